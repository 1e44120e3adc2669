"""An agent process: one or more agents of a scenario on one Zenoh session.

The hosted agents' arithmetic is one vectorised :class:`~hanes_agents.agent.Group` (the
same code as the reference simulator, so the trajectory is the same bit for bit).
:class:`Host` composes the parts, each owning its state and given the others it needs:

* :class:`~.topology.Topology`: who is hosted, who hears whom (fixed);
* :class:`~.bus.HostBus`: the session, publishers, inbox and step channels;
* :class:`~.receive.Receiver`: every sample decoded, checked and routed;
* :class:`~.peers.Peers`: the other agents, heard, down or gone, and the barrier's view;
* :class:`~.orders.LauncherOrders`: start, stop and halt, and who is there;
* :class:`~.fates.MessageFates`: each copy's fate, filed and landed at its step;
* :class:`~.outbox.Outbox`: row batches, telemetry and progress;
* :class:`~.waiter.Waiter`, :class:`~.handshake.Handshake`, :class:`~.coupled_rounds.CoupledRounds`,
  :class:`~.rejoin.Rejoin`, :class:`~.self_faults.SelfFaults`;
* :class:`~.lockstep.LockstepLoop` or :class:`~.realtime.RealtimeLoop`.

Phases of a run: **hello** (:mod:`.handshake`), **nash** (:mod:`.coupled_rounds`),
**steps** (the loop), **result** (an :class:`~hanes_agents.runtime.agent_result.AgentResult`
per agent for the launcher, then wait for its ``stop``).  A control or state that is not
finite stops the process at that step, as it stops ``hanes simulate``: it says so to the
launcher (status ``stopped``), which halts every process at that step (control ``halt``).
SIGTERM ends it after a last batch of rows.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import os
import signal
import sys
import time
from collections.abc import Sequence

import numpy as np

from hanes_agents.agent import Group, StepRecord
from hanes_agents.nash import Strategy, solve
from hanes_agents.runtime.agent_result import AgentResult
from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.clock import StepClock
from hanes_agents.runtime.host.coupled_rounds import CoupledRounds
from hanes_agents.runtime.host.errors import Halted, NonFinite
from hanes_agents.runtime.host.fates import MessageFates
from hanes_agents.runtime.host.handshake import Handshake
from hanes_agents.runtime.host.integrity import SLACK, StreamIntegrity
from hanes_agents.runtime.host.lanes import Lanes
from hanes_agents.runtime.host.lockstep import LockstepLoop
from hanes_agents.runtime.host.options import Options
from hanes_agents.runtime.host.orders import LauncherOrders
from hanes_agents.runtime.host.outbox import Outbox
from hanes_agents.runtime.host.parts import LoopParts
from hanes_agents.runtime.host.peers import Peers
from hanes_agents.runtime.host.realtime import RealtimeLoop
from hanes_agents.runtime.host.receive import Receiver
from hanes_agents.runtime.host.rejoin import Rejoin
from hanes_agents.runtime.host.self_faults import SelfFaults
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.host.waiter import Waiter
from hanes_agents.runtime.spool import SpoolWriter, spool_name
from hanes_agents.scenario import Scenario
from hanes_bus.keys import RunKeys
from hanes_bus.link import LinkLayer

SWITCH_INTERVAL_S = 1e-4


class Host:
    """Runs the agents ``ids`` of ``sc``; :meth:`run` returns when the launcher says stop."""

    def __init__(self, sc: Scenario, ids: Sequence[str], opts: Options):
        self.sc, self.opts = sc, opts
        realtime = opts.mode == "realtime"
        self.period = sc.dt * opts.time_scale
        self.topo = topo = Topology(sc, ids)
        self.clock = clock = StepClock()
        self.orders = orders = LauncherOrders()
        keys = RunKeys(opts.run_id)
        link = LinkLayer(sc.seed, sc.faults, horizon=sc.steps)
        self.fates = fates = MessageFates(topo, link, self.period, report=opts.telemetry)
        self.peers = peers = Peers(sc, topo, link, realtime)
        self.lanes = lanes = Lanes(sc, topo, peers, fates)
        self.bus = bus = HostBus(sc, topo, keys, opts)
        # lockstep: a sender is never more than the lead window ahead of us; real time: of the clock
        ahead = SLACK if realtime else opts.lead_window + SLACK
        self.integrity = StreamIntegrity(keep=opts.lead_window + 2 * SLACK, ahead_by=ahead, steps=sc.steps)
        self.receiver = receiver = Receiver(
            sc,
            topo,
            keys,
            bus,
            peers,
            lanes,
            orders,
            clock,
            self.integrity,
            first_claim=bool(opts.rejoin),
            period=self.period if realtime else 0.0,
        )
        # the process's record lives in its spool file: every completed step survives a lost bus or a kill
        self.spool = (
            SpoolWriter(
                opts.spool / spool_name(topo.host_id, opts.rejoin),
                sc,
                opts.run_id,
                topo.host_id,
                topo.ids,
                opts.rejoin,
                opts.spool_tidy,
            )
            if opts.spool is not None
            else None
        )
        self.outbox = outbox = Outbox(sc, topo, bus, fates, orders, clock, opts.telemetry, self.spool)
        self.rejoin = rejoin = Rejoin(sc, topo, bus, receiver, peers, orders, clock)
        self.waiter = waiter = Waiter(
            sc.steps, realtime, opts.on_peer_loss == "stop", bus, receiver, peers, orders, clock, rejoin.answer
        )
        self.faults = faults = SelfFaults(sc, topo, bus, outbox, clock)
        self.handshake = Handshake(topo, bus, peers, waiter)
        self.nash = CoupledRounds(sc, topo, bus, peers, waiter)
        parts = LoopParts(topo, bus, receiver, peers, lanes, fates, outbox, waiter, faults, rejoin, orders, clock)
        self.loop: LockstepLoop | RealtimeLoop
        if realtime:
            self.loop = RealtimeLoop(sc, self.period, opts.startup_timeout, parts)
        else:
            self.loop = LockstepLoop(sc, opts, parts)
        self.grp: Group | None = None

    async def run(self) -> str | None:
        """The whole life of the process; returns why it stopped early (``None``: it did not)."""
        opts, topo = self.opts, self.topo
        # Zenoh's threads need the GIL for every callback; the default 5 ms switch interval
        # would let the step loop keep it for that long while a message waits.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        if opts.mode == "realtime" and opts.rt_priority > 0:
            # before the session opens, so Zenoh's threads inherit it; needs CAP_SYS_NICE
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(opts.rt_priority))
            except (PermissionError, OSError) as err:
                print(
                    f"hanes host {','.join(topo.ids)}: cannot use SCHED_FIFO ({err}); normal priority", file=sys.stderr
                )
        loop = asyncio.get_running_loop()
        # SIGTERM (the launcher ending the run early): leave through the stack below, which
        # sends the launcher our last completed rows
        task = asyncio.current_task()
        assert task is not None  # asyncio.run runs this coroutine as a task
        loop.add_signal_handler(signal.SIGTERM, task.cancel)
        self.receiver.attach(loop)
        try:
            return await self._life(loop)
        finally:
            self._settle_spool()

    async def _life(self, loop: asyncio.AbstractEventLoop) -> str | None:
        bus, clock = self.bus, self.clock
        with contextlib.ExitStack() as stack:
            bus.open(stack, loop, self.receiver.on_alive)
            stack.callback(self.handshake.close)
            stack.callback(self._last_rows)  # ending early, whatever the cause: keep our rows
            try:
                return await self._phases()
            except asyncio.CancelledError:
                return f"stopped by SIGTERM after step {clock.done_to}"
        return None  # not reached: the stack does not swallow exceptions

    def _settle_spool(self) -> None:
        """The spool goes once the launcher has every result (ours among them) or when it holds
        no step; otherwise it stays, and we say where."""
        spool = self.spool
        if spool is None:
            return
        if self.orders.results_in or self.clock.done_to < self.clock.first:
            spool.remove()
        else:
            print(
                f"hanes host {','.join(self.topo.ids)}: rows of steps {self.clock.first}..{self.clock.done_to} "
                f"kept in {spool.path} (no launcher said it has every result; "
                "`hanes collect RUN_DIR FILE` adds them to the run)",
                file=sys.stderr,
            )

    def _record(self) -> StepRecord | None:
        """The group's record: the spool's (None: the group allocates its own)."""
        return self.spool.rec if self.spool is not None else None

    def _last_rows(self) -> None:
        if self.grp is not None and self.clock.done_to < self.sc.steps - 1 and not self.outbox.rows_final:
            self.outbox.checkpoint(self.grp, final=True)

    async def _phases(self) -> str | None:
        opts, sc, topo, bus, outbox, clock = self.opts, self.sc, self.topo, self.bus, self.outbox, self.clock
        t0, hello_start = time.perf_counter(), time.time()
        k0 = 0
        if opts.rejoin:
            strategy = solve(sc, eigenvalues=False)  # the same gains the others computed together
            t1 = t2 = time.perf_counter()
            grp = Group(sc, strategy, topo.idx, topo.plant, self._record())
            k0 = self.rejoin.resync(grp, opts.startup_timeout, opts.mode == "realtime", self.period, opts.rejoin)
        else:
            await self.handshake.run(opts.startup_timeout)
            t1 = time.perf_counter()
            strategy = await self.nash.solve(opts.startup_timeout)
            t2 = time.perf_counter()
            grp = Group(sc, strategy, topo.idx, topo.plant, self._record())
            bus.log(
                0,
                f"agents {', '.join(topo.ids)}: {strategy.solver} strategy in {t2 - t1:.2f} s "
                f"(residual {strategy.residual:.1e}, {strategy.iterations} iterations); start-up {t2 - t0:.2f} s",
            )
            if opts.telemetry:  # the recorder started beside us: no step before it listens
                await self.waiter.wait(
                    lambda: self.orders.recorder_seen,
                    "recorder (--telemetry is for `hanes record`)",
                    opts.startup_timeout,
                )
        t_rec = time.perf_counter()  # the loop's time starts here, after any wait for the recorder
        loop_start = time.time()
        self.grp = grp
        self.rejoin.serve(grp)
        outbox.start_at(k0)
        # Everything allocated so far (numpy, scipy, the scenario) lives for the whole run:
        # keep the cyclic garbage collector from walking it again in the step loop.
        gc.collect()
        gc.freeze()
        try:
            # an overflow is not a warning but a stop (NonFinite), as in `hanes simulate`
            with np.errstate(over="ignore", invalid="ignore"):
                stats = await self.loop.run(grp, k0)
        except (NonFinite, Halted) as exc:
            bus.log(min(clock.done_to + 1, sc.steps - 1), f"stopped: {exc}", "ERROR")
            if isinstance(exc, NonFinite):
                # the status before the rows: the launcher waits for every process's last
                # rows, and then has every status
                bus.send(topo.ids[0], "status", "stopped", exc.step, {"agents": exc.agents, "reason": str(exc)})
            outbox.checkpoint(grp, final=True)
            self.orders.clear_halt()  # done: now only wait for stop
            await self._await_stop()
            return str(exc)
        t3 = time.perf_counter()
        bus.log(
            sc.steps - 1,
            f"finished {sc.steps - k0} steps in {t3 - t_rec:.2f} s; {len(grp.jumps)} jumps, "
            f"{len(grp.mode_switches)} mode switches",
        )
        wall = {
            "hello_s": t1 - t0,
            "nash_s": t2 - t1,
            "recorder_wait_s": t_rec - t2,
            "loop_s": t3 - t_rec,
            "loop_start": loop_start,
            "hello_start": hello_start,
        }
        for q, result in enumerate(self._results(grp, strategy, wall, stats)):
            bus.send(topo.ids[q], "result", "result", sc.steps, result.to_body())
        await self._await_stop()
        return None

    def _results(self, grp: Group, strategy: Strategy, wall: dict[str, float], stats: dict) -> list[AgentResult]:
        """Each hosted agent's result (the per-process counts on the first agent only)."""
        sc, realtime = self.sc, self.opts.mode == "realtime"
        link_stats = self.fates.link.stats()
        dec, rx = self.receiver.decoder, self.receiver
        codec_counts = {
            **dec.counts,
            "foreign": rx.foreign,
            "garbage": self.bus.garbage,
            "handler_errors": self.bus.handler_errors,
            "rejected": dict(dec.invalid),
            "last_rejected": dec.last_invalid,
        }
        nash = {
            "solver": strategy.solver,
            "residual": strategy.residual,
            "iterations": strategy.iterations,
            "distributed": bool(strategy.info.get("distributed", False)),
        }
        out = []
        for q, i in enumerate(self.topo.idx):
            a = self.topo.ids[q]
            mine = {k: v for k, v in link_stats.items() if k.endswith(f"->{i}")}
            out.append(
                AgentResult(
                    index=i,
                    first_step=self.clock.first,
                    series=grp.rec.of_agent(q),
                    jumps=[jp for jp in grp.jumps if jp["agent"] == a],
                    events=[ev for ev in grp.events if ev["agent"] == a],
                    declined=int(grp.declined[q]),
                    broadcasts=int(grp.broadcasts[q]),
                    links_sent=int(grp.out_degree[q] * grp.rec.broadcast[:, q].sum()),
                    delivered=int(sum(v["delivered"] for v in mine.values())),
                    dropped=int(sum(v["dropped"] for v in mine.values())),
                    nash=nash,
                    wall=wall,
                    mode_switches=[sw for sw in grp.mode_switches if sw["agent"] == a],
                    gone_log=self.peers.gone_log,
                    stale=grp.stale if q == 0 else 0,  # per process; counted once
                    integrity={**self.integrity.report(), "sent": self.bus.sent.of} if q == 0 else {},
                    late=self.fates.late if q == 0 else 0,
                    duplicated=int(sum(v["duplicated"] for v in mine.values())),
                    links=mine,
                    codec=codec_counts,
                    timing=stats if realtime else None,
                    profile=None if realtime else stats,
                    states=int(grp.broadcasts[q]),
                    ticks=0 if realtime else int(sc.steps - grp.broadcasts[q]),
                )
            )
        return out

    async def _await_stop(self) -> None:
        """After the result: wait for ``stop``, or for the launcher's token to vanish for good.

        A token also vanishes while the router is away; the result stays in the advanced
        publisher's cache, so wait ``launcher_grace`` s for the launcher to come back.
        """
        opts, orders, wait = self.opts, self.orders, self.waiter.wait
        while True:
            if not orders.launcher_seen:  # agents started by hand and no `hanes run` to collect: do not wait an hour
                try:
                    await wait(
                        lambda: orders.stop_requested or orders.launcher_seen,
                        "a launcher",
                        opts.startup_timeout,
                        blocking=list,
                    )
                except TimeoutError:
                    print(
                        f"hanes host {','.join(self.topo.ids)}: no launcher (hanes run) appeared within "
                        f"{opts.startup_timeout:g} s to collect the result; leaving (a recorder, if one ran, has the run)",
                        file=sys.stderr,
                    )
                    return
                if orders.stop_requested:
                    return
            await wait(
                lambda: orders.stop_requested or orders.launcher_gone,
                "stop from the launcher",
                opts.stop_timeout,
                blocking=list,
            )
            if orders.stop_requested:
                return
            try:
                if opts.launcher_grace <= 0:
                    return
                await wait(
                    lambda: orders.stop_requested or not orders.launcher_gone,
                    "the launcher to come back",
                    opts.launcher_grace,
                    blocking=list,
                )
            except TimeoutError:
                return  # it is gone: nobody is left to collect the result
