"""Helpers for tests that start real agent processes."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def hanes(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hanes_agents.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def hosts_running(tag: str = "hanes_agents.cli (host|record)") -> list[str]:
    out = subprocess.run(["pgrep", "-af", tag], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "pgrep" not in line]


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
