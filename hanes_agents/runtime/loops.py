"""The step loops of an agent process: lockstep (a conservative barrier) and real time.

Mixed into :class:`hanes_agents.runtime.host.Host`; both run the phases of
:class:`hanes_agents.agent.Group` and move the messages with the network layer
(:mod:`hanes_agents.runtime.network`).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import defaultdict
from typing import Any

import numpy as np

from hanes_agents.agent import Group
from hanes_agents.runtime.network import PeerLost
from hanes_agents.runtime.state import HostState

PROGRESS_PERIOD_S = 0.2
COAST_S = 0.2  # real time: a tick this late (and >= 3 periods) is coasted: the process was paused


class StepLoops(HostState):
    def _jump(self, grp: Group, k: int) -> None:
        """Phase 1, and its events: the jumps and the scheduled disturbances applied at step k."""
        n_ev = len(grp.events)
        for jp in grp.jump(k):
            self._send(jp["agent"], "event", "jump", k, jp)
        for ev in grp.events[n_ev:]:
            self._send(ev["agent"], "event", "scheduled", k, ev)
        self._declines(grp)

    def _declines(self, grp: Group) -> None:
        """The jump decisions that chose to flow since the last call, for the recording."""
        for d in grp.declines:
            self._send(d["agent"], "event", "declined", int(d["step"]), d)
        grp.declines.clear()

    async def _steps(self, grp: Group, k0: int = 0) -> None:
        """Lockstep from step k0: a conservative barrier on every remote in-neighbour.

        Step k needs sender a's message of step ``k - dmin_a`` (``dmin_a``: the fewest
        steps any copy takes on a's links to us); every message is decided as soon as it
        is here and waits in ``arrivals`` for its step.  A sender that is gone (liveliness
        lost, or the barrier stalled on it for ``emergency.stall`` s) is not waited for
        until a message of it arrives that is current again.
        """
        sc, idx = self.sc, self.idx
        em = sc.emergency
        remote = self.remote_links
        self.dmin = {a: self.dmin_of(a) for a in remote}
        local = [q for q, j in enumerate(idx) if self.listeners[j]]  # hosted senders with hosted listeners
        arrivals: dict[int | None, list] = defaultdict(list)
        last_progress = 0.0
        clock = time.perf_counter
        t_pub = t_wait = 0.0
        t_start, cpu_start = clock(), time.process_time()
        stall = em.stall if em.enabled else self.opts.step_timeout

        def waiting(k: int) -> list[str]:
            return [
                a
                for a, d in self.dmin.items()
                if a not in self.gone
                and (since := self.since[a]) is not None
                and k - d >= since
                and self.peers[a].max_step < k - d
            ]

        def channel_of(senders: list[str]) -> str | None:
            """The step channel to block on for the first of ``senders`` (its process's, or the
            one channel of every process's steps that a restarted process reads)."""
            if not senders:
                return None
            host = self.peers[senders[0]].host
            return host if host is not None and host in self.fifo else "*"

        async def barrier(k: int) -> None:
            """Until every message step k needs is here (PeerLost / TimeoutError otherwise)."""
            await self._wait(
                lambda: not waiting(k),
                f"step {k} from in-neighbours",
                # the first step also waits for the neighbours' start-up (a local Nash solve
                # takes a different time in each process): that is not a stall
                stall if k > k0 else max(stall, self.opts.startup_timeout),
                lambda: len({self.peers[a].host for a in waiting(k)}),
                lambda: [a for a in waiting(k) if a in self.dead],
                lambda: channel_of(waiting(k)),
            )

        k = k0 - 1
        while k + 1 < sc.steps:
            k += 1
            self.k_now = k
            self._fault(k)
            if self.frozen and remote:
                k = await self._catch_up(grp, k)
                if k >= sc.steps:
                    break
                self.k_now = k
            self._network(grp, k)
            self._jump(grp, k)
            bc = grp.broadcast(k)
            t1 = clock()
            self._send_batch(k, bc, grp.x, grp.jump_count)  # states, and heartbeats for those that did not broadcast
            t2 = clock()
            t_pub += t2 - t1
            for q in local:
                self._file(idx[q], k, (grp.x[q].copy(), int(grp.jump_count[q])) if bc[q] else None, arrivals, k)
            if remote:
                t3 = clock()
                self._drain()
                while waiting(k):  # most steps at a fast pace: the messages are here already
                    try:
                        await barrier(k)
                    except (TimeoutError, PeerLost) as exc:
                        if not (em.enabled or self.opts.on_peer_loss == "continue"):
                            raise
                        self._mark_gone(waiting(k), "stall" if isinstance(exc, TimeoutError) else "liveliness", k)
                t_wait += clock() - t3
                for a in remote:
                    peer = self.peers[a]
                    for s_, x in peer.buffer:
                        self._file(self.id_index[a], s_, x, arrivals, k)
                    peer.buffer.clear()
            self._land(grp, arrivals.pop(k, []), k)
            grp.control(k)
            self._step_done(grp, k)
            now = time.monotonic()
            if now - last_progress > PROGRESS_PERIOD_S:
                last_progress = now
                self._status(grp, k)
                await asyncio.sleep(0)  # let the hello announcer finish its round
        if remote:  # the last dmin steps' messages are due after the end: decide them too (in flight or lost)
            last = sc.steps - 1

            def behind() -> list[str]:
                return [a for a in remote if a not in self.gone and self.peers[a].max_step < last]

            with contextlib.suppress(TimeoutError, PeerLost):
                await self._wait(
                    lambda: not behind(), "the last step messages", stall, channel=lambda: channel_of(behind())
                )
            for a in remote:
                for s_, x in self.peers[a].buffer:
                    self._file(self.id_index[a], s_, x, arrivals, sc.steps)
                self.peers[a].buffer.clear()
        total = clock() - t_start
        # where the loop's time went: publishing, waiting at the barrier, everything else
        # (the control step, decoding and filing messages, the fault decisions)
        # cpu_s: CPU time of the whole process (Zenoh's threads included) during the loop
        self.stats["profile"] = {
            "loop_s": total,
            "publish_s": t_pub,
            "wait_s": t_wait,
            "compute_s": total - t_pub - t_wait,
            "cpu_s": time.process_time() - cpu_start,
        }

    async def _steps_realtime(self, grp: Group, k0: int = 0) -> dict[str, Any]:
        """Tick on the wall clock every ``dt * time_scale``; use whatever has arrived.

        Every tick publishes a step message (states or heartbeats).  Link delays are
        injected in wall time: a copy with a delay of d steps is released d * period after
        it was sent.  A tick that starts more than ``COAST_S`` late (the process was
        paused) is not computed: the plant flows with the last control
        (:meth:`Group.coast`) until the clock is caught up.  Returns lateness statistics:
        lateness = tick start - deadline; a miss is a tick whose work ended after the next
        deadline.
        """
        sc, idx = self.sc, self.idx
        period = self.period
        local = [q for q, j in enumerate(idx) if self.listeners[j]]  # hosted senders with hosted listeners
        if k0 == 0:
            self._send(self.ids[0], "status", "ready", 0, {"agents": self.ids})
            await self._wait(lambda: self.start_at is not None, "start from the launcher", self.opts.startup_timeout)
        t0 = self.start_at
        assert t0 is not None  # set by the launcher's start (awaited above) or, for a restart, by _resync
        pending: list[tuple[float, int, int, int, np.ndarray | None]] = []  # (release, row, src, send step, x)
        late = np.zeros(sc.steps)
        coast = np.zeros(sc.steps, dtype=bool)
        missed = coasted = 0
        last_status = 0.0
        cpu0, wall0 = time.process_time(), time.time()
        for k in range(k0, sc.steps):
            self.k_now = k
            deadline = t0 + k * period
            wait = deadline - time.time()
            if wait > 0:
                await asyncio.sleep(wait)
            elif -wait > max(COAST_S, 3 * period):
                late[k] = -wait
                coast[k] = True
                self._coast(grp, k)
                grp.heard_at[:] = k  # we were the ones stopped: our neighbours were not silent
                coasted += 1
                self._step_done(grp, k)
                continue
            start = time.time()
            late[k] = start - deadline
            self._fault(k)
            if self.frozen:  # paused in _fault: this tick and the missed ones are coasted
                self.frozen = False
                coast[k] = True
                self._coast(grp, k)
                grp.heard_at[:] = k
                self._step_done(grp, k)
                continue
            self._network(grp, k)
            self._jump(grp, k)
            bc = grp.broadcast(k)
            self._send_batch(k, bc, grp.x, grp.jump_count)
            got: dict = {}
            for q in local:
                self._file(idx[q], k, (grp.x[q].copy(), int(grp.jump_count[q])) if bc[q] else None, got, k, wall=start)
            self._drain()
            for a, peer in self.peers.items():
                for (s_, x), w in zip(peer.buffer, peer.walls, strict=True):  # appended and cleared together
                    self._file(self.id_index[a], s_, x, got, k, wall=w)
                peer.buffer.clear()
                peer.walls.clear()
            pending += got.get(None, [])
            now = time.time()
            due = sorted((p for p in pending if p[0] <= now), key=lambda p: p[3])
            pending = [p for p in pending if p[0] > now]
            self._land(grp, [p[1:] for p in due], k)
            grp.control(k)
            self._step_done(grp, k)
            if time.time() > deadline + period:
                missed += 1
            if start - last_status > PROGRESS_PERIOD_S:
                last_status = start
                self._status(grp, k)
        run = late[k0:][~coast[k0:]]  # the ticks computed, not the ones coasted
        n_ticks = max(1, run.size)
        return {
            "period_s": period,
            "lateness_p50_s": float(np.percentile(run, 50)) if run.size else 0.0,
            "lateness_p99_s": float(np.percentile(run, 99)) if run.size else 0.0,
            "lateness_max_s": float(run.max()) if run.size else 0.0,
            "missed": int(missed),
            "coasted": int(coasted),
            "miss_rate": missed / n_ticks,
            # CPU time of the whole process (Zenoh's threads included) over the ticks, and the
            # ticks' wall time: their ratio is the share of a core the process needed
            "cpu_s": time.process_time() - cpu0,
            "ticks_s": time.time() - wall0,
            "lateness": late,  # per tick, s (0 before a restart's first step)
        }
