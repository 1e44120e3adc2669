"""Processes started before they are needed, so that their imports overlap the launcher's work.

An agent process spends 1.1–1.5 s of CPU on its imports (scipy.linalg alone about 0.4 s)
and the recorder 2–3 s (rerun), so on two cores they put seconds before the first step.
``hanes run`` starts two helpers first, while it validates the scenario and solves the game:

* a **fork server** that imports numpy, scipy and the host; each ``hanes host`` is then a
  fork of it, with its own session, process group, log and exit status, tied to the
  server as the server is tied to the launcher (a killed launcher still ends them:
  :func:`~hanes_agents.runtime.procgroup.tie_to_parent`).  Fork is safe only in a process
  with one thread: the server counts its threads after its imports (one, with one BLAS
  thread, :data:`~hanes_agents.runtime.procgroup.BLAS_THREADS`; no Zenoh session is open
  before a fork) and otherwise refuses, and the launcher starts its processes by exec;
* a **warm recorder**: a process that imports the recorder (rerun starts threads at import,
  so it is not forked) and then waits for its command line, which needs the router's
  address and credentials that exist only later, and becomes ``hanes record``.

``HANES_PRESTART=0`` turns both off (every process is exec'd when it is needed).

Protocol, JSON lines on the helper's stdin: ``{"argv": ["-m", MODULE, ARGS...], "log":
PATH}``, the command line the process would have been exec'd with, less the interpreter.  The fork server answers on its stdout ``{"pid": PID}`` or
``{"error": WHY}`` for each request, and ``{"exit": PID, "code": RC}`` when a child ends
(RC as :attr:`subprocess.Popen.returncode`: negative for a signal); at end of input it
waits for its children and exits.  A warm recorder reads one request; at end of input
without one it exits.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import importlib
import json
import os
import queue
import runpy
import select
import signal
import subprocess
import sys
import threading
import traceback
from pathlib import Path

from hanes_agents.runtime.procgroup import PARENT_ENV, child_env, tie_to_parent

ENV = "HANES_PRESTART"  # "0": no fork server, no warm recorder; every process exec'd when needed
HOST_MODULES = (
    "numpy",
    "scipy.linalg",
    "hanes_agents.cli",
    "hanes_agents.cli.commands",
    "hanes_agents.runtime.host.process",
)
RECORDER_MODULES = ("hanes_agents.cli", "hanes_agents.cli.commands", "hanes_agents.recording.recorder")
# room in a helper's argument area for the command line its child shows (ps, pgrep: _retitle)
TITLE_ROOM = " " * 8192


# -- the server -----------------------------------------------------------------------------


def _reply(obj: dict) -> None:
    with contextlib.suppress(BrokenPipeError):  # the launcher is gone: nobody to tell
        os.write(1, (json.dumps(obj) + "\n").encode())


def _preload(modules: tuple[str, ...]) -> str | None:
    """Import ``modules``; what failed, or None."""
    try:
        for name in modules:
            importlib.import_module(name)
    except Exception as exc:  # a broken install: the exec'd processes will say what is wrong
        return f"importing {name} failed: {exc!r}"
    return None


def _unsafe() -> str | None:
    """Why this process must not fork (None: it may), after its imports."""
    if (why := _preload(HOST_MODULES)) is not None:
        return why
    threads = len(os.listdir("/proc/self/task"))
    return None if threads == 1 else f"{threads} threads after its imports (a fork copies only one)"


def _retitle(argv: list[str]) -> None:
    """Have /proc/self/cmdline (what ps and pgrep show) say ``argv``, as if it had been exec'd.

    The kernel reads a command line from the process's argument area, which Python copied at
    start-up; the helpers are started with :data:`TITLE_ROOM` of blanks so that a long command
    fits (a longer one is cut).  Unlike setproctitle, the environment area is left alone, so
    /proc/PID/environ stays true.
    """
    with contextlib.suppress(OSError, ValueError, IndexError):
        stat = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        start, end = int(stat[45]), int(stat[46])  # fields 48 and 49: arg_start, arg_end
        data = b"\0".join(a.encode() for a in argv)[: end - start - 1]
        ctypes.memmove(start, data.ljust(end - start, b"\0"), end - start)


def _become(req: dict, inherited: list[int], ack: int | None) -> None:
    """Become ``python ARGV`` with its output in the request's log; never returns.  A fork
    (``ack``: the pipe its server waits on) also leads a new session, like
    ``start_new_session``, so that signals to its group reach it alone."""
    fork = ack is not None
    code = 1
    try:
        if fork:
            os.setsid()
        for fd in inherited:  # the server's pidfds (its pipes, 0 and 1, are replaced below)
            os.close(fd)
        log = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(log, 1)  # the server's pipes to the launcher are replaced, not shared
        os.dup2(log, 2)
        os.close(log)
        os.close(null)
        if fork:
            os.environ[PARENT_ENV] = str(os.getppid())  # tied to the server, which is tied to the launcher
        flag, module, *args = req["argv"]  # what `python -m MODULE ARGS` would have run
        if flag != "-m":
            raise ValueError(f"a request runs `-m MODULE ARGS`, not {req['argv'][:2]}")
        _retitle([sys.executable, *req["argv"]])
        if ack is not None:
            os.close(ack)  # the launcher may signal our group and find us by command line now
        sys.argv = [module, *args]  # runpy puts the module's path first, as `python -m` does
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
        code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        with contextlib.suppress(BaseException):
            atexit._run_exitfuncs()
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def serve() -> None:
    """The server's loop: fork on request, report each child's exit, leave after the last."""
    tie_to_parent()
    why = _unsafe()
    kids: dict[int, int] = {}  # pidfd -> pid
    buf, eof = b"", False
    while not eof or kids:
        ready, _, _ = select.select(([0] if not eof else []) + list(kids), [], [])
        for fd in ready:
            if fd != 0:
                pid = kids.pop(fd)
                os.close(fd)
                _, status = os.waitpid(pid, 0)
                _reply({"exit": pid, "code": os.waitstatus_to_exitcode(status)})
                continue
            chunk = os.read(0, 65536)
            eof = not chunk
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                if why is not None:
                    _reply({"error": why})
                    continue
                r, w = os.pipe()
                pid = os.fork()
                if pid == 0:
                    os.close(r)
                    _become(json.loads(line), list(kids), ack=w)
                os.close(w)
                os.read(r, 1)  # end of file once the child leads its session (or has died)
                os.close(r)
                kids[os.pidfd_open(pid)] = pid
                _reply({"pid": pid})


def wait_and_become() -> None:
    """The warm recorder: import, wait for the one request, become it (or leave at end of input)."""
    tie_to_parent()
    _preload(RECORDER_MODULES)  # a failure shows again, with its traceback, in the process's log
    line = sys.stdin.buffer.readline()
    if not line.strip():
        os._exit(0)
    _become(json.loads(line), [], ack=None)


# -- the launcher's side --------------------------------------------------------------------


def _end_input(proc: subprocess.Popen[bytes], timeout: float) -> None:
    """Close a helper's input, at whose end it leaves; killed if it has not after ``timeout``."""
    with contextlib.suppress(BrokenPipeError, OSError):
        assert proc.stdin is not None
        proc.stdin.close()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class ForkedProcess:
    """A forked ``hanes`` process, with what the launcher uses of :class:`subprocess.Popen`."""

    def __init__(self, pid: int, server: ForkServer):
        self.pid, self._server = pid, server

    @property
    def returncode(self) -> int | None:
        return self._server.code(self.pid)

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        with self._server.changed:
            if not self._server.changed.wait_for(lambda: self.returncode is not None, timeout):
                raise subprocess.TimeoutExpired(f"hanes process {self.pid}", timeout or 0.0)
        code = self.returncode
        assert code is not None
        return code

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The launcher's handle on the server: :meth:`spawn` forks a ``hanes`` process from it."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hanes_agents.runtime.prestart", TITLE_ROOM],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
            env=child_env(),  # one BLAS thread (else the server may not fork); ends with this process
        )
        self.changed = threading.Condition()
        self.codes: dict[int, int] = {}
        self.down = False  # the server is gone: children it had end by their parent-death signal
        self.refused: str | None = None  # why the server does not fork
        self.replies: queue.Queue[dict] = queue.Queue()
        threading.Thread(target=self._read, name="hanes-fork-server", daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            msg = json.loads(line)
            if "exit" in msg:
                with self.changed:
                    self.codes[msg["exit"]] = msg["code"]
                    self.changed.notify_all()
            else:
                self.replies.put(msg)
        with self.changed:
            self.down = True
            self.changed.notify_all()
        self.replies.put({"error": "the fork server exited"})

    def code(self, pid: int) -> int | None:
        """``pid``'s exit status, None while it runs."""
        with self.changed:
            if pid in self.codes:
                return self.codes[pid]
            if not self.down:
                return None
        try:  # the server died first: the child was re-parented, and no status will come
            os.kill(pid, 0)
            return None
        except ProcessLookupError:
            return -signal.SIGTERM  # its parent-death signal

    def spawn(self, argv: list[str], log: Path, timeout: float = 120.0) -> ForkedProcess | None:
        """``python ARGV`` (``-m MODULE ARGS``) forked from the server, its output in ``log``;
        None if the server does not fork (:attr:`refused` says why): exec it then."""
        if self.refused is not None:
            return None
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write((json.dumps({"argv": argv, "log": str(log)}) + "\n").encode())
            self.proc.stdin.flush()
            msg = self.replies.get(timeout=timeout)  # the first waits for the server's imports
        except (BrokenPipeError, queue.Empty):
            msg = {"error": "the fork server did not answer"}
        if "pid" not in msg:
            self.refused = msg["error"]
            return None
        return ForkedProcess(msg["pid"], self)

    def close(self, timeout: float = 10.0) -> None:
        """End the server: it leaves once its children have; killed after ``timeout``."""
        _end_input(self.proc, timeout)


if __name__ == "__main__":
    if "--become" in sys.argv[1:]:
        wait_and_become()
    else:
        serve()


class WarmProcess:
    """A process that has imported the recorder and waits for its command line (:meth:`become`)."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = subprocess.Popen(
            [sys.executable, "-m", "hanes_agents.runtime.prestart", "--become", TITLE_ROOM],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
            env=child_env(),
        )

    def become(self, argv: list[str], log: Path) -> subprocess.Popen[bytes] | None:
        """The process, now ``python ARGV`` (``-m MODULE ARGS``) with its output in ``log``;
        None if it is used up or gone (exec it then)."""
        proc, self.proc = self.proc, None
        if proc is None or proc.poll() is not None:
            return None
        assert proc.stdin is not None
        try:
            proc.stdin.write((json.dumps({"argv": argv, "log": str(log)}) + "\n").encode())
            proc.stdin.close()
        except (BrokenPipeError, OSError):
            proc.kill()
            proc.wait()
            return None
        return proc

    def close(self) -> None:
        """Not needed after all: it leaves at end of input."""
        proc, self.proc = self.proc, None
        if proc is not None:
            _end_input(proc, 10.0)


class Prestarted:
    """The helpers ``hanes run`` starts first: a fork server for its agent processes, a warm
    recorder.  Either may be None (not wanted, ``HANES_PRESTART=0``, not Linux)."""

    def __init__(self, hosts: bool, recorder: bool):
        on = os.environ.get(ENV, "1") != "0" and sys.platform.startswith("linux")  # pidfds, prctl
        self.hosts = ForkServer() if on and hosts else None
        self.recorder = WarmProcess() if on and recorder else None

    def close(self) -> None:
        """After the run: the warm recorder if unused, then the fork server (after its children)."""
        if self.recorder is not None:
            self.recorder.close()
        if self.hosts is not None:
            self.hosts.close()
