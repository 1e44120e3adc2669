"""A run across "machines": Linux network namespaces joined by veth links.

Topology (made by the test, deleted afterwards; 10.213.<k>.0/30 point-to-point links)::

      ns a: hanes host 1,2 ──10.213.1.2 ─── 10.213.1.1─┐
      ns b: hanes host 3,4 ──10.213.2.2 ─── 10.213.2.1─┤ ns r: hanes router (listens on all three)
      ns c: hanes record,  ──10.213.3.2 ─── 10.213.3.1─┘
            hanes run --spawn none (the collector)

Agents, recorder and launcher each reach only the router's address on their own link,
so every message between the two agent processes, and everything the recorder and the
launcher hear, goes through the router over two veth links.  The lockstep result must
still equal the single-process simulator bit for bit.

Start order: router; recorder and launcher; then, once both their liveliness tokens are
up (a probe in ns c asks), the two agent hosts.  The agents wait for nobody but each
other, so this order makes the recorder and the launcher hear everything live
(``recovered == 0`` in the recorder's ledger).  Both read telemetry and results through
advanced subscribers, so a late collector would still get them from the publishers'
caches, and finished agents wait for the launcher's ``stop``; but without any launcher
they would wait for ``stop`` for an hour (``stop_timeout``), so the launcher comes first.
The hosts need ``--telemetry`` for the recorder to get per-step samples (``hanes run``
passes it to the agents it spawns; with ``--spawn none`` it is up to whoever starts them).
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from netns_helpers import (
    REPO,
    hanes_procs,
    star_lab,
    wait_alive,
    wait_file,
)

SCENARIO = "scenarios/leader_follower.toml"
T_FINAL = 5.0
K = 501  # steps of t_final = 5 s at dt = 0.01
SETS = ["--set", f"t_final={T_FINAL}"]  # given identically to every process
PORT = 7447
MIN_AGENT_LINK_BYTES = (
    5_000  # an agent host's traffic each way over its veth (measured 15-300 kB; the leader hears little)
)


@pytest.fixture
def lab(tmp_path):
    tag = str(os.getpid())
    with star_lab(tmp_path / "logs", tag, "r", ["a", "b", "c"], leak_tag=f"netns-{tag}-") as lab:
        yield lab


def test_run_across_namespaces_equals_simulate(lab, tmp_path):
    from hanes_agents.recording import read_rrd

    t0 = time.monotonic()
    timings = {}
    run = f"netns-{lab.tag}-{secrets.token_hex(3)}"
    R, A, B, C = (lab.ns(x) for x in "rabc")
    ids = ["1", "2", "3", "4"]

    # the reference, single process, in the test's own namespace (no network), meanwhile
    sim_dir = tmp_path / "sim"
    sim = subprocess.Popen(
        [sys.executable, "-m", "hanes_agents.cli", "simulate", SCENARIO, *SETS, "--out", str(sim_dir)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # the isolation is real: a leaf has a route to its own link only
        assert lab.run_in(A, "ip", "route", "get", lab.leaf_addr(B)).returncode != 0
        assert lab.run_in(A, "ip", "route", "get", lab.hub_addr(A)).returncode == 0

        ready = tmp_path / f"router-{run}.ready"
        listen = [a for ns in (A, B, C) for a in ("--listen", f"tcp/{lab.hub_addr(ns)}:{PORT}")]
        router = lab.hanes("router", R, "router", *listen, "--ready-file", str(ready))
        assert wait_file(ready, router), "router did not come up\n" + lab.tails()
        timings["router"] = time.monotonic() - t0

        ep_c = f"tcp/{lab.hub_addr(C)}:{PORT}"
        rrd = tmp_path / "run.rrd"
        out = tmp_path / "run"
        recorder = lab.hanes(
            "recorder",
            C,
            "record",
            SCENARIO,
            *SETS,
            "--run",
            run,
            "--out",
            str(rrd),
            "--connect",
            ep_c,
            "--timeout",
            "120",
        )
        launcher = lab.hanes(
            "launcher",
            C,
            "run",
            SCENARIO,
            *SETS,
            "--connect",
            ep_c,
            "--run",
            run,
            "--spawn",
            "none",
            "--out",
            str(out),
            "--no-record",
            "--quiet",
        )
        # the agents do not wait for the collectors: start them once launcher and recorder
        # are subscribed (each declares its token after its subscribers)
        probe = wait_alive(lab, C, ep_c, run, ["launcher", "recorder"])
        assert probe.returncode == 0, probe.stderr + "\n" + lab.tails()
        timings["collectors up"] = time.monotonic() - t0

        before = {ns: lab.counters(ns, "eth0") for ns in (A, B, C)}
        t_run = time.monotonic()
        hosts = [
            lab.hanes(
                f"host-{ns[-1]}",
                ns,
                "host",
                SCENARIO,
                *SETS,
                "--agents",
                agents,
                "--run",
                run,
                "--connect",
                f"tcp/{lab.hub_addr(ns)}:{PORT}",
                "--telemetry",
            )
            for ns, agents in ((A, "1,2"), (B, "3,4"))
        ]
        # the router's view while the run is under way: connections from every namespace
        seen: set[tuple[str, str, str]] = set()
        deadline = t_run + 90
        while launcher.popen.poll() is None and time.monotonic() < deadline:
            if not {lab.leaf_addr(A), lab.leaf_addr(B)} <= {p for _, p, _ in seen}:
                seen |= set(lab.established(R, PORT))
            time.sleep(0.1)
        rc = launcher.popen.wait(timeout=max(1.0, deadline - time.monotonic()))
        timings["run"] = time.monotonic() - t_run
        assert rc == 0, "launcher failed\n" + lab.tails()
        for h in hosts:
            assert h.popen.wait(timeout=30) == 0, lab.tails()
        assert recorder.popen.wait(timeout=30) == 0, lab.tails()
        after = {ns: lab.counters(ns, "eth0") for ns in (A, B, C)}
        _, err = sim.communicate(timeout=60)
        assert sim.returncode == 0, err

        # the run: complete, nothing missing, collected from agents this launcher did not start
        m = json.loads((out / "metrics.json").read_text())
        assert m["complete"] is True and m["reason"] is None, m.get("reason")
        assert m["run_id"] == run and m["router"] == ep_c
        assert m["processes"] == 0 and m["missing_agents"] == [] and sorted(m["agents"]) == ids
        assert m["steps"] == K
        ms = json.loads((sim_dir / "metrics.json").read_text())
        for key in ("t_conv", "e_final", "jumps"):
            assert m[key] == ms[key], key

        # bit for bit the single-process reference
        zr, zs = np.load(out / "trajectory.npz"), np.load(sim_dir / "trajectory.npz")
        assert zr["x"].shape[0] == K
        for key in ("x", "u"):
            assert np.array_equal(zr[key], zs[key]), f"{key}: max |diff| {np.max(np.abs(zr[key] - zs[key]))}"

        # the recording, made in a third namespace: every agent's every step
        rec = read_rrd(rrd)
        assert rec.has_footer
        for i, a in enumerate(ids):
            steps, values = rec.scalars(f"/agents/{a}/x")
            assert np.array_equal(steps, np.arange(K)), f"agent {a}: {len(steps)} samples"
            assert np.array_equal(values, zr["x"][:, i])
        ledger = json.loads((tmp_path / "run.rrd.ledger.json").read_text())
        assert ledger["samples"] == K * len(ids) and ledger["missing"] == 0
        assert ledger["recovered"] == 0  # heard live: the recorder was up before the agents

        # the traffic crossed the namespaces: the router saw each agent host from its own
        # link address, recorder and launcher from ns c ...
        peers = {(local, peer) for local, peer, _ in seen}
        assert (lab.hub_addr(A), lab.leaf_addr(A)) in peers, seen
        assert (lab.hub_addr(B), lab.leaf_addr(B)) in peers, seen
        assert len({port for local, peer, port in seen if peer == lab.leaf_addr(C)}) >= 2, seen
        # ... and the veth links carried it
        moved = {ns: (after[ns][0] - before[ns][0], after[ns][1] - before[ns][1]) for ns in (A, B, C)}
        for ns in (A, B):
            assert min(moved[ns]) > MIN_AGENT_LINK_BYTES, moved
        assert moved[C][0] > MIN_AGENT_LINK_BYTES, moved  # results and telemetry into ns c

        os.killpg(router.popen.pid, signal.SIGTERM)
        assert router.popen.wait(timeout=10) == 0, lab.tails()
        assert hanes_procs(run) == []
        timings["total"] = time.monotonic() - t0
        print(
            f"\nnetns run {run}: "
            + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items())
            + f"; bytes (rx, tx) per leaf: {moved}"
            f"; router connections seen: {sorted(seen)}; launcher {m['steps_per_s']:.0f} steps/s"
        )
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.communicate()
