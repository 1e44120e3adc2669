"""The launcher's agent processes: spawn them, carry out their scheduled faults, notice exits.

Mixed into :class:`hanes_agents.runtime.launcher.Launcher`: starting one ``hanes host``
process per group of agents (and the recorder), resuming a paused one, respawning a
restarted one, and telling an exit that was planned from one that fails the run.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hanes_agents.runtime.prestart import ForkedProcess
from hanes_agents.runtime.procgroup import child_env, kill_group, signal_group
from hanes_agents.runtime.state import LauncherState
from hanes_agents.scenario import Scenario
from hanes_bus.auth import credentials_file


class RunFailed(RuntimeError):
    """The run cannot finish: the message says why (an agent process died, a timeout, ...)."""


@dataclass
class _Child:
    agents: list[str]
    proc: subprocess.Popen | ForkedProcess
    log: Path
    done: set[str] = field(default_factory=set)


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


class Children(LauncherState):
    def _spawn(self) -> None:
        mine = (
            None
            if self.opts.spawn == "all"
            else set()
            if self.opts.spawn == "none"
            else set(self.opts.spawn.split(","))
        )
        for group in groups(self.sc, self.opts.agents_per_process):
            g = [a for a in group if mine is None or a in mine]
            if g:
                self.children.append(self._spawn_group(g))

    def _spawn_group(self, g: list[str], rejoin: int = 0) -> _Child:
        logs = self.opts.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "hanes_agents.cli", "host", str(self.opts.scenario_path), "--agents", ",".join(g)]
        cn = identity(g)
        cmd += [
            "--run",
            self.run_id,
            *self._bus_args(cn),
            "--lease-ms",
            str(self.opts.lease_ms),
            "--mode",
            self.opts.mode,
        ]
        cmd += ["--time-scale", repr(self.opts.time_scale), "--on-peer-loss", self.opts.on_agent_loss]
        cmd += ["--rt-priority", str(self.opts.rt_priority)] + (["--telemetry"] if self.opts.record else [])
        cmd += ["--rejoin", str(rejoin)] if rejoin else []
        # the embedded router dies with this launcher: then there is nothing to wait for
        cmd += ["--launcher-grace", "0" if not self.opts.connect else repr(self.opts.router_grace)]
        for o in self.opts.overrides:
            cmd += ["--set", o]
        log = logs / (f"host-{g[0]}.log" if not rejoin else f"host-{g[0]}-restart{rejoin}.log")
        # forked from the server that has imported the host already (seconds saved per run), or exec'd
        forked = self.forks.spawn(cmd[1:], log) if self.forks is not None else None
        proc: subprocess.Popen | ForkedProcess
        if forked is not None:
            proc = forked
        else:
            with open(log, "wb") as fh:
                proc = subprocess.Popen(
                    cmd,
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,
                    env=child_env(),  # it ends with this launcher, even a killed one
                )
        return _Child(g, proc, log)

    def _bus_args(self, cn: str) -> list[str]:
        """--connect and --zenoh-config for a child whose certificate common name is ``cn``."""
        out = [a for ep in self.endpoints for a in ("--connect", ep)]
        cfg = zenoh_config_for(self.opts.zenoh_config, cn, self.run_id)
        out += ["--zenoh-config", str(cfg)] if cfg else []
        # the embedded router's credentials: a path to the process's own private file, never the secret itself
        return out + (["--auth-file", str(credentials_file(self.auth_dir, cn))] if self.auth_dir is not None else [])

    def identities(self) -> list[str]:
        """The identity (user name, certificate CN) of each agent process, as :mod:`hanes_bus.acl` names them."""
        return [identity(g) for g in groups(self.sc, self.opts.agents_per_process)]

    def _child_of(self, agent: str) -> _Child:
        return next(c for c in reversed(self.children) if agent in c.agents)

    def _on_fault(self, body: dict[str, Any], step: int) -> None:
        """A process announced its scheduled fault and is stopping or killing itself now."""
        agents, kind, duration = list(body["agents"]), body["kind"], float(body["duration"])
        child = self._child_of(agents[0])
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
        new = self._spawn_group(agents, rejoin=n)
        self.children.append(new)
        entry["restarted_wall"] = time.time()
        entry["new_pid"] = new.proc.pid
        self.loop.call_later(self.opts.lease_ms / 1000 + 5.0, self._settle, agents)

    def _settle(self, agents: list[str]) -> None:
        """A paused or restarted process is back: a later loss is a failure again."""
        for a in agents:
            self.expected.pop(a, None)
        self.lost = [a for a in self.lost if a not in agents]

    def _check_recorder(self) -> None:
        """A recorder that died mid-run is started again; the new one fetches from the agents'
        caches what the first had (``Recorder``), so the recording still ends complete or its
        ledger says what is missing.  ``recorder_deaths`` in metrics lists each death."""
        rec = self.recorder
        if rec is None or rec.poll() is None or rec.returncode == 0:
            return  # running, or finished (every result recorded, or told to stop)
        if self.recorder_lives and self.recorder_lives[-1]["pid"] == rec.pid:
            return  # already handled: out of restarts
        restart = len(self.recorder_lives) < self.opts.recorder_restarts
        entry = {"pid": rec.pid, "status": rec.returncode, "step": self.progress_step + 1, "wall": time.time()}
        entry["restarted"] = restart
        self.recorder_lives.append(entry)
        print(
            f"hanes run: the recorder exited with status {rec.returncode} at about step {entry['step']}; "
            + (
                "starting it again"
                if restart
                else f"not started again (--recorder-restarts {self.opts.recorder_restarts})"
            ),
            file=sys.stderr,
            flush=True,
        )
        if restart:
            self.recorder_up = False
            self._spawn_recorder(life=len(self.recorder_lives))

    def _spawn_recorder(self, life: int = 0) -> None:
        logs = self.opts.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        cmd = [
            sys.executable,
            "-m",
            "hanes_agents.cli",
            "record",
            str(self.opts.scenario_path),
            "--out",
            str(self.opts.record),
        ]
        cmd += ["--run", self.run_id, "--mode", self.opts.mode, *self._bus_args("recorder")]
        cmd += (
            ["--serve", "--linger", "-1" if self.opts.linger else "0"] if self.opts.serve else []
        )  # the launcher times it
        for o in self.opts.overrides:
            cmd += ["--set", o]
        log = logs / ("recorder.log" if not life else f"recorder-restart{life}.log")
        # the first recorder has imported already (prestart.WarmProcess); a restarted one is exec'd
        warm, self.warm_recorder = self.warm_recorder, None
        self.recorder = warm.become(cmd[1:], log) if warm is not None else None
        if self.recorder is not None:
            return
        with open(log, "wb") as fh:
            self.recorder = subprocess.Popen(
                cmd,
                stdout=fh,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                env=child_env(),
            )

    async def _await_recorder(self, timeout: float = 30.0) -> None:
        """Until the recorder is subscribed (its liveliness token is up).  The agents start beside
        it, but take no step (lockstep) and get no start (real time) before that."""
        recorder = self.recorder
        assert recorder is not None  # _spawn_recorder ran first
        deadline = time.monotonic() + timeout
        while not self.recorder_up:
            if recorder.poll() is not None:
                raise RunFailed(
                    f"the recorder exited with status {recorder.returncode} (log: {self.opts.out_dir / 'logs' / 'recorder.log'})"
                )
            if time.monotonic() > deadline:
                raise RunFailed(f"the recorder did not start within {timeout:.0f} s")
            await asyncio.sleep(0.05)
        url = Path(str(self.opts.record) + ".viewer-url")
        if self.opts.serve and url.exists():
            print(
                f"hanes run: web viewer at {url.read_text().strip()}"
                + (" (while the run lasts)" if not self.opts.linger else " (after the run too; Ctrl-C stops it)"),
                file=sys.stderr,
                flush=True,
            )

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
            why = (
                f"agent process for {','.join(c.agents)} exited with status {rc}"
                + (f": {tail[0]}" if tail else "")
                + f" (log: {c.log})"
            )
            if self.opts.on_agent_loss != "continue":
                raise RunFailed(why)
            self.gone |= missing
            self.losses.append(why)

    def _stop_children(self, grace: float = 5.0) -> None:
        """Wait up to ``grace`` s for the children to exit, then kill what is left."""
        deadline = time.monotonic() + grace
        for c in self.children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        for c in self.children:
            if c.proc.poll() is None:
                kill_group(c.proc)
