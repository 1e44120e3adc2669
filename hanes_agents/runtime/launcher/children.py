"""The launcher's agent processes: spawn them, carry out their scheduled faults, notice exits.

One ``hanes host`` process per group of agents, forked from the fork server when there is
one (:mod:`hanes_agents.runtime.prestart`) or exec'd; a paused one is resumed, a restarted
one respawned, and an exit that was planned is told from one that fails the run.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Container
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hanes_agents.runtime.launcher.absence import Absence
from hanes_agents.runtime.launcher.options import RunFailed, RunOptions
from hanes_agents.runtime.prestart import ForkedProcess, ForkServer
from hanes_agents.runtime.procgroup import child_env, kill_group, signal_group
from hanes_agents.runtime.spool import spool_dir
from hanes_agents.scenario import Scenario
from hanes_bus.auth import credentials_file


@dataclass
class Child:
    agents: list[str]
    proc: subprocess.Popen | ForkedProcess
    log: Path


def groups(sc: Scenario, per_process: int) -> list[list[str]]:
    ids = [a.id for a in sc.agents]
    return [ids[i : i + per_process] for i in range(0, len(ids), per_process)]


def identity(group: list[str]) -> str:
    """A process's identity under access control (:mod:`hanes_bus.acl`)."""
    return f"agent-{group[0]}" if len(group) == 1 else f"host-{group[0]}"


def zenoh_config_for(path: Path | None, cn: str, run_id: str) -> Path | None:
    """The Zenoh config of one process: ``{cn}`` and ``{run}`` in the path are replaced, so
    ``--zenoh-config 'certs/{cn}.json5'`` gives each process its own certificate (deploy/)."""
    return Path(str(path).replace("{cn}", cn).replace("{run}", run_id)) if path else None


@dataclass
class BusArgs:
    """How a child reaches the run's bus: the routers, its Zenoh config, its credentials."""

    run_id: str
    endpoints: list[str]
    zenoh_config: Path | None
    auth_dir: Path | None  # the embedded router's credentials (None: an external router)

    def of(self, cn: str) -> list[str]:
        """--connect, --zenoh-config and --auth-file for a child whose identity is ``cn``."""
        out = [a for ep in self.endpoints for a in ("--connect", ep)]
        cfg = zenoh_config_for(self.zenoh_config, cn, self.run_id)
        out += ["--zenoh-config", str(cfg)] if cfg else []
        # a path to the process's own private file, never the secret itself
        return out + (["--auth-file", str(credentials_file(self.auth_dir, cn))] if self.auth_dir is not None else [])


def exec_logged(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
    """``cmd`` exec'd with its output in ``log``, in its own session, ending with this launcher
    (even a killed one)."""
    with open(log, "wb") as fh:
        return subprocess.Popen(
            cmd,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env=child_env(),
        )


class Children:
    """Every agent process this launcher started (a restart adds a new one)."""

    def __init__(
        self,
        sc: Scenario,
        opts: RunOptions,
        bus_args: BusArgs,
        absence: Absence,
        loop: asyncio.AbstractEventLoop,
        forks: ForkServer | None,
    ):
        self.sc, self.opts, self.bus_args, self.absence, self.loop, self.forks = (
            sc,
            opts,
            bus_args,
            absence,
            loop,
            forks,
        )
        self.all: list[Child] = []
        self.executed: list[dict[str, Any]] = []  # the process faults as carried out

    def spawn(self) -> None:
        spawn = self.opts.spawn
        mine = None if spawn == "all" else set() if spawn == "none" else set(spawn.split(","))
        for group in groups(self.sc, self.opts.agents_per_process):
            g = [a for a in group if mine is None or a in mine]
            if g:
                self.all.append(self._spawn_group(g))

    def _spawn_group(self, g: list[str], rejoin: int = 0) -> Child:
        opts = self.opts
        logs = opts.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "hanes_agents.cli", "host", str(opts.scenario_path), "--agents", ",".join(g)]
        cmd += ["--run", self.bus_args.run_id, *self.bus_args.of(identity(g)), "--lease-ms", str(opts.lease_ms)]
        cmd += ["--mode", opts.mode, "--time-scale", repr(opts.time_scale), "--on-peer-loss", opts.on_agent_loss]
        cmd += ["--lead-window", str(opts.lead_window), "--spool", str(spool_dir(opts.out_dir))]
        cmd += ["--rt-priority", str(opts.rt_priority)] + (["--telemetry"] if opts.record else [])
        cmd += ["--rejoin", str(rejoin)] if rejoin else []
        # the embedded router dies with this launcher: then there is nothing to wait for
        cmd += ["--launcher-grace", "0" if not opts.connect else repr(opts.router_grace)]
        for o in opts.overrides:
            cmd += ["--set", o]
        log = logs / (f"host-{g[0]}.log" if not rejoin else f"host-{g[0]}-restart{rejoin}.log")
        # forked from the server that has imported the host already (seconds saved), or exec'd
        forked = self.forks.spawn(cmd[1:], log) if self.forks is not None else None
        return Child(g, forked if forked is not None else exec_logged(cmd, log), log)

    def identities(self) -> list[str]:
        """The identity (user name, certificate CN) of each agent process, as :mod:`hanes_bus.acl` names them."""
        return [identity(g) for g in groups(self.sc, self.opts.agents_per_process)]

    def of(self, agent: str) -> Child:
        """The latest process of ``agent``."""
        return next(c for c in reversed(self.all) if agent in c.agents)

    def agents_of(self, agent: str) -> list[str] | None:
        """The agents the latest process of ``agent`` was started with (None: not started here)."""
        return next((c.agents for c in reversed(self.all) if agent in c.agents), None)

    def exited(self) -> set[str]:
        """Agents whose latest process has exited."""
        return {a for c in self.all if c.proc.poll() is not None for a in c.agents if self.of(a) is c}

    # -- scheduled faults ----------------------------------------------------------------

    def on_fault(self, body: dict[str, Any], step: int) -> None:
        """A process announced its scheduled fault and is stopping or killing itself now."""
        agents, kind, duration = list(body["agents"]), body["kind"], float(body["duration"])
        child = self.of(agents[0])
        entry = {
            "agents": agents,
            "kind": kind,
            "step": step,
            "t": step * self.sc.dt,
            "wall": body["wall"],
            "duration": duration,
            "pid": child.proc.pid,
        }
        self.executed.append(entry)
        for a in agents:
            self.absence.expected[a] = kind
        if kind == "pause":
            self.loop.call_later(duration, self._resume, child, agents, entry)
        elif kind == "restart":
            self.loop.call_later(duration, self._restart, child, agents, entry)

    def _resume(self, child: Child, agents: list[str], entry: dict[str, Any]) -> None:
        entry["resumed_wall"] = time.time() if signal_group(child.proc.pid, signal.SIGCONT) else None
        self.loop.call_later(self.opts.lease_ms / 1000 + 2.0, self.absence.settle, agents)

    def _restart(self, child: Child, agents: list[str], entry: dict[str, Any]) -> None:
        try:
            child.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            kill_group(child.proc)
        n = 1 + sum(1 for e in self.executed if e["kind"] == "restart" and e["agents"] == agents and e is not entry)
        new = self._spawn_group(agents, rejoin=n)
        self.all.append(new)
        entry["restarted_wall"] = time.time()
        entry["new_pid"] = new.proc.pid
        self.loop.call_later(self.opts.lease_ms / 1000 + 5.0, self.absence.settle, agents)

    # -- exits ---------------------------------------------------------------------------

    def check(self, results: Container[str]) -> None:
        """An agent process that exited before its agents' results: planned, or RunFailed (or,
        with ``--on-agent-loss continue``, its agents are gone)."""
        absence = self.absence
        for c in self.all:
            rc = c.proc.poll()
            missing = {a for a in c.agents if a not in results} - absence.gone
            if rc in (None, 0) or not missing:
                continue
            if any(absence.expected.get(a) in ("crash", "restart") for a in missing):
                if all(absence.expected.get(a) == "crash" for a in missing):
                    absence.gone |= missing  # planned: it will not report
                continue
            if c is not self.of(next(iter(missing))):
                continue  # an earlier life of a restarted process
            tail = c.log.read_text(errors="replace").strip().splitlines()[-1:] if c.log.exists() else []
            why = (
                f"agent process for {','.join(c.agents)} exited with status {rc}"
                + (f": {tail[0]}" if tail else "")
                + f" (log: {c.log})"
            )
            if self.opts.on_agent_loss != "continue":
                raise RunFailed(why)
            absence.gone |= missing
            absence.losses.append(why)

    def terminate(self) -> None:
        """SIGTERM to every process still running (it sends its last rows and leaves)."""
        for c in self.all:
            if c.proc.poll() is None:
                signal_group(c.proc.pid, signal.SIGTERM)

    def stop(self, grace: float = 5.0) -> None:
        """Wait up to ``grace`` s for the children to exit, then kill what is left."""
        deadline = time.monotonic() + grace
        for c in self.all:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        for c in self.all:
            if c.proc.poll() is None:
                kill_group(c.proc)
