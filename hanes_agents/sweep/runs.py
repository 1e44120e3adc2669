"""``hanes sweep``: executing runs — the two engines, worker processes, interruption and progress.

Engine ``run`` starts a ``hanes run`` subprocess per run (each in a session of its own,
so a stop reaches its agent processes too); engine ``simulate`` calls
``experiment.run_reference`` in a process pool.  Both call ``done(task, result)`` as runs
finish and, on :class:`Interrupted`, stop everything they started before re-raising.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hanes_agents.runtime import signal_group
from hanes_agents.sweep.grid import Task
from hanes_agents.sweep.resume import metrics_complete, read_json

STDERR_TAIL = 20  # lines of a failed run's stderr kept in run.json and echoed
KILL_GRACE = 15.0  # s a `hanes run` child gets after SIGTERM (it stops its own agents in ~5 s)


class Interrupted(Exception):
    """SIGINT or SIGTERM reached the sweep."""


def _tail(path: Path, n: int = STDERR_TAIL) -> list[str]:
    try:
        return path.read_text(errors="replace").rstrip().splitlines()[-n:]
    except OSError:
        return []


def _descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (Linux /proc; empty elsewhere)."""
    children: dict[int, list[int]] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return []
    for e in entries:
        if not e.isdigit():
            continue
        try:
            stat = Path(f"/proc/{e}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rpartition(")")[2].split()[1])
        children.setdefault(ppid, []).append(int(e))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _is_hanes(pid: int) -> bool:
    try:
        return b"hanes_agents" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def stop_processes(procs: Sequence[subprocess.Popen], grace: float = KILL_GRACE) -> None:
    """SIGTERM every process's group, wait up to ``grace`` s, then SIGKILL what is left — and their agents.

    A ``hanes run`` child stops its agent processes itself on SIGTERM; the agents run in
    sessions of their own, so their pids are noted first and any that outlive their
    launcher are killed too.
    """
    procs = [p for p in procs if p.poll() is None]
    offspring = {p.pid: _descendants(p.pid) for p in procs}
    for p in procs:
        signal_group(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            offspring[p.pid] = sorted(set(offspring[p.pid]) | set(_descendants(p.pid)))
            signal_group(p.pid, signal.SIGKILL)
            p.wait()
    time.sleep(0.2)
    for pids in offspring.values():
        for pid in pids:
            if _is_hanes(pid):
                signal_group(pid, signal.SIGKILL)  # agents lead their own process groups
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, signal.SIGKILL)


def _child_env() -> dict[str, str]:
    """The environment for ``python -m hanes_agents.cli``: this package importable from any cwd."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


class RunEngine:
    """``hanes run`` subprocesses, at most ``workers`` at a time (threads wait on them)."""

    def __init__(
        self,
        scenario: Path,
        workers: int,
        agents_per_process: int,
        timeout: float | None,
        watchdog: float,
        allow_unstable: bool = False,
    ):
        self.scenario, self.workers, self.allow_unstable = scenario, workers, allow_unstable
        self.agents_per_process, self.timeout, self.watchdog = agents_per_process, timeout, watchdog
        self.stopping = threading.Event()
        self.lock = threading.Lock()
        self.procs: set[subprocess.Popen] = set()
        self.env = _child_env()

    def command(self, task: Task) -> list[str]:
        cmd = [
            sys.executable,
            "-m",
            "hanes_agents.cli",
            "run",
            str(self.scenario),
            "--out",
            str(task.dir),
            "--no-record",
            "--quiet",
        ]
        cmd += ["--agents-per-process", str(self.agents_per_process)]
        if self.allow_unstable:
            cmd += ["--allow-unstable"]
        if self.timeout is not None:
            cmd += ["--timeout", repr(self.timeout)]
        for o in task.overrides:
            cmd += ["--set", o]
        return cmd

    def run_one(self, task: Task) -> dict[str, Any]:
        if self.stopping.is_set():
            return {"status": "incomplete", "returncode": None, "elapsed_s": 0.0, "note": "not started (interrupted)"}
        t0 = time.monotonic()
        with open(task.dir / "stdout.txt", "wb") as out, open(task.dir / "stderr.txt", "wb") as err:
            proc = subprocess.Popen(
                self.command(task),
                stdout=out,
                stderr=err,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                env=self.env,
            )
        with self.lock:
            self.procs.add(proc)
        note = None
        try:
            if self.stopping.is_set():
                stop_processes([proc])
            try:
                rc = proc.wait(timeout=self.watchdog)
            except subprocess.TimeoutExpired:
                note = f"no exit within the sweep's watchdog of {self.watchdog:.0f} s; killed"
                stop_processes([proc])
                rc = proc.wait()
        finally:
            with self.lock:
                self.procs.discard(proc)
        res: dict[str, Any] = {"returncode": rc, "elapsed_s": time.monotonic() - t0, "note": note}
        if rc == 0 and metrics_complete(read_json(task.dir / "metrics.json")):
            res["status"] = "ok"
        else:
            res["status"] = "incomplete" if self.stopping.is_set() else "failed"
            res["stderr_tail"] = _tail(task.dir / "stderr.txt")
        return res

    def execute(self, tasks: Sequence[Task], done) -> None:
        from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

        pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="sweep")
        futs = {pool.submit(self.run_one, t): t for t in tasks}
        try:
            pending = set(futs)
            while pending:
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for f in finished:
                    done(futs[f], f.result())
        except Interrupted:
            self.stopping.set()
            for f in futs:
                f.cancel()
            with self.lock:
                procs = list(self.procs)
            print(f"\nsweep: interrupted; stopping {len(procs)} run(s)", file=sys.stderr, flush=True)
            stop_processes(procs)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the sweep decides; Ctrl-C must not spray tracebacks
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    one_blas_thread()


def one_blas_thread() -> None:
    """One BLAS thread in this worker process: the pool's workers fill the cores already, and
    BLAS threads of their own, spinning beside the other workers, made each run slower
    (leader_follower at -j 2 on two cores: 8 runs in 1.8 s instead of 2.1-2.6 s)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def simulate_one(scenario: str, overrides: list[str], out_dir: str, allow_unstable: bool = False) -> dict[str, Any]:
    """One reference run in a worker process (``hanes simulate`` without the printing)."""
    import traceback

    t0 = time.monotonic()
    out = Path(out_dir)
    try:
        from hanes_agents.nash import network_problem
        from hanes_agents.results import run_reference, solve_timed
        from hanes_agents.scenario import load_scenario

        sc = load_scenario(Path(scenario), overrides)
        solved = solve_timed(sc)  # once: for the network check and for the run
        if not allow_unstable and (why := network_problem(sc, solved[0])) is not None:  # as `hanes simulate` refuses it
            line = f"hanes: error: {sc.path}: {why} (--allow-unstable runs it anyway)"
            (out / "stderr.txt").write_text(line + "\n")
            return {"status": "failed", "returncode": 2, "elapsed_s": time.monotonic() - t0, "stderr_tail": [line]}
        m = run_reference(sc, out, solved=solved)
    except Exception:
        (out / "stderr.txt").write_text(traceback.format_exc())
        return {
            "status": "failed",
            "returncode": 1,
            "elapsed_s": time.monotonic() - t0,
            "stderr_tail": _tail(out / "stderr.txt"),
        }
    if not m["complete"]:  # stopped early (a non-finite value): its data so far is in out_dir
        (out / "stderr.txt").write_text(f"hanes simulate: stopped: {m['reason']}\n")
        return {
            "status": "incomplete",
            "returncode": 1,
            "elapsed_s": time.monotonic() - t0,
            "stderr_tail": [m["reason"]],
        }
    return {"status": "ok", "returncode": 0, "elapsed_s": time.monotonic() - t0}


class SimulateEngine:
    """``experiment.run_reference`` in a pool of worker processes."""

    def __init__(self, scenario: Path, workers: int, allow_unstable: bool = False):
        self.scenario, self.workers, self.allow_unstable = scenario, workers, allow_unstable

    def execute(self, tasks: Sequence[Task], done) -> None:
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        pool = ProcessPoolExecutor(max_workers=self.workers, initializer=_worker_init)
        futs = {
            pool.submit(simulate_one, str(self.scenario), t.overrides, str(t.dir), self.allow_unstable): t
            for t in tasks
        }
        try:
            pending = set(futs)
            while pending:
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for f in finished:
                    try:
                        res = f.result()
                    except Exception as exc:
                        msg = f"worker failed: {type(exc).__name__}: {exc}"
                        (futs[f].dir / "stderr.txt").write_text(msg + "\n")
                        res = {"status": "failed", "returncode": None, "elapsed_s": None, "stderr_tail": [msg]}
                    done(futs[f], res)
        except Interrupted:
            for f in futs:
                f.cancel()
            print("\nsweep: interrupted; stopping the workers", file=sys.stderr, flush=True)
            for p in list((getattr(pool, "_processes", None) or {}).values()):
                p.terminate()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def default_workers(engine: str) -> int:
    """``run``: half the cores (each run is a launcher plus one process per agent); ``simulate``: all cores."""
    cpus = os.cpu_count() or 1
    return max(1, cpus // 2) if engine == "run" else cpus


class Progress:
    """``sweep 7/36 runs  (2 failed)  eta 40 s`` on stderr: in place on a terminal, every ~10 % otherwise."""

    def __init__(self, total: int, already: int, todo: int):
        self.total, self.count, self.todo = total, already, todo
        self.ran = self.failed = 0
        self.t0 = time.monotonic()
        self.tty = sys.stderr.isatty()
        self.last_decile = 0
        self.extra: Callable[[], str] | None = None  # more to say (a cluster's running tasks, per worker)

    def line(self) -> str:
        left = self.todo - self.ran
        if self.ran and left:
            eta = f"eta {(time.monotonic() - self.t0) / self.ran * left:.0f} s"
        else:
            eta = "eta ?" if left else f"{time.monotonic() - self.t0:.0f} s"
        more = f"  {self.extra()}" if self.extra is not None else ""
        return f"sweep {self.count}/{self.total} runs  ({self.failed} failed){more}  {eta}"

    def step(self, status: str) -> None:
        self.ran += 1
        self.count += 1
        self.failed += status == "failed"
        if self.tty:
            print("\r" + self.line() + "   ", end="", file=sys.stderr, flush=True)
        elif int(10 * self.ran / max(1, self.todo)) > self.last_decile or self.ran == self.todo:
            self.last_decile = int(10 * self.ran / max(1, self.todo))
            print(self.line(), file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty and self.ran:
            print(file=sys.stderr)
