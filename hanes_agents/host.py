"""An agent process: one or more agents of a scenario on one Zenoh session, in lockstep.

Each hosted agent has its own publishers and liveliness token; the hosted agents'
arithmetic is one vectorised :class:`~hanes_agents.core.Group` (the same code as the
reference simulator, so the trajectory is the same bit for bit).

Phases of a run:

1. **hello**: subscribe, then announce.  Each hello lists the agents this host has heard;
   an agent starts once every neighbour (in or out) has said it hears it, so nobody
   publishes before its listeners are subscribed.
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
"""

from __future__ import annotations

import asyncio
import gc
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import zenoh
import zenoh.ext

from hanes_bus import codec
from hanes_bus.bridge import AsyncInbox
from hanes_bus.keys import RunKeys
from hanes_bus.link import LinkLayer
from hanes_bus.liveliness import declare_alive, watch_alive
from hanes_bus.session import client_config, open_session

from .core import Group, build_plant
from .nash import solve
from .nash.coupled import Coupling, coupled_residuals, coupled_sweep
from .nash.decoupled import decoupled_riccati, local_gains
from .nash.game import graphical_game
from .nash.iteration import Monitor
from .nash.strategy import Strategy
from .scenario.model import Scenario

HELLO_PERIOD_S = 0.05
PROGRESS_PERIOD_S = 0.2
LAUNCHER_ID = "launcher"  # the launcher's liveliness token: hanes/<run>/alive/launcher
EVENT_CACHE = 10_000  # jump events kept per agent for late recorders
SWITCH_INTERVAL_S = 1e-4


class PeerLost(RuntimeError):
    """A neighbour this host waits for disappeared (liveliness) or went silent."""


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


@dataclass
class _Peer:
    """What this host knows about one other agent."""

    steps: dict[int, np.ndarray | None] = field(default_factory=dict)  # send step -> state (None = tick)
    heard: set[str] = field(default_factory=set)
    hello: bool = False
    ready: bool = False  # its handshake is done
    host: str | None = None  # host id of the process that publishes its steps
    nash: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)  # round -> (P, delta)


class Host:
    """Runs the agents ``ids`` of ``sc``; :meth:`run` returns when the launcher says stop."""

    def __init__(self, sc: Scenario, ids: Sequence[str], opts: Options):
        self.sc, self.opts = sc, opts
        self.keys = RunKeys(opts.run_id)
        self.idx = sorted(sc.index(a) for a in ids)
        self.ids = [sc.agents[i].id for i in self.idx]
        self.hosted = set(self.idx)
        self.plant = build_plant(sc)
        uses = self.plant.uses
        self.in_nb = {i: [int(j) for j in self.plant.in_links(i)] for i in self.idx}
        self.out_nb = {i: [int(j) for j in np.flatnonzero(uses[:, i])] for i in self.idx}
        remote = {j for i in self.idx for j in self.in_nb[i] + self.out_nb[i]} - self.hosted
        self.remote_ids = {sc.agents[j].id: j for j in sorted(remote)}
        self.peers: dict[str, _Peer] = {sc.agents[j].id: _Peer() for j in range(sc.N) if j not in self.hosted}
        self.host_id = self.ids[0]  # names this process's batched step messages
        self.remote_in = {sc.agents[j].id for i in self.idx for j in self.in_nb[i]} - set(self.ids)
        self.host_subs: dict[str, Any] = {}
        self.decoder = codec.Decoder()
        self.link = LinkLayer(sc.seed, sc.faults)
        self.seq: dict[tuple[str, str], int] = {}
        self.host_seq = 0
        self.host_seq_rec = 0
        self.drops: list[list[int]] = []  # (src, dst) of the messages dropped in this step
        self.counts = {"foreign": 0}  # samples outside the key schema
        self.stop_requested = False
        self.launcher_gone = False
        self.start_at: float | None = None
        self.rt_arrivals: list[tuple[str, int, np.ndarray, float]] = []
        self.lost: set[str] = set()
        self.stats: dict[str, Any] = {}

    # -- bus ------------------------------------------------------------------------------

    def _send(self, agent: str, topic: str, kind: str, step: int, body: dict[str, Any]) -> None:
        # one sequence per publisher (agent and topic), so a receiver sees gaps as losses
        seq = self.seq[(agent, topic)] = self.seq.get((agent, topic), 0) + 1
        data = codec.encode(kind, agent, seq, step, step * self.sc.dt, body)
        self.pubs[agent][topic].put(data)

    def _send_batch(self, step: int, bc: np.ndarray, x: np.ndarray) -> None:
        """This process's step message: one per step for all hosted agents (``bc``: who broadcast)."""
        self.host_seq += 1
        data = codec.encode("step", self.host_id, self.host_seq, step, step * self.sc.dt, {"ids": self.ids, "bc": bc.tolist(), "x": x})
        self.step_pub.put(data)

    @staticmethod
    def _cached(session: zenoh.Session, key: str, samples: int):
        return zenoh.ext.declare_advanced_publisher(
            session,
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            cache=zenoh.ext.CacheConfig(max_samples=samples),
            publisher_detection=True,
        )

    def _telemetry(self, grp: Group, k: int) -> None:
        """Step k's record of every hosted agent, for ``hanes record`` (one message per process)."""
        if self.opts.telemetry:
            self.host_seq_rec += 1
            body = {"ids": self.ids, "x": grp.rec_x[k], "u": grp.rec_u[k], "e": grp.rec_e[k], "V": grp.rec_V[k], "drops": self.drops}
            self.record_pub.put(codec.encode("record", self.host_id, self.host_seq_rec, k, k * self.sc.dt, body))
        self.drops = []

    def _absorb(self, item: tuple[str, bytes]) -> None:
        """File one received sample into the peer tables (never raises)."""
        key, data = item
        try:
            kind, agent_id, topic = self.keys.parse(key)
        except ValueError:
            self.counts["foreign"] += 1
            return
        if kind == "control":
            if topic == "stop":
                self.stop_requested = True
            elif topic == "start":
                msg = self.decoder.try_decode(data)
                if msg is not None:
                    self.start_at = float(msg.body["t0"])
            return
        msg = self.decoder.try_decode(data)
        if msg is None:
            return
        if kind == "host":
            self._absorb_batch(msg)
            return
        if agent_id not in self.peers:
            return
        peer = self.peers[agent_id]
        if topic == "nash":
            peer.nash[int(msg.body["round"])] = (msg.body.get("P"), float(msg.body["delta"]))
        elif topic == "hello":
            host = msg.body.get("host")
            if not peer.hello and agent_id in self.remote_in and host not in self.host_subs:
                # subscribe before we say we heard it: only then may it start stepping
                self.host_subs[host] = self.session.declare_subscriber(self.keys.host(host), self.inbox.handler)
            peer.hello = True
            peer.host = host
            peer.heard = set(msg.body.get("heard", ()))
            peer.ready = bool(msg.body.get("ready", False))

    def _absorb_batch(self, msg: codec.Message) -> None:
        """One process's step message: every hosted agent's state, or a tick where it did not broadcast."""
        body = msg.body
        for q, a in enumerate(body["ids"]):
            peer = self.peers.get(a)
            if peer is None:
                continue
            if self.opts.mode == "realtime":
                if body["bc"][q]:
                    self.rt_arrivals.append((a, msg.step, body["x"][q], msg.wall))
            else:
                peer.steps[msg.step] = body["x"][q] if body["bc"][q] else None

    def _drain(self) -> None:
        self.inbox.drain(self._absorb)

    async def _wait(self, ready, what: str, timeout: float, missing=None, blocking=None) -> None:
        """Process messages until ``ready()`` is true; PeerLost / TimeoutError otherwise.

        ``missing()``, if given, counts the messages still needed, so the inbox wakes this
        task once they are all there instead of once per message.  ``blocking()`` names
        the lost agents whose messages are still needed (default: every lost agent); a
        lost agent whose messages have all arrived (a leader that finished) is no failure.
        """
        deadline = time.monotonic() + timeout
        while True:
            self._drain()
            if ready():
                return
            stuck = sorted(blocking() if blocking else self.lost)
            if stuck and self.opts.on_peer_loss == "stop":
                raise PeerLost(f"{', '.join(stuck)} disappeared while waiting for {what}")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {what} within {timeout:g} s")
            await self.inbox.wait(min(left, 0.5), max(1, missing()) if missing else 1)

    def _on_alive(self, agent_id: str, alive: bool) -> None:  # Zenoh thread
        self.loop.call_soon_threadsafe(self._alive_changed, agent_id, alive)

    def _alive_changed(self, agent_id: str, alive: bool) -> None:
        if agent_id == LAUNCHER_ID:
            self.launcher_gone = not alive
        elif agent_id in self.remote_ids and not alive:
            self.lost.add(agent_id)

    # -- phases ---------------------------------------------------------------------------

    async def _hello(self) -> None:
        mine = set(self.ids)

        def ready() -> bool:  # every other agent hears all of ours (so it has subscribed)
            return all(p.hello and mine <= p.heard for p in self.peers.values())

        async def announce() -> None:
            # Until every agent, us included, has finished its handshake: then nobody
            # needs our hellos any more, and they would only wake every process.
            while True:
                heard = [a for a, p in self.peers.items() if p.hello]
                me_ready = ready()
                for a in self.ids:
                    self._send(a, "hello", "hello", 0, {"heard": heard, "ready": me_ready, "host": self.host_id})
                if me_ready and all(p.ready for p in self.peers.values()):
                    return
                await asyncio.sleep(HELLO_PERIOD_S)

        self._announcer = asyncio.ensure_future(announce())
        await self._wait(ready, "hello from every agent", self.opts.startup_timeout)

    async def _nash(self) -> Strategy:
        sc = self.sc
        if sc.game.solver == "coupled" and sc.game.gain_source == "solver":
            return await self._coupled()
        return solve(sc, eigenvalues=False)

    async def _coupled(self) -> Strategy:
        sc, cfg = self.sc, self.sc.game.coupled
        t0 = time.perf_counter()
        game = graphical_game(sc)
        coupling = Coupling(game)
        rows = np.asarray(self.idx)
        P = decoupled_riccati(game).P  # round 0: every host computes all of it, identically
        P_ric = P.copy()
        needed = sorted({j for i in self.idx for j in self.in_nb[i]} - self.hosted)
        others = [sc.agents[j].id for j in range(sc.N) if j not in self.hosted]
        monitor = Monitor("coupled iteration (distributed)", cfg.tol, hint=f"try a smaller game.coupled.relaxation (now {cfg.relaxation:g})")
        for r in range(1, cfg.max_iter + 1):
            P_new, P_ric_rows, delta, _ = coupled_sweep(game, coupling, P, P_ric, rows, cfg.relaxation)
            P_ric[rows] = P_ric_rows
            for q, i in enumerate(self.idx):
                self._send(sc.agents[i].id, "nash", "nash", 0, {"round": r, "P": P_new[q], "delta": float(delta[q])})
            await self._wait(lambda: all(r in self.peers[a].nash for a in others), f"nash round {r}", self.opts.startup_timeout)
            P[rows] = P_new
            for j in needed:
                P[j] = self.peers[sc.agents[j].id].nash[r][0]
            worst = max([float(delta.max(initial=0.0))] + [self.peers[a].nash[r][1] for a in others])
            for a in others:  # keep memory flat over hundreds of rounds
                self.peers[a].nash.pop(r - 1, None)
            if monitor.record(r, worst):
                break
        else:
            raise monitor.not_converged(cfg.max_iter)
        K = local_gains(game, P)
        res = coupled_residuals(game, P)[rows]
        return Strategy("coupled", True, K, P, float(res.max()), r, np.array([]), time.perf_counter() - t0, {"distributed": True, "contraction": monitor.contraction})

    async def _steps(self, grp: Group) -> None:
        sc = self.sc
        idx = self.idx
        row_of = {i: q for q, i in enumerate(idx)}
        # in-links of hosted agents: (row, src index, src id, delay)
        in_links = [(row_of[i], j, sc.agents[j].id, sc.faults.link(j, i).delay) for i in idx for j in self.in_nb[i]]
        remote_links = [(q, j, a, d, idx[q]) for q, j, a, d in in_links if j not in self.hosted]
        local_links = [(q, j, d, idx[q]) for q, j, a, d in in_links if j in self.hosted]
        sent_local: dict[tuple[int, int], np.ndarray] = {}
        max_d = max([d for *_, d, _ in local_links] + [0])
        keep = {}  # per remote sender: the largest delay on its links to us
        for _, _, a, d, _ in remote_links:
            keep[a] = max(keep.get(a, 0), d)
        needs = sorted({(a, d) for _, _, a, d, _ in remote_links})  # (sender, delay): one message each per step
        last_progress = 0.0
        clock = time.perf_counter
        t_pub = t_wait = 0.0
        t_start, cpu_start = clock(), time.process_time()
        for k in range(sc.steps):
            for jp in grp.jump(k):
                self._send(jp["agent"], "event", "jump", k, jp)
            bc = grp.broadcast(k)
            t1 = clock()
            self._send_batch(k, bc, grp.x)  # states, and ticks for the agents that did not broadcast
            for q in np.flatnonzero(bc):
                sent_local[(idx[q], k)] = grp.x[q].copy()
            t2 = clock()
            t_pub += t2 - t1
            rows, srcs, sends, vals = [], [], [], []
            for q, j, d, i in local_links:
                s = k - d
                if s >= 0 and (j, s) in sent_local:
                    self._deliver(j, i, s, q, sent_local[(j, s)], rows, srcs, sends, vals)
            if remote_links:
                def absent() -> list[tuple[str, int]]:
                    return [(a, k - d) for a, d in needs if k - d >= 0 and (k - d) not in self.peers[a].steps]

                def missing() -> int:  # messages, not agents: one process batches its agents
                    return len({(self.peers[a].host, s_) for a, s_ in absent() if a not in self.lost})

                def blocking() -> list[str]:
                    return [a for a, _ in absent() if a in self.lost]

                t3 = clock()
                await self._wait(lambda: missing() == 0, f"step {k} from in-neighbours", self.opts.step_timeout, missing, blocking)
                t_wait += clock() - t3
                for q, j, a, d, i in remote_links:
                    s = k - d
                    if s < 0 or a in self.lost:
                        continue
                    x = self.peers[a].steps.get(s)
                    if x is not None:
                        self._deliver(j, i, s, q, x, rows, srcs, sends, vals)
                for a, d in keep.items():  # no later step needs what was sent at k - d
                    self.peers[a].steps.pop(k - d, None)
            if rows:
                grp.deliver(np.array(rows), np.array(srcs), np.array(sends), np.array(vals))
            grp.control(k)
            self._telemetry(grp, k)
            if max_d >= 0:
                for i in idx:
                    sent_local.pop((i, k - max_d), None)
            now = time.monotonic()
            if now - last_progress > PROGRESS_PERIOD_S:
                last_progress = now
                self._status(grp, k)
                await asyncio.sleep(0)  # let the hello announcer finish its round
        total = clock() - t_start
        # where the loop's time went: publishing, waiting at the barrier, everything else
        # (the control step, decoding and filing messages, the fault decisions)
        # cpu_s: CPU time of the whole process (Zenoh's threads included) during the loop
        self.stats["profile"] = {"loop_s": total, "publish_s": t_pub, "wait_s": t_wait, "compute_s": total - t_pub - t_wait, "cpu_s": time.process_time() - cpu_start}

    async def _steps_realtime(self, grp: Group) -> dict[str, Any]:
        """Tick on the wall clock every ``dt * time_scale``; use whatever has arrived.

        Link delays are injected in wall time: a state sent at wall time w on a link with
        delay d steps is released to the receiver at w + d * period.  Returns lateness
        statistics: lateness = tick start - deadline; a miss is a tick whose work ended
        after the next deadline.
        """
        sc, idx = self.sc, self.idx
        period = sc.dt * self.opts.time_scale
        row_of = {i: q for q, i in enumerate(idx)}
        id_index = {a.id: i for i, a in enumerate(sc.agents)}
        listeners = {j: [i for i in idx if j in self.in_nb[i]] for j in range(sc.N)}
        self._send(self.ids[0], "status", "ready", 0, {"agents": self.ids})
        await self._wait(lambda: self.start_at is not None, "start from the launcher", self.opts.startup_timeout)
        t0 = self.start_at
        pending: list[tuple[float, int, int, int, np.ndarray]] = []  # (release, src, dst, send step, x)
        late = np.zeros(sc.steps)
        missed = 0
        last_status = 0.0
        for k in range(sc.steps):
            deadline = t0 + k * period
            wait = deadline - time.time()
            if wait > 0:
                await asyncio.sleep(wait)
            start = time.time()
            late[k] = start - deadline
            for jp in grp.jump(k):
                self._send(jp["agent"], "event", "jump", k, jp)
            bc = grp.broadcast(k)
            if bc.any():
                self._send_batch(k, bc, grp.x)
            for q in np.flatnonzero(bc):
                i = idx[q]
                for d_i in listeners[i]:  # hosted listeners get it through memory
                    pending.append((start + self.link.delay_seconds(i, d_i, k, period), i, d_i, k, grp.x[q].copy()))
            self._drain()
            for a, s_, x, wall in self.rt_arrivals:
                j = id_index[a]
                for d_i in listeners[j]:
                    pending.append((wall + self.link.delay_seconds(j, d_i, s_, period), j, d_i, s_, x))
            self.rt_arrivals.clear()
            now = time.time()
            due = [p for p in pending if p[0] <= now]
            pending = [p for p in pending if p[0] > now]
            rows, srcs, sends, vals = [], [], [], []
            for _, j, i, s_, x in sorted(due, key=lambda p: p[3]):
                self._deliver(j, i, s_, row_of[i], x, rows, srcs, sends, vals)
            if rows:
                grp.deliver(np.array(rows), np.array(srcs), np.array(sends), np.array(vals))
            grp.control(k)
            self._telemetry(grp, k)
            if time.time() > deadline + period:
                missed += 1
            if start - last_status > PROGRESS_PERIOD_S:
                last_status = start
                self._status(grp, k)
        return {
            "period_s": period,
            "lateness_p50_s": float(np.percentile(late, 50)),
            "lateness_p99_s": float(np.percentile(late, 99)),
            "lateness_max_s": float(late.max()),
            "missed": int(missed),
            "miss_rate": missed / sc.steps,
            "lateness": late,  # per tick, s
        }

    def _status(self, grp: Group, k: int) -> None:
        """Progress for the launcher: this host's step and message counts so far."""
        tot = self.link.totals()
        self._send(self.ids[0], "status", "progress", k, {"agents": self.ids, "sent": grp.links_sent, "dropped": tot.get("dropped", 0)})

    def _deliver(self, src: int, dst: int, s: int, row: int, x, rows, srcs, sends, vals) -> None:
        if self.link.decide(src, dst, s).dropped:
            self.drops.append([src, dst])  # reported with this step's telemetry
            return
        rows.append(row)
        srcs.append(src)
        sends.append(s)
        vals.append(x)

    def _results(self, grp: Group, strategy: Strategy, wall: dict[str, float]) -> None:
        link_stats = self.link.stats()
        for q, i in enumerate(self.idx):
            a = self.ids[q]
            mine = {k: v for k, v in link_stats.items() if k.endswith(f"->{i}")}
            body = {
                "index": i,
                "x": grp.rec_x[:, q].copy(),
                "u": grp.rec_u[:, q].copy(),
                "e": grp.rec_e[:, q].copy(),
                "V": grp.rec_V[:, q].copy(),
                "broadcast": grp.rec_bc[:, q].copy(),
                "jumps": [jp for jp in grp.jumps if jp["agent"] == a],
                "events": [ev for ev in grp.events if ev["agent"] == a],
                "declined": int(grp.declined[q]),
                "broadcasts": int(grp.broadcasts[q]),
                "links_sent": int(grp.out_degree[q] * grp.rec_bc[:, q].sum()),
                "delivered": int(sum(v["delivered"] for v in mine.values())),
                "dropped": int(sum(v["dropped"] for v in mine.values())),
                "links": mine,
                "nash": {"solver": strategy.solver, "residual": strategy.residual, "iterations": strategy.iterations, "distributed": bool(strategy.info.get("distributed", False))},
                "wall": wall,
                "codec": dict(self.decoder.counts),
                "timing": self.stats.get("timing"),
                "profile": self.stats.get("profile"),
                "states": int(grp.broadcasts[q]),
                "ticks": 0 if self.opts.mode == "realtime" else int(self.sc.steps - grp.broadcasts[q]),
            }
            if grp.rec_P_hat is not None:
                body["P_hat"] = grp.rec_P_hat[:, q].copy()
            self._send(a, "result", "result", self.sc.steps, body)

    # -- main -----------------------------------------------------------------------------

    async def run(self) -> None:
        # Zenoh's threads need the GIL for every callback; the default 5 ms switch interval
        # would let the step loop keep it for that long while a message waits.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        if self.opts.mode == "realtime" and self.opts.rt_priority > 0:
            # before the session opens, so Zenoh's threads inherit it; needs CAP_SYS_NICE
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.opts.rt_priority))
            except (PermissionError, OSError) as err:
                print(f"hanes host {','.join(self.ids)}: cannot use SCHED_FIFO ({err}); normal priority", file=sys.stderr)
        self.loop = asyncio.get_running_loop()
        self.inbox = AsyncInbox(self.loop)
        session = open_session(client_config(list(self.opts.connect), lease_ms=self.opts.lease_ms))
        subs, tokens = [], []
        try:
            k = self.keys
            self.session = session
            subs.append(session.declare_subscriber(k.agents("nash"), self.inbox.handler))
            subs.append(session.declare_subscriber(k.agents("hello"), self.inbox.handler))
            subs.append(session.declare_subscriber(k.control("stop"), self.inbox.handler))
            subs.append(session.declare_subscriber(k.control("start"), self.inbox.handler))
            subs.append(watch_alive(session, k, self._on_alive))
            # Lockstep cannot lose a message (a lost tick stalls the barrier), so publishers
            # block instead of dropping when Zenoh's queue is full.  No ``express``: it
            # costs ~24 us per put here and did not shorten the round trip (measured).
            block = zenoh.CongestionControl.BLOCK
            self.pubs = {
                a: {t: session.declare_publisher(k.agent(a, t), congestion_control=block) for t in ("hello", "nash", "status")}
                for a in self.ids
            }
            # What a recorder must not lose is kept in Zenoh's advanced-publisher cache, sized
            # for the whole run, so a recorder that joins late or restarts gets it all again.
            for a in self.ids:
                self.pubs[a]["event"] = self._cached(session, k.agent(a, "event"), EVENT_CACHE)
                self.pubs[a]["result"] = self._cached(session, k.agent(a, "result"), 1)
            self.step_pub = session.declare_publisher(k.host(self.host_id), congestion_control=block)
            self.record_pub = self._cached(session, k.host(self.host_id, "record"), self.sc.steps) if self.opts.telemetry else None
            tokens = [declare_alive(session, k, a) for a in self.ids]
            t0 = time.perf_counter()
            await self._hello()
            t1 = time.perf_counter()
            strategy = await self._nash()
            t2 = time.perf_counter()
            grp = Group(self.sc, strategy, self.idx, self.plant)
            # Everything allocated so far (numpy, scipy, the scenario) lives for the whole run:
            # keep the cyclic garbage collector from walking it again in the step loop.
            gc.collect()
            gc.freeze()
            if self.opts.mode == "realtime":
                self.stats["timing"] = await self._steps_realtime(grp)
            else:
                await self._steps(grp)
            t3 = time.perf_counter()
            self._results(grp, strategy, {"hello_s": t1 - t0, "nash_s": t2 - t1, "loop_s": t3 - t2})
            await self._wait(lambda: self.stop_requested or self.launcher_gone, "stop from the launcher", self.opts.stop_timeout, blocking=list)
        finally:
            ann = getattr(self, "_announcer", None)
            if ann is not None:
                ann.cancel()
            for t in tokens:
                t.undeclare()
            for s in subs + list(self.host_subs.values()):
                s.undeclare()
            session.close()
