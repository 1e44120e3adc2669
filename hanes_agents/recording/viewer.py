"""Rerun viewers: for a recording as it is written, native (``--viewer``) or web
(``--serve``); for a file afterwards (``hanes view``), and as a PNG without a display.

Both run the ``rerun`` executable that ships with rerun-sdk as a child process bound to
127.0.0.1 (the SDK's own ``serve_web_viewer`` listens on every interface); the recording
stream then tees into it with a :class:`rerun.GrpcSink` next to its file sink.
"""

from __future__ import annotations

import os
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


# -- viewing a recording afterwards ----------------------------------------------------------
LAVAPIPE_ICD = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")  # Mesa's software Vulkan driver


def viewer_command(rrd: Path, web: bool = False) -> list[str]:
    """``rerun FILE`` with every server it opens bound to 127.0.0.1 (the native viewer's own
    gRPC port listens on every interface otherwise)."""
    from hanes_agents.recording.reader import rerun_cli

    return [*rerun_cli(), str(rrd), "--bind", "127.0.0.1", *(["--web-viewer"] if web else [])]


def software_renderer_problem() -> str | None:
    """Why :func:`screenshot` cannot run here (None: Xvfb and the lavapipe driver are installed)."""
    import shutil

    if shutil.which("Xvfb") is None:
        return "Xvfb is not installed (Debian: apt-get install -y xvfb mesa-vulkan-drivers)"
    if not LAVAPIPE_ICD.exists():
        return f"{LAVAPIPE_ICD} is missing (Debian: apt-get install -y mesa-vulkan-drivers)"
    return None


def screenshot(rrd: Path, out: Path, size: tuple[int, int] = (1600, 1000), timeout: float = 240.0) -> Path:
    """What the native viewer shows of ``rrd``, as a PNG, without a display or a GPU: the
    viewer on a private Xvfb server with Mesa's software Vulkan driver (lavapipe)."""
    if (why := software_renderer_problem()) is not None:
        raise ViewerError(why)
    out.parent.mkdir(parents=True, exist_ok=True)
    read_fd, write_fd = os.pipe()
    xvfb = subprocess.Popen(
        [
            "Xvfb",
            "-displayfd",
            str(write_fd),
            "-screen",
            "0",
            f"{size[0] + 320}x{size[1] + 200}x24",
            "-nolisten",
            "tcp",
        ],
        pass_fds=(write_fd,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    os.close(write_fd)
    try:
        with os.fdopen(read_fd) as fh:
            display = fh.readline().strip()  # Xvfb writes the display number it took, once it is up
        if not display:
            raise ViewerError("Xvfb did not start")
        env = {**os.environ, "DISPLAY": f":{display}", "VK_ICD_FILENAMES": str(LAVAPIPE_ICD)}
        cmd = [*viewer_command(rrd), "--renderer", "vulkan", "--window-size", f"{size[0]}x{size[1]}"]
        res = subprocess.run(
            [*cmd, "--screenshot-to", str(out)], env=env, capture_output=True, text=True, timeout=timeout
        )
        if res.returncode != 0 or not out.exists():
            tail = (res.stderr.strip().splitlines() or ["(no output)"])[-1][-300:]
            raise ViewerError(f"the viewer exited with status {res.returncode} without a screenshot: {tail}")
        return out
    finally:
        signal_group(xvfb.pid, signal.SIGTERM)
        try:
            xvfb.wait(timeout=10)
        except subprocess.TimeoutExpired:
            kill_group(xvfb)
