"""The lockstep loop of an agent process: a conservative barrier on every remote in-neighbour.

Step k needs sender a's message of step ``k - dmin_a`` (``dmin_a``: the fewest steps any
copy takes on a's links to us); every message is decided as soon as it is here and waits
in ``arrivals`` for its step.  A sender that is gone (down, or the barrier stalled on it
for ``emergency.stall`` s) is not waited for until a message of it arrives that is
current again.

The lead window: a process publishes step k only once every remote agent that listens to
its agents has published step k - W (``--lead-window``).  A leader waits for nobody's
values, and without it would run ahead by the whole run, its lead waiting in the
listeners' queues (memory, and a progress line that says done while they are not).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import defaultdict
from typing import Any

from hanes_agents.agent import Group
from hanes_agents.runtime.host import phases
from hanes_agents.runtime.host.errors import PeerLost
from hanes_agents.runtime.host.options import Options
from hanes_agents.runtime.host.parts import LoopParts
from hanes_agents.scenario import Scenario
from hanes_bus.liveliness import alive_now

PROGRESS_PERIOD_S = 0.2
FAST_BLOCK_S = 0.05  # the barrier's own block on an awaited channel; a longer wait is the waiter's
RECONNECT_S = 15.0  # after SIGCONT: how long to wait for the session to carry messages again


class LockstepLoop:
    def __init__(self, sc: Scenario, opts: Options, parts: LoopParts):
        self.sc, self.opts, self.parts = sc, opts, parts

    async def run(self, grp: Group, k0: int = 0) -> dict[str, Any]:
        """Steps k0 .. K-1; returns where the loop's time went."""
        sc, p = self.sc, self.parts
        topo, peers, fates, outbox, clock, bus = p.topo, p.peers, p.fates, p.outbox, p.clock, p.bus
        idx, em = topo.idx, sc.emergency
        remote = topo.remote_links
        peers.fix_delays()
        local = topo.local_senders
        arrivals: dict[int | None, list] = defaultdict(list)
        last_progress = 0.0
        perf = time.perf_counter
        t_pub = t_wait = 0.0
        t_start, cpu_start, main_start = perf(), time.process_time(), time.thread_time()
        stall = em.stall if em.enabled else self.opts.step_timeout
        tolerate = em.enabled or self.opts.on_peer_loss == "continue"
        waiting, take, id_index = peers.first_waiting, peers.take, topo.id_index
        file, drain, lanes = fates.file, self.parts.receiver.drain, p.lanes
        at_once = fates.local_at_once
        window = self.opts.lead_window
        window_to = -1 if peers.listeners else 1 << 62  # the last step we may publish, as last found
        pace_every = max(1, window // 8)

        k = k0 - 1
        while k + 1 < sc.steps:
            k += 1
            clock.k = k
            self.parts.faults.carry_out(grp, k)
            if clock.frozen and remote:
                k = await self._catch_up(grp, k)
                if k >= sc.steps:
                    break
                clock.k = k
            bc = phases.before_send(grp, k, peers, topo, bus)
            if k > window_to:
                t3 = perf()
                window_to = await self._window(k, window, stall)
                t_wait += perf() - t3
            t1 = perf()
            bus.send_step(k, bc, grp.x, grp.jump_count)  # states, and heartbeats for those that did not broadcast
            t2 = perf()
            t_pub += t2 - t1
            mine = fates.local(grp, bc, k) if at_once else None  # hosted to hosted: at once, as arrays
            if not at_once:
                for q in local:
                    file(idx[q], k, (grp.x[q].copy(), int(grp.jump_count[q])) if bc[q] else None, arrivals, k)
            if remote:
                t3 = perf()
                drain()
                if waiting(k) is not None:  # at a fast pace the messages are often here already: one look
                    self._block(k)
                    while waiting(k) is not None:
                        try:
                            await self._barrier(k, k0, stall)
                        except (TimeoutError, PeerLost) as exc:
                            if not tolerate:
                                raise
                            why = "stall" if isinstance(exc, TimeoutError) else "liveliness"
                            peers.mark_gone(peers.waiting(k), why, k)
                t_wait += perf() - t3
                if peers.buffered:  # the general way's messages (the lanes' are theirs)
                    peers.buffered = False
                    for a in remote:
                        for s_, x in take(a):
                            file(id_index[a], s_, x, arrivals, k)
            items = arrivals.pop(k, None)
            if items or mine is not None or not lanes.land_floats(grp, k):  # most steps of a small agent: in floats
                fates.land(grp, items or [], k, (mine, lanes.due(k)))
            grp.control(k)
            outbox.step_done(grp, k)
            if remote and (k % pace_every == 0 or k == sc.steps - 1):
                bus.send_pace(k)  # for the senders that keep within their lead window of us
            now = time.monotonic()
            if now - last_progress > PROGRESS_PERIOD_S:
                last_progress = now
                outbox.status(grp, k)
                self.parts.rejoin.answer()
                await asyncio.sleep(0)  # let the hello announcer finish its round
        if remote:  # the last dmin steps' messages are due after the end: decide them too (in flight or lost)
            await self._last_messages(arrivals, stall)
        total = perf() - t_start
        # where the loop's time went: publishing, waiting at the barrier, everything else
        # (the control step, decoding and filing messages, the fault decisions)
        # cpu_s: CPU time of the whole process (Zenoh's threads included) during the loop;
        # cpu_main_s: of the loop's own thread
        return {
            "loop_s": total,
            "publish_s": t_pub,
            "wait_s": t_wait,
            "compute_s": total - t_pub - t_wait,
            "cpu_s": time.process_time() - cpu_start,
            "cpu_main_s": time.thread_time() - main_start,
            "max_ahead": float(peers.max_ahead),  # steps: how far ahead a sender's message came (its lead)
            "lane_messages": float(p.lanes.taken),  # step messages read by a fast lane (perfect links)
        }

    def _channel_of(self, senders: list[str]) -> str | None:
        """The step channel to block on for the first of ``senders`` (its process's, its pace
        for a process that only listens to ours, or the one channel of every process's steps
        that a restarted process reads)."""
        if not senders:
            return None
        host = self.parts.peers.host_of(senders[0])
        fifo = self.parts.bus.fifo
        if host is not None and host in fifo:
            return host
        return f"{host}/pace" if host is not None and f"{host}/pace" in fifo else "*"

    def _block(self, k: int) -> None:
        """The barrier's common wait: a message of an awaited sender is not here yet.  Block on
        that sender's channel (the GIL released) for what arrives, sender after sender, at most
        ``FAST_BLOCK_S`` each; stop at anything else (a sender down, an order of the launcher, a
        wake-up without a sample), which the waiter then looks at, as it does at a longer wait."""
        p = self.parts
        peers, fifo, orders, absorb = p.peers, p.bus.fifo, p.orders, p.receiver.absorb_step
        for _ in range(len(peers.dmin)):
            first = peers.first_waiting(k)
            if first is None or peers.down or orders.halt_at is not None:
                return
            name = self._channel_of([first])
            if name is None or name not in fifo or not fifo.block(name, FAST_BLOCK_S, absorb):
                return

    async def _barrier(self, k: int, k0: int, stall: float) -> None:
        """Until every message step k needs is here (PeerLost / TimeoutError otherwise)."""
        peers = self.parts.peers
        await self.parts.waiter.wait(
            lambda: peers.first_waiting(k) is None,
            f"step {k} from in-neighbours",
            # the first step also waits for the neighbours' start-up (a local Nash solve
            # takes a different time in each process): that is not a stall
            stall if k > k0 else max(stall, self.opts.startup_timeout),
            lambda: len({peers.host_of(a) for a in peers.waiting(k)}),
            lambda: [a for a in peers.waiting(k) if a in peers.down],
            lambda: self._channel_of([a] if (a := peers.first_waiting(k)) is not None else []),
        )

    async def _window(self, k: int, window: int, stall: float) -> int:
        """Until step k is within ``window`` of every live remote listener; returns the last step
        we may publish then.  Once it waits, it waits until half the window is free again
        (one wait per half window, not one per step).  A listener that stalls for ``stall`` s
        is not waited for any more (it needs nothing of ours that it does not have); this
        wait never fails the run."""
        peers = self.parts.peers
        self.parts.receiver.drain()
        if k <= (to := peers.window_to(window)):
            return to
        with contextlib.suppress(TimeoutError, PeerLost):
            await self.parts.waiter.wait(
                lambda: k + window // 2 <= peers.window_to(window),
                f"the listeners of step {k - window}",
                stall,
                blocking=list,
                channel=lambda: self._channel_of(peers.behind(k - window // 2)),
            )
        if k > peers.window_to(window):
            peers.mark_gone(peers.behind(k - window), "stall", k)
        return peers.window_to(window)

    async def _last_messages(self, arrivals: dict[int | None, list], stall: float) -> None:
        sc, peers, remote = self.sc, self.parts.peers, self.parts.topo.remote_links
        last = sc.steps - 1

        def behind() -> list[str]:
            return [a for a in remote if a not in peers.gone and peers.of[a].max_step < last]

        with contextlib.suppress(TimeoutError, PeerLost):
            await self.parts.waiter.wait(
                lambda: not behind(), "the last step messages", stall, channel=lambda: self._channel_of(behind())
            )
        self.parts.lanes.flush()  # what the lanes keep is past the end: decided the general way
        for a in remote:
            for s_, x in peers.take(a):
                self.parts.fates.file(self.parts.topo.id_index[a], s_, x, arrivals, sc.steps)

    async def _catch_up(self, grp: Group, k: int) -> int:
        """After this process was stopped: the others went on without us.

        The plant does not stop with its controller: coast (last control held, nothing
        sent) up to the step the in-neighbours are at now, then rejoin from there.
        """
        peers, bus = self.parts.peers, self.parts.bus
        self.parts.clock.frozen = False
        bus.resubscribe()
        # After a stop longer than the lease the router has dropped our session: Zenoh
        # reconnects by itself, which takes a moment; wait for fresh steps from a neighbour.
        t_resume = time.monotonic()
        deadline = t_resume + RECONNECT_S
        refreshed = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() - refreshed > 0.5:
                # our own lease ran out while we were stopped, so our session may have reported
                # everyone's token as gone; ask who is alive now
                alive = alive_now(bus.session, bus.keys, timeout=0.5)
                peers.refresh_down(alive)
                refreshed = time.monotonic()
            self.parts.receiver.drain()
            ahead = peers.live_max_steps()
            # every live in-neighbour's messages reach us up to where we stand (they may be
            # waiting for us) or beyond: the backlog is in
            if ahead and min(ahead) >= k - 1 and time.monotonic() - t_resume > 0.3:
                break
            await bus.inbox.wait(0.1)
        ahead = peers.live_max_steps()
        target = min(max(min(ahead) + 1, k) if ahead else k, self.sc.steps)
        self.parts.lanes.flush()  # resume_at drops from the buffers what the coasted steps no longer need
        for s_ in range(k, target):
            phases.coast(grp, s_, bus)
            self.parts.outbox.step_done(grp, s_)
        peers.resume_at(target)
        grp.mark_heard(target)
        peers.note(
            {
                "agent": ",".join(self.parts.topo.ids),
                "step": target,
                "why": f"resumed: coasted steps {k}..{target - 1}",
                "reconnect_s": time.monotonic() - t_resume,
            }
        )
        return target
