"""Restart of an agent process: the ``held`` queryable and the rejoin of a run under way.

Mixed into :class:`hanes_agents.runtime.host.Host`.  Every process answers queries on
``host/<id>/held`` with its step and what it holds of every agent; a restarted process
asks them all and starts from the freshest state anyone holds of its agents.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import zenoh

from hanes_agents.agent import Group
from hanes_agents.runtime.state import HostState
from hanes_bus import codec


class Rejoin(HostState):
    def _on_held_query(self, query: zenoh.Query) -> None:  # Zenoh thread
        """Reply with this process's step and what it holds of every agent (its own included)."""
        grp = self.grp
        if grp is None:
            return
        try:
            held = {}
            for j in range(self.sc.N):
                q = int(np.argmax(grp.held_step[:, j])) if grp.G else 0
                held[self.sc.agents[j].id] = [int(grp.held_step[q, j]), grp.held[q, j].copy()]
            for q, a in enumerate(self.ids):
                held[a] = [int(self.k_now), grp.x[q].copy()]
            body = {"step": int(self.k_now), "held": held, "t0": self.start_at}
            query.reply(
                self.keys.host(self.host_id, "held"),
                codec.encode("held", self.host_id, 1, self.k_now, self.k_now * self.sc.dt, body),
            )
        except Exception as exc:  # never into Zenoh's thread
            print(f"hanes host: held query failed: {exc}", file=sys.stderr)

    def _resync(self, grp: Group) -> int:
        """A restarted process joins the run: the step it starts at, and the states it starts from.

        Asks every process (queryable ``host/*/held``) for its step and what it holds; our
        agents restart from the freshest value anyone holds of them (the plant did not stop),
        and their neighbours' values are the freshest held too.  Starts two steps after the
        newest step reported, so the messages it waits for are sent after it subscribed.
        """
        sc, k = self.sc, self.keys
        best: dict[str, tuple[int, np.ndarray]] = {}
        newest = -1
        t0 = None
        deadline = time.monotonic() + self.opts.startup_timeout
        while newest < 0 and time.monotonic() < deadline:
            replies = self.session.get(
                f"hanes/{k.run_id}/host/*/held",
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=2.0,
            )
            for reply in replies:
                if reply.ok is None:
                    continue
                try:  # the replier's process is named by its key (host/<id>/held)
                    _, owner, _ = k.parse(str(reply.ok.key_expr))
                except ValueError:
                    continue
                msg = self.decoder.try_decode(reply.ok.payload.to_bytes(), self.schema.checker("host", owner, "held"))
                if msg is None or msg.sender in self.ids:
                    continue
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
        if self.opts.mode == "realtime":
            if t0 is None:
                raise TimeoutError("the running processes did not report the run's start time")
            self.start_at = t0
            k0 = min(math.ceil((time.time() - t0) / self.period) + 2, sc.steps - 1)
        for q, a in enumerate(self.ids):
            if a in best:
                grp.x[q] = best[a][1]
                grp.x_hat[q] = best[a][1]
        for j, a in enumerate(x.id for x in sc.agents):
            if a in best:
                grp.held[:, j] = best[a][1]
                grp.held_step[:, j] = best[a][0]
        grp.heard_at[:] = k0
        for a in self.since:
            self.since[a] = k0 - self.dmin_of(a)
        self.first_step = k0
        self.gone_log.append({"agent": ",".join(self.ids), "step": k0, "why": f"rejoined (restart {self.opts.rejoin})"})
        return k0
