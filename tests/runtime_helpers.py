"""Helpers for tests that start real agent processes."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def hanes(*args: str, timeout: float = 300, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hanes_agents.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def ours(pid: int) -> bool:
    """Whether process ``pid`` was started by this test session (it carries our HANES_TEST_SESSION)."""
    marker = f"HANES_TEST_SESSION={os.environ['HANES_TEST_SESSION']}".encode()
    try:
        return marker in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:  # gone meanwhile, or not ours to read
        return False


def hosts_running(tag: str = "hanes_agents.(cli (host|record)|runtime.prestart)") -> list[str]:
    """``pgrep -af tag`` lines of the HANES processes this test session started and that still run
    (by default agent processes, recorders, and the launcher's fork server and warm recorder)."""
    out = subprocess.run(["pgrep", "-af", tag], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "pgrep" not in line and ours(int(line.split()[0]))]


def stepping(stderr: str, past: int = 1) -> bool:
    """Whether ``hanes run``'s progress lines (its stderr) show the agents past step ``past``
    (a line every 10 % and every 5 s)."""
    return any(int(k) > past for k in re.findall(r"hanes run: step (\d+)/", stderr))


def wait_no_hosts(timeout: float = 10.0) -> list[str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = hosts_running()
        if not left:
            return []
        time.sleep(0.1)
    return hosts_running()


def max_diff(a: Path, b: Path, keys=("x", "u")) -> float:
    A, B = np.load(a / "trajectory.npz"), np.load(b / "trajectory.npz")
    return max(float(np.max(np.abs(A[k] - B[k]))) for k in keys)


from hanes_agents.scenario import random_graph_scenario  # noqa: E402,F401
