"""Distributed runtime throughput and timing, measured with real agent processes.

    python bench/runtime.py            # the full table (a few minutes on 2 cores)
    python bench/runtime.py --quick    # shorter runs

Prints lockstep steps per second for N = 4 (the leader-follower scenario, one process
per agent, and two processes of two agents), N = 16 (random graph, one process per agent) and N = 64 (random graph,
4 processes x 16 agents), where each loop's time goes (publishing, waiting at the
barrier, the rest: control step, decoding, fault decisions), and for real time at
100 Hz with N = 16 processes the deadline-miss rate and p50/p99 lateness.  Beside each
lockstep case without delays: the minimal Zenoh program (bench/reference_zenoh.py --plain) at the
same graph, grouping and steps, run right after, and the ratio; and for N = 4, dora-rs
(bench/reference_dora.py) and pyzmq PUB/SUB (bench/reference_zmq.py) if they are installed
(pip install '.[bench]').

Steps per second = steps / loop time of the slowest agent (start-up, the distributed
Nash phase and result collection excluded; they are printed separately, and the whole
run's wall time beside the reference's).  The README's main command is also timed whole,
beside its step loop, with and without the start-up helpers (HANES_PRESTART), and
bench/simulate.py prints `hanes simulate` against a plain numpy loop.  ``--only PART``
runs a part alone.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reference_dora import lockstep as dora_lockstep  # noqa: E402  (bench/, this script's directory)
from reference_zenoh import lockstep  # noqa: E402
from reference_zmq import lockstep as zmq_lockstep  # noqa: E402

from hanes_agents.scenario import random_graph_scenario  # noqa: E402

PARTS = ("lockstep", "references", "main", "simulate", "realtime")


def run(scenario: Path, out: Path, *extra: str) -> dict:
    # --no-record: this measures the runtime alone (bench/recorder.py measures the recorder)
    cmd = [
        sys.executable,
        "-m",
        "hanes_agents.cli",
        "run",
        str(scenario),
        "--out",
        str(out),
        "--quiet",
        "--no-record",
        *extra,
    ]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"run failed: {' '.join(cmd)}\n{p.stderr}")
    return {**json.loads((out / "metrics.json").read_text()), "bench_wall_s": wall}


def profile(m: dict) -> str:
    prof = [a["profile"] for a in m["agents"].values() if a.get("profile")]
    steps = m["steps"]
    us = lambda key: np.mean([p[key] for p in prof]) / steps * 1e6  # noqa: E731
    return f"{us('compute_s'):8.0f} {us('publish_s'):8.0f} {us('wait_s'):8.0f} {us('cpu_s'):8.0f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs, one pair per case")
    ap.add_argument(
        "--repeat", type=int, default=None, help="pairs (HANES, reference) per case (default 3; 1 with --quick)"
    )
    ap.add_argument(
        "--only",
        action="append",
        choices=PARTS,
        help="run only this part (repeatable): lockstep cases and their zenoh reference, the dora-rs and "
        "pyzmq references, the README's main command, hanes simulate against a plain loop (bench/simulate.py), "
        "real time",
    )
    args = ap.parse_args()
    parts = set(args.only or PARTS)
    if args.repeat is None:
        args.repeat = 1 if args.quick else 3
    tmp = Path(tempfile.mkdtemp(prefix="hanes-bench-"))
    t16, t64, trt = (3.0, 2.0, 3.0) if args.quick else (10.0, 5.0, 10.0)
    (tmp / "r16.toml").write_text(random_graph_scenario(16, seed=3, t_final=t16))
    (tmp / "r64.toml").write_text(random_graph_scenario(64, seed=3, t_final=t64))
    (tmp / "rt16.toml").write_text(random_graph_scenario(16, seed=3, t_final=trt))
    d1 = ["--set", "faults.default.delay=1"]
    lf = ROOT / "scenarios/leader_follower.toml"
    cases = [  # (name, scenario, options, agents per process for the reference or None)
        ("N=4 leader-follower", lf, [], 1),
        ("N=4 leader-follower, d=1", lf, d1, None),
        ("N=4 leader-follower, 2x2 hosted", lf, ["--agents-per-process", "2"], 2),
        ("N=16 random", tmp / "r16.toml", [], 1),
        ("N=16 random, d=1", tmp / "r16.toml", d1, None),
        ("N=64 random, 4x16 hosted", tmp / "r64.toml", ["--agents-per-process", "16"], 16),
        ("N=64 4x16 hosted, d=1", tmp / "r64.toml", ["--agents-per-process", "16", *d1], None),
    ]
    if "lockstep" in parts:
        print("lockstep (per agent and step, mean over agents, microseconds of wall time: compute / publish / wait at")
        print("the barrier; cpu = CPU time of the agent's whole process, Zenoh threads included)")
        print("d=1: every link delayed by one step, so an agent needs its neighbours' previous step only")
        print("ref: bench/reference_zenoh.py --plain (the least a Python program on Zenoh does per step: plain floats,")
        print("no numpy, FIFO recv), run right after,")
        print("same graph, grouping and steps; ratio = HANES / ref, the median of --repeat interleaved pairs;")
        print("wall: the whole `hanes run` (start-up, Nash phase, results) / the reference's whole run")
        print(
            f"{'case':30s} {'procs':>5s} {'steps':>6s} {'loop s':>7s} {'steps/s':>8s} {'ref':>7s} {'ratio':>6s} {'nash s':>7s} {'compute':>8s} {'publish':>8s} {'wait':>8s} {'cpu':>8s} {'wall s':>12s}"
        )
        for name, path, extra, per in cases:
            # HANES and the reference in interleaved pairs: this shared VM's speed drifts by 2x
            # within minutes, so only a pair's ratio means much; the row shows the median pair
            pairs = []
            for r in range(args.repeat if per is not None else 1):
                m = run(path, tmp / f"{''.join(ch for ch in name if ch.isalnum())}{r}", *extra)
                t0 = time.perf_counter()
                ref = lockstep(path, m["steps"], per, plain=True) if per is not None else None
                ref_wall = time.perf_counter() - t0
                pairs.append((m["steps_per_s"] / ref if ref else 0.0, m, ref, ref_wall))
            _, m, ref, ref_wall = sorted(pairs, key=lambda p: p[0])[len(pairs) // 2]
            refs = f"{ref:7.0f} {m['steps_per_s'] / ref:6.2f}" if ref else f"{'-':>7s} {'-':>6s}"
            walls = f"{m['bench_wall_s']:5.1f} / {ref_wall:4.1f}" if ref else f"{m['bench_wall_s']:5.1f} /    -"
            print(
                f"{name:30s} {m['processes']:5d} {m['steps']:6d} {m['loop_s']:7.2f} {m['steps_per_s']:8.0f} {refs} {m['nash']['solve_s']:7.2f} {profile(m)} {walls:>12s}"
            )
    if "references" in parts:
        if shutil.which("dora"):  # the bench-only extra: pip install '.[bench]'
            got = []
            for r in range(args.repeat):
                m = run(lf, tmp / f"dora-pair{r}")
                got.append((m["steps_per_s"] / (rate := dora_lockstep(lf, m["steps"])), m["steps_per_s"], rate))
            ratio, hanes_rate, rate = sorted(got)[len(got) // 2]
            print(
                f"N=4 leader-follower against dora-rs 1.1 (a Python node per agent, bench/reference_dora.py), "
                f"{args.repeat} interleaved pairs, the median: HANES {hanes_rate:.0f}, dora-rs {rate:.0f} steps/s, "
                f"ratio {ratio:.2f} (all: {', '.join(f'{g[0]:.2f}' for g in got)})"
            )
        else:
            print("dora-rs is not installed (pip install '.[bench]'): no dora-rs row")
        try:
            import zmq  # noqa: F401  (the bench-only extra)
        except ImportError:
            print("pyzmq is not installed (pip install '.[bench]'): no pyzmq row")
        else:
            got = []
            for r in range(args.repeat):
                m = run(lf, tmp / f"zmq-pair{r}")
                got.append((m["steps_per_s"] / (rate := zmq_lockstep(lf, m["steps"], 1)), m["steps_per_s"], rate))
            ratio, hanes_rate, rate = sorted(got)[len(got) // 2]
            print(
                f"N=4 leader-follower against pyzmq PUB/SUB (brokerless, bench/reference_zmq.py), "
                f"{args.repeat} interleaved pairs, the median: HANES {hanes_rate:.0f}, pyzmq {rate:.0f} steps/s, "
                f"ratio {ratio:.2f} (all: {', '.join(f'{g[0]:.2f}' for g in got)})"
            )
    if "main" in parts:
        # the README's main command (recorded, as a user runs it): its wall time beside its step loop,
        # with the start-up helpers (runtime/prestart.py) and without them, in interleaved pairs
        print("README main command (hanes run scenarios/leader_follower.toml, recorded); milestones in s after start:")
        print("run = the launcher's own work done (imports, validation, solve), spawned = the agent processes")
        print("started, recorder = the recorder subscribed, loop = the last agent's loop started / ended, written")
        for r in range(args.repeat):
            for prestart in ("1", "0"):
                out = tmp / f"main{r}-{prestart}"
                t0 = time.perf_counter()
                p = subprocess.run(
                    [sys.executable, "-m", "hanes_agents.cli", "run", str(lf), "--out", str(out), "--quiet"],
                    capture_output=True,
                    text=True,
                    cwd=ROOT,
                    env={**os.environ, "HANES_PRESTART": prestart},
                )
                wall = time.perf_counter() - t0
                if p.returncode != 0:
                    raise SystemExit(f"the main command failed:\n{p.stderr}")
                m = json.loads((out / "metrics.json").read_text())
                up, loop = m["startup"], m["loop_s"]
                print(
                    f"  {'prestarted' if prestart == '1' else 'exec only ':10s} {wall:5.1f} s in all, step loop {loop:5.1f} s, "
                    f"{wall - loop:4.1f} s around it (target 3 s): run {up['run_s']:.2f}, spawned {up['spawned_s']:.2f}, "
                    f"recorder {up['recorder_up_s']:.2f}, loop {up['loop_start_s']:.2f} / {up['loop_end_s']:.2f}, "
                    f"written {up['written_s']:.2f}"
                )
    print()
    if "simulate" in parts:  # the issue's simulate row: bench/simulate.py, as it prints it
        print()
        sim = subprocess.run(
            [sys.executable, str(ROOT / "bench/simulate.py"), "--repeat", str(args.repeat)], text=True, cwd=ROOT
        )
        if sim.returncode != 0:
            raise SystemExit("bench/simulate.py failed")
        print()
    if "realtime" in parts:
        # the CPU the agent processes need (cores, from each process's CPU time over its ticks) says
        # whether a configuration can keep its deadlines on this machine at all
        print(f"this machine: {os.cpu_count()} cores")
        for label, extra, per in (
            ("16 processes, normal priority", [], 1),
            ("16 processes, --rt-priority 10 (SCHED_FIFO)", ["--rt-priority", "10"], 1),
            ("4 processes x 4 agents, normal priority", ["--agents-per-process", "4"], 4),
            ("4 processes x 4 agents, --rt-priority 10", ["--agents-per-process", "4", "--rt-priority", "10"], 4),
        ):
            m = run(tmp / "rt16.toml", tmp / f"rt16-{len(extra)}-{per}", "--mode", "realtime", *extra)
            rt = m["realtime"]
            timing = [a["timing"] for a in m["agents"].values()]
            cores = sum(t["cpu_s"] / t["ticks_s"] for t in timing) / per  # each process's agents share one timing
            tick_us = np.mean([t["cpu_s"] for t in timing]) / m["steps"] * 1e6
            print(f"real time at {1 / rt['period_s']:.0f} Hz, N = 16, {label}, {m['steps']} ticks:")
            print(
                f"  deadline misses {100 * rt['miss_rate']:.2f} %   lateness p50 {1e3 * rt['lateness_p50_s']:.2f} ms   "
                f"p99 {1e3 * rt['lateness_p99_s']:.2f} ms   max {1e3 * rt['lateness_max_s']:.2f} ms   "
                f"CPU per process and tick {tick_us:.0f} us, {cores:.2f} cores in all"
            )
    print(f"(outputs in {tmp})")


if __name__ == "__main__":
    main()
