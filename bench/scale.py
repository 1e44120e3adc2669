"""Lockstep at scale over four "machines": N = 64, 256 and 1024 agents in network namespaces.

    sudo python bench/scale.py [--sizes 64,256,1024] [--t-final 1.0]

Topology (made here, deleted afterwards, as tests/test_runtime_netns.py does it)::

    ns h1 .. h4: hanes host, N/4 agents each ──veth── ns r: hanes router
    ns c: hanes run --spawn none (the collector) ──veth──┘

Every message between the hosts goes through the router over two veth links.  For each N
(``random_graph_scenario(N, seed=3)``, the distributed ``coupled`` Nash phase) the run is
compared with ``hanes simulate`` bit for bit, and the script prints steps per second, the
per-step critical path (the slowest process's loop time over the steps), where a step's
time goes in the hosts (compute / publish / wait at the barrier, the mean over the hosts)
and the start-up phases (the hello once every process is in it, how far apart the processes
began it, Nash), and how each grows with N against the smallest N.
Needs root (``ip netns``); nothing is left behind.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the namespace lab of the netns tests

from netns_helpers import Lab, NetnsError, unavailable, wait_alive  # noqa: E402

from hanes_agents.scenario import random_graph_scenario  # noqa: E402

PORT = 7447
HOSTS = 4


def one(lab: Lab, tmp: Path, N: int, t_final: float) -> dict:
    """One lockstep run of N agents over the lab, and its comparison with hanes simulate."""
    scen = tmp / f"random{N}.toml"
    scen.write_text(random_graph_scenario(N, seed=3, t_final=t_final))
    sim = tmp / f"sim{N}"
    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "hanes_agents.cli", "simulate", str(scen), "--out", str(sim)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    sim_s = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"simulate failed: {p.stderr}")
    run = f"scale-{lab.tag}-{N}-{secrets.token_hex(2)}"
    C = lab.ns("c")
    ep_c = f"tcp/{lab.hub_addr(C)}:{PORT}"
    out = tmp / f"run{N}"
    cmd = ["run", str(scen), "--connect", ep_c, "--run", run, "--spawn", "none", "--out", str(out)]
    launcher = lab.hanes(f"launcher-{N}", C, *cmd, "--no-record", "--quiet")
    probe = wait_alive(lab, C, ep_c, run, ["launcher"], timeout=60)
    if probe.returncode != 0:
        raise SystemExit(f"the launcher did not come up: {probe.stderr}\n{lab.tails()}")
    ids = [f"a{i}" for i in range(N)]
    per = N // HOSTS
    t0 = time.perf_counter()
    hosts = []
    for h in range(HOSTS):
        ns = lab.ns(f"h{h + 1}")
        group = ",".join(ids[h * per : (h + 1) * per] if h < HOSTS - 1 else ids[h * per :])
        cmd = ["host", str(scen), "--agents", group, "--run", run, "--connect", f"tcp/{lab.hub_addr(ns)}:{PORT}"]
        hosts.append(lab.hanes(f"host-{N}-{h + 1}", ns, *cmd))
    rc = launcher.popen.wait(timeout=1800)
    wall = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"the run of N = {N} failed\n{lab.tails()}")
    for h in hosts:
        h.popen.wait(timeout=60)
    m = json.loads((out / "metrics.json").read_text())
    zr, zs = np.load(out / "trajectory.npz"), np.load(sim / "trajectory.npz")
    same = all(np.array_equal(zr[k], zs[k]) for k in ("x", "u"))
    prof = [a["profile"] for a in m["agents"].values() if a.get("profile")]
    walls = [a["wall"] for a in m["agents"].values()]
    us = lambda key: float(np.mean([p[key] for p in prof])) / m["steps"] * 1e6  # noqa: E731
    return {
        "N": N,
        "steps": m["steps"],
        "complete": m["complete"],
        "bit_for_bit": same,
        "loop_s": m["loop_s"],
        "steps_per_s": m["steps_per_s"],
        "critical_ms": 1e3 * m["loop_s"] / m["steps"],
        "compute_us": us("compute_s"),
        "publish_us": us("publish_s"),
        "wait_us": us("wait_s"),
        # the hello once every process is in it (from the last one's start to the last one's end),
        # and how far apart the processes started it (their own start-up: imports, scenario)
        "hello_s": max(w["hello_start"] + w["hello_s"] for w in walls) - max(w["hello_start"] for w in walls),
        "skew_s": max(w["hello_start"] for w in walls) - min(w["hello_start"] for w in walls),
        "nash_s": max(w["nash_s"] for w in walls),
        "nash_rounds": m["nash"].get("iterations"),
        "wall_s": wall,
        "simulate_s": sim_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,256,1024", help="agent counts, comma-separated (multiples of 4)")
    ap.add_argument("--t-final", type=float, default=1.0, help="simulated seconds per run (dt = 0.01)")
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    if why := unavailable():
        raise SystemExit(f"bench/scale.py: {why}")
    tmp = Path(tempfile.mkdtemp(prefix="hanes-scale-"))
    lab = Lab(tag=f"s{os.getpid() % 100000}", logs=tmp / "logs")
    rows = []
    try:
        try:
            lab.star("r", [f"h{h + 1}" for h in range(HOSTS)] + ["c"])
        except NetnsError as err:
            raise SystemExit(f"bench/scale.py: cannot make the namespaces: {err}") from None
        listen = [a for leaf in lab.links for a in ("--listen", f"tcp/{lab.hub_addr(leaf)}:{PORT}")]
        ready = tmp / "router.ready"
        router = lab.hanes("router", lab.ns("r"), "router", *listen, "--ready-file", str(ready))
        deadline = time.monotonic() + 30
        while not (ready.exists() and ready.read_text().strip()) and time.monotonic() < deadline:
            time.sleep(0.05)
        if router.popen.poll() is not None or not ready.exists():
            raise SystemExit(f"the router did not come up\n{lab.tails()}")
        for N in sizes:
            print(f"N = {N}: {HOSTS} hosts of {N // HOSTS} agents ...", file=sys.stderr, flush=True)
            rows.append(one(lab, tmp, N, args.t_final))
    finally:
        problems = lab.close()
        if problems:
            print(f"cleanup: {problems}", file=sys.stderr)
    base = rows[0]
    print(
        f"lockstep over {HOSTS} network namespaces through one router (random graph, coupled Nash, {base['steps']} steps)"
    )
    print("critical = the slowest host's loop time per step; compute / publish / wait: per step, the mean host;")
    print("growth: against the smallest N")
    print(
        f"{'N':>5s} {'equal':>6s} {'steps/s':>8s} {'critical ms':>11s} {'compute us':>10s} {'publish us':>10s} "
        f"{'wait us':>8s} {'hello s':>8s} {'skew s':>7s} {'nash s':>7s} {'rounds':>6s} {'wall s':>7s} {'growth':>17s}"
    )
    for r in rows:
        growth = f"x{r['critical_ms'] / base['critical_ms']:.1f} for N x{r['N'] / base['N']:.0f}"
        print(
            f"{r['N']:5d} {'yes' if r['bit_for_bit'] else 'NO':>6s} {r['steps_per_s']:8.1f} {r['critical_ms']:11.1f} "
            f"{r['compute_us']:10.0f} {r['publish_us']:10.0f} {r['wait_us']:8.0f} {r['hello_s']:8.2f} {r['skew_s']:7.2f} "
            f"{r['nash_s']:7.1f} {r['nash_rounds']!s:>6s} {r['wall_s']:7.1f} {growth:>17s}"
        )
    if not all(r["bit_for_bit"] and r["complete"] for r in rows):
        raise SystemExit("a run was incomplete or differed from hanes simulate")


if __name__ == "__main__":
    main()
