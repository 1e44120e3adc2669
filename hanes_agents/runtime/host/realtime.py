"""The real-time loop of an agent process: tick on the wall clock, use whatever has arrived.

Every tick publishes a step message (states or heartbeats).  Link delays are injected in
wall time: a copy with a delay of d steps is released d * period after it was sent.  A
tick that starts more than ``COAST_S`` late (the process was paused) is not computed: the
plant flows with the last control (:meth:`Group.coast`) until the clock is caught up.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np

from hanes_agents.agent import Group
from hanes_agents.runtime.host import phases
from hanes_agents.runtime.host.parts import LoopParts
from hanes_agents.scenario import Scenario

PROGRESS_PERIOD_S = 0.2
COAST_S = 0.2  # a tick this late (and >= 3 periods) is coasted: the process was paused


class RealtimeLoop:
    def __init__(self, sc: Scenario, period: float, startup_timeout: float, parts: LoopParts):
        self.sc, self.period, self.startup_timeout, self.parts = sc, period, startup_timeout, parts

    def _coast(self, grp: Group, k: int) -> None:
        phases.coast(grp, k, self.parts.bus)
        grp.mark_heard(k)  # we were the ones stopped: our neighbours were not silent
        self.parts.outbox.step_done(grp, k)

    async def run(self, grp: Group, k0: int = 0) -> dict[str, Any]:
        """Ticks k0 .. K-1; returns lateness statistics: lateness = tick start - deadline; a
        miss is a tick whose work ended after the next deadline."""
        sc, p = self.sc, self.parts
        topo, peers, fates, outbox, clock, bus = p.topo, p.peers, p.fates, p.outbox, p.clock, p.bus
        idx, period = topo.idx, self.period
        local = topo.local_senders
        if k0 == 0:
            bus.send(topo.ids[0], "status", "ready", 0, {"agents": topo.ids})
            await self.parts.waiter.wait(
                lambda: self.parts.orders.start_at is not None, "start from the launcher", self.startup_timeout
            )
        t0 = self.parts.orders.start_at
        assert t0 is not None  # set by the launcher's start (awaited above) or, for a restart, by the resync
        pending: list[tuple[float, int, int, int, np.ndarray | None]] = []  # (release, row, src, send step, x)
        late = np.zeros(sc.steps)
        coast = np.zeros(sc.steps, dtype=bool)
        missed = coasted = 0
        last_status = 0.0
        cpu0, main0, wall0 = time.process_time(), time.thread_time(), time.time()
        for k in range(k0, sc.steps):
            clock.k = k
            deadline = t0 + k * period
            wait = deadline - time.time()
            if wait > 0:
                await asyncio.sleep(wait)
            elif -wait > max(COAST_S, 3 * period):
                late[k] = -wait
                coast[k] = True
                coasted += 1
                self._coast(grp, k)
                continue
            start = time.time()
            late[k] = start - deadline
            self.parts.faults.carry_out(grp, k)
            if clock.frozen:  # paused in carry_out: this tick and the missed ones are coasted
                clock.frozen = False
                coast[k] = True
                self._coast(grp, k)
                continue
            bc = phases.before_send(grp, k, peers, topo, bus)
            bus.send_step(k, bc, grp.x, grp.jump_count)
            got: dict = {}
            for q in local:
                fates.file(idx[q], k, (grp.x[q].copy(), int(grp.jump_count[q])) if bc[q] else None, got, k, wall=start)
            self.parts.receiver.drain()
            for a in peers.of:
                for (s_, x), w in peers.take_timed(a):
                    fates.file(topo.id_index[a], s_, x, got, k, wall=w)
            pending += got.get(None, [])
            now = time.time()
            due = sorted((p for p in pending if p[0] <= now), key=lambda p: p[3])
            pending = [p for p in pending if p[0] > now]
            items = [p[1:] for p in due]
            if items or not self.parts.lanes.land_floats(grp, k, now):  # a small agent's common tick: in floats
                fates.land(grp, items, k, (self.parts.lanes.due(k, now),))
            grp.control(k)
            outbox.step_done(grp, k)
            if time.time() > deadline + period:
                missed += 1
            if start - last_status > PROGRESS_PERIOD_S:
                last_status = start
                outbox.status(grp, k)
                self.parts.rejoin.answer()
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
            "cpu_main_s": time.thread_time() - main0,  # of the loop's own thread (the rest: Zenoh's threads)
            "ticks_s": time.time() - wall0,
            "lateness": late,  # per tick, s (0 before a restart's first step)
        }
