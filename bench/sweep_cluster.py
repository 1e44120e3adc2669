"""What a Dask cluster costs a campaign: ``hanes sweep --cluster local:2`` against the local pool ``-j 2``.

The same campaign (``--runs`` runs of ``--engine simulate``, leader_follower at ``--t-final``,
long enough for runs of >= 0.5 s) is run both ways, in turn, ``--repeat`` times; each
campaign's wall time over its runs gives a time per run, and the ratio cluster / local is the
overhead the cluster adds per run (its start-up included: the LocalCluster's two worker
processes, and each task's scenario text and returned files).  The mean run time (the runs'
own ``wall_s``) is printed too, and what each campaign spends around a run beyond it: the
runs need not take the same time both ways (Dask's workers run with one BLAS thread each,
the local pool's inherit the machine's default).

    python bench/sweep_cluster.py [--runs 200] [--t-final 60] [--repeat 2]

Prints one line per campaign and the ratios; exit 0 whatever the figures (it measures, it
does not judge).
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
    ap.add_argument("--t-final", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    ratios = []
    with tempfile.TemporaryDirectory(prefix="hanes-bench-cluster-") as tmp:
        for k in range(args.repeat):
            got = {}
            for cluster in (False, True):
                name = "cluster local:2" if cluster else "local pool -j 2"
                wall, run_s = campaign(Path(tmp) / f"{k}-{cluster}", args.runs, args.t_final, cluster)
                got[cluster] = wall
                per = wall / args.runs * 2  # two workers
                overhead = per - run_s  # what the campaign spends per run beyond the run itself
                print(
                    f"{name:16s} {args.runs} runs in {wall:6.1f} s: {per:.3f} s per run per worker, the runs' own "
                    f"mean wall_s {run_s:.3f} s, so {overhead:.3f} s ({100 * overhead / run_s:.1f} %) around each run",
                    flush=True,
                )
            ratios.append(got[True] / got[False])
            print(f"ratio cluster / local, campaign wall: {ratios[-1]:.3f}")
    print(f"ratios over {args.repeat} pairs: {', '.join(f'{r:.3f}' for r in ratios)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
