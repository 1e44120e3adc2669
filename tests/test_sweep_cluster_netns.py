"""``hanes sweep --cluster`` across "machines": a Dask scheduler, two workers and the client,
each in its own network namespace, joined by veth links (made by the test, deleted after)::

      ns w1: dask worker ──10.213.1.2 ─── 10.213.1.1─┐
      ns w2: dask worker ──10.213.2.2 ─── 10.213.2.1─┤ ns s: dask scheduler
      ns c:  hanes sweep ──10.213.3.2 ─── 10.213.3.1─┘

A leaf reaches only the scheduler's address on its own link: the client and the workers
never talk directly, so every task and every run's files travel through the scheduler
(the client gathers through it). Each worker runs in a directory of its own and
``--engine run`` starts ``hanes run`` with its embedded router on the worker's own loopback.
Both engines' ``results.csv`` must equal the same campaign on the local process pool.
"""

from __future__ import annotations

import os
import sys

import pytest
from netns_helpers import star_lab
from runtime_helpers import hanes
from test_sweep_cluster import GRID, SCEN, SETS, numbers, sweep

PORT = 8786
WAIT = r"""
import sys
from distributed import Client
with Client(sys.argv[1], timeout=30) as c:
    c.wait_for_workers(int(sys.argv[2]), timeout=60)
    print(sorted(c.scheduler_info()["workers"]))
"""
RUN_SETS = ["--set", "t_final=3", "--set", "events.0.t=0.5", "--set", "game.solver=decoupled"]


@pytest.fixture
def lab(tmp_path):
    tag = f"d{os.getpid()}"
    with star_lab(tmp_path / "logs", tag, "s", ["w1", "w2", "c"], leak_tag=f"hanes-{tag}-") as lab:
        yield lab


def test_a_campaign_across_namespaces_equals_the_local_sweep(lab, tmp_path):
    S, W1, W2, C = (lab.ns(x) for x in ("s", "w1", "w2", "c"))
    # the isolation is real: a worker has no route to the client or the other worker
    assert lab.run_in(W1, "ip", "route", "get", lab.leaf_addr(C)).returncode != 0
    assert lab.run_in(W1, "ip", "route", "get", lab.leaf_addr(W2)).returncode != 0

    # 0.0.0.0 inside the scheduler's namespace: its loopback and its three veth ends, nothing else
    lab.spawn(
        "scheduler",
        S,
        "-m",
        "distributed.cli.dask_scheduler",
        "--host",
        "0.0.0.0",
        "--port",
        str(PORT),
        "--no-dashboard",
    )
    for w, ns in (("w1", W1), ("w2", W2)):
        home = tmp_path / w  # each worker's own working directory: nothing shared with the client's
        home.mkdir()
        lab.spawn(
            w,
            ns,
            "-m",
            "distributed.cli.dask_worker",
            f"tcp://{lab.hub_addr(ns)}:{PORT}",
            "--host",
            lab.leaf_addr(ns),
            "--nthreads",
            "1",
            "--no-nanny",
            "--no-dashboard",
            "--local-directory",
            str(home),
        )
    scheduler = f"tcp://{lab.hub_addr(C)}:{PORT}"
    ready = lab.run_in(C, sys.executable, "-c", WAIT, scheduler, "2", timeout=120)
    assert ready.returncode == 0, ready.stderr + lab.tails()
    assert lab.leaf_addr(W1) in ready.stdout and lab.leaf_addr(W2) in ready.stdout

    def remote(out, *args: str):
        cmd = [
            sys.executable,
            "-m",
            "hanes_agents.cli",
            "sweep",
            SCEN,
            *args,
            "--out",
            str(out),
            "--cluster",
            scheduler,
        ]
        return lab.run_in(C, *cmd, timeout=300)

    # --engine simulate: six runs, in the workers' processes
    local, cl = tmp_path / "local", tmp_path / "cl"
    a = sweep(local, "-j", "2")
    b = remote(cl, "--engine", "simulate", *GRID, *SETS)
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr, lab.tails())
    assert "plain-TCP scheduler off this machine" in b.stderr  # 10.213.3.1 is not loopback
    for addr in (lab.leaf_addr(W1), lab.leaf_addr(W2)):
        assert addr in b.stderr  # the per-worker counts name both workers
    assert numbers(cl) == numbers(local)

    # --engine run: real agent processes and an embedded router on each worker's loopback
    grid = ["--grid", "loss=0,0.3", "--seeds", "1", *RUN_SETS]
    local, cl = tmp_path / "local-run", tmp_path / "cl-run"
    a = hanes("sweep", SCEN, "--engine", "run", *grid, "--out", str(local), "-j", "1", timeout=300)
    b = remote(cl, "--engine", "run", *grid)
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr, lab.tails())
    assert numbers(cl) == numbers(local)
