"""Signals to child process groups: every child HANES starts leads a session of its own."""

from __future__ import annotations

import os
import signal
import subprocess


def signal_group(pid: int, sig: int) -> bool:
    """Send ``sig`` to the process group led by ``pid``; False if it is gone (or not ours)."""
    try:
        os.killpg(pid, sig)
        return True
    except (ProcessLookupError, PermissionError):
        return False


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL ``proc``'s group and reap ``proc``."""
    signal_group(proc.pid, signal.SIGKILL)
    proc.wait()
