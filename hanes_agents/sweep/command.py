"""``hanes sweep``: a fault-injection campaign — one scenario over a grid of overrides x seeds.

Every grid point and seed is one run, written to ``DIR/runs/<name>/`` by ``hanes run``
(engine ``run``: a subprocess per run, lockstep, ``--no-record``) or by the in-process
reference simulator (engine ``simulate``: ``experiment.run_reference`` in a worker
process).  The sweep validates every grid point before it starts, skips the runs a
previous invocation finished (resume), records failures and carries on, and ends with a
tidy ``DIR/results.csv`` (one row per run), ``DIR/summary.png`` and a summary table.

This module is the command (orchestration and argparse); the parts live beside it:
:mod:`.sweep_grid` (``--grid`` parsing, aliases, validation, run names),
:mod:`.sweep_resume` (the manifest, which runs are done), :mod:`.sweep_runs` (the
engines, stopping children, progress) and :mod:`.sweep_results` (results.csv, the
summary table and plot).

Only the standard library is imported at module level, here and in those modules:
``hanes_agents.cli`` imports this module to register the subcommand.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import math
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

from hanes_agents.sweep.grid import Task, parse_grid, run_name, validate
from hanes_agents.sweep.results import (
    result_row,
    summary_plot,
    summary_table,
    write_csv,
)
from hanes_agents.sweep.resume import (
    MANIFEST,
    RUN_INFO,
    check_manifest,
    is_done,
    make_manifest,
    run_fingerprint,
    write_json,
)
from hanes_agents.sweep.runs import (
    Interrupted,
    Progress,
    RunEngine,
    SimulateEngine,
    default_workers,
)

EXIT_USAGE = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130
WORKERS_PER_CORE = 4  # -j beyond this many per core is capped (each worker is a process or several)


# -- the command ------------------------------------------------------------------------------


def _seeds(args: argparse.Namespace, scenario_seed: int) -> list[int]:
    if args.seed_list is not None:
        return args.seed_list
    if args.seeds is not None:
        return list(range(args.seeds))
    return [scenario_seed]


def _raise_interrupt(_signum: int, _frame: FrameType | None) -> NoReturn:  # a signal handler's signature
    raise Interrupted()


def cmd_sweep(args: argparse.Namespace) -> int:
    file = str(args.scenario)
    params = parse_grid(args.grid, file)
    base = validate(args.scenario, args.overrides, [], None)  # the file and the --set items alone first
    seeds = _seeds(args, base.seed)
    sc = validate(args.scenario, args.overrides, params, seeds[0])
    workers = args.jobs or default_workers(args.engine)
    cluster = None
    if args.cluster_certs is not None and args.cluster is None:
        print("hanes: error: --cluster-certs applies to --cluster tls://HOST:PORT", file=sys.stderr)
        return EXIT_USAGE
    if args.keep != "all" and args.cluster is None:
        print("hanes: error: --keep applies to --cluster (a local sweep writes its runs in place)", file=sys.stderr)
        return EXIT_USAGE
    if args.cluster is not None:
        from hanes_agents.sweep.cluster import ClusterSpec, is_loopback, parse_cluster

        try:
            cluster = parse_cluster(args.cluster, args.cluster_certs)
        except ValueError as exc:
            print(f"hanes: error: --cluster {exc}", file=sys.stderr)
            return EXIT_USAGE
        if cluster.address is None:
            cluster = ClusterSpec(None, cluster.workers or workers)
            workers = cluster.workers or workers
        elif cluster.address.startswith("tcp://") and not is_loopback(cluster.address):
            print(
                f"sweep: warning: {cluster.address} is a plain-TCP scheduler off this machine: "
                "anyone on that network can submit code to its workers; use tls:// (deploy/README.md)",
                file=sys.stderr,
            )

    sha = hashlib.sha256(args.scenario.read_bytes()).hexdigest()
    out: Path = args.out
    manifest = make_manifest(args, sha, params, seeds)
    why = check_manifest(out / MANIFEST, manifest, args.force)
    if why:
        print(f"hanes: error: {out / MANIFEST}: {why}", file=sys.stderr)
        return EXIT_USAGE
    (out / "runs").mkdir(parents=True, exist_ok=True)
    write_json(out / MANIFEST, manifest)

    tasks = []
    for point in itertools.product(*(p.values for p in params)):
        for seed in seeds:
            ov = list(args.overrides) + [f"{p.key}={v}" for p, v in zip(params, point, strict=True)] + [f"seed={seed}"]
            name = run_name(params, point, seed)
            tasks.append(Task(name, point, seed, ov, out / "runs" / name, run_fingerprint(sha, ov, args.engine)))
    todo = []
    for t in tasks:
        if is_done(t):
            t.status = "ok"
        else:
            todo.append(t)
    n_points = math.prod(len(p.values) for p in params)
    # more workers than runs to do, or than a few per core, only cost processes and memory
    cap = max(1, min(len(todo), WORKERS_PER_CORE * (os.cpu_count() or 1)))
    capped = ""
    if workers > cap:
        why = "the runs to do" if cap == len(todo) else f"{WORKERS_PER_CORE} per CPU core"
        capped, workers = f" (-j {workers} capped at {cap}: {why})", cap
    print(
        f"sweep: {len(tasks)} run{'s' * (len(tasks) != 1)} ({n_points} grid point{'s' * (n_points != 1)} x {len(seeds)} seed{'s' * (len(seeds) != 1)}): "
        f"{len(tasks) - len(todo)} done, {len(todo)} to run; engine {args.engine}, "
        + (
            f"cluster {cluster.label}"
            if cluster is not None and cluster.address is not None
            else f"{workers} worker{'s' * (workers != 1)}{capped}"
            + (" (a local Dask cluster)" if cluster is not None else "")
        ),
        file=sys.stderr,
        flush=True,
    )

    watchdog = (args.timeout if args.timeout is not None else 60.0 + sc.steps * sc.N / 500.0) + 60.0
    if cluster is not None:
        from hanes_agents.sweep.cluster import ClusterEngine

        options = {
            "agents_per_process": args.agents_per_process,
            "timeout": args.timeout,
            "watchdog": watchdog,
            "allow_unstable": args.allow_unstable,
        }
        engine: Any = ClusterEngine(cluster, args.engine, args.scenario, args.keep, options, str(args.scenario))
        try:
            engine.connect()
        except ConnectionError as exc:
            print(f"hanes: error: --cluster {cluster.label}: {exc}", file=sys.stderr)
            return EXIT_USAGE
    elif args.engine == "run":
        engine = RunEngine(args.scenario, workers, args.agents_per_process, args.timeout, watchdog, args.allow_unstable)
    else:
        engine = SimulateEngine(args.scenario, workers, args.allow_unstable)
    bar = Progress(len(tasks), len(tasks) - len(todo), len(todo))
    if cluster is not None:
        bar.extra = engine.status  # running tasks and runs per worker

    def done(task: Task, res: dict[str, Any]) -> None:
        task.status = res["status"]
        info = {
            "name": task.name,
            "params": {p.name: v for p, v in zip(params, task.point, strict=True)},
            "seed": task.seed,
            "engine": args.engine,
            "overrides": task.overrides,
            "fingerprint": task.fingerprint,
            **res,
        }
        if task.dir.exists():
            write_json(task.dir / RUN_INFO, info)
        if task.status == "failed":
            last = next((ln for ln in reversed(res.get("stderr_tail") or []) if ln.strip()), res.get("note") or "")
            print(
                ("\n" if bar.tty else "") + f"sweep: run {task.name} failed (exit {res.get('returncode')}): {last}",
                file=sys.stderr,
                flush=True,
            )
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
    task_error = None
    try:
        if todo:
            engine.execute(todo, done)
    except Interrupted:
        interrupted = True
    except Exception as exc:
        from hanes_agents.sweep.cluster import TaskError  # the standard library only: cheap

        if not isinstance(exc, TaskError):
            raise
        task_error = exc  # a task that could not run at all (HANES missing on a worker): said once
    finally:
        if on_main:  # no second signal while the children are being stopped and results written
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if cluster is not None:
            engine.close()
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
    if task_error is not None:
        print(f"hanes: error: --cluster {cluster.label if cluster else ''}: {task_error}", file=sys.stderr)
        return EXIT_USAGE
    if interrupted:
        print("sweep: interrupted; re-run the same command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_FAILED if counts["failed"] or counts["incomplete"] else 0


# -- argparse ---------------------------------------------------------------------------------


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

--cluster local[:N] | tcp://HOST:PORT | tls://HOST:PORT runs every run as a task of a
Dask distributed scheduler instead (pip install -e '.[cluster]'; workers: `dask worker
ADDRESS --nthreads 1` on machines with HANES): each run's files come back to this machine
and land in DIR/runs/<name>/ as it finishes (--keep metrics: metrics.json only); a worker
lost mid-run has its task run again elsewhere, and resume works the same (docs/sweeps.md).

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
  hanes sweep scenarios/leader_follower.toml --grid loss=0,0.3 --seeds 50 --engine simulate \\
      --cluster tcp://10.0.0.1:8786 --out runs/lf-campaign
"""
