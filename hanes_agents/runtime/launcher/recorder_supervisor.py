"""The launcher's recorder (``hanes record``): start it, wait for it, restart it, let it finish.

A recorder that dies mid-run is started again; the new one fetches from the agents'
caches what the first had, so the recording still ends complete or its ledger says what is
missing.  ``recorder_deaths`` in metrics lists each death.  The dead one's file is never
overwritten: it is kept beside as ``FILE.rrd.before-restart<k>`` until the new recording
is known to hold every sample (:meth:`RecorderSupervisor.settle`), and stays, named in
metrics, when it does not.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hanes_agents.runtime.launcher.children import BusArgs, exec_logged
from hanes_agents.runtime.launcher.options import RunFailed, RunOptions
from hanes_agents.runtime.prestart import WarmProcess
from hanes_agents.runtime.procgroup import kill_group, signal_group

# less free than this where the recording is, after the recorder died: the disk is full
DISK_FULL_BYTES = 1 << 20


class RecorderSupervisor:
    def __init__(self, opts: RunOptions, bus_args: BusArgs, warm: WarmProcess | None):
        self.opts, self.bus_args = opts, bus_args
        self.warm = warm  # the first recorder is this process, which has imported already (None: exec'd)
        self.proc: subprocess.Popen[bytes] | None = None
        self.up = False  # its liveliness token is there: its subscriptions are up
        self.deaths: list[dict[str, Any]] = []  # its deaths mid-run, and what was done

    def on_alive(self, alive: bool) -> None:  # Zenoh thread
        self.up = alive

    def spawn(self, life: int = 0) -> None:
        opts = self.opts
        logs = opts.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "hanes_agents.cli", "record", str(opts.scenario_path), "--out", str(opts.record)]
        cmd += ["--run", self.bus_args.run_id, "--mode", opts.mode, *self.bus_args.of("recorder")]
        # the launcher times its linger
        cmd += ["--serve", "--linger", "-1" if opts.linger else "0"] if opts.serve else []
        for o in opts.overrides:
            cmd += ["--set", o]
        log = logs / ("recorder.log" if not life else f"recorder-restart{life}.log")
        # the first recorder has imported already (prestart.WarmProcess); a restarted one is exec'd
        warm, self.warm = self.warm, None
        proc = warm.become(cmd[1:], log) if warm is not None else None
        self.proc = proc if proc is not None else exec_logged(cmd, log)

    def check(self, step: int) -> None:
        """A recorder that died mid-run (``step``: about where the run is) is started again."""
        rec = self.proc
        if rec is None or rec.poll() is None or rec.returncode == 0:
            return  # running, or finished (every result recorded, or told to stop)
        if self.deaths and self.deaths[-1]["pid"] == rec.pid:
            return  # already handled: out of restarts
        free = _free_bytes(Path(self.opts.record).parent) if self.opts.record is not None else None
        full = free is not None and free < DISK_FULL_BYTES  # a new recorder would die of it too
        restart = not full and len(self.deaths) < self.opts.recorder_restarts
        entry = {
            "pid": rec.pid,
            "status": rec.returncode,
            "step": step,
            "wall": time.time(),
            "restarted": restart,
            "disk_full": full,
        }
        self.deaths.append(entry)
        if full:
            why = f"the disk of {self.opts.record} is full ({free} bytes free); not started again"
        elif restart:
            why = "starting it again"
        else:
            why = f"not started again (--recorder-restarts {self.opts.recorder_restarts})"
        print(
            f"hanes run: the recorder exited with status {rec.returncode} at about step {step}; {why}",
            file=sys.stderr,
            flush=True,
        )
        if restart:
            self.up = False
            kept = Path(f"{self.opts.record}.before-restart{len(self.deaths)}")
            if self.opts.record is not None and Path(self.opts.record).exists():
                Path(self.opts.record).replace(kept)  # the new recorder writes a file of its own
                entry["previous_file"], entry["previous_file_kept"] = str(kept), True
            self.spawn(life=len(self.deaths))

    def settle(self, samples: int | None, expected: int) -> list[str]:
        """After the run: the dead recorders' files that a complete recording (``samples`` of
        ``expected``, from its ledger) supersedes are removed (``previous_file_kept`` False in
        their death's entry); returns those that stay."""
        kept = []
        for d in self.deaths:
            if d.get("previous_file_kept"):
                if samples is not None and samples >= expected:
                    Path(d["previous_file"]).unlink(missing_ok=True)
                    d["previous_file_kept"] = False
                else:
                    kept.append(d["previous_file"])
        return kept

    async def await_up(self, timeout: float = 30.0) -> None:
        """Until the recorder is subscribed (its liveliness token is up).  The agents start beside
        it, but take no step (lockstep) and get no start (real time) before that."""
        proc = self.proc
        assert proc is not None  # spawn ran first
        deadline = time.monotonic() + timeout
        while not self.up:
            if proc.poll() is not None:
                raise RunFailed(
                    f"the recorder exited with status {proc.returncode} (log: {self.opts.out_dir / 'logs' / 'recorder.log'})"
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

    async def await_finish(self, failed: bool, restart_at: int | None = None, timeout: float = 90.0) -> None:
        """Until the recorder has finished its file: it exits, or -- serving a viewer that
        lingers -- it says so in ``FILE.rrd.serving``.  It finishes once it has every result
        (or 1 s after stop); ``failed``: no results will come, so it is told to finish with
        what arrived.  ``restart_at`` (the step the run is at; before the agents are told to
        stop): one that dies meanwhile is started again (:meth:`check`), while the agents'
        caches last.  Killed after ``timeout`` (a restarted one may still be catching up)."""
        if self.proc is None:
            return
        if failed:
            signal_group(self.proc.pid, signal.SIGTERM)
        serving = Path(str(self.opts.record) + ".serving")
        deadline = time.monotonic() + timeout
        while True:
            if restart_at is not None:
                self.check(restart_at)  # a death noticed only now: a new recorder, and wait for it
            proc = self.proc
            if proc.poll() is not None or serving.exists():
                return
            if time.monotonic() > deadline:
                proc.kill()
                proc.wait()
                return
            await asyncio.sleep(0.05)

    def linger(self) -> None:
        """After the run: keep the recorder's web viewer up for ``--linger`` seconds, or until
        Ctrl-C, then stop it."""
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        url = Path(str(self.opts.record) + ".viewer-url")
        where = url.read_text().strip() if url.exists() else "the web viewer"
        how = "until Ctrl-C" if self.opts.linger < 0 else f"for {self.opts.linger:g} s (Ctrl-C stops it)"
        print(f"hanes run: still serving {where} {how}", file=sys.stderr, flush=True)
        try:
            proc.wait(timeout=None if self.opts.linger < 0 else self.opts.linger)
        except (subprocess.TimeoutExpired, KeyboardInterrupt):
            pass
        finally:
            if proc.poll() is None:
                signal_group(proc.pid, signal.SIGTERM)  # it stops its viewer and exits
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    kill_group(proc)


def _free_bytes(d: Path) -> int | None:
    """Bytes free to this user on the file system of ``d`` (None: it cannot be told)."""
    try:
        st = os.statvfs(d)
    except OSError:
        return None
    return st.f_bavail * st.f_frsize
