"""Restart of an agent process: the held-value queries every process answers, and the rejoin.

Every process answers queries on ``host/<id>/held`` with its step and what it holds of
every agent; a restarted process asks them all and starts from the freshest state anyone
holds of its agents.  Queries wait in a Zenoh channel and are answered on the event loop
(:meth:`Rejoin.answer`, at every progress status and every look of a wait), never on
Zenoh's thread.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import zenoh

from hanes_agents.agent import Group
from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.clock import StepClock
from hanes_agents.runtime.host.orders import LauncherOrders
from hanes_agents.runtime.host.peers import Peers
from hanes_agents.runtime.host.receive import Receiver
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.scenario import Scenario
from hanes_bus import codec


class Rejoin:
    def __init__(
        self,
        sc: Scenario,
        topo: Topology,
        bus: HostBus,
        receiver: Receiver,
        peers: Peers,
        orders: LauncherOrders,
        clock: StepClock,
    ):
        self.sc, self.topo, self.bus, self.receiver = sc, topo, bus, receiver
        self.peers, self.orders, self.clock = peers, orders, clock
        self.grp: Group | None = None  # answered from once the step loop has a group

    def serve(self, grp: Group) -> None:
        self.grp = grp

    def answer(self) -> None:
        """Reply to the held-value queries waiting (none before the loop has a group)."""
        while (query := self.bus.held_queries.try_recv()) is not None:
            if self.grp is None:
                continue  # nothing held yet: the query ends unanswered, as it is dropped
            try:
                self._reply(query, self.grp)
            except Exception as exc:  # a failed reply is this query's, not the run's
                print(f"hanes host: held query failed: {exc}", file=sys.stderr)

    def _reply(self, query: zenoh.Query, grp: Group) -> None:
        """This process's step and what it holds of every agent (its own included)."""
        k_now, names = int(self.clock.k), self.topo.names
        held: dict[str, list] = {names[j]: [s, x] for j, (s, x) in grp.held_snapshot().items()}
        for q, a in enumerate(self.topo.ids):
            held[a] = [k_now, grp.x[q].copy()]
        body = {"step": k_now, "held": held, "t0": self.orders.start_at}
        host = self.topo.host_id
        query.reply(self.bus.keys.host(host, "held"), codec.encode("held", host, 1, k_now, k_now * self.sc.dt, body))

    def resync(self, grp: Group, startup_timeout: float, realtime: bool, period: float, restart: int) -> int:
        """A restarted process joins the run: the step it starts at, and the states it starts from.

        Asks every process (queryable ``host/*/held``) for its step and what it holds; our
        agents restart from the freshest value anyone holds of them (the plant did not stop),
        and their neighbours' values are the freshest held too.  Starts two steps after the
        newest step reported, so the messages it waits for are sent after it subscribed.
        """
        sc, k = self.sc, self.bus.keys
        decoder, schema = self.receiver.decoder, self.receiver.schema
        best: dict[str, tuple[int, np.ndarray]] = {}
        newest = -1
        t0 = None
        deadline = time.monotonic() + startup_timeout
        while newest < 0 and time.monotonic() < deadline:
            replies = self.bus.session.get(
                f"hanes/{k.run_id}/host/*/held",
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=2.0,
            )
            answers: dict[str, dict[bytes, codec.Message]] = {}  # per replier: its distinct answers
            for reply in replies:
                if reply.ok is None:
                    continue
                try:  # the replier's process is named by its key (host/<id>/held)
                    _, owner, _ = k.parse(str(reply.ok.key_expr))
                except ValueError:
                    continue
                data = reply.ok.payload.to_bytes()
                msg = decoder.try_decode(data, schema.checker("host", owner, "held"))
                if msg is not None and owner is not None and msg.sender not in self.topo.ids:
                    answers.setdefault(owner, {})[data] = msg
            for owner, got in answers.items():
                if len(got) > 1:  # a process answers a query once: the other is a second sender's
                    self.receiver.integrity.held_conflict(owner, len(got), self.clock.k)
                    continue
                (msg,) = got.values()
                newest = max(newest, int(msg.body["step"]))
                t0 = msg.body.get("t0") if msg.body.get("t0") is not None else t0
                for a, (s_, x) in msg.body["held"].items():
                    if s_ >= 0 and (a not in best or s_ > best[a][0]):
                        best[a] = (int(s_), np.asarray(x, dtype=float))
            if newest < 0:
                time.sleep(0.2)
        if newest < 0:
            raise TimeoutError("no running agent process answered (host/*/held): nothing to rejoin")
        k0 = min(newest + 2, sc.steps - 1)
        if realtime:
            if t0 is None:
                raise TimeoutError("the running processes did not report the run's start time")
            self.orders.adopt_start(t0)
            k0 = min(math.ceil((time.time() - t0) / period) + 2, sc.steps - 1)
        own = {q: best[a][1] for q, a in enumerate(self.topo.ids) if a in best}
        held = {j: best[a.id] for j, a in enumerate(sc.agents) if a.id in best}
        grp.resume_from(own, held, k0)
        self.peers.rejoin_at(k0)
        self.clock.first = k0
        self.peers.note({"agent": ",".join(self.topo.ids), "step": k0, "why": f"rejoined (restart {restart})"})
        return k0
