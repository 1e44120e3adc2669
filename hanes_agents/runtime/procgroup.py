"""Child processes' lifetimes: signals to their groups (every child HANES starts leads a
session of its own), and the tie that ends a child when its launcher dies, however it dies."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import time
from pathlib import Path
from typing import Protocol

PARENT_ENV = "HANES_PARENT_PID"  # set by the launcher for the children it starts
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


# One BLAS thread per process unless the user says otherwise: a run is one process per
# agent, so BLAS's own threads would oversubscribe the cores and spin against each other.
# Measured (five agents, two states, 5 processes on 2 cores): 201 lockstep steps took 15 s
# with OpenBLAS's default threads and 2.7 s with one.
BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def child_env() -> dict[str, str]:
    """The environment for a child that must not outlive this process (see :func:`tie_to_parent`),
    with one BLAS thread (:data:`BLAS_THREADS`) where the user has not set the variable."""
    return {**BLAS_THREADS, **os.environ, PARENT_ENV: str(os.getpid())}


def tie_to_parent() -> None:
    """A child started with :func:`child_env` gets SIGTERM when its launcher dies, even by SIGKILL.

    Linux's parent-death signal: without it a killed launcher leaves its agents stepping and
    its recorder holding a file without footer until their own timeouts, an hour later.
    SIGTERM, not SIGKILL, so the child still leaves cleanly (the recorder writes its footer).
    """
    parent = os.environ.get(PARENT_ENV)
    if not parent or not sys.platform.startswith("linux"):
        return
    os.environ.pop(PARENT_ENV)  # not for the grandchildren (a recorder's viewer)
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != int(parent):  # it died before the prctl: nobody will send the signal
        os.kill(os.getpid(), signal.SIGTERM)


def signal_group(pid: int, sig: int) -> bool:
    """Send ``sig`` to the process group led by ``pid``; False if it is gone (or not ours)."""
    try:
        os.killpg(pid, sig)
        return True
    except (ProcessLookupError, PermissionError):
        return False


class Process(Protocol):
    """What is used of a child process: a :class:`subprocess.Popen`, or a fork of the
    launcher's fork server (:class:`~hanes_agents.runtime.prestart.ForkedProcess`)."""

    pid: int

    def poll(self) -> int | None: ...
    def wait(self, timeout: float | None = None) -> int: ...


def kill_group(proc: Process) -> None:
    """SIGKILL ``proc``'s group and reap ``proc``."""
    signal_group(proc.pid, signal.SIGKILL)
    proc.wait()


def process_start() -> float:
    """When this process started, in epoch seconds, to about 10 ms (Linux's /proc; else now)."""
    try:
        stat = Path("/proc/self/stat").read_text()
        ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, starttime: clock ticks after boot
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return time.time() - uptime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return time.time()
