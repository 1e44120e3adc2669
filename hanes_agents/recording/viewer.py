"""A Rerun viewer for a recording as it is written: native (``--viewer``) or web (``--serve``).

Both run the ``rerun`` executable that ships with rerun-sdk as a child process bound to
127.0.0.1 (the SDK's own ``serve_web_viewer`` listens on every interface); the recording
stream then tees into it with a :class:`rerun.GrpcSink` next to its file sink.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from hanes_agents.runtime import kill_group, signal_group
from hanes_bus.session import free_port


class ViewerError(RuntimeError):
    """The viewer could not be started (the message says why)."""


@dataclass
class Viewer:
    proc: subprocess.Popen
    grpc_url: str  # where the recording stream sends its data
    web_url: str | None  # what a browser opens (--serve only)
    log: Path

    def stop(self) -> None:
        if self.proc.poll() is None:
            signal_group(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                kill_group(self.proc)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def start_viewer(kind: str, log: Path, timeout: float = 15.0) -> Viewer:
    """Start a ``native`` viewer or a ``web`` viewer server on 127.0.0.1; wait until it listens."""
    grpc_port = free_port()
    cmd = [sys.executable, "-m", "rerun", "--bind", "127.0.0.1", "--port", str(grpc_port)]
    web_port = None
    if kind == "web":
        web_port = free_port()
        cmd += ["--serve-web", "--web-viewer-port", str(web_port)]
    elif kind != "native":
        raise ValueError(f"kind must be native or web, got {kind!r}")
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as fh:
        proc = subprocess.Popen(
            cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )
    deadline = time.monotonic() + timeout
    while not _listening(grpc_port):
        if proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
            hint = " (no display? try --serve for the web viewer)" if kind == "native" else ""
            raise ViewerError(
                f"the Rerun {kind} viewer exited with status {proc.returncode}{hint}: {tail[0][-300:]} (log: {log})"
            )
        if time.monotonic() > deadline:
            Viewer(proc, "", None, log).stop()
            raise ViewerError(
                f"the Rerun {kind} viewer did not listen on 127.0.0.1:{grpc_port} within {timeout:.0f} s (log: {log})"
            )
        time.sleep(0.1)
    grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    web_url = f"http://127.0.0.1:{web_port}/?url={quote(grpc_url, safe='')}" if web_port else None
    return Viewer(proc, grpc_url, web_url, log)
