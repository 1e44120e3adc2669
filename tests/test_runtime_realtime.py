"""Real-time mode: agents tick on the wall clock; results match lockstep qualitatively."""

from __future__ import annotations

import json

import pytest
from runtime_helpers import hanes, wait_no_hosts

from hanes_agents.scenario import load_scenario


def test_pursuit_evasion_realtime(tmp_path):
    out = tmp_path / "pe"
    run = hanes("run", "scenarios/pursuit_evasion.toml", "--mode", "realtime", "--out", str(out), "--quiet")
    assert run.returncode == 0, run.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["mode"] == "realtime" and m["complete"]
    assert sorted(j["agent"] for j in m["jumps"]) == ["p1", "p2"]  # as in lockstep
    assert m["t_conv"] is not None and m["t_conv"] < 2.5  # lockstep: 2.03 s
    rt = m["realtime"]
    # how many deadlines a loaded 2-core machine misses is a figure for bench/runtime.py, not a test;
    # here: the rate is what the agents counted
    timing = [r["timing"] for r in m["agents"].values()]
    assert rt["period_s"] == 0.01 and 0 <= rt["miss_rate"] <= 1
    assert rt["miss_rate"] == pytest.approx(sum(t["missed"] for t in timing) / (len(timing) * 301))
    assert rt["lateness_p99_s"] >= rt["lateness_p50_s"]
    import numpy as np

    late = np.load(out / "trajectory.npz")["lateness"]  # recorded per tick and agent
    assert late.shape == (301, 4) and np.isfinite(late).all()
    ids = [a.id for a in load_scenario("scenarios/pursuit_evasion.toml").agents]
    for i, a in enumerate(ids):  # an agent's median is over the ticks it computed (a coasted tick is not)
        t = m["agents"][a]["timing"]
        if t["coasted"] == 0:
            assert np.median(late[:, i]) == pytest.approx(t["lateness_p50_s"], abs=1e-12)
    assert rt["lateness_p50_s"] == pytest.approx(np.median([t["lateness_p50_s"] for t in timing]), abs=1e-12)
    assert wait_no_hosts() == []


def test_leader_follower_realtime_faster_than_wall_clock(tmp_path):
    out = tmp_path / "lf"
    run = hanes(
        "run",
        "scenarios/leader_follower.toml",
        "--mode",
        "realtime",
        "--time-scale",
        "0.5",
        "--set",
        "t_final=10.0",
        "--out",
        str(out),
        "--quiet",
    )
    assert run.returncode == 0, run.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert [(j["agent"], j["step"]) for j in m["jumps"]] == [("2", 250)]  # the scheduled leader jump
    assert m["complete"] and m["realtime"]["period_s"] == 0.005
    # ticks on the wall clock at half speed: 10 s of the experiment take at least 5 s.  How
    # well it tracks when a loaded machine misses deadlines (t_conv) is bench/runtime.py's figure.
    assert m["loop_s"] >= 0.95 * 0.5 * 10.0
    assert wait_no_hosts() == []
