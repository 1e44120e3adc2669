"""``hanes run``: the embedded router, one process per agent (or host group), the results.

The launcher starts a Zenoh router inside its own process on a free loopback port,
starts the agent processes as clients of it, follows their progress and liveliness,
and gathers every agent's trajectory into the same ``trajectory.npz`` / ``metrics.json``
as ``hanes simulate``.  A crashed agent, Ctrl-C or the timeout ends the run cleanly:
every child is stopped, what arrived is written and marked incomplete, and the exit
status says why.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
import zenoh.ext

from hanes_agents.agent import fault_schedule, nonfinite_reason
from hanes_agents.nash import Strategy, solve
from hanes_agents.results import (
    build_metrics,
    nash_summary,
    partial_metrics,
    write_json,
    write_trajectory_npz,
)
from hanes_agents.runtime.assemble import assemble
from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.runtime.children import Children, RunFailed, groups, zenoh_config_for
from hanes_agents.runtime.messages import RunSchema
from hanes_agents.runtime.prestart import Prestarted
from hanes_agents.runtime.procgroup import kill_group, process_start, signal_group
from hanes_agents.scenario import Scenario
from hanes_bus import codec
from hanes_bus.acl import access_control
from hanes_bus.auth import DICTIONARY, new_credentials
from hanes_bus.bridge import AsyncInbox, hand_over
from hanes_bus.keys import LAUNCHER_ID, RECORDER_ID, RunKeys, new_run_id
from hanes_bus.liveliness import alive_now, declare_alive, watch_alive
from hanes_bus.session import EmbeddedRouter, client_config, open_session

EXIT_RUN_FAILED = 1


@dataclass
class RunOptions:
    scenario_path: Path
    overrides: Sequence[str]
    out_dir: Path
    mode: str = "lockstep"
    agents_per_process: int = 1
    timeout: float | None = None  # whole run; default grows with the number of steps
    lease_ms: int = 10_000
    progress: bool = True
    time_scale: float = 1.0
    rt_priority: int = 0
    record: Path | None = None  # start `hanes record` writing this .rrd before the agents
    on_agent_loss: str = "stop"  # stop: end the run; continue: the others hold its last value and go on
    serve: bool = False  # the recorder also serves the web viewer on 127.0.0.1
    linger: float = -1.0  # with serve: seconds to keep serving after the run (-1: until Ctrl-C)
    connect: Sequence[str] = ()  # external Zenoh router(s); empty: start one in this process
    run_id: str | None = None  # default: a new one
    spawn: str = "all"  # all | none | comma-separated ids: the agents this launcher starts
    zenoh_config: Path | None = None  # base Zenoh config for every session (TLS, access control)
    router_grace: float = 15.0  # external router: how long it may be gone before the run fails
    recorder_restarts: int = 3  # a recorder that dies mid-run is started again, this many times at most


class _Progress:
    """One status line on stderr: rewritten in place on a terminal; otherwise (a log file) a
    line every 10 %, and at least every ``PERIOD_S`` of wall time on a long run."""

    PERIOD_S = 5.0

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled
        self.tty = sys.stderr.isatty()
        self.last_decile = -1
        self.t0 = self.last_line = time.monotonic()

    def show(self, step: int, results: int, n_agents: int, sent: int, dropped: int) -> None:
        if not self.enabled:
            return
        frac = step / max(1, self.total - 1)
        line = (
            f"hanes run: step {step + 1}/{self.total} ({100 * frac:3.0f} %), messages {sent} sent, {dropped} dropped, "
            f"results {results}/{n_agents}, {time.monotonic() - self.t0:5.1f} s"
        )
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif int(frac * 10) > self.last_decile or time.monotonic() - self.last_line >= self.PERIOD_S:
            self.last_decile = max(self.last_decile, int(frac * 10))
            self.last_line = time.monotonic()
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled and self.tty:
            print(file=sys.stderr)


class _ExternalRouter:
    """The launcher's session as a client of routers started elsewhere (``hanes router``)."""

    def __init__(self, opts: RunOptions, run_id: str):
        self.opts, self.run_id = opts, run_id
        self.endpoint = ",".join(opts.connect)

    def __enter__(self) -> _ExternalRouter:
        cfg = zenoh_config_for(self.opts.zenoh_config, "launcher", self.run_id)
        if cfg is not None and not cfg.exists():
            raise RunFailed(f"{cfg}: no such Zenoh config (from --zenoh-config {self.opts.zenoh_config})")
        try:
            self.session = open_session(client_config(list(self.opts.connect), lease_ms=self.opts.lease_ms, file=cfg))
        except Exception as exc:
            raise RunFailed(f"cannot reach the router at {self.endpoint}: {exc}") from None
        return self

    def __exit__(self, *_exc) -> None:
        self.session.close()


class Launcher(Children):
    def __init__(self, sc: Scenario, opts: RunOptions, strategy: Strategy | None = None, pre: Prestarted | None = None):
        # strategy: the centrally solved profile for the summary, when the caller has it already;
        # pre: the fork server and warm recorder started early (they import while the caller
        # validates); without them every process is exec'd
        self.sc, self.opts, self.strategy = sc, opts, strategy
        self.forks = pre.hosts if pre is not None else None
        self.warm_recorder = pre.recorder if pre is not None else None
        self.run_id = opts.run_id or new_run_id()
        self.keys = RunKeys(self.run_id)
        self.results = {}
        self.children = []
        self.lost = []
        self.progress_step = -1
        self.counts: dict[str, tuple[int, int]] = {}  # per host: (sent, dropped) so far
        self.gone = set()  # agents lost for good (continue mode)
        self.losses = []
        self.ready: set[str] = set()
        self.started = False
        self.decoder = codec.Decoder()
        self.endpoint = None
        self.endpoints = []
        self.auth_dir: Path | None = None
        self.schema = RunSchema(sc)
        self.router_down_since: float | None = None
        self.recover_until: float | None = None
        self.router_outages: list[dict[str, float]] = []
        self.recorder = None
        self.recorder_up = False
        self.recorder_lives: list[dict[str, Any]] = []  # the recorder's deaths mid-run, and what was done
        self.faulty = {sc.agents[f.agent].id for f in sc.faults.agent_faults}
        self.executed = []  # the process faults as carried out
        self.expected = {}  # agent -> kind of a fault under way (its loss is planned)
        self.rows = Checkpoints(sc)  # every agent's rows so far, for a run that ends early
        self.stops: list[tuple[int, list[str]]] = []  # (step, agents) of processes that stopped (non-finite)
        self.halt_deadline: float | None = None  # every process was told to halt; wait for their rows until then
        self.endpoint_for_respawn: str | None = None
        self.marks = {"start": process_start()}  # epoch seconds of the start-up's milestones

    # -- bus ------------------------------------------------------------------------------

    def _absorb(self, item: tuple[str, bytes]) -> None:
        """File one received sample (a handler error is counted by the inbox)."""
        key, data = item
        try:
            kind, agent_id, topic = self.keys.parse(key)
        except ValueError:
            return
        if agent_id is None:
            return  # a control key: none is subscribed to here
        msg = self.decoder.try_decode(data, self.schema.checker(kind, agent_id, topic))
        if msg is None:
            return
        if (why := self._speaks_for(kind, agent_id, topic, msg)) is not None:
            self.decoder.refuse(msg, why)
            return
        if topic == "result":
            self.results[agent_id] = msg.body
        elif topic == "rows":
            self.rows.file(msg.body)
        elif topic == "status":
            if msg.kind == "fault":
                self._on_fault(msg.body, msg.step)
            elif msg.kind == "ready":
                self.ready.update(msg.body["agents"])
            elif msg.kind == "stopped":
                self.stops.append((msg.step, list(msg.body["agents"])))
            else:
                self.progress_step = max(self.progress_step, msg.step)
                self.counts[agent_id] = (int(msg.body.get("sent", 0)), int(msg.body.get("dropped", 0)))

    def _speaks_for(self, kind: str, agent_id: str, topic: str | None, msg: codec.Message) -> str | None:
        """Whether the publisher of this message may speak for the agents it names.

        A process this launcher started speaks for the agents it was started with; a result
        is its own agent's.  (Processes started elsewhere are checked by their key alone:
        the launcher cannot signal them anyway.)
        """
        if topic == "result":
            if msg.body["index"] != self.sc.index(agent_id):
                return f"identity: agent {agent_id!r} reports the result of index {msg.body['index']}"
            return None
        if kind == "host" and topic == "rows":
            named = list(msg.body["ids"])
        elif topic == "status":
            named = list(msg.body["agents"])
        else:
            return None
        mine = next((c.agents for c in reversed(self.children) if agent_id in c.agents), None)
        stray = [a for a in named if mine is not None and a not in mine]
        if stray:
            return f"identity: {kind}/{agent_id} speaks for {', '.join(stray)}, not of its process"
        return None

    def _on_alive(self, agent_id: str, alive: bool) -> None:  # Zenoh thread
        if agent_id == RECORDER_ID:
            self.recorder_up = alive
            if alive:  # when its token came, as the agents see it (the wait below polls)
                self.marks.setdefault("recorder_up", time.time())
        elif agent_id == LAUNCHER_ID:
            pass
        elif not alive:
            hand_over(self.loop, self.lost.append, agent_id)

    async def _collect(self, bar: _Progress) -> None:
        N = self.sc.N
        timeout = self.opts.timeout if self.opts.timeout is not None else 60.0 + self.sc.steps * self.sc.N / 500.0
        deadline = time.monotonic() + timeout
        while len(self.results) + len(self.gone - set(self.results)) < N:
            await self.inbox.wait(0.1)
            self._drain()
            recording = self.opts.record is None or self.recorder_up
            if self.opts.mode == "realtime" and not self.started and len(self.ready) == N and recording:
                # a common start time, a little ahead so every host is sleeping when it comes
                self.start_pub.put(codec.encode("start", "launcher", 1, 0, 0.0, {"t0": time.time() + 0.3}))
                self.started = True
            sent = sum(c[0] for c in self.counts.values())
            bar.show(max(self.progress_step, 0), len(self.results), N, sent, sum(c[1] for c in self.counts.values()))
            if self.stops and self._halted():
                raise RunFailed(self._stop_reason())
            self._check_children()
            self._check_recorder()
            if self.opts.connect and self._router_down():
                continue  # every token vanishes with the router: not the agents' fault
            for a in [a for a in self.lost if self.expected.get(a) == "crash"]:
                self.gone.add(a)  # planned crash: its rows up to the crash came before it
            gone = [a for a in self.lost if a not in self.results and a not in self.gone and a not in self.expected]
            if gone:
                await asyncio.sleep(0.2)  # its result may still be in flight
                self._drain()
                gone = sorted({a for a in gone if a not in self.results and a not in self.expected})
                if gone:
                    why = f"agent {', '.join(gone)} disappeared (liveliness lost) at about step {self.progress_step + 1} before finishing"
                    if self.opts.on_agent_loss != "continue":
                        raise RunFailed(why)
                    self.gone |= set(gone)
                    self.losses.append(why)
            if time.monotonic() > deadline:
                raise RunFailed(f"timeout: {len(self.results)}/{N} agents finished within {timeout:.0f} s")

    def _router_down(self) -> bool:
        """External router: is our session without a router?  Fails the run after ``router_grace`` s.

        While it is down every liveliness token is reported gone; once it is back the
        agents' tokens are asked for again and those alive are no longer counted lost.
        """
        now = time.monotonic()
        if self.session.info.routers_zid():
            if self.router_down_since is not None:
                self.router_outages.append({"down_s": now - self.router_down_since, "wall": time.time()})
                self.router_down_since = None
                self.recover_until = now + self.opts.router_grace  # the agents reconnect at their own pace
            if self.recover_until is not None:
                alive = alive_now(self.session, self.keys, timeout=0.5)
                self.lost = [a for a in self.lost if a not in alive]
                waiting = [
                    a for a in self.lost if a not in self.results and a not in self.gone and a not in self.expected
                ]
                if waiting and now < self.recover_until:
                    return True
                self.recover_until = None
            return False
        if self.router_down_since is None:
            self.router_down_since = now
            print(
                f"hanes run: lost the Zenoh router at {self.endpoint}; waiting up to {self.opts.router_grace:g} s for it",
                file=sys.stderr,
                flush=True,
            )
        if now - self.router_down_since > self.opts.router_grace:
            raise RunFailed(
                f"lost the Zenoh router at {self.endpoint} for more than {self.opts.router_grace:g} s "
                f"(at about step {self.progress_step + 1}; the agents went on in emergency mode)"
            )
        return True

    def _drain(self) -> None:
        self.inbox.drain(self._absorb)

    def _halted(self, timeout: float = 10.0) -> bool:
        """A process stopped at step k (non-finite): halt every process at k, then wait (at most
        ``timeout`` s) for their last rows, so the data of all agents ends where a simulation's does."""
        if self.halt_deadline is None:
            k = min(s for s, _ in self.stops)
            self.halt_pub.put(codec.encode("halt", LAUNCHER_ID, 1, k, k * self.sc.dt, {"step": k}))
            self.halt_deadline = time.monotonic() + timeout
        return not self._awaiting_rows() or time.monotonic() > self.halt_deadline

    def _awaiting_rows(self) -> set[str]:
        """Agents whose process may still send its last batch of rows: no result, no final
        batch, not gone, and its (latest) process alive."""
        dead = {a for c in self.children if c.proc.poll() is not None for a in c.agents if self._child_of(a) is c}
        waiting = {a.id for a in self.sc.agents} - set(self.results) - self.gone - self.rows.final
        return waiting - set(self.lost) - dead

    def _stop_reason(self) -> str:
        """The earliest non-finite stop, with every agent that stopped at that step (as simulate says it)."""
        k = min(s for s, _ in self.stops)
        who = {a for s, agents in self.stops if s == k for a in agents}
        return nonfinite_reason(sorted(who, key=self.sc.index), k, self.sc.dt)

    async def _await_last_rows(self, timeout: float) -> None:
        """After a halt: until every unfinished agent's last batch of rows is here (or ``timeout``)."""
        deadline = time.monotonic() + timeout
        while True:
            self._drain()
            if not self._awaiting_rows() or time.monotonic() > deadline:
                return
            await self.inbox.wait(0.1)

    async def _run(self) -> dict[str, Any]:
        self.loop = asyncio.get_running_loop()
        # SIGTERM (e.g. from a job scheduler) ends the run like Ctrl-C: children stopped, partial results
        task = asyncio.current_task()
        assert task is not None  # asyncio.run runs this coroutine as a task
        self.loop.add_signal_handler(signal.SIGTERM, task.cancel)
        self.inbox = AsyncInbox(self.loop, accept=codec.plausible)  # garbage is counted, never queued
        bar = _Progress(self.sc.steps, self.opts.progress)
        self.marks["run"] = time.time()
        reason = None
        t0 = time.perf_counter()
        if self.opts.connect:
            router_cm: _ExternalRouter | EmbeddedRouter = _ExternalRouter(self.opts, self.run_id)
        else:
            # the embedded router admits only this run's processes, each under its own name and
            # with its own password (a private file each), and lets each speak only on its keys
            hosts = {g[0]: g for g in groups(self.sc, self.opts.agents_per_process) if len(g) > 1}  # host-<g[0]>
            self.auth_dir = new_credentials(self.run_id, [*self.identities(), RECORDER_ID])
            acl = access_control([a.id for a in self.sc.agents], [], hosts, by="usernames")
            router_cm = EmbeddedRouter(lease_ms=self.opts.lease_ms, users=self.auth_dir / DICTIONARY, acl=acl)
        with contextlib.ExitStack() as cleanup, router_cm as router:
            if self.auth_dir is not None:
                cleanup.callback(shutil.rmtree, self.auth_dir, True)
            s = router.session
            assert s is not None  # the router's session is open once entered
            self.session = s
            # results through an advanced subscriber: a result published while the router was
            # away is fetched from the agent's cache when the connection comes back
            hist = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
            subs: list[zenoh.ext.AdvancedSubscriber[None] | zenoh.Subscriber[None]] = [
                zenoh.ext.declare_advanced_subscriber(
                    s, self.keys.agents("result"), self.inbox.handler, history=hist, subscriber_detection=True
                ),
                s.declare_subscriber(self.keys.agents("status"), self.inbox.handler),
                watch_alive(s, self.keys, self._on_alive),
            ]
            subs.append(s.declare_subscriber(f"hanes/{self.run_id}/host/*/rows", self.inbox.handler))
            stop_pub = s.declare_publisher(self.keys.control("stop"))
            # agents that finished wait for stop, or leave when this token vanishes (launcher killed)
            token = declare_alive(s, self.keys, LAUNCHER_ID)
            self.start_pub = s.declare_publisher(self.keys.control("start"))
            self.halt_pub = s.declare_publisher(self.keys.control("halt"))
            try:
                self.endpoint = router.endpoint
                self.endpoints = list(self.opts.connect) or [router.endpoint]
                # the recorder and the agents start side by side (each takes seconds to import);
                # the agents take no step before the recorder's token is up
                if self.opts.record:
                    self._spawn_recorder()
                self._spawn()
                self.marks["spawned"] = time.time()
                if self.opts.record:
                    await self._await_recorder()
                await self._collect(bar)
                if self.losses:
                    reason = "; ".join(self.losses) + "; the others continued"
            except RunFailed as exc:
                reason = str(exc)
            except (KeyboardInterrupt, asyncio.CancelledError):
                reason = "interrupted (signal)"
            finally:
                bar.close()
                if reason is not None:
                    # Halt every process where it stands and take its last rows *before* anyone
                    # leaves: a process that saw another's token vanish would step on in
                    # emergency mode, and those rows would not be the run's.
                    if self.halt_deadline is None:
                        self.halt_pub.put(codec.encode("halt", LAUNCHER_ID, 1, 0, 0.0, {"step": 0}))
                    await self._await_last_rows(3.0)
                    if self.stops:  # the others may have stopped at the same step meanwhile
                        reason = self._stop_reason()
                stop_pub.put(codec.encode("stop", LAUNCHER_ID, 1, self.sc.steps, 0.0, {}))
                if reason is not None:
                    for c in self.children:
                        if c.proc.poll() is None:
                            signal_group(c.proc.pid, signal.SIGTERM)
                self._stop_children()
                if reason is not None:
                    self._drain()  # the last rows of processes that did not halt (SIGTERM sends them)
                if self.recorder is not None:
                    if reason is not None:  # no results will come: finish the file with what arrived
                        signal_group(self.recorder.pid, signal.SIGTERM)
                    await self._await_recording(90.0)  # a restarted recorder may still be catching up on the history
                for sub in subs:
                    sub.undeclare()
                token.undeclare()
        return self._write(reason, time.perf_counter() - t0)

    # -- results --------------------------------------------------------------------------

    def _degraded(self) -> list[str]:
        """Disturbances of a run that finished: the router away, agents lost, the recorder dead."""
        out = [
            f"the Zenoh router was away for {o['down_s']:.1f} s; every message meanwhile was lost"
            for o in self.router_outages
        ]
        out += self.losses  # --on-agent-loss continue
        for d in self.recorder_lives:
            out.append(
                f"the recorder died (status {d['status']}) at about step {d['step']}"
                + ("; a new one fetched the history" if d["restarted"] else "; the recording ends there")
            )
        return out

    def _write(self, reason: str | None, wall_s: float) -> dict[str, Any]:
        sc, out = self.sc, self.opts.out_dir
        out.mkdir(parents=True, exist_ok=True)
        res = assemble(self.sc, self.results, self.rows, self.gone)
        planned_down = self.gone & {a for a, kd in self.expected.items() if kd == "crash"}
        complete = reason is None and len(self.results) + len(planned_down - set(self.results)) == sc.N
        expected_data = {a.id for a in sc.agents} - planned_down
        if not complete:  # the data is what every agent completed, as in a simulation that stopped
            res.keep_to(self.rows.complete_to(expected_data, set(self.results)))
            res.stopped = reason
        done_to = {a.id: sc.steps - 1 if a.id in self.results else self.rows.upto.get(a.id, -1) for a in sc.agents}
        t0 = time.perf_counter()
        nash: dict[str, Any] = (
            nash_summary(sc, solve(sc, eigenvalues=False) if self.strategy is None else self.strategy, 0.0)
            if complete
            else {"solver": sc.game.solver}
        )
        agents_nash = {a: r["nash"] for a, r in self.results.items()}
        if agents_nash:
            nash["residual"] = max(v["residual"] for v in agents_nash.values())
            nash["iterations"] = max(v["iterations"] for v in agents_nash.values())
            nash["distributed"] = all(v["distributed"] for v in agents_nash.values())
            nash["solve_s"] = max(r["wall"]["nash_s"] for r in self.results.values())
        nash["gap_s"] = time.perf_counter() - t0
        m = (
            build_metrics(sc, res, nash, mode=self.opts.mode)
            if complete
            else partial_metrics(sc, res, nash, self.opts.mode)
        )
        m["faults"] = {**fault_schedule.planned(sc), "executed": self.executed}
        m["crashed_agents"] = sorted(self.gone & self.faulty)
        m["agent_steps"] = done_to  # the last step each agent completed, as far as the launcher knows
        m["complete"] = complete
        m["reason"] = reason
        m["run_id"] = self.run_id
        m["wall_s"] = wall_s
        m["agents"] = {
            a: {
                "messages": {k: r[k] for k in ("links_sent", "delivered", "dropped", "broadcasts", "states", "ticks")},
                "links": r["links"],
                "wall": r["wall"],
                "codec": r["codec"],
                "timing": {k: v for k, v in r["timing"].items() if k != "lateness"} if r.get("timing") else None,
                "profile": r.get("profile"),
                "network": r.get("gone_log", []),  # neighbours gone and back, as this process saw them
            }
            for a, r in sorted(self.results.items())
        }
        timing = [r["timing"] for r in self.results.values() if r.get("timing")]
        if timing:
            m["realtime"] = {
                "period_s": timing[0]["period_s"],
                "miss_rate": sum(t["missed"] for t in timing) / (len(timing) * sc.steps),
                "lateness_p50_s": float(np.median([t["lateness_p50_s"] for t in timing])),
                "lateness_p99_s": max(t["lateness_p99_s"] for t in timing),
                "lateness_max_s": max(t["lateness_max_s"] for t in timing),
            }
        m["missing_agents"] = sorted({a.id for a in sc.agents} - set(self.results))
        m["processes"] = len(self.children)
        m["forked"] = self.forks is not None and self.forks.refused is None and bool(self.children)
        m["startup"] = self._startup()
        m["router"] = self.endpoint
        m["router_outages"] = self.router_outages
        if complete:  # what only the runtime sees, beside what the data shows (build_metrics)
            m["degraded"] = self._degraded() + m["degraded"]
        # messages the launcher could not decode or refused (garbage: not even an envelope)
        m["launcher_codec"] = {**self.decoder.counts, "garbage": self.inbox.refused}
        m["launcher_rejected"] = {"by_source": dict(self.decoder.invalid), "last": self.decoder.last_invalid}
        m["launcher_handler_errors"] = self.inbox.handler_errors
        if self.opts.record:
            ledger = Path(str(self.opts.record) + ".ledger.json")
            m["record"] = str(self.opts.record)
            m["recorder"] = json.loads(ledger.read_text()) if ledger.exists() else None
            m["recorder_deaths"] = self.recorder_lives
        write_trajectory_npz(out / "trajectory.npz", res, [a.id for a in self.sc.agents], self.sc.hybrid.dwell)
        write_json(out / "metrics.json", m)
        return m

    def _startup(self) -> dict[str, float | None]:
        """Where a run's wall time outside its step loop went, in seconds since this process
        started (``hanes run`` itself: the interpreter, imports, validation, the game's solve)."""
        loops = [(r["wall"]["loop_start"], r["wall"]["loop_s"]) for r in self.results.values()]
        first = max((s for s, _ in loops), default=None)  # the last process to start its loop
        since = lambda t: None if t is None else round(t - self.marks["start"], 3)  # noqa: E731
        return {
            "run_s": since(self.marks.get("run")),
            "spawned_s": since(self.marks.get("spawned")),
            "recorder_up_s": since(self.marks.get("recorder_up")),
            "loop_start_s": since(first),
            "loop_end_s": since(max((s + d for s, d in loops), default=None)),
            "written_s": since(time.time()),
        }

    async def _await_recording(self, timeout: float) -> None:
        """Until the recorder has finished its file: it exits, or -- serving a viewer that
        lingers -- it says so in ``FILE.rrd.serving``.  It finishes once it has every
        result (or 1 s after stop); killed after ``timeout``."""
        recorder = self.recorder
        assert recorder is not None
        serving = Path(str(self.opts.record) + ".serving")
        deadline = time.monotonic() + timeout
        while recorder.poll() is None and not serving.exists():
            if time.monotonic() > deadline:
                recorder.kill()
                recorder.wait()
                return
            await asyncio.sleep(0.05)

    def linger(self) -> None:
        """After the run: keep the recorder's web viewer up for ``--linger`` seconds, or until
        Ctrl-C, then stop it."""
        recorder = self.recorder
        if recorder is None or recorder.poll() is not None:
            return
        url = Path(str(self.opts.record) + ".viewer-url")
        where = url.read_text().strip() if url.exists() else "the web viewer"
        how = "until Ctrl-C" if self.opts.linger < 0 else f"for {self.opts.linger:g} s (Ctrl-C stops it)"
        print(f"hanes run: still serving {where} {how}", file=sys.stderr, flush=True)
        try:
            recorder.wait(timeout=None if self.opts.linger < 0 else self.opts.linger)
        except (subprocess.TimeoutExpired, KeyboardInterrupt):
            pass
        finally:
            if recorder.poll() is None:
                signal_group(recorder.pid, signal.SIGTERM)  # it stops its viewer and exits
                try:
                    recorder.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    kill_group(recorder)

    def run(self) -> dict[str, Any]:
        return asyncio.run(self._run())
