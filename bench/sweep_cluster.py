"""What a Dask cluster costs a campaign: ``hanes sweep --cluster local:2`` against the local pool ``-j 2``.

The same campaign (``--runs`` runs of ``--engine simulate``, leader_follower at ``--t-final``,
long enough for runs of >= 0.5 s) is run both ways, in turn, ``--repeat`` times.  Each
campaign's wall time over its runs gives a time per run; the cluster's overhead per run is
how much longer that is on the cluster than on the local pool (its start-up included: the
LocalCluster's scheduler and two worker processes, each task's scenario text and returned
files).  Both run every run with one BLAS thread per worker, so the runs themselves cost
the same both ways; the runs' own mean ``wall_s`` is printed, and what each campaign spends
around a run beyond it.

    python bench/sweep_cluster.py [--runs 200] [--t-final 150] [--repeat 3]

Prints one line per campaign, the overhead of each pair and in how many pairs it is within
``--target`` (20 %); exit 0 whatever the figures (it measures, it does not judge).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def campaign(out: Path, runs: int, t_final: float, cluster: bool) -> tuple[float, float]:
    """(wall s of the whole campaign, mean wall_s of its runs)."""
    seeds = max(1, runs // 2)
    cmd = [sys.executable, "-m", "hanes_agents.cli", "sweep", str(ROOT / "scenarios" / "leader_follower.toml")]
    cmd += ["--engine", "simulate", "--grid", "loss=0,0.2", "--seeds", str(seeds), "--set", f"t_final={t_final}"]
    cmd += ["--out", str(out)] + (["--cluster", "local:2"] if cluster else ["-j", "2"])
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.monotonic() - t0
    if p.returncode != 0:
        sys.exit(f"bench: the campaign failed: {p.stderr.strip().splitlines()[-1:]}")
    with open(out / "results.csv", newline="") as fh:
        per_run = [float(r["wall_s"]) for r in csv.DictReader(fh)]
    return wall, statistics.mean(per_run)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--t-final", type=float, default=150.0, help="simulated s per run (150: runs of 0.5-0.7 s here)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--target", type=float, default=0.20, help="overhead per run the cluster may add (0.20: 20 %%)")
    args = ap.parse_args()
    ratios, shortest = [], float("inf")
    with tempfile.TemporaryDirectory(prefix="hanes-bench-cluster-") as tmp:
        for k in range(args.repeat):
            got = {}
            for cluster in (False, True):
                name = "cluster local:2" if cluster else "local pool -j 2"
                wall, run_s = campaign(Path(tmp) / f"{k}-{cluster}", args.runs, args.t_final, cluster)
                got[cluster] = wall
                shortest = min(shortest, run_s)
                per = wall / args.runs * 2  # two workers
                overhead = per - run_s  # what the campaign spends per run beyond the run itself
                print(
                    f"{name:16s} {args.runs} runs in {wall:6.1f} s: {per:.3f} s per run per worker, the runs' own "
                    f"mean wall_s {run_s:.3f} s, so {overhead:.3f} s ({100 * overhead / run_s:.1f} %) around each run",
                    flush=True,
                )
            ratios.append(got[True] / got[False])
            print(
                f"ratio cluster / local, campaign wall: {ratios[-1]:.3f}: overhead per run {100 * (ratios[-1] - 1):+.1f} %"
            )
    within = sum(r - 1 <= args.target for r in ratios)
    print(
        f"overhead per run over {args.repeat} pairs: {', '.join(f'{100 * (r - 1):+.1f} %' for r in ratios)} "
        f"(median {100 * (statistics.median(ratios) - 1):+.1f} %); within {100 * args.target:g} % in {within} of "
        f"{args.repeat}; the shortest campaign's mean run took {shortest:.3f} s"
        + ("" if shortest >= 0.5 else " (under 0.5 s: raise --t-final for the target's runs)")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
