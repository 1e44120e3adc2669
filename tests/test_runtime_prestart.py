"""The fork server and the warm recorder (hanes_agents.runtime.prestart): real processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from hanes_agents.runtime.prestart import ForkServer, WarmProcess
from hanes_agents.runtime.procgroup import kill_group

LF = "scenarios/leader_follower.toml"
CLI = ["-m", "hanes_agents.cli"]  # a request is the command line less the interpreter


def _cmdline(pid: int) -> str:
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()


def test_forked_processes_behave_like_exec_ed_ones(tmp_path):
    server = ForkServer()
    try:
        # a finished command: its exit status and its output in its log
        done = server.spawn([*CLI, "nash", LF, "--json"], tmp_path / "nash.log")
        assert done is not None, server.refused
        assert done.wait(timeout=120) == 0
        assert json.loads((tmp_path / "nash.log").read_text())  # the whole JSON document
        # a user's mistake: the CLI's error and status, no traceback
        bad = server.spawn([*CLI, "simulate", "no-such.toml", "--out", str(tmp_path / "x")], tmp_path / "bad.log")
        assert bad is not None and bad.wait(timeout=60) == 2
        text = (tmp_path / "bad.log").read_text()
        assert "no-such.toml" in text and "Traceback" not in text
        # a running one: its own process group, the command line ps shows, signals, a timeout
        long = server.spawn(
            [*CLI, "simulate", LF, "--out", str(tmp_path / "long"), "--set", "t_final=3000"], tmp_path / "l.log"
        )
        assert long is not None
        assert os.getpgid(long.pid) == long.pid
        assert _cmdline(long.pid).endswith(
            f"-m hanes_agents.cli simulate {LF} --out {tmp_path / 'long'} --set t_final=3000"
        )
        assert long.poll() is None
        with pytest.raises(subprocess.TimeoutExpired):
            long.wait(timeout=0.2)
        kill_group(long)
        assert long.returncode == -signal.SIGKILL
    finally:
        server.close()
    assert server.proc.returncode == 0  # it left at end of input, after its children


def test_fork_server_refuses_to_fork_with_threads(tmp_path, monkeypatch):
    """Two BLAS threads: a fork would copy one of three threads, so the server refuses and
    says why, and the launcher falls back to exec."""
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    server = ForkServer()
    try:
        assert server.spawn([*CLI, "nash", LF], tmp_path / "n.log") is None
        assert server.refused is not None and "threads" in server.refused
    finally:
        server.close()
    assert server.proc.returncode == 0


def test_warm_process_becomes_its_command_or_leaves(tmp_path):
    warm = WarmProcess()
    proc = warm.become([*CLI, "nash", LF, "--json"], tmp_path / "nash.log")
    assert proc is not None and proc.wait(timeout=120) == 0
    assert json.loads((tmp_path / "nash.log").read_text())
    assert warm.become([*CLI, "nash", LF], tmp_path / "again.log") is None  # used up
    unused = WarmProcess()
    t0 = time.monotonic()
    unused.close()
    assert unused.proc is None and time.monotonic() - t0 < 30
