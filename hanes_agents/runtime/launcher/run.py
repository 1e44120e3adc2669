"""``hanes run``: the embedded router, one process per agent (or host group), the results.

The launcher starts a Zenoh router inside its own process on a free loopback port,
starts the agent processes as clients of it, follows their progress and liveliness,
and gathers every agent's trajectory into the same ``trajectory.npz`` / ``metrics.json``
as ``hanes simulate``.  A crashed agent, Ctrl-C or the timeout ends the run cleanly:
every child is stopped, what arrived is written and marked incomplete, and the exit
status says why.

:class:`Launcher` composes its parts: :class:`~.children.Children` (the agent processes
and their faults), :class:`~.recorder_supervisor.RecorderSupervisor`,
:class:`~.collector.Collector` (results, rows, statuses), :class:`~.absence.Absence` (who
is down or gone) and, on an external router, :class:`~.routers.RouterWatch`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
import zenoh.ext

from hanes_agents.agent import nonfinite_reason
from hanes_agents.nash import Strategy, solve
from hanes_agents.results import nash_summary, write_json, write_trajectory_npz
from hanes_agents.runtime.assemble import trajectory
from hanes_agents.runtime.launcher.absence import Absence
from hanes_agents.runtime.launcher.acl_links import process_links
from hanes_agents.runtime.launcher.children import BusArgs, Children, groups, identity
from hanes_agents.runtime.launcher.collector import Collector
from hanes_agents.runtime.launcher.integrity import integrity_reason, integrity_summary
from hanes_agents.runtime.launcher.options import RunFailed, RunOptions
from hanes_agents.runtime.launcher.progress import ProgressLine
from hanes_agents.runtime.launcher.recorder_supervisor import RecorderSupervisor
from hanes_agents.runtime.launcher.routers import ExternalRouter, RouterWatch
from hanes_agents.runtime.prestart import Prestarted
from hanes_agents.runtime.procgroup import process_start
from hanes_agents.runtime.run_metrics import RunOutcome, run_metrics, startup_milestones
from hanes_agents.runtime.spool import LauncherView, merge, read_spools, save_view, spool_dir, write_run_record
from hanes_agents.scenario import Scenario
from hanes_bus import codec
from hanes_bus.acl import access_control
from hanes_bus.auth import DICTIONARY, new_credentials, remove_stale
from hanes_bus.bridge import AsyncInbox, hand_over
from hanes_bus.keys import LAUNCHER_ID, RECORDER_ID, RunKeys, new_run_id
from hanes_bus.liveliness import declare_alive, watch_alive
from hanes_bus.session import EmbeddedRouter

OUTAGE_CACHE = 64  # router outages the launcher keeps for a recorder that reconnects later than it


class Launcher:
    def __init__(self, sc: Scenario, opts: RunOptions, strategy: Strategy | None = None, pre: Prestarted | None = None):
        # strategy: the centrally solved profile for the summary, when the caller has it already;
        # pre: the fork server and warm recorder started early (they import while the caller
        # validates); without them every process is exec'd
        self.sc, self.opts, self.strategy, self.pre = sc, opts, strategy, pre
        self.run_id = opts.run_id or new_run_id()
        self.keys = RunKeys(self.run_id)
        self.absence = Absence()
        self.faulty = {sc.agents[f.agent].id for f in sc.faults.agent_faults}
        self.started = False
        self.endpoint: str | None = None
        self.halt_deadline: float | None = None  # every process was told to halt; wait for their rows until then
        self.stop_claim: tuple[int, list[str]] | None = None  # a process's non-finite stop: (step, agents)
        self.marks = {"start": process_start()}  # epoch seconds of the start-up's milestones
        self.recorder: RecorderSupervisor | None = None
        self.children: Children | None = None
        self.watch: RouterWatch | None = None

    # -- the run --------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        return asyncio.run(self._run())

    def linger(self) -> None:
        """After the run: keep the recorder's web viewer up (``--linger``), then stop it."""
        if self.recorder is not None:
            self.recorder.linger()

    async def _run(self) -> dict[str, Any]:
        sc, opts = self.sc, self.opts
        self.loop = loop = asyncio.get_running_loop()
        # SIGTERM (e.g. from a job scheduler) ends the run like Ctrl-C: children stopped, partial results
        task = asyncio.current_task()
        assert task is not None  # asyncio.run runs this coroutine as a task
        loop.add_signal_handler(signal.SIGTERM, task.cancel)
        self.inbox = AsyncInbox(loop, accept=codec.plausible)  # garbage is counted, never queued
        bar = ProgressLine(sc.steps, opts.progress)
        self.marks["run"] = time.time()
        reason = None
        t0 = time.perf_counter()
        auth_dir: Path | None = None
        router_cm: ExternalRouter | EmbeddedRouter
        if opts.connect:
            router_cm = ExternalRouter(opts, self.run_id)
        else:
            # the embedded router admits only this run's processes, each under its own name and
            # with its own password (a private file each), and lets each speak only on its keys
            hosts = {g[0]: g for g in groups(sc, opts.agents_per_process) if len(g) > 1}  # host-<g[0]>
            ids = [identity(g) for g in groups(sc, opts.agents_per_process)]
            remove_stale()  # left by launchers that were killed (their password files, mode 0600)
            auth_dir = new_credentials(self.run_id, [*ids, RECORDER_ID])
            # least privilege: each agent process receives the data of the processes it hears
            # and that hear it, and its own; the recorder and the launcher everything
            links = process_links(sc, groups(sc, opts.agents_per_process))
            acl = access_control([a.id for a in sc.agents], [], hosts, by="usernames", links=links)
            router_cm = EmbeddedRouter(lease_ms=opts.lease_ms, users=auth_dir / DICTIONARY, acl=acl)
        with contextlib.ExitStack() as cleanup, router_cm as router:
            if auth_dir is not None:
                cleanup.callback(shutil.rmtree, auth_dir, True)
            s = router.session
            assert s is not None  # the router's session is open once entered
            self.endpoint = router.endpoint
            bus_args = BusArgs(self.run_id, list(opts.connect) or [router.endpoint], opts.zenoh_config, auth_dir)
            # the agent processes spool their rows here; what the run was goes first (hanes collect)
            write_run_record(spool_dir(opts.out_dir), self.run_id, opts.scenario_path, list(opts.overrides))
            self.children = children = Children(
                sc, opts, bus_args, self.absence, loop, self.pre.hosts if self.pre is not None else None
            )
            self.collector = col = Collector(sc, self.keys, children.agents_of, children.on_fault)
            if opts.record:
                self.recorder = RecorderSupervisor(opts, bus_args, self.pre.recorder if self.pre is not None else None)
            if opts.connect:
                self.watch = RouterWatch(s, self.keys, router.endpoint, opts.router_grace)
            # cached: the recorder reconnects after the router at its own pace and fetches the
            # outages it missed (a one-shot put raced its reconnection and its finish)
            self.outage_pub = zenoh.ext.declare_advanced_publisher(
                s,
                self.keys.control("outage"),
                congestion_control=zenoh.CongestionControl.BLOCK,
                cache=zenoh.ext.CacheConfig(max_samples=OUTAGE_CACHE),
                publisher_detection=True,
            )
            # results through an advanced subscriber: a result published while the router was
            # away is fetched from the agent's cache when the connection comes back
            # (one publisher per process, a cached result per agent it hosts)
            hist = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=sc.N)
            subs: list[zenoh.ext.AdvancedSubscriber[None] | zenoh.Subscriber[None]] = [
                zenoh.ext.declare_advanced_subscriber(
                    s, self.keys.hosts("result"), self.inbox.handler, history=hist, subscriber_detection=True
                ),
                s.declare_subscriber(self.keys.agents("status"), self.inbox.handler),
                watch_alive(s, self.keys, self._on_alive),
                s.declare_subscriber(f"hanes/{self.run_id}/host/*/rows", self.inbox.handler),
            ]
            stop_pub = s.declare_publisher(self.keys.control("stop"))
            # agents that finished wait for stop, or leave when this token vanishes (launcher killed)
            token = declare_alive(s, self.keys, LAUNCHER_ID)
            self.start_pub = s.declare_publisher(self.keys.control("start"))
            self.halt_pub = s.declare_publisher(self.keys.control("halt"))
            try:
                # the recorder and the agents start side by side (each takes seconds to import);
                # the agents take no step before the recorder's token is up
                if self.recorder is not None:
                    self.recorder.spawn()
                children.spawn()
                self.marks["spawned"] = time.time()
                spawned = time.monotonic()  # --timeout counts from here: the start-up is the run's too
                if self.recorder is not None:
                    await self.recorder.await_up()
                await self._collect(bar, spawned)
                if self.absence.losses:
                    reason = "; ".join(self.absence.losses) + "; the others continued"
            except RunFailed as exc:
                reason = str(exc)
            except (KeyboardInterrupt, asyncio.CancelledError):
                reason = "interrupted (signal)"
            finally:
                bar.close()
                self._tell_outages()  # an outage that ended with the last step
                if reason is not None:
                    # Halt every process where it stands and take its last rows *before* anyone
                    # leaves: a process that saw another's token vanish would step on in
                    # emergency mode, and those rows would not be the run's.
                    if self.halt_deadline is None:
                        self.halt_pub.put(codec.encode("halt", LAUNCHER_ID, 1, 0, 0.0, {"step": 0}))
                    await self._await_last_rows(3.0)
                    if col.stops:  # the others may have stopped at the same step meanwhile
                        reason = self._stop_reason()
                elif self.recorder is not None and not self.absence.gone:
                    # Every result is in.  A recorder started again mid-run may still be importing
                    # or fetching the history from the agents' caches, which go with the agents:
                    # they are told to stop once it has every result too (it then finishes); one
                    # that dies meanwhile is started again, while the caches last.
                    await self.recorder.await_finish(failed=False, restart_at=sc.steps - 1)
                # "complete": every result is here, so a process that sent its own needs its spool no more
                stop_pub.put(codec.encode("stop", LAUNCHER_ID, 1, sc.steps, 0.0, {"complete": reason is None}))
                if reason is not None:
                    children.terminate()
                children.stop()
                if reason is not None:
                    self._drain()  # the last rows of processes that did not halt (SIGTERM sends them)
                if self.recorder is not None:
                    # no results will come after a failure: it finishes the file with what arrived
                    await self.recorder.await_finish(failed=reason is not None)
                for sub in subs:
                    sub.undeclare()
                token.undeclare()
        return self._write(reason, time.perf_counter() - t0)

    def _on_alive(self, agent_id: str, alive: bool) -> None:  # Zenoh thread
        if agent_id == RECORDER_ID:
            if self.recorder is not None:
                self.recorder.on_alive(alive)
                if alive:
                    self.marks.setdefault("recorder_up", time.time())
        elif agent_id == LAUNCHER_ID:
            pass
        elif not alive:
            hand_over(self.loop, self.absence.down.append, agent_id)

    def _drain(self) -> None:
        self.inbox.drain(self.collector.absorb)

    async def _collect(self, bar: ProgressLine, spawned: float) -> None:
        sc, opts, col, absence = self.sc, self.opts, self.collector, self.absence
        assert self.children is not None  # set by _run
        N = sc.N
        timeout = opts.timeout if opts.timeout is not None else 60.0 + sc.steps * sc.N / 500.0
        deadline = spawned + timeout
        while len(col.results) + len(absence.gone - set(col.results)) < N:
            await self.inbox.wait(0.1)
            self._drain()
            recording = self.recorder is None or self.recorder.up
            if opts.mode == "realtime" and not self.started and len(col.ready) == N and recording:
                # a common start time, a little ahead so every host is sleeping when it comes
                self.start_pub.put(codec.encode("start", "launcher", 1, 0, 0.0, {"t0": time.time() + 0.3}))
                self.started = True
            sent, dropped = col.messages()
            step, who = col.slowest(absence.gone)
            bar.show(max(step, 0), who, len(col.results), N, sent, dropped)
            if col.stops and self._halted():
                raise RunFailed(self._stop_reason())
            self.children.check(col.results)
            if self.recorder is not None:
                self.recorder.check(col.progress_step + 1)
            # the slowest agent's step; every token vanishes with the router: not the agents' fault
            if self.watch is not None and self.watch.down(absence, col.results, step):
                continue
            self._tell_outages()
            for a in [a for a in absence.down if absence.expected.get(a) == "crash"]:
                absence.gone.add(a)  # planned crash: its rows up to the crash came before it
            if absence.unexplained(col.results):
                await asyncio.sleep(0.2)  # its result may still be in flight
                self._drain()
                lost = sorted({a for a in absence.unexplained(col.results) if a not in absence.expected})
                if lost:
                    why = f"agent {', '.join(lost)} disappeared (liveliness lost) at about step {col.progress_step + 1} before finishing"
                    if opts.on_agent_loss != "continue":
                        raise RunFailed(why)
                    absence.gone |= set(lost)
                    absence.losses.append(why)
            if time.monotonic() > deadline:
                raise RunFailed(f"timeout: {len(col.results)}/{N} agents finished within {timeout:g} s")

    def _tell_outages(self) -> None:
        """The router outages that ended, for the recording's ``/faults`` (cached for a recorder
        still reconnecting: it fetches them, and waits for them before it finishes)."""
        watch = self.watch
        if watch is None or not watch.untold:
            return
        for o in watch.untold:
            self.outage_pub.put(codec.encode("outage", LAUNCHER_ID, 1, o["step"], o["step"] * self.sc.dt, o))
        watch.untold = []

    # -- a halted run ---------------------------------------------------------------------

    def _halted(self, timeout: float = 10.0) -> bool:
        """A process stopped at step k (non-finite): halt every process at k, then wait (at most
        ``timeout`` s) for their last rows, so the data of all agents ends where a simulation's does."""
        if self.halt_deadline is None:
            k = min(s for s, _ in self.collector.stops)
            self.halt_pub.put(codec.encode("halt", LAUNCHER_ID, 1, k, k * self.sc.dt, {"step": k}))
            self.halt_deadline = time.monotonic() + timeout
        return not self._awaiting_rows() or time.monotonic() > self.halt_deadline

    def _awaiting_rows(self) -> set[str]:
        """Agents whose process may still send its last batch of rows: no result, no final
        batch, not gone, and its (latest) process alive."""
        assert self.children is not None
        col, absence = self.collector, self.absence
        waiting = {a.id for a in self.sc.agents} - set(col.results) - absence.gone - col.rows.final
        return waiting - set(absence.down) - self.children.exited()

    def _stop_reason(self) -> str:
        """The earliest non-finite stop, with every agent that stopped at that step (as simulate says it)."""
        stops = self.collector.stops
        k = min(s for s, _ in stops)
        who = sorted({a for s, agents in stops if s == k for a in agents}, key=self.sc.index)
        self.stop_claim = (k, who)
        return nonfinite_reason(who, k, self.sc.dt)

    def _unconfirmed(self, k: int, who: list[str]) -> str:
        """A process said its agents' values were not finite at step k; their rows say otherwise
        when every one of them arrived up to k and is finite there (an empty string: they do not)."""
        rows = self.collector.rows
        if any(rows.upto.get(a, -1) < k for a in who):
            return ""  # not all here: nothing to say against the claim
        idx = [self.sc.index(a) for a in who]
        if np.isfinite(rows.rec.x[k, idx]).all() and np.isfinite(rows.rec.u[k, idx]).all():
            return f" (reported by agent {', '.join(who)}, not confirmed: its rows at step {k} are finite)"
        return ""

    async def _await_last_rows(self, timeout: float) -> None:
        """After a halt: until every unfinished agent's last batch of rows is here (or ``timeout``)."""
        deadline = time.monotonic() + timeout
        while True:
            self._drain()
            if not self._awaiting_rows() or time.monotonic() > deadline:
                return
            await self.inbox.wait(0.1)

    # -- results --------------------------------------------------------------------------

    def _write(self, reason: str | None, wall_s: float) -> dict[str, Any]:
        sc, out, col, absence = self.sc, self.opts.out_dir, self.collector, self.absence
        children = self.children
        assert children is not None
        out.mkdir(parents=True, exist_ok=True)
        # what the bus did not deliver (a router lost, a process killed), the spools have
        spools, refused = read_spools([spool_dir(out)], sc, self.run_id)
        merged = merge(col.rows, spools)
        self._drain()  # what the processes sent before they left: a result, or rows, that contradicts one taken
        ledger = Path(str(self.opts.record) + ".ledger.json") if self.opts.record else None
        recorder_ledger = _read_ledger(ledger)
        stop = self.stop_claim if reason is not None else None
        unconfirmed = self._unconfirmed(*stop) if stop is not None else ""
        if stop is not None and unconfirmed:  # a stop its agents' rows contradict: another sender's
            k, who = stop
            claim = f"a stop for values not finite at step {k} that its rows contradict"
            col.conflicts.append({"kind": "status", "agent": ", ".join(who), "step": str(k), "why": claim})
        integrity = integrity_summary(col.results, col.conflicts, (recorder_ledger or {}).get("integrity"))
        if reason is not None:
            reason += unconfirmed
        if (why := integrity_reason(integrity)) is not None:  # a second sender: never a clean run
            reason = why if reason is None else f"{reason}; {why}"
        planned_down = absence.gone & {a for a, kd in absence.expected.items() if kd == "crash"}
        res, complete, done_to = trajectory(sc, col.results, col.rows, absence.gone, planned_down, reason)
        t0 = time.perf_counter()
        nash: dict[str, Any] = (
            nash_summary(sc, solve(sc, eigenvalues=False) if self.strategy is None else self.strategy, 0.0)
            if complete
            else {"solver": sc.game.solver}
        )
        agents_nash = {a: r.nash for a, r in col.results.items()}
        if agents_nash:
            nash["residual"] = max(v["residual"] for v in agents_nash.values())
            nash["iterations"] = max(v["iterations"] for v in agents_nash.values())
            nash["distributed"] = all(v["distributed"] for v in agents_nash.values())
            nash["solve_s"] = max(r.wall["nash_s"] for r in col.results.values())
        nash["gap_s"] = time.perf_counter() - t0
        forks = self.pre.hosts if self.pre is not None else None
        if self.recorder is not None:  # a dead recorder's file goes once a complete one supersedes it
            samples = recorder_ledger.get("samples") if recorder_ledger is not None else None
            self.recorder.settle(samples if isinstance(samples, int) else None, sc.N * sc.steps)
        outcome = RunOutcome(
            sc=sc,
            mode=self.opts.mode,
            run_id=self.run_id,
            res=res,
            nash=nash,
            results=col.results,
            complete=complete,
            reason=reason,
            wall_s=wall_s,
            agent_steps=done_to,
            gone=absence.gone,
            faulty=self.faulty,
            executed=children.executed,
            processes=len(children.all),
            forked=forks is not None and forks.refused is None and bool(children.all),
            startup=startup_milestones(self.marks, col.results, time.time()),
            router=self.endpoint,
            router_outages=self.watch.outages if self.watch is not None else [],
            losses=absence.losses,
            recorder_deaths=self.recorder.deaths if self.recorder is not None else [],
            launcher_codec={**col.decoder.counts, "garbage": self.inbox.refused},
            launcher_rejected={
                "by_source": dict(col.decoder.invalid),
                "last": col.decoder.last_invalid,
                "why": dict(col.decoder.why),
            },
            launcher_handler_errors=self.inbox.handler_errors,
            record=str(self.opts.record) if self.opts.record else None,
            recorder_ledger=recorder_ledger,
        )
        m = run_metrics(outcome)
        m["integrity"] = integrity
        m["spools"] = {"merged": merged, "refused": refused, "kept": None}
        if not complete:
            m["spools"]["kept"] = self._keep_view(planned_down, reason)
        path = out / "trajectory.npz"
        try:
            write_trajectory_npz(path, res, [a.id for a in sc.agents], sc.hybrid.dwell)
            path = out / "metrics.json"
            write_json(path, m)
        except OSError as exc:  # a full disk: numpy's and json's errors do not name the file
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        if complete:  # every row is in the results now
            shutil.rmtree(spool_dir(out), ignore_errors=True)
        elif m["spools"]["kept"] is not None:
            for s in spools:  # in the launcher's own file now
                s.path.unlink(missing_ok=True)
        return m

    def _keep_view(self, planned_down: set[str], reason: str | None) -> str | None:
        """An incomplete run: every row and result the launcher has, kept for ``hanes collect``
        (spools of processes elsewhere may add to them); the directory (None: it could not be
        saved, and the processes' own spools stay)."""
        d, col = spool_dir(self.opts.out_dir), self.collector
        view = LauncherView(dict(col.result_data), reason, set(self.absence.gone), planned_down)
        try:
            save_view(d, self.run_id, col.rows, view)
        except OSError:
            return None
        return str(d)


def _read_ledger(path: Path | None) -> dict[str, Any] | None:
    """The recorder's ledger (None without a recorder or a file); one it could not write whole
    (a full disk, a recorder killed while writing it) says so instead of failing the run."""
    if path is None or not path.exists():
        return None
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError) as exc:
        return {"unreadable": f"{path}: {type(exc).__name__}: {exc}"}
