"""An agent process: one or more agents of a scenario on one Zenoh session, in lockstep.

Each hosted agent has its own publishers and liveliness token; the hosted agents'
arithmetic is one vectorised :class:`~hanes_agents.agent.Group` (the same code as the
reference simulator, so the trajectory is the same bit for bit).

Phases of a run:

1. **hello**: subscribe, then announce.  A process's first agent's hello lists the agents
   the process has heard; its other agents' hellos name only their process, and go out
   every ``HELLO_FULL_EVERY``-th round while a process that hears the first lacks them (at
   256 agents a process, every agent's hello every round swamped the processes); an agent
   starts once every neighbour (in or out) has said it hears it, so nobody publishes
   before its listeners are subscribed.
2. **nash**: the gains.  ``coupled`` is computed distributedly, one Jacobi sweep per
   round: a host publishes its agents' ``P_i`` and update size, takes its in-neighbours'
   ``P_j`` of the same round and stops when every agent's update is below ``tol`` — the
   same sweeps, in the same order, as the single-process solver.  Other solvers are
   solved locally (every host gets the same answer).
3. **steps**: a conservative barrier.  Each process publishes one step message per step
   for all its agents (a state, or a tick where the trigger did not fire).  Step k needs,
   from each in-neighbour j, its entry for step ``k - d_ji``.  Whether a state is lost is
   the shared seeded decision of :mod:`hanes_bus.link`.
4. **result**: each agent publishes its trajectory and counters for the launcher, then
   waits for the launcher's ``stop``.

On the way the process sends its completed rows in batches (``host/<id>/rows``, about once
a second, and before anything ends it early), so a run that fails keeps its data
(:mod:`hanes_agents.runtime.checkpoints`).  A control or state that is not finite stops
the process at that step, as it stops ``hanes simulate``: it says so to the launcher
(status ``stopped``), which halts every process at that step (control ``halt``), so all
agents' data ends where the simulation's does.  SIGTERM ends it after a last batch.

The step loops are in :mod:`hanes_agents.runtime.loops`, the network layer (message fates,
lost neighbours, process faults) in :mod:`hanes_agents.runtime.network`, and the rejoin of a
restarted process in :mod:`hanes_agents.runtime.rejoin`.
"""

from __future__ import annotations

import asyncio
import gc
import itertools
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
import zenoh.ext

from hanes_agents.agent import Group, build_plant, nonfinite_reason
from hanes_agents.nash import (
    Strategy,
    solve,
)
from hanes_agents.runtime import step_message
from hanes_agents.runtime.distributed_nash import DistributedNash
from hanes_agents.runtime.loops import StepLoops
from hanes_agents.runtime.messages import RunSchema
from hanes_agents.runtime.network import FROZEN_S, REJOIN_SLACK, NetworkLayer, PeerLost
from hanes_agents.runtime.rejoin import Rejoin
from hanes_agents.runtime.state import StateCopy
from hanes_agents.runtime.telemetry import RecordLayout
from hanes_agents.scenario import Scenario
from hanes_bus import codec
from hanes_bus.auth import load_credentials
from hanes_bus.bridge import AsyncInbox, hand_over
from hanes_bus.fifo import FifoInbox
from hanes_bus.keys import LAUNCHER_ID, RECORDER_ID, RunKeys
from hanes_bus.link import LinkLayer
from hanes_bus.liveliness import declare_alive, watch_alive
from hanes_bus.session import client_config, open_session

HELLO_PERIOD_S = 0.05
HELLO_FULL_EVERY = 4  # rounds: a process's other agents' hellos go out every 4th round only
EVENT_CACHE = 10_000  # jump events kept per agent for late recorders
SWITCH_INTERVAL_S = 1e-4
CHECKPOINT_S = 1.0  # how often the completed rows go to the launcher
TELEMETRY_PERIOD_S = 0.02  # how often the telemetry rows go to the recorder (a live viewer redraws at ~30 Hz)


class Halted(RuntimeError):
    """The launcher halted the run at a step (another process stopped there); we completed it."""


class NonFinite(RuntimeError):
    """A hosted agent's control or state left the finite numbers at ``step``."""

    def __init__(self, agents: list[str], step: int, dt: float):
        super().__init__(nonfinite_reason(agents, step, dt))
        self.agents, self.step = agents, step


@dataclass
class Options:
    connect: Sequence[str]
    run_id: str
    startup_timeout: float = 30.0
    step_timeout: float = 10.0  # silence from a needed neighbour that counts as lost
    stop_timeout: float = 3600.0  # after the result: wait for stop, or for the launcher's token to vanish
    on_peer_loss: str = "stop"  # stop | continue (hold its last value, treat its messages as lost)
    lease_ms: int | None = None
    mode: str = "lockstep"  # lockstep | realtime
    time_scale: float = 1.0  # realtime: wall seconds per simulated second
    rt_priority: int = 0  # realtime: SCHED_FIFO priority for this process (0 = leave as is)
    telemetry: bool = False  # publish every step's x, u, e, V for a recorder
    rejoin: int = 0  # > 0: this is the n-th restart of these agents, joining a run under way
    zenoh_config: Path | None = None  # base Zenoh config file (TLS, access control)
    launcher_grace: float = 15.0  # after the result: how long the launcher's token may be gone (router away)
    auth_file: Path | None = None  # credentials for a run's embedded router (hanes_bus.auth)


@dataclass
class _Peer:
    """What this host knows about one other agent."""

    buffer: list[tuple[int, StateCopy]] = field(
        default_factory=list
    )  # (send step, state or None = heartbeat), not yet filed
    walls: list[float] = field(default_factory=list)  # real time: wall time each buffered message was sent
    max_step: int = -1  # newest send step received (a publisher's messages arrive in order)
    heard: set[str] = field(default_factory=set)
    hello: bool = False
    ready: bool = False  # its handshake is done
    host: str | None = None  # host id of the process that publishes its steps
    nash: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)  # round -> (P, delta)


class Host(NetworkLayer, StepLoops, Rejoin, DistributedNash):
    """Runs the agents ``ids`` of ``sc``; :meth:`run` returns when the launcher says stop."""

    def __init__(self, sc: Scenario, ids: Sequence[str], opts: Options):
        self.sc, self.opts = sc, opts
        self.keys = RunKeys(opts.run_id)
        self.idx = sorted(sc.index(a) for a in ids)
        self.idx_arr = np.array(self.idx, dtype=np.int32)
        self.ids = [sc.agents[i].id for i in self.idx]
        self.hosted = set(self.idx)
        self.plant = build_plant(sc)
        uses = self.plant.uses
        self.in_nb = {i: [int(j) for j in self.plant.in_links(i)] for i in self.idx}
        self.out_nb = {i: [int(j) for j in np.flatnonzero(uses[:, i])] for i in self.idx}
        remote = {j for i in self.idx for j in self.in_nb[i] + self.out_nb[i]} - self.hosted
        self.remote_ids = {sc.agents[j].id: j for j in sorted(remote)}
        self.peers = {sc.agents[j].id: _Peer() for j in range(sc.N) if j not in self.hosted}
        self.host_id = self.ids[0]  # names this process's batched step messages
        self.remote_in = {sc.agents[j].id for i in self.idx for j in self.in_nb[i]} - set(self.ids)
        self.host_subs = {}
        self.decoder = codec.Decoder()
        self.schema = RunSchema(sc)
        self.layout = RecordLayout.of(sc, self.plant)  # of its telemetry records
        self.owner_of: dict[str, str] = dict.fromkeys(self.ids, self.ids[0])  # agent -> its process (host id)
        self.claims: dict[str, tuple[int, ...]] = {}  # process -> the agents of its step messages last found its own
        self.link = LinkLayer(sc.seed, sc.faults, horizon=sc.steps)
        self.seq: dict[tuple[str, str], int] = {}
        self.host_seq = 0
        self.tel_rows: list[np.ndarray] = []  # telemetry rows not yet sent (steps tel_first ..)
        self.tel_first = 0
        self.tel_sent_at = time.monotonic()
        self.host_seq_rows = 0
        self.drops = []  # (src, dst) of the messages dropped in this step
        self.delays: list[list[float]] = []  # [src, dst, sent step, delay in steps] of the states delivered
        self.counts = {"foreign": 0}  # samples outside the key schema
        self.stop_requested = False
        self.launcher_gone = False
        self.launcher_seen = False  # a launcher's token was seen: someone collects the result
        self.recorder_seen = False  # the recorder's token was seen: its subscriptions are up
        self.start_at = None
        self.dead = set()  # remote agents whose liveliness token is gone
        self.gone = set()  # remote agents not waited for (dead, or the barrier stalled on them)
        self.gone_log = []
        self.id_index = {a.id: i for i, a in enumerate(sc.agents)}
        self.row_of = {i: q for q, i in enumerate(self.idx)}
        self.listeners = {j: [i for i in self.idx if j in self.in_nb[i]] for j in range(sc.N)}
        self.remote_links = {}
        for i in self.idx:
            for j in self.in_nb[i]:
                if j not in self.hosted:
                    self.remote_links.setdefault(sc.agents[j].id, []).append((j, i))
        self.since = dict.fromkeys(self.remote_links, 0)  # first send step waited for
        self.dmin = {}
        self.k_now = 0
        self.late = 0  # copies that arrived after their step (from a sender that fell behind)
        self.period = sc.dt * opts.time_scale
        # a restarted process's messages come from a new publisher: "<id>~r<n>" in ledgers
        self.life = f"~r{opts.rejoin}" if opts.rejoin else ""
        # scheduled process faults of the hosted agents, by step (executed by this process on itself)
        self.faults_at = {round(f.t / sc.dt): f for f in sc.faults.agent_faults if f.agent in self.hosted}
        self.grp = None
        self.first_step = 0
        self.frozen = False  # this process was stopped: catch up before the next step
        self.stats = {}
        self.done_to = -1  # the last step completed
        self.halt_at: int | None = None  # the launcher halts the run: complete this step, then stop
        self.rows_from = 0  # the first completed row not yet sent to the launcher
        self.rows_sent_at = time.monotonic()
        self.rows_final = False  # the last batch was sent (the process is stopping)

    # -- bus ------------------------------------------------------------------------------

    def _log(self, step: int, text: str, level: str = "INFO") -> None:
        """A line of this process's log: to its stderr (``logs/host-<id>.log``) and, as an event
        of its first agent, into the recording."""
        print(f"{time.strftime('%H:%M:%S')} host {self.host_id} step {step}: {text}", file=sys.stderr, flush=True)
        a = self.ids[0]
        self._send(a, "event", "log", step, {"step": step, "agent": a, "level": level, "text": text[:1000]})

    def _send(self, agent: str, topic: str, kind: str, step: int, body: dict[str, Any]) -> None:
        # one sequence per publisher (agent and topic), so a receiver sees gaps as losses
        seq = self.seq[(agent, topic)] = self.seq.get((agent, topic), 0) + 1
        data = codec.encode(kind, agent + self.life, seq, step, step * self.sc.dt, body)
        self.pubs[agent][topic].put(data)

    def _send_batch(self, step: int, bc: np.ndarray, x: np.ndarray, jc: np.ndarray) -> None:
        """This process's step message: one per step for all hosted agents (``bc``: who broadcast;
        ``jc``: their jump counts, so that receivers can tell a value from after a jump)."""
        self.host_seq += 1
        # only the states that were broadcast travel; the others' entries are heartbeats
        self.step_pub.put(step_message.encode(self.host_seq, step, time.time(), self.idx_arr, bc, jc, x[bc]))

    @staticmethod
    def _cached(session: zenoh.Session, key: str, samples: int) -> zenoh.ext.AdvancedPublisher:
        return zenoh.ext.declare_advanced_publisher(
            session,
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            cache=zenoh.ext.CacheConfig(max_samples=samples),
            publisher_detection=True,
        )

    def _telemetry(self, grp: Group, k: int) -> None:
        """Step k's row of every hosted agent, for ``hanes record``: kept, and sent with the
        rows before it every ``TELEMETRY_PERIOD_S`` (one message per process, not per step)."""
        if not self.opts.telemetry:
            self.drops, self.delays = [], []
            return
        if self.tel_rows and k != self.tel_first + len(self.tel_rows):  # not the next step: a record holds a run
            self._send_telemetry()
        if not self.tel_rows:
            self.tel_first = k
        self.tel_rows.append(
            self.layout.pack(
                grp.rec_x[k],
                grp.rec_u[k],
                grp.rec_e[k],
                grp.rec_V[k],
                grp.rec_mode[k],
                grp.rec_bc[k],
                np.full(grp.G, time.time()),
                grp.held[grp.rows[:, None], grp.nbr],  # what step k's errors were made of
                grp.held_step[grp.rows[:, None], grp.nbr],
                None if grp.rec_P_hat is None else grp.rec_P_hat[k],
            )
        )
        if k >= self.sc.steps - 1 or time.monotonic() - self.tel_sent_at >= TELEMETRY_PERIOD_S:
            self._send_telemetry()

    def _send_telemetry(self) -> None:
        """The telemetry rows kept so far, in one record (steps first .. first + S - 1), with the
        messages dropped and delayed since the last one."""
        self.tel_sent_at = time.monotonic()
        if not self.tel_rows:
            return
        assert self.record_pub is not None  # declared in run() whenever telemetry is on
        first, S = self.tel_first, len(self.tel_rows)
        body = {
            "ids": self.ids,
            "first": first,
            "rows": np.stack(self.tel_rows),
            "drops": self.drops,
            "delays": self.delays,
        }
        # a record numbers the steps it holds: sequence number first + 1 for step first, so that
        # a restart's gap shows as missing steps and a resent step as a duplicate
        data = codec.encode("record", self.host_id, first + 1, first + S - 1, (first + S - 1) * self.sc.dt, body)
        self.record_pub.put(data)
        self.tel_rows, self.drops, self.delays = [], [], []

    def _step_done(self, grp: Group, k: int) -> None:
        """Step k is computed (or coasted): check it is finite, record it, maybe send a batch of rows."""
        if bad := grp.nonfinite(k):
            raise NonFinite([self.ids[q] for q in bad], k, self.sc.dt)
        self.done_to = k
        self._telemetry(grp, k)
        if self.halt_at is not None and k >= self.halt_at:
            raise Halted(
                f"halted by the launcher after step {k} (another agent stopped the run at step {self.halt_at})"
            )
        if time.monotonic() - self.rows_sent_at > CHECKPOINT_S:
            self._checkpoint(grp)

    def _checkpoint(self, grp: Group, final: bool = False) -> None:
        """Send the rows completed since the last batch (``final``: the process is stopping)."""
        if self.opts.telemetry:
            self._send_telemetry()  # whenever the rows go out, the telemetry goes with them
        s0, s1 = self.rows_from, self.done_to + 1
        self.rows_sent_at = time.monotonic()
        if s1 <= s0 and not final:
            return
        s1 = max(s1, s0)
        body = {
            "ids": self.ids,
            "first": min(s0, self.sc.steps - 1),
            "final": final,
            "x": grp.rec_x[s0:s1],
            "u": grp.rec_u[s0:s1],
            "e": grp.rec_e[s0:s1],
            "V": grp.rec_V[s0:s1],
            "mode": grp.rec_mode[s0:s1],
            "bc": grp.rec_bc[s0:s1],
        }
        self.host_seq_rows += 1
        self.rows_final = final
        data = codec.encode("rows", self.host_id, self.host_seq_rows, max(0, s1 - 1), (s1 - 1) * self.sc.dt, body)
        self.rows_pub.put(data)
        self.rows_from = s1

    def _absorb(self, item: tuple[str, bytes]) -> None:
        """File one received sample (a handler error is counted by the inbox)."""
        key, data = item
        try:
            kind, agent_id, topic = self.keys.parse(key)
        except ValueError:
            self.counts["foreign"] += 1
            return
        if kind == "control":
            msg = self.decoder.try_decode(data, self.schema.checker(kind, agent_id, topic))
            if msg is not None and topic == "stop":
                self.stop_requested = True
            elif msg is not None and topic == "start":
                self.start_at = float(msg.body["t0"])
            elif msg is not None and topic == "halt":
                self.halt_at = int(msg.body["step"])
                self.inbox.wake()  # a barrier waiting for a stopped process gives up now
            return
        msg = self.decoder.try_decode(data, self.schema.checker(kind, agent_id, topic))
        if msg is None:
            return
        if kind == "host":
            if topic == "nash" and agent_id is not None and agent_id != self.host_id:
                self._absorb_nash(agent_id, msg)
            return
        if agent_id not in self.peers:
            return
        peer = self.peers[agent_id]
        if topic == "hello":
            host = msg.body.get("host")
            if not peer.hello and agent_id in self.remote_in and host is not None and host not in self.fifo:
                # subscribe before we say we heard it: only then may it start stepping
                self.fifo.subscribe(host, self.keys.host(host))
            peer.hello = True
            if host is not None and self.owner_of.get(agent_id) != host:
                self.owner_of[agent_id] = host  # the process that speaks for this agent from now on
                self.claims.clear()
            peer.host = host
            if "heard" in msg.body:  # its process's first agent: for the whole process
                peer.heard = set(msg.body["heard"])
            peer.ready = bool(msg.body.get("ready", False))

    def _absorb_nash(self, host: str, msg: codec.Message) -> None:
        """A process's round of the distributed coupled iteration, for each of its agents: it
        may speak for the agents its hellos named (``owner_of``), and no others."""
        ids = list(msg.body["ids"])
        if (why := RunSchema.owns(ids, host, self.owner_of)) is not None:
            self.decoder.refuse(msg, why)
            return
        r, delta = int(msg.body["round"]), float(msg.body["delta"])
        for q, a in enumerate(ids):
            if a in self.peers:
                self.peers[a].nash[r] = (msg.body["P"][q], delta)

    def _absorb_batch(self, msg: step_message.StepMessage) -> None:
        """One process's step message: every hosted agent's state, or a tick where it did not broadcast."""
        agents = self.sc.agents
        bc, jc = msg.bc, msg.jc
        row = -1  # where agent q's state is in msg.x (the broadcast ones only)
        for q, j in enumerate(msg.agents):
            sent = bc[q]
            row += sent
            a = agents[j].id
            peer = self.peers.get(a)
            if peer is None or a not in self.remote_links:
                continue
            if msg.step <= peer.max_step and a not in self.gone:
                continue  # an old copy (e.g. a restarted sender's first messages overlap)
            since = self.since.get(a)
            if since is not None and msg.step < since:
                continue  # from before we (re)joined
            peer.max_step = max(peer.max_step, msg.step)
            peer.buffer.append((msg.step, (msg.x[row], jc[q]) if sent else None))
            if self.opts.mode == "realtime":
                peer.walls.append(msg.wall)
            if a in self.gone and a not in self.dead and msg.step >= self.k_now - self.dmin.get(a, 0) - REJOIN_SLACK:
                # recent again (resumed, restarted, reconnected): wait for it from our next step on;
                # it is at most REJOIN_SLACK steps behind and needs nothing we have not sent
                self.gone.discard(a)
                self.since[a] = max(msg.step, self.k_now + 1 - self.dmin.get(a, 0))
                self.gone_log.append({"agent": a, "step": self.k_now, "why": "back"})

    def _drain(self) -> None:
        """Everything that waits: the control plane's inbox, then the step messages' channels."""
        self.inbox.drain(self._absorb)
        self.fifo.take(self._absorb_step)

    def _absorb_step(self, channel: str, key: str, data: bytes) -> None:
        """One sample from a step channel (``channel``: the sender process; ``*``: any, from its key)."""
        host: str | None = channel
        if host == "*":
            try:
                _, host, _ = self.keys.parse(key)
            except ValueError:
                host = None
        if host is None:
            self.counts["foreign"] += 1
            return
        try:
            msg = step_message.decode(data, self.sc.N, self.sc.n, self.sc.steps)
        except step_message.StepError as err:
            self.decoder.refuse_from(host, "step", str(err), err.reason)
            return
        claim = msg.agents
        if self.claims.get(host) != claim:
            # a restarted process missed the hellos: a process then owns the agents it speaks for first
            ids = [self.sc.agents[j].id for j in claim]
            why = RunSchema.owns(ids, host, self.owner_of, first_claim=bool(self.opts.rejoin))
            if why is not None:
                self.decoder.refuse_from(host, "step", why)
                return
            self.claims[host] = claim
        self.decoder.ok += 1
        self._absorb_batch(msg)

    async def _wait(
        self,
        ready: Callable[[], bool],
        what: str,
        timeout: float,
        missing: Callable[[], int] | None = None,
        blocking: Callable[[], Iterable[str]] | None = None,
        channel: Callable[[], str | None] | None = None,
    ) -> None:
        """Process messages until ``ready()`` is true; PeerLost / TimeoutError otherwise.

        ``missing()``, if given, counts the messages still needed, so the inbox wakes this
        task once they are all there instead of once per message.  ``blocking()`` names
        the lost agents whose messages are still needed (default: every lost agent); a
        lost agent whose messages have all arrived (a leader that finished) is no failure.
        ``channel()``, if given, names the step channel (a sender process) whose message is
        awaited: the wait blocks on that channel, with the GIL released, instead of on the
        inbox (a liveliness change, a control message or 0.5 s wake it up anyway).
        """
        deadline = time.monotonic() + timeout
        last = time.monotonic()
        while True:
            self._drain()
            if ready():
                return
            now = time.monotonic()
            if now - last > FROZEN_S:  # we were stopped (SIGSTOP) or starved: that time was not spent waiting
                deadline += now - last
                # Real time: the plant went on meanwhile, so catch up by coasting.  Lockstep: a
                # scheduled pause announces itself (NetworkLayer._fault); a gap alone may be a
                # starved process on a loaded machine, and coasting then would change the run.
                if self.opts.mode == "realtime":
                    self.frozen = True
            last = now
            if self.halt_at is not None and self.k_now > self.halt_at and self.done_to < self.sc.steps - 1:
                raise Halted(f"halted by the launcher at step {self.k_now} while waiting for {what}")
            stuck = sorted(blocking() if blocking else self.dead)
            if stuck and self.opts.on_peer_loss == "stop":
                raise PeerLost(f"{', '.join(stuck)} disappeared while waiting for {what}")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {what} within {timeout:g} s")
            name = channel() if channel is not None else None
            if name is not None and name in self.fifo:
                self.fifo.block(name, min(left, 0.5), self._absorb_step)
                await asyncio.sleep(0)  # what the block held back: a liveliness change, SIGTERM
            else:
                await self.inbox.wait(min(left, 0.5), max(1, missing()) if missing else 1)

    def _on_alive(self, agent_id: str, alive: bool) -> None:  # Zenoh thread
        hand_over(self.loop, self._alive_changed, agent_id, alive)
        self.fifo.wake()  # a barrier blocked on a channel: let the loop see it now

    def _alive_changed(self, agent_id: str, alive: bool) -> None:
        if agent_id == RECORDER_ID:
            self.recorder_seen = self.recorder_seen or alive
        elif agent_id == LAUNCHER_ID:
            self.launcher_gone = not alive
            self.launcher_seen = self.launcher_seen or alive
        elif agent_id in self.remote_ids:
            if alive:
                self.dead.discard(agent_id)
            else:
                self.dead.add(agent_id)
                self._mark_gone([agent_id], "liveliness", self.k_now)
                self.inbox.wake()  # a barrier waiting for it must not sleep on until its next timeout

    # -- phases ---------------------------------------------------------------------------

    async def _hello(self) -> None:
        mine, first = set(self.ids), self.ids[0]

        def lead(p: _Peer) -> _Peer:  # the agent that speaks for p's process: its first
            return self.peers.get(p.host, p) if p.host is not None else p

        def leads() -> list[_Peer]:  # one per process heard from (and the agents not heard yet)
            return list({id(q): q for q in map(lead, self.peers.values())}.values())

        def ready() -> bool:  # every other agent hears all of ours (so it has subscribed)
            # checked after every hello that arrives: one subset test per process, not per
            # agent (at 4 x 256 agents, per agent was seconds a round)
            return all(p.hello for p in self.peers.values()) and all(mine <= q.heard for q in leads())

        async def announce() -> None:
            # Until every agent, us included, has finished its handshake: then nobody
            # needs our hellos any more, and they would only wake every process.
            for rounds in itertools.count():
                heard = [a for a, p in self.peers.items() if p.hello]
                me_ready = ready()
                self._send(first, "hello", "hello", 0, {"heard": heard, "ready": me_ready, "host": self.host_id})
                if rounds % HELLO_FULL_EVERY == 0:
                    # Our other agents' hellos, on demand: while a process that hears our
                    # first agent (so it is subscribed) lacks some of them, as its first
                    # agent's hello says.  Sent every round to everyone, they cost every
                    # process a decode each, 3 x 256 every 50 ms at 4 x 256 agents, and a
                    # process fell so far behind that its session was dropped (its agents "disappeared").
                    hearing = [q for q in leads() if first in q.heard]
                    for a in self.ids[1:]:
                        if any(a not in q.heard for q in hearing):
                            self._send(a, "hello", "hello", 0, {"ready": me_ready, "host": self.host_id})
                if me_ready and all(lead(p).ready for p in self.peers.values()):
                    return
                await asyncio.sleep(HELLO_PERIOD_S)

        self._announcer = asyncio.ensure_future(announce())
        try:
            await self._wait(ready, "hello from every agent", self.opts.startup_timeout)
        except TimeoutError as exc:  # say who is missing: a process that never came, or one slow to hear us
            silent = sorted(a for a, p in self.peers.items() if not p.hello)
            deaf = sorted({str(p.host) for p in self.peers.values() if p.hello and not mine <= lead(p).heard})
            why = (
                f"; no hello from {len(silent)} agents ({', '.join(silent[:8])}{', ...' if len(silent) > 8 else ''})"
                if silent
                else ""
            )
            why += f"; processes that have not heard all of ours: {', '.join(deaf)}" if deaf else ""
            raise TimeoutError(f"{exc}{why}") from None

    def _status(self, grp: Group, k: int) -> None:
        """Progress for the launcher: this host's step and message counts so far."""
        tot = self.link.totals()
        self._send(
            self.ids[0],
            "status",
            "progress",
            k,
            {"agents": self.ids, "sent": grp.links_sent, "dropped": tot.get("dropped", 0)},
        )

    def _results(self, grp: Group, strategy: Strategy, wall: dict[str, float]) -> None:
        link_stats = self.link.stats()
        for q, i in enumerate(self.idx):
            a = self.ids[q]
            mine = {k: v for k, v in link_stats.items() if k.endswith(f"->{i}")}
            body = {
                "index": i,
                "first_step": self.first_step,
                "x": grp.rec_x[:, q].copy(),
                "u": grp.rec_u[:, q].copy(),
                "e": grp.rec_e[:, q].copy(),
                "V": grp.rec_V[:, q].copy(),
                "broadcast": grp.rec_bc[:, q].copy(),
                "jumps": [jp for jp in grp.jumps if jp["agent"] == a],
                "mode_switches": [sw for sw in grp.mode_switches if sw["agent"] == a],
                "mode": grp.rec_mode[:, q].copy(),
                "gone_log": self.gone_log,
                "stale": grp.stale if q == 0 else 0,  # per process; counted once
                "late": self.late if q == 0 else 0,
                "duplicated": int(sum(v["duplicated"] for v in mine.values())),
                "events": [ev for ev in grp.events if ev["agent"] == a],
                "declined": int(grp.declined[q]),
                "broadcasts": int(grp.broadcasts[q]),
                "links_sent": int(grp.out_degree[q] * grp.rec_bc[:, q].sum()),
                "delivered": int(sum(v["delivered"] for v in mine.values())),
                "dropped": int(sum(v["dropped"] for v in mine.values())),
                "links": mine,
                "nash": {
                    "solver": strategy.solver,
                    "residual": strategy.residual,
                    "iterations": strategy.iterations,
                    "distributed": bool(strategy.info.get("distributed", False)),
                },
                "wall": wall,
                "codec": {
                    **self.decoder.counts,
                    **self.counts,
                    "garbage": self.inbox.refused + self.fifo.refused,
                    "handler_errors": self.inbox.handler_errors + self.fifo.handler_errors,
                    "rejected": dict(self.decoder.invalid),
                    "last_rejected": self.decoder.last_invalid,
                },
                "timing": self.stats.get("timing"),
                "profile": self.stats.get("profile"),
                "states": int(grp.broadcasts[q]),
                "ticks": 0 if self.opts.mode == "realtime" else int(self.sc.steps - grp.broadcasts[q]),
            }
            if grp.rec_P_hat is not None:
                body["P_hat"] = grp.rec_P_hat[:, q].copy()
            self._send(a, "result", "result", self.sc.steps, body)

    async def _await_stop(self) -> None:
        """After the result: wait for ``stop``, or for the launcher's token to vanish for good.

        A token also vanishes while the router is away; the result stays in the advanced
        publisher's cache, so wait ``launcher_grace`` s for the launcher to come back.
        """
        while True:
            if not self.launcher_seen:  # agents started by hand and no `hanes run` to collect: do not wait an hour
                try:
                    await self._wait(
                        lambda: self.stop_requested or self.launcher_seen,
                        "a launcher",
                        self.opts.startup_timeout,
                        blocking=list,
                    )
                except TimeoutError:
                    print(
                        f"hanes host {','.join(self.ids)}: no launcher (hanes run) appeared within {self.opts.startup_timeout:g} s "
                        "to collect the result; leaving (a recorder, if one ran, has the run)",
                        file=sys.stderr,
                    )
                    return
                if self.stop_requested:
                    return
            await self._wait(
                lambda: self.stop_requested or self.launcher_gone,
                "stop from the launcher",
                self.opts.stop_timeout,
                blocking=list,
            )
            if self.stop_requested:
                return
            try:
                if self.opts.launcher_grace <= 0:
                    return
                await self._wait(
                    lambda: self.stop_requested or not self.launcher_gone,
                    "the launcher to come back",
                    self.opts.launcher_grace,
                    blocking=list,
                )
            except TimeoutError:
                return  # it is gone: nobody is left to collect the result

    # -- main -----------------------------------------------------------------------------

    async def run(self) -> str | None:
        """The whole life of the process; returns why it stopped early (``None``: it did not)."""
        # Zenoh's threads need the GIL for every callback; the default 5 ms switch interval
        # would let the step loop keep it for that long while a message waits.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        if self.opts.mode == "realtime" and self.opts.rt_priority > 0:
            # before the session opens, so Zenoh's threads inherit it; needs CAP_SYS_NICE
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.opts.rt_priority))
            except (PermissionError, OSError) as err:
                print(
                    f"hanes host {','.join(self.ids)}: cannot use SCHED_FIFO ({err}); normal priority", file=sys.stderr
                )
        self.loop = asyncio.get_running_loop()
        # SIGTERM (the launcher ending the run early): leave through the finally below, which
        # sends the launcher our last completed rows
        task = asyncio.current_task()
        assert task is not None  # asyncio.run runs this coroutine as a task
        self.loop.add_signal_handler(signal.SIGTERM, task.cancel)
        self.inbox = AsyncInbox(self.loop, accept=codec.plausible)  # garbage is counted, never queued
        auth = load_credentials(self.opts.auth_file) if self.opts.auth_file is not None else None
        session = open_session(
            client_config(list(self.opts.connect), lease_ms=self.opts.lease_ms, file=self.opts.zenoh_config, auth=auth)
        )
        subs: list[zenoh.Subscriber[None] | zenoh.Queryable[None]] = []
        tokens: list[zenoh.LivelinessToken] = []
        # Step messages wait in FIFO channels until the step loop takes them: no Python
        # callback per message interrupts the step's own work (docs/runtime.md, "Receiving").
        # A channel bounds, not allocates; a full one would hold Zenoh's receiving thread back.
        self.fifo = FifoInbox(
            session,
            capacity=4 * self.sc.steps + 100_000,
            poke=lambda: self.inbox.qsize() > 0,  # a control message: only the loop can take it
        )
        try:
            k = self.keys
            self.session = session
            subs.append(session.declare_subscriber(k.hosts("nash"), self.inbox.handler))
            subs.append(session.declare_subscriber(k.agents("hello"), self.inbox.handler))
            subs.append(session.declare_subscriber(k.control("stop"), self.inbox.handler))
            subs.append(session.declare_subscriber(k.control("start"), self.inbox.handler))
            subs.append(session.declare_subscriber(k.control("halt"), self.inbox.handler))
            subs.append(watch_alive(session, k, self._on_alive))
            # Lockstep cannot lose a message (a lost tick stalls the barrier), so publishers
            # block instead of dropping when Zenoh's queue is full.  No ``express``: it
            # costs ~24 us per put here and did not shorten the round trip (measured).
            block = zenoh.CongestionControl.BLOCK
            self.pubs: dict[str, dict[str, zenoh.Publisher | zenoh.ext.AdvancedPublisher]] = {
                a: {
                    t: session.declare_publisher(k.agent(a, t), congestion_control=block)
                    for t in ("hello", "nash", "status")
                }
                for a in self.ids
            }
            # What a recorder must not lose is kept in Zenoh's advanced-publisher cache, sized
            # for the whole run, so a recorder that joins late or restarts gets it all again.
            for a in self.ids:
                self.pubs[a]["event"] = self._cached(session, k.agent(a, "event"), EVENT_CACHE)
                self.pubs[a]["result"] = self._cached(session, k.agent(a, "result"), 1)
            self.step_pub = session.declare_publisher(k.host(self.host_id), congestion_control=block)
            self.rows_pub = session.declare_publisher(k.host(self.host_id, "rows"), congestion_control=block)
            self.record_pub = (
                self._cached(session, k.host(self.host_id, "record"), self.sc.steps) if self.opts.telemetry else None
            )
            subs.append(session.declare_queryable(k.host(self.host_id, "held"), self._on_held_query))
            if self.opts.rejoin:
                # every process's step messages: we have missed the hellos that name them
                self.fifo.subscribe("*", f"hanes/{k.run_id}/host/*/step", wake_key=k.host("_wake"))
            tokens = [declare_alive(session, k, a) for a in self.ids]
            t0 = time.perf_counter()
            k0 = 0
            if self.opts.rejoin:
                strategy = solve(self.sc, eigenvalues=False)  # the same gains the others computed together
                t1 = t2 = time.perf_counter()
                grp = Group(self.sc, strategy, self.idx, self.plant)
                k0 = self._resync(grp)
            else:
                await self._hello()
                t1 = time.perf_counter()
                strategy = await self._nash()
                t2 = time.perf_counter()
                grp = Group(self.sc, strategy, self.idx, self.plant)
                self._log(
                    0,
                    f"agents {', '.join(self.ids)}: {strategy.solver} strategy in {t2 - t1:.2f} s "
                    f"(residual {strategy.residual:.1e}, {strategy.iterations} iterations); start-up {t2 - t0:.2f} s",
                )
                if self.opts.telemetry:  # the recorder started beside us: no step before it listens
                    await self._wait(
                        lambda: self.recorder_seen,
                        "recorder (--telemetry is for `hanes record`)",
                        self.opts.startup_timeout,
                    )
            t_rec = time.perf_counter()  # the loop's time starts here, after any wait for the recorder
            loop_start = time.time()
            self.grp = grp
            self.rows_from, self.done_to = k0, k0 - 1
            # Everything allocated so far (numpy, scipy, the scenario) lives for the whole run:
            # keep the cyclic garbage collector from walking it again in the step loop.
            gc.collect()
            gc.freeze()
            try:
                # an overflow is not a warning but a stop (NonFinite), as in `hanes simulate`
                with np.errstate(over="ignore", invalid="ignore"):
                    if self.opts.mode == "realtime":
                        self.stats["timing"] = await self._steps_realtime(grp, k0)
                    else:
                        await self._steps(grp, k0)
            except (NonFinite, Halted) as exc:
                self._log(min(self.done_to + 1, self.sc.steps - 1), f"stopped: {exc}", "ERROR")
                if isinstance(exc, NonFinite):
                    # the status before the rows: the launcher waits for every process's last
                    # rows, and then has every status
                    self._send(self.ids[0], "status", "stopped", exc.step, {"agents": exc.agents, "reason": str(exc)})
                self._checkpoint(grp, final=True)
                self.halt_at = None  # done: now only wait for stop
                await self._await_stop()
                return str(exc)
            t3 = time.perf_counter()
            self._log(
                self.sc.steps - 1,
                f"finished {self.sc.steps - k0} steps in {t3 - t_rec:.2f} s; {len(grp.jumps)} jumps, "
                f"{len(grp.mode_switches)} mode switches",
            )
            self._results(
                grp,
                strategy,
                {
                    "hello_s": t1 - t0,
                    "nash_s": t2 - t1,
                    "recorder_wait_s": t_rec - t2,
                    "loop_s": t3 - t_rec,
                    "loop_start": loop_start,
                },
            )
            await self._await_stop()
        except asyncio.CancelledError:
            return f"stopped by SIGTERM after step {self.done_to}"
        finally:
            if self.grp is not None and self.done_to < self.sc.steps - 1 and not self.rows_final:
                self._checkpoint(self.grp, final=True)  # ending early, whatever the cause: keep our rows
            ann = getattr(self, "_announcer", None)
            if ann is not None:
                ann.cancel()
            for t in tokens:
                t.undeclare()
            for s in subs + list(self.host_subs.values()):
                s.undeclare()
            self.fifo.close()
            session.close()
        return None
