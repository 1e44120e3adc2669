"""``hanes sweep``: a fault-injection campaign — one scenario over a grid of overrides x seeds.

Every grid point and seed is one run, written to ``DIR/runs/<name>/`` by ``hanes run``
(engine ``run``: a subprocess per run, lockstep, ``--no-record``) or by the in-process
reference simulator (engine ``simulate``: ``experiment.run_reference`` in a worker
process).  The sweep validates every grid point before it starts, skips the runs a
previous invocation finished (resume), records failures and carries on, and ends with a
tidy ``DIR/results.csv`` (one row per run), ``DIR/summary.png`` and a summary table.

Only the standard library is imported at module level: ``hanes_agents.cli`` imports this
module to register the subcommand.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

EXIT_USAGE = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130

#: ``--grid`` short names -> scenario override keys (anything else is taken as a key itself).
ALIASES: dict[str, str] = {
    "loss": "faults.default.loss",
    "delay": "faults.default.delay",
    "jitter": "faults.default.jitter",
    "trigger": "trigger.rule",
}

#: results.csv columns after the grid parameters.
COLUMNS = ("seed", "status", "t_conv", "e_final", "jumps", "sent", "dropped", "delivered", "broadcasts", "wall_s", "run")
_RESERVED = set(COLUMNS)

MANIFEST = "sweep.json"
RUN_INFO = "run.json"  # per run: parameters, fingerprint, status (written by the sweep)
_COMPARED = ("scenario_sha256", "overrides", "grid", "seeds", "engine")  # what makes two sweeps the same
STDERR_TAIL = 20  # lines of a failed run's stderr kept in run.json and echoed
KILL_GRACE = 15.0  # s a `hanes run` child gets after SIGTERM (it stops its own agents in ~5 s)


class _Interrupted(Exception):
    """SIGINT or SIGTERM reached the sweep."""


# -- the grid ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Param:
    name: str  # as the user wrote it: the results.csv column
    key: str  # scenario override key
    values: tuple[str, ...]  # value texts, as written (parsed by load_scenario like --set values)


@dataclass
class Task:
    name: str
    point: tuple[str, ...]  # one value text per grid parameter
    seed: int
    overrides: list[str]  # the base --set items, then the grid's, then seed=
    dir: Path
    fingerprint: str
    status: str = "incomplete"


def split_values(text: str) -> list[str]:
    """``0,0.1,[1.0, 2.0],"a,b"`` -> the comma-separated items, commas inside [] {} or quotes kept."""
    out, cur, depth, quote = [], [], 0, None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_grid(items: Sequence[str], file: str) -> list[Param]:
    """``--grid NAME=V1,V2,...`` items -> parameters (syntax only; values are checked by loading)."""
    from .scenario import ScenarioError

    params: list[Param] = []
    for item in items:
        name, sep, rest = item.partition("=")
        name = name.strip()
        if not sep or not name or not rest.strip():
            raise ScenarioError(file, "--grid", f"expected NAME=V1,V2,..., got '{item}'")
        if name in _RESERVED:
            hint = "; use --seeds K or --seed-list" if name == "seed" else ""
            raise ScenarioError(file, "--grid", f"'{name}' cannot be a grid parameter{hint} (from --grid {item})")
        if any(p.name == name for p in params):
            raise ScenarioError(file, "--grid", f"'{name}' is given twice (from --grid {item})")
        key = ALIASES.get(name, name)
        if any(p.key == key for p in params):
            raise ScenarioError(file, "--grid", f"'{name}' sets {key}, which another --grid already sets (from --grid {item})")
        values = split_values(rest)
        if any(v == "" for v in values):
            raise ScenarioError(file, "--grid", f"empty value in '{item}'")
        dup = sorted({v for v in values if values.count(v) > 1})
        if dup:
            raise ScenarioError(file, "--grid", f"value '{dup[0]}' listed twice (from --grid {item})")
        params.append(Param(name, key, tuple(values)))
    return params


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)


def run_name(params: Sequence[Param], point: Sequence[str], seed: int) -> str:
    """``loss=0.1,delay=5,seed=3``; sanitised for file names (plus a short hash when that changed it)."""
    raw = ",".join([f"{p.name}={v}" for p, v in zip(params, point)] + [f"seed={seed}"])
    safe = _safe(raw)
    if safe != raw or len(safe) > 150:
        safe = safe[:150] + "~" + hashlib.sha1(raw.encode()).hexdigest()[:8]
    return safe


def _fingerprint(scenario_sha: str, overrides: Sequence[str], engine: str) -> str:
    data = json.dumps({"scenario_sha256": scenario_sha, "overrides": list(overrides), "engine": engine}, sort_keys=True)
    return hashlib.sha256(data.encode()).hexdigest()[:16]


def _grid_error(err, params: Sequence[Param], point: Sequence[str]):
    """A loader error about a grid item, reworded to point at ``--grid`` rather than ``--set``."""
    from .scenario import ScenarioError
    from .scenario.errors import suggest

    reason = err.reason
    for p, v in zip(params, point):
        note = f"(from --set {p.key}={v})"
        if reason.endswith(note):
            reason = reason[: -len(note)] + f"(from --grid {p.name}={v})"
            if p.name == p.key and "." not in p.name and "unknown key" in reason:
                reason += f"; --grid aliases: {', '.join(sorted(ALIASES))}{suggest(p.name, ALIASES)}"
            return ScenarioError(err.file, err.field, reason)
    return err


def validate(scenario: Path, base: Sequence[str], params: Sequence[Param], seed: int | None):
    """Load the scenario at every grid point (raises the first ScenarioError); returns the base scenario."""
    from .scenario import ScenarioError, load_scenario

    seed_item = [] if seed is None else [f"seed={seed}"]
    sc = load_scenario(scenario, list(base) + seed_item)
    for point in itertools.product(*(p.values for p in params)):
        items = [f"{p.key}={v}" for p, v in zip(params, point)]
        try:
            load_scenario(scenario, list(base) + items + seed_item)
        except ScenarioError as err:
            raise _grid_error(err, params, point) from None
    return sc


# -- run state on disk ------------------------------------------------------------------------


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def metrics_complete(m: Any) -> bool:
    """A finished run's metrics: ``hanes run`` marks incomplete ones ``"complete": false`` (simulate has no key)."""
    return isinstance(m, dict) and m.get("complete", True) is True and all(k in m for k in ("t_conv", "e_final", "messages"))


def is_done(task: Task) -> bool:
    info = _read_json(task.dir / RUN_INFO)
    if not isinstance(info, dict) or info.get("fingerprint") != task.fingerprint or info.get("status") != "ok":
        return False
    return metrics_complete(_read_json(task.dir / "metrics.json"))


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def _manifest(args: argparse.Namespace, sha: str, params: Sequence[Param], seeds: Sequence[int]) -> dict[str, Any]:
    return {
        "format": 1,
        "scenario": str(args.scenario),
        "scenario_sha256": sha,
        "overrides": list(args.overrides),
        "grid": [{"name": p.name, "key": p.key, "values": list(p.values)} for p in params],
        "seeds": list(seeds),
        "engine": args.engine,
    }


def check_manifest(path: Path, new: dict[str, Any], force: bool) -> str | None:
    """None if ``path`` is absent or describes the same sweep (or ``force``), else why not."""
    old = _read_json(path)
    if old is None or force:
        return None
    if not isinstance(old, dict):
        return "is not a sweep manifest"
    diff = [k for k in _COMPARED if old.get(k) != new.get(k)]
    if not diff:
        return None
    what = {"scenario_sha256": "the scenario file's contents", "overrides": "the --set items", "grid": "the grid", "seeds": "the seeds", "engine": "the engine"}
    return (
        f"holds a different sweep (changed: {', '.join(what[k] for k in diff)}); "
        "re-run with --force to replace it (runs whose own parameters are unchanged are kept), or use another --out"
    )


# -- executing runs ---------------------------------------------------------------------------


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


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_processes(procs: Sequence[subprocess.Popen], grace: float = KILL_GRACE) -> None:
    """SIGTERM every process's group, wait up to ``grace`` s, then SIGKILL what is left — and their agents.

    A ``hanes run`` child stops its agent processes itself on SIGTERM; the agents run in
    sessions of their own, so their pids are noted first and any that outlive their
    launcher are killed too.
    """
    procs = [p for p in procs if p.poll() is None]
    offspring = {p.pid: _descendants(p.pid) for p in procs}
    for p in procs:
        _signal_group(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            offspring[p.pid] = sorted(set(offspring[p.pid]) | set(_descendants(p.pid)))
            _signal_group(p.pid, signal.SIGKILL)
            p.wait()
    time.sleep(0.2)
    for pids in offspring.values():
        for pid in pids:
            if _is_hanes(pid):
                _signal_group(pid, signal.SIGKILL)  # agents lead their own process groups
                try:
                    os.kill(pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass


def _child_env() -> dict[str, str]:
    """The environment for ``python -m hanes_agents.cli``: this package importable from any cwd."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


class RunEngine:
    """``hanes run`` subprocesses, at most ``workers`` at a time (threads wait on them)."""

    def __init__(self, scenario: Path, workers: int, agents_per_process: int, timeout: float | None, watchdog: float):
        self.scenario, self.workers = scenario, workers
        self.agents_per_process, self.timeout, self.watchdog = agents_per_process, timeout, watchdog
        self.stopping = threading.Event()
        self.lock = threading.Lock()
        self.procs: set[subprocess.Popen] = set()
        self.env = _child_env()

    def command(self, task: Task) -> list[str]:
        cmd = [sys.executable, "-m", "hanes_agents.cli", "run", str(self.scenario), "--out", str(task.dir), "--no-record", "--quiet"]
        cmd += ["--agents-per-process", str(self.agents_per_process)]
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
            proc = subprocess.Popen(self.command(task), stdout=out, stderr=err, stdin=subprocess.DEVNULL, start_new_session=True, env=self.env)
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
        out = {"returncode": rc, "elapsed_s": time.monotonic() - t0, "note": note}
        if rc == 0 and metrics_complete(_read_json(task.dir / "metrics.json")):
            out["status"] = "ok"
        else:
            out["status"] = "incomplete" if self.stopping.is_set() else "failed"
            out["stderr_tail"] = _tail(task.dir / "stderr.txt")
        return out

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
        except _Interrupted:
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


def simulate_one(scenario: str, overrides: list[str], out_dir: str) -> dict[str, Any]:
    """One reference run in a worker process (``hanes simulate`` without the printing)."""
    import traceback

    t0 = time.monotonic()
    out = Path(out_dir)
    try:
        from .experiment import run_reference
        from .scenario import load_scenario

        run_reference(load_scenario(Path(scenario), overrides), out)
    except Exception:  # noqa: BLE001 - recorded as a failed run, the sweep goes on
        (out / "stderr.txt").write_text(traceback.format_exc())
        return {"status": "failed", "returncode": 1, "elapsed_s": time.monotonic() - t0, "stderr_tail": _tail(out / "stderr.txt")}
    return {"status": "ok", "returncode": 0, "elapsed_s": time.monotonic() - t0}


class SimulateEngine:
    """``experiment.run_reference`` in a pool of worker processes."""

    def __init__(self, scenario: Path, workers: int):
        self.scenario, self.workers = scenario, workers

    def execute(self, tasks: Sequence[Task], done) -> None:
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        pool = ProcessPoolExecutor(max_workers=self.workers, initializer=_worker_init)
        futs = {pool.submit(simulate_one, str(self.scenario), t.overrides, str(t.dir)): t for t in tasks}
        try:
            pending = set(futs)
            while pending:
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for f in finished:
                    try:
                        res = f.result()
                    except Exception as exc:  # noqa: BLE001 - a worker died (e.g. killed, out of memory)
                        msg = f"worker failed: {type(exc).__name__}: {exc}"
                        (futs[f].dir / "stderr.txt").write_text(msg + "\n")
                        res = {"status": "failed", "returncode": None, "elapsed_s": None, "stderr_tail": [msg]}
                    done(futs[f], res)
        except _Interrupted:
            for f in futs:
                f.cancel()
            print("\nsweep: interrupted; stopping the workers", file=sys.stderr, flush=True)
            for p in list((getattr(pool, "_processes", None) or {}).values()):
                p.terminate()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


# -- progress, results, summary ---------------------------------------------------------------


class Progress:
    """``sweep 7/36 runs  (2 failed)  eta 40 s`` on stderr: in place on a terminal, every ~10 % otherwise."""

    def __init__(self, total: int, already: int, todo: int):
        self.total, self.count, self.todo = total, already, todo
        self.ran = self.failed = 0
        self.t0 = time.monotonic()
        self.tty = sys.stderr.isatty()
        self.last_decile = 0

    def line(self) -> str:
        left = self.todo - self.ran
        if self.ran and left:
            eta = f"eta {(time.monotonic() - self.t0) / self.ran * left:.0f} s"
        else:
            eta = "eta ?" if left else f"{time.monotonic() - self.t0:.0f} s"
        return f"sweep {self.count}/{self.total} runs  ({self.failed} failed)  {eta}"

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


def result_row(params: Sequence[Param], task: Task) -> dict[str, Any]:
    row: dict[str, Any] = {p.name: v for p, v in zip(params, task.point)}
    row.update(seed=task.seed, status=task.status, run=task.name)
    m = _read_json(task.dir / "metrics.json") if task.status == "ok" else None
    if isinstance(m, dict):
        msgs = m.get("messages") or {}
        bc = msgs.get("broadcasts")
        row.update(
            t_conv=m.get("t_conv"),
            e_final=m.get("e_final"),
            jumps=m.get("jump_count", len(m.get("jumps") or [])),
            sent=msgs.get("sent"),
            dropped=msgs.get("dropped"),
            delivered=msgs.get("delivered"),
            broadcasts=sum(bc.values()) if isinstance(bc, dict) else bc,
            wall_s=m.get("wall_s"),
        )
    return row


def write_csv(path: Path, params: Sequence[Param], rows: Sequence[dict[str, Any]]) -> None:
    cols = [p.name for p in params] + list(COLUMNS)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: "" if r.get(c) is None else r[c] for c in cols})
    tmp.replace(path)


def _mean(xs: Sequence[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "-" if x is None else format(x, spec)


def summary_table(params: Sequence[Param], rows: Sequence[dict[str, Any]]) -> str:
    """Per grid point: runs ok of all, converged, mean t_conv (of the converged), e_final, sent, dropped."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[p.name] for p in params), []).append(r)
    head = [p.name for p in params] + ["n", "failed", "conv", "t_conv", "e_final", "sent", "dropped"]
    lines = [head]
    for point, rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        conv = [r["t_conv"] for r in ok if r.get("t_conv") is not None]
        lines.append(
            list(point)
            + [f"{len(ok)}/{len(rs)}", str(sum(r["status"] == "failed" for r in rs)), f"{len(conv)}/{len(ok)}", _fmt(_mean(conv), ".3f")]
            + [_fmt(_mean([r[k] for r in ok if r.get(k) is not None]), spec) for k, spec in (("e_final", ".3g"), ("sent", ".6g"), ("dropped", ".6g"))]
        )
    widths = [max(len(str(line[i])) for line in lines) for i in range(len(head))]
    return "\n".join("  ".join(str(c).rjust(w) for c, w in zip(line, widths)) for line in lines)


def _ci(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % t-interval (0 for a single value)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    from scipy import stats

    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)


def _numeric(texts: Sequence[str]) -> list[float] | None:
    from .scenario.overrides import parse_value

    vals = [parse_value(t) for t in texts]
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return [float(v) for v in vals]
    return None


def _band(ax, rows, xp, xs_text, xpos, gp, g, key, colour, style, label) -> bool:
    """Mean of ``key`` over the ok runs at each x (and group value ``g``), with its 95 % interval."""
    mx, lo, hi, mean = [], [], [], []
    for x, xt in zip(xpos, xs_text):
        vals = [
            float(r[key]) for r in rows
            if r["status"] == "ok" and r.get(key) is not None
            and (xp is None or r[xp.name] == xt) and (gp is None or r[gp.name] == g)
        ]
        if vals:
            m, h = _ci(vals)
            mx.append(x), mean.append(m), lo.append(m - h), hi.append(m + h)
    if mx:
        ax.plot(mx, mean, marker="o", linestyle=style, color=colour, label=label)
        ax.fill_between(mx, lo, hi, color=colour, alpha=0.2, linewidth=0)
    return bool(mx)


def summary_plot(path: Path, params: Sequence[Param], rows: Sequence[dict[str, Any]], title: str) -> None:
    """t_conv and messages sent against the first grid parameter, one line per value of the second."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if params:
        xp = params[0]
        xs_text = list(xp.values)
        xlabel = xp.name if xp.name == xp.key else f"{xp.name} ({xp.key})"
    else:
        xp, xs_text, xlabel = None, ["all"], "(no grid)"
    num = _numeric(xs_text)
    xpos = num if num is not None else list(range(len(xs_text)))
    gp = params[1] if len(params) > 1 else None
    pooled = [p.name for p in params[2:]]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    panels = ((axes[0], "t_conv", "t_conv [s] (converged runs)"), (axes[1], "sent", "messages sent (solid), delivered (dashed)"))
    for ax, key, ylabel in panels:
        drawn = False
        for i, g in enumerate(gp.values if gp else [None]):
            colour = f"C{i % 10}"
            if key == "sent":
                _band(ax, rows, xp, xs_text, xpos, gp, g, "delivered", colour, "--", None)
            drawn |= _band(ax, rows, xp, xs_text, xpos, gp, g, key, colour, "-", f"{gp.name}={g}" if gp else "mean")
        if not drawn:
            ax.text(0.5, 0.5, "no run converged" if key == "t_conv" else "no successful run", transform=ax.transAxes, ha="center", color="0.4")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        if num is None:
            ax.set_xticks(xpos, xs_text)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", title="mean, 95 % CI")
    sub = f"; pooled over {', '.join(pooled)}" if pooled else ""
    fig.suptitle(f"{title}{sub}", fontsize="medium")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the command ------------------------------------------------------------------------------


def _seeds(args: argparse.Namespace, scenario_seed: int) -> list[int]:
    if args.seed_list is not None:
        return args.seed_list
    if args.seeds is not None:
        return list(range(args.seeds))
    return [scenario_seed]


def _raise_interrupt(signum, frame):  # noqa: ARG001
    raise _Interrupted()


def cmd_sweep(args: argparse.Namespace) -> int:
    file = str(args.scenario)
    params = parse_grid(args.grid, file)
    base = validate(args.scenario, args.overrides, [], None)  # the file and the --set items alone first
    seeds = _seeds(args, base.seed)
    sc = validate(args.scenario, args.overrides, params, seeds[0])
    workers = args.jobs or default_workers(args.engine)

    sha = hashlib.sha256(args.scenario.read_bytes()).hexdigest()
    out: Path = args.out
    manifest = _manifest(args, sha, params, seeds)
    why = check_manifest(out / MANIFEST, manifest, args.force)
    if why:
        print(f"hanes: error: {out / MANIFEST}: {why}", file=sys.stderr)
        return EXIT_USAGE
    (out / "runs").mkdir(parents=True, exist_ok=True)
    _write_json(out / MANIFEST, manifest)

    tasks = []
    for point in itertools.product(*(p.values for p in params)):
        for seed in seeds:
            ov = list(args.overrides) + [f"{p.key}={v}" for p, v in zip(params, point)] + [f"seed={seed}"]
            name = run_name(params, point, seed)
            tasks.append(Task(name, point, seed, ov, out / "runs" / name, _fingerprint(sha, ov, args.engine)))
    todo = []
    for t in tasks:
        if is_done(t):
            t.status = "ok"
        else:
            todo.append(t)
    n_points = math.prod(len(p.values) for p in params)
    print(
        f"sweep: {len(tasks)} run{'s' * (len(tasks) != 1)} ({n_points} grid point{'s' * (n_points != 1)} x {len(seeds)} seed{'s' * (len(seeds) != 1)}): "
        f"{len(tasks) - len(todo)} done, {len(todo)} to run; engine {args.engine}, {workers} worker{'s' * (workers != 1)}",
        file=sys.stderr,
        flush=True,
    )

    if args.engine == "run":
        watchdog = (args.timeout if args.timeout is not None else 60.0 + sc.steps * sc.N / 500.0) + 60.0
        engine: Any = RunEngine(args.scenario, workers, args.agents_per_process, args.timeout, watchdog)
    else:
        engine = SimulateEngine(args.scenario, workers)
    bar = Progress(len(tasks), len(tasks) - len(todo), len(todo))

    def done(task: Task, res: dict[str, Any]) -> None:
        task.status = res["status"]
        info = {
            "name": task.name,
            "params": {p.name: v for p, v in zip(params, task.point)},
            "seed": task.seed,
            "engine": args.engine,
            "overrides": task.overrides,
            "fingerprint": task.fingerprint,
            **res,
        }
        if task.dir.exists():
            _write_json(task.dir / RUN_INFO, info)
        if task.status == "failed":
            last = next((ln for ln in reversed(res.get("stderr_tail") or []) if ln.strip()), res.get("note") or "")
            print(("\n" if bar.tty else "") + f"sweep: run {task.name} failed (exit {res.get('returncode')}): {last}", file=sys.stderr, flush=True)
        if task.status != "incomplete":
            bar.step(task.status)

    for t in todo:  # a fresh directory for every run that is (re-)run
        shutil.rmtree(t.dir, ignore_errors=True)
        t.dir.mkdir(parents=True)

    interrupted = False
    old_term = signal.getsignal(signal.SIGTERM)
    on_main = threading.current_thread() is threading.main_thread()
    if on_main:
        signal.signal(signal.SIGTERM, _raise_interrupt)
        old_int = signal.signal(signal.SIGINT, _raise_interrupt)
    try:
        if todo:
            engine.execute(todo, done)
    except _Interrupted:
        interrupted = True
    finally:
        if on_main:  # no second signal while the children are being stopped and results written
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        bar.close()
        rows = [result_row(params, t) for t in tasks]
        write_csv(out / "results.csv", params, rows)
        wrote = [str(out / "results.csv")]
        if not interrupted:
            summary_plot(out / "summary.png", params, rows, f"{sc.name}: {len(tasks)} runs, engine {args.engine}")
            wrote.append(str(out / "summary.png"))
            print(summary_table(params, rows))
    finally:
        if on_main:
            signal.signal(signal.SIGTERM, old_term)
            signal.signal(signal.SIGINT, old_int)
    counts = {s: sum(t.status == s for t in tasks) for s in ("ok", "failed", "incomplete")}
    print(
        f"sweep: {counts['ok']} ok, {counts['failed']} failed, {counts['incomplete']} incomplete "
        f"(ran {bar.ran} in {time.monotonic() - bar.t0:.1f} s); wrote {', '.join(wrote)}",
        file=sys.stderr,
    )
    if interrupted:
        print("sweep: interrupted; re-run the same command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_FAILED if counts["failed"] or counts["incomplete"] else 0


def default_workers(engine: str) -> int:
    """``run``: half the cores (each run is a launcher plus one process per agent); ``simulate``: all cores."""
    cpus = os.cpu_count() or 1
    return max(1, cpus // 2) if engine == "run" else cpus


# -- argparse ---------------------------------------------------------------------------------


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got '{text}'") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct integers >= 0, got '{text}'")
    return seeds


def _positive(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got '{text}'") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {k}")
    return k


DESCRIPTION = """\
Run one scenario over a grid of parameter values x seeds (a fault-injection campaign).

Every combination of the --grid values and every seed is one run, written to
DIR/runs/<name>/ (metrics.json, trajectory.npz; engine run: also logs/, stdout.txt,
stderr.txt), where <name> is e.g. loss=0.1,delay=5,seed=3.  All grid points are
validated before anything runs: a bad name or value is a one-line error (exit 2).

--grid NAME=V1,V2,...  NAME is an alias or any key --set accepts (dotted path); the
values are parsed like --set values (TOML, else a plain string; commas inside [...] or
quotes do not split).  Aliases:
%(aliases)s
Grid values are applied after the --set items, the seed last.

Outputs: DIR/sweep.json (the manifest: scenario, its sha256, --set items, grid,
seeds, engine), DIR/results.csv (one row per run: the grid parameters, seed, status
ok/failed/incomplete, t_conv, e_final, jumps, sent, dropped, delivered, broadcasts,
wall_s, run), DIR/summary.png (mean t_conv and messages sent with 95 %% t-intervals
against the first grid parameter, one line per value of the second; further
parameters pooled) and a summary table on stdout.

Resume: the same command again skips every run whose metrics.json is complete and
was made with the same parameters; failed, incomplete and missing runs are run again.
A different sweep in DIR is refused (exit 2) unless --force.

A failed run (non-zero exit) is recorded as failed (its stderr in its run directory) and
the sweep goes on.  Ctrl-C or SIGTERM stops every child, writes results.csv and exits 130.
Exit status: 0 if every run is ok, 1 otherwise.
"""

EPILOG = """\
example:
  hanes sweep scenarios/leader_follower.toml --grid loss=0,0.1,0.3 --grid delay=0,5,20 \\
      --seeds 10 -j 2 --set t_final=10 --out runs/lf-sweep
  hanes sweep scenarios/leader_follower.toml --grid trigger=periodic,static,dynamic \\
      --grid faults.default.loss=0,0.2 --seed-list 3,7 --engine simulate --out runs/trig
"""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``hanes sweep`` on the ``hanes`` subparsers."""
    aliases = "\n".join(f"  {k:<8} -> {v}" for k, v in ALIASES.items())
    p = subparsers.add_parser(
        "sweep",
        help="run a scenario over a grid of overrides x seeds (fault-injection campaign); results.csv, summary.png",
        description=DESCRIPTION % {"aliases": aliases},
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", type=Path, help="scenario file (TOML), e.g. scenarios/leader_follower.toml")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...", help="a grid parameter and its values (repeatable; the first is the plots' x axis, the second their lines)")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=_positive, default=None, metavar="K", help="run seeds 0..K-1 at every grid point (default: the scenario's own seed)")
    seeds.add_argument("--seed-list", type=_seed_list, default=None, metavar="S,S,...", help="run exactly these seeds, e.g. 3,7")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="override a scenario field in every run, like `hanes run --set` (repeatable)")
    p.add_argument("--engine", choices=("run", "simulate"), default="run", help="run (default): `hanes run` lockstep, one process per agent, as a subprocess per run; simulate: the in-process reference simulator in a worker pool (much faster, same results)")
    p.add_argument("-j", "--jobs", type=_positive, default=None, metavar="WORKERS", help="runs at a time (default: half the CPU cores for run, since each run is several processes; all cores for simulate)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="sweep directory (created if missing)")
    p.add_argument("--force", action="store_true", help="replace a different sweep's manifest in DIR (runs with unchanged parameters are still reused)")
    p.add_argument("--agents-per-process", type=_positive, default=1, metavar="K", help="engine run: host K agents per process (default 1)")
    p.add_argument("--timeout", type=float, default=None, metavar="S", help="engine run: each run's `hanes run --timeout` (default: hanes run's)")
    p.set_defaults(func=cmd_sweep)
    return p
