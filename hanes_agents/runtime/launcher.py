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
import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import zenoh
import zenoh.ext

from hanes_agents.agent import build_plant, fault_schedule, reference, true_errors
from hanes_agents.nash import solve
from hanes_agents.results import (
    build_metrics,
    nash_summary,
    write_json,
    write_trajectory_npz,
)
from hanes_agents.runtime.procgroup import kill_group, signal_group
from hanes_agents.scenario import Scenario
from hanes_agents.simulate import SimResult, jump_counter, number_jumps
from hanes_bus import codec
from hanes_bus.bridge import AsyncInbox
from hanes_bus.keys import LAUNCHER_ID, RECORDER_ID, RunKeys, new_run_id
from hanes_bus.liveliness import alive_now, declare_alive, watch_alive
from hanes_bus.session import EmbeddedRouter, client_config, open_session

EXIT_RUN_FAILED = 1


class RunFailed(RuntimeError):
    """The run could not complete (the message says why)."""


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
    serve: bool = False  # the recorder also serves the web viewer on 127.0.0.1 (for the run's duration)
    connect: Sequence[str] = ()  # external Zenoh router(s); empty: start one in this process
    run_id: str | None = None  # default: a new one
    spawn: str = "all"  # all | none | comma-separated ids: the agents this launcher starts
    zenoh_config: Path | None = None  # base Zenoh config for every session (TLS, access control)
    router_grace: float = 15.0  # external router: how long it may be gone before the run fails


@dataclass
class _Child:
    agents: list[str]
    proc: subprocess.Popen
    log: Path
    done: set[str] = field(default_factory=set)


def groups(sc: Scenario, per_process: int) -> list[list[str]]:
    ids = [a.id for a in sc.agents]
    return [ids[i : i + per_process] for i in range(0, len(ids), per_process)]


class _Progress:
    """One status line on stderr: rewritten in place on a terminal, every 10 % otherwise."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled
        self.tty = sys.stderr.isatty()
        self.last_decile = -1
        self.t0 = time.monotonic()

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
        elif int(frac * 10) > self.last_decile:
            self.last_decile = int(frac * 10)
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled and self.tty:
            print(file=sys.stderr)


def zenoh_config_for(path: Path | None, cn: str, run_id: str) -> Path | None:
    """The Zenoh config of one process: ``{cn}`` and ``{run}`` in the path are replaced, so
    ``--zenoh-config 'certs/{cn}.json5'`` gives each process its own certificate (deploy/)."""
    return Path(str(path).replace("{cn}", cn).replace("{run}", run_id)) if path else None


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


class Launcher:
    def __init__(self, sc: Scenario, opts: RunOptions):
        self.sc, self.opts = sc, opts
        self.run_id = opts.run_id or new_run_id()
        self.keys = RunKeys(self.run_id)
        self.results: dict[str, dict[str, Any]] = {}
        self.children: list[_Child] = []
        self.lost: list[str] = []
        self.progress_step = -1
        self.counts: dict[str, tuple[int, int]] = {}  # per host: (sent, dropped) so far
        self.gone: set[str] = set()  # agents lost for good (continue mode)
        self.losses: list[str] = []
        self.ready: set[str] = set()
        self.started = False
        self.decoder = codec.Decoder()
        self.endpoint: str | None = None
        self.endpoints: list[str] = []
        self.router_down_since: float | None = None
        self.recover_until: float | None = None
        self.router_outages: list[dict[str, float]] = []
        self.recorder: subprocess.Popen | None = None
        self.recorder_up = False
        self.faulty = {sc.agents[f.agent].id for f in sc.faults.agent_faults}
        self.executed: list[dict[str, Any]] = []  # the process faults as carried out
        self.expected: dict[str, str] = {}  # agent -> kind of a fault under way (its loss is planned)
        self.telemetry: dict[str, dict[int, tuple]] = {}  # agent -> step -> (x, u, e, V, mode), for faulted agents
        self.endpoint_for_respawn: str | None = None

    # -- children -------------------------------------------------------------------------

    def _spawn(self, endpoint: str) -> None:
        mine = None if self.opts.spawn == "all" else set() if self.opts.spawn == "none" else set(self.opts.spawn.split(","))
        for g in groups(self.sc, self.opts.agents_per_process):
            g = [a for a in g if mine is None or a in mine]
            if g:
                self.children.append(self._spawn_group(endpoint, g))

    def _spawn_group(self, endpoint: str, g: list[str], rejoin: int = 0) -> _Child:
        logs = self.opts.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "hanes_agents.cli", "host", str(self.opts.scenario_path), "--agents", ",".join(g)]
        cn = f"agent-{g[0]}" if len(g) == 1 else f"host-{g[0]}"  # its identity under access control (deploy/)
        cmd += ["--run", self.run_id, *self._bus_args(cn), "--lease-ms", str(self.opts.lease_ms), "--mode", self.opts.mode]
        cmd += ["--time-scale", repr(self.opts.time_scale), "--on-peer-loss", self.opts.on_agent_loss]
        # telemetry for the recorder, and for the launcher itself when a process is to be killed
        telemetry = self.opts.record or self.faulty
        cmd += ["--rt-priority", str(self.opts.rt_priority)] + (["--telemetry"] if telemetry else [])
        cmd += ["--rejoin", str(rejoin)] if rejoin else []
        # the embedded router dies with this launcher: then there is nothing to wait for
        cmd += ["--launcher-grace", "0" if not self.opts.connect else repr(self.opts.router_grace)]
        for o in self.opts.overrides:
            cmd += ["--set", o]
        log = logs / (f"host-{g[0]}.log" if not rejoin else f"host-{g[0]}-restart{rejoin}.log")
        with open(log, "wb") as fh:
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        return _Child(g, proc, log)

    def _bus_args(self, cn: str) -> list[str]:
        """--connect and --zenoh-config for a child whose certificate common name is ``cn``."""
        out = [a for ep in self.endpoints for a in ("--connect", ep)]
        cfg = zenoh_config_for(self.opts.zenoh_config, cn, self.run_id)
        return out + (["--zenoh-config", str(cfg)] if cfg else [])

    def _child_of(self, agent: str) -> _Child:
        return next(c for c in reversed(self.children) if agent in c.agents)

    def _on_fault(self, body: dict[str, Any], step: int) -> None:
        """A process announced its scheduled fault and is stopping or killing itself now."""
        agents, kind, duration = list(body["agents"]), body["kind"], float(body["duration"])
        child = self._child_of(agents[0])
        entry = {"agents": agents, "kind": kind, "step": step, "t": step * self.sc.dt, "wall": body["wall"], "duration": duration, "pid": child.proc.pid}
        self.executed.append(entry)
        for a in agents:
            self.expected[a] = kind
        if kind == "pause":
            self.loop.call_later(duration, self._resume, child, agents, entry)
        elif kind == "restart":
            self.loop.call_later(duration, self._restart, child, agents, entry)

    def _resume(self, child: _Child, agents: list[str], entry: dict[str, Any]) -> None:
        entry["resumed_wall"] = time.time() if signal_group(child.proc.pid, signal.SIGCONT) else None
        self.loop.call_later(self.opts.lease_ms / 1000 + 2.0, self._settle, agents)

    def _restart(self, child: _Child, agents: list[str], entry: dict[str, Any]) -> None:
        try:
            child.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            kill_group(child.proc)
        n = 1 + sum(1 for e in self.executed if e["kind"] == "restart" and e["agents"] == agents and e is not entry)
        new = self._spawn_group(self.endpoint, agents, rejoin=n)
        self.children.append(new)
        entry["restarted_wall"] = time.time()
        entry["new_pid"] = new.proc.pid
        self.loop.call_later(self.opts.lease_ms / 1000 + 5.0, self._settle, agents)

    def _settle(self, agents: list[str]) -> None:
        """A paused or restarted process is back: a later loss is a failure again."""
        for a in agents:
            self.expected.pop(a, None)
        self.lost = [a for a in self.lost if a not in agents]

    def _spawn_recorder(self, endpoint: str) -> None:
        logs = self.opts.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "hanes_agents.cli", "record", str(self.opts.scenario_path), "--out", str(self.opts.record)]
        cmd += ["--run", self.run_id, *self._bus_args("recorder")]
        cmd += ["--serve", "--linger", "0"] if self.opts.serve else []
        for o in self.opts.overrides:
            cmd += ["--set", o]
        log = logs / "recorder.log"
        with open(log, "wb") as fh:
            self.recorder = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)

    async def _await_recorder(self, timeout: float = 30.0) -> None:
        """Agents start only once the recorder is subscribed (its liveliness token is up)."""
        deadline = time.monotonic() + timeout
        while not self.recorder_up:
            if self.recorder.poll() is not None:
                raise RunFailed(f"the recorder exited with status {self.recorder.returncode} (log: {self.opts.out_dir / 'logs' / 'recorder.log'})")
            if time.monotonic() > deadline:
                raise RunFailed(f"the recorder did not start within {timeout:.0f} s")
            await asyncio.sleep(0.05)
        url = Path(str(self.opts.record) + ".viewer-url")
        if self.opts.serve and url.exists():
            print(f"hanes run: web viewer at {url.read_text().strip()} (while the run lasts; afterwards: rerun {self.opts.record} --web-viewer --bind 127.0.0.1)", file=sys.stderr, flush=True)

    def _check_children(self) -> None:
        for c in self.children:
            rc = c.proc.poll()
            missing = set(c.agents) - set(self.results) - self.gone
            if rc in (None, 0) or not missing:
                continue
            if any(self.expected.get(a) in ("crash", "restart") for a in missing):
                if all(self.expected.get(a) == "crash" for a in missing):
                    self.gone |= missing  # planned: it will not report
                continue
            if c is not self._child_of(next(iter(missing))):
                continue  # an earlier life of a restarted process
            tail = c.log.read_text(errors="replace").strip().splitlines()[-1:] if c.log.exists() else []
            why = f"agent process for {','.join(c.agents)} exited with status {rc}" + (f": {tail[0]}" if tail else "") + f" (log: {c.log})"
            if self.opts.on_agent_loss != "continue":
                raise RunFailed(why)
            self.gone |= missing
            self.losses.append(why)

    def _stop_children(self, grace: float = 5.0) -> None:
        """Wait up to ``grace`` s for the children to exit, then kill what is left."""
        deadline = time.monotonic() + grace
        for c in self.children:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for c in self.children:
            if c.proc.poll() is None:
                kill_group(c.proc)

    # -- bus ------------------------------------------------------------------------------

    def _absorb(self, item: tuple[str, bytes]) -> None:
        key, data = item
        try:
            _, agent_id, topic = self.keys.parse(key)
        except ValueError:
            return
        msg = self.decoder.try_decode(data)
        if msg is None:
            return
        if topic == "result":
            self.results[agent_id] = msg.body
        elif topic == "record":
            b = msg.body
            for q, a in enumerate(b["ids"]):
                self.telemetry.setdefault(a, {})[msg.step] = (b["x"][q], b["u"][q], b["e"][q], float(b["V"][q]), int(b.get("mode", [0] * len(b["ids"]))[q]))
        elif topic == "status":
            if msg.kind == "fault":
                self._on_fault(msg.body, msg.step)
            elif msg.kind == "ready":
                self.ready.update(msg.body["agents"])
            else:
                self.progress_step = max(self.progress_step, msg.step)
                self.counts[agent_id] = (int(msg.body.get("sent", 0)), int(msg.body.get("dropped", 0)))

    def _on_alive(self, agent_id: str, alive: bool) -> None:  # Zenoh thread
        if agent_id == RECORDER_ID:
            self.recorder_up = alive
        elif agent_id == LAUNCHER_ID:
            pass
        elif not alive:
            self.loop.call_soon_threadsafe(self.lost.append, agent_id)

    async def _collect(self, bar: _Progress) -> None:
        N = self.sc.N
        timeout = self.opts.timeout if self.opts.timeout is not None else 60.0 + self.sc.steps * self.sc.N / 500.0
        deadline = time.monotonic() + timeout
        while len(self.results) + len(self.gone - set(self.results)) < N:
            await self.inbox.wait(0.1)
            self._drain()
            if self.opts.mode == "realtime" and not self.started and len(self.ready) == N:
                # a common start time, a little ahead so every host is sleeping when it comes
                self.start_pub.put(codec.encode("start", "launcher", 1, 0, 0.0, {"t0": time.time() + 0.3}))
                self.started = True
            sent = sum(c[0] for c in self.counts.values())
            bar.show(max(self.progress_step, 0), len(self.results), N, sent, sum(c[1] for c in self.counts.values()))
            self._check_children()
            if self.opts.connect and self._router_down():
                continue  # every token vanishes with the router: not the agents' fault
            for a in [a for a in self.lost if self.expected.get(a) == "crash"]:
                self.gone.add(a)  # planned crash: its data up to the crash came as telemetry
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
                waiting = [a for a in self.lost if a not in self.results and a not in self.gone and a not in self.expected]
                if waiting and now < self.recover_until:
                    return True
                self.recover_until = None
            return False
        if self.router_down_since is None:
            self.router_down_since = now
            print(f"hanes run: lost the Zenoh router at {self.endpoint}; waiting up to {self.opts.router_grace:g} s for it", file=sys.stderr, flush=True)
        if now - self.router_down_since > self.opts.router_grace:
            raise RunFailed(f"lost the Zenoh router at {self.endpoint} for more than {self.opts.router_grace:g} s "
                            f"(at about step {self.progress_step + 1}; the agents went on in emergency mode)")
        return True

    def _drain(self) -> None:
        self.inbox.drain(self._absorb)

    async def _run(self) -> dict[str, Any]:
        self.loop = asyncio.get_running_loop()
        # SIGTERM (e.g. from a job scheduler) ends the run like Ctrl-C: children stopped, partial results
        self.loop.add_signal_handler(signal.SIGTERM, asyncio.current_task().cancel)
        self.inbox = AsyncInbox(self.loop)
        bar = _Progress(self.sc.steps, self.opts.progress)
        reason = None
        t0 = time.perf_counter()
        router_cm = _ExternalRouter(self.opts, self.run_id) if self.opts.connect else EmbeddedRouter(lease_ms=self.opts.lease_ms)
        with router_cm as router:
            s = router.session
            self.session = s
            # results through an advanced subscriber: a result published while the router was
            # away is fetched from the agent's cache when the connection comes back
            hist = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
            subs = [
                zenoh.ext.declare_advanced_subscriber(s, self.keys.agents("result"), self.inbox.handler, history=hist, subscriber_detection=True),
                s.declare_subscriber(self.keys.agents("status"), self.inbox.handler),
                watch_alive(s, self.keys, self._on_alive),
            ]
            if self.faulty:
                subs.append(s.declare_subscriber(f"hanes/{self.run_id}/host/*/record", self.inbox.handler))
            stop_pub = s.declare_publisher(self.keys.control("stop"))
            # agents that finished wait for stop, or leave when this token vanishes (launcher killed)
            token = declare_alive(s, self.keys, LAUNCHER_ID)
            self.start_pub = s.declare_publisher(self.keys.control("start"))
            try:
                self.endpoint = router.endpoint
                self.endpoints = list(self.opts.connect) or [router.endpoint]
                if self.opts.record:
                    self._spawn_recorder(router.endpoint)
                    await self._await_recorder()
                self._spawn(router.endpoint)
                await self._collect(bar)
                if self.losses:
                    reason = "; ".join(self.losses) + "; the others continued"
            except RunFailed as exc:
                reason = str(exc)
            except (KeyboardInterrupt, asyncio.CancelledError):
                reason = "interrupted (signal)"
            finally:
                bar.close()
                stop_pub.put(b"")
                if reason is not None:
                    for c in self.children:
                        if c.proc.poll() is None:
                            signal_group(c.proc.pid, signal.SIGTERM)
                self._stop_children()
                if self.recorder is not None:
                    try:  # it finishes once it has every result (or 1 s after stop)
                        self.recorder.wait(timeout=30)
                    except subprocess.TimeoutExpired:
                        self.recorder.kill()
                        self.recorder.wait()
                for sub in subs:
                    sub.undeclare()
                token.undeclare()
        return self._write(reason, time.perf_counter() - t0)

    # -- results --------------------------------------------------------------------------

    def _assemble(self) -> SimResult:
        sc = self.sc
        N, n, m, K = sc.N, sc.n, sc.m, sc.steps
        plant = build_plant(sc)
        x = np.full((K, N, n), np.nan)
        u = np.full((K, N, m), np.nan)
        e = np.full((K, N, n), np.nan)
        V = np.full((K, N), np.nan)
        bc = np.zeros((K, N), dtype=bool)
        P_hat = np.full((K, N, n, n), np.nan) if sc.game.gain_source == "critic" else None
        jumps, switches, events = [], [], []
        mode = np.zeros((K, N), dtype=np.int8)
        declined = np.zeros(N, dtype=np.int64)
        sent = delivered = dropped = 0
        broadcasts = {}
        for aid, rows in self.telemetry.items():  # faulted processes: what they sent before going down
            i = sc.index(aid)
            for k_, (xk, uk, ek, Vk, mk) in rows.items():
                x[k_, i], u[k_, i], e[k_, i], V[k_, i], mode[k_, i] = xk, uk, ek, Vk, mk
        for aid, r in self.results.items():
            i = int(r["index"])
            f = int(r.get("first_step", 0))  # a restarted process reports from its first step on
            x[f:, i], u[f:, i], e[f:, i], V[f:, i], bc[f:, i] = r["x"][f:], r["u"][f:], r["e"][f:], r["V"][f:], r["broadcast"][f:]
            if P_hat is not None and "P_hat" in r:
                P_hat[:, i] = r["P_hat"]
            jumps += r["jumps"]
            switches += r.get("mode_switches", [])
            events += r["events"]
            if "mode" in r:
                mode[f:, i] = r["mode"][f:]
            declined[i] = r["declined"]
            sent += r["links_sent"]
            delivered += r["delivered"]
            dropped += r["dropped"]
            broadcasts[aid] = r["broadcasts"]
        t = np.arange(K) * sc.dt
        ref = np.array([reference(sc, tk, n)[0] for tk in t])
        jumps, switches = number_jumps(jumps, switches, {a.id: i for i, a in enumerate(sc.agents)})
        crashed = sorted(sc.index(a) for a in self.gone)  # their states end at the crash: errors of the others only
        res = SimResult(t, x, u, e, true_errors(sc, plant, x, ref, exclude=crashed), jump_counter(jumps + switches, K), V, ref, bc, P_hat, jumps, switches, mode, events)
        res.messages = {
            "sent": sent, "delivered": delivered, "dropped": dropped,
            "duplicated": sum(r.get("duplicated", 0) for r in self.results.values()),
            "stale": sum(r.get("stale", 0) for r in self.results.values()),
            "in_flight": sent - delivered - dropped, "broadcasts": broadcasts,
        }
        res.declined = declined
        loops = [r["wall"]["loop_s"] for r in self.results.values()]
        res.loop_s = max(loops) if loops else 0.0
        if any(r.get("timing") for r in self.results.values()):
            late = np.full((K, N), np.nan)
            for r in self.results.values():
                late[:, int(r["index"])] = r["timing"]["lateness"]
            res.lateness = late
        return res

    def _write(self, reason: str | None, wall_s: float) -> dict[str, Any]:
        sc, out = self.sc, self.opts.out_dir
        out.mkdir(parents=True, exist_ok=True)
        res = self._assemble()
        planned_down = self.gone & {a for a, kd in self.expected.items() if kd == "crash"}
        complete = reason is None and len(self.results) + len(planned_down - set(self.results)) == sc.N
        t0 = time.perf_counter()
        nash = nash_summary(sc, solve(sc, eigenvalues=False), 0.0) if complete else {"solver": sc.game.solver}
        agents_nash = {a: r["nash"] for a, r in self.results.items()}
        if agents_nash:
            nash["residual"] = max(v["residual"] for v in agents_nash.values())
            nash["iterations"] = max(v["iterations"] for v in agents_nash.values())
            nash["distributed"] = all(v["distributed"] for v in agents_nash.values())
            nash["solve_s"] = max(r["wall"]["nash_s"] for r in self.results.values())
        nash["gap_s"] = time.perf_counter() - t0
        if complete:
            m = build_metrics(sc, res, nash, mode=self.opts.mode)
        else:
            m = {"scenario": sc.name, "scenario_file": sc.path, "seed": sc.seed, "mode": self.opts.mode, "nash": nash}
            m["jumps"], m["messages"] = res.jumps, res.messages
        m["faults"] = {**fault_schedule.planned(sc), "executed": self.executed}
        m["crashed_agents"] = sorted(self.gone & self.faulty)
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
        m["missing_agents"] = sorted(set(a.id for a in sc.agents) - set(self.results))
        m["processes"] = len(self.children)
        m["router"] = self.endpoint
        m["router_outages"] = self.router_outages
        m["launcher_codec"] = dict(self.decoder.counts)  # messages the launcher could not decode
        if self.opts.record:
            ledger = Path(str(self.opts.record) + ".ledger.json")
            m["record"] = str(self.opts.record)
            m["recorder"] = json.loads(ledger.read_text()) if ledger.exists() else None
        write_trajectory_npz(out / "trajectory.npz", res)
        write_json(out / "metrics.json", m)
        return m

    def run(self) -> dict[str, Any]:
        return asyncio.run(self._run())
