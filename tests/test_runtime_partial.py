"""A run that ends early keeps every step that every agent completed, in both engines.

Real agent processes on the embedded router.  Each way of ending early -- an agent's
non-finite value, an agent process killed, SIGTERM to the launcher, the launcher's
timeout -- leaves ``trajectory.npz`` holding steps ``0 .. complete_to_step`` exactly as
``hanes simulate`` computes them (NaN after), and ``metrics.json`` saying why and up to where.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from runtime_helpers import hanes, hosts_running, stepping, wait_no_hosts

SCENARIO = "scenarios/leader_follower.toml"
# stall 30 s: on a loaded machine a slow neighbour must not become a mode switch (the runs are compared)
QUIET = ["--set", "emergency.stall=30", "--set", "game.solver=decoupled"]
# far longer than the test lets the run last (lockstep runs 1-3 k steps/s on two cores): it is
# still going when it is ended, however fast the machine
T_FINAL = {"kill-agent": 1000, "sigterm": 1000, "timeout": 2000}
PAST = 2000  # steps the leader shows before the run is ended: the slow agents 3 and 4 have sent rows by then


def _same_rows(run_dir, sim_dir, last: int) -> None:
    z, s = np.load(run_dir / "trajectory.npz"), np.load(sim_dir / "trajectory.npz")
    for key in ("x", "u", "e", "V", "broadcast", "mode"):
        assert np.array_equal(z[key][: last + 1], s[key][: last + 1]), key  # bit for bit up to there
    kept = json.loads((run_dir / "metrics.json").read_text())["complete_to_step"]
    assert np.isnan(z["x"][kept + 1 :]).all() and not z["broadcast"][kept + 1 :].any()  # and nothing after


def test_a_non_finite_value_stops_both_engines_at_the_same_step(tmp_path):
    # with the coupled gains the sampled loop is unstable at dt = 0.5 (spectral radius 2.2): agents 3
    # and 4 overflow at step 895; --allow-unstable runs it all the same
    diverge = ["--set", "dt=0.5", "--set", "t_final=600", "--set", "emergency.stall=30", "--allow-unstable"]
    diverge += ["--set", "game.solver=coupled"]
    sim = hanes("simulate", SCENARIO, "--out", str(tmp_path / "sim"), *diverge)
    run = hanes("run", SCENARIO, "--out", str(tmp_path / "run"), "--quiet", "--no-record", *diverge)
    assert sim.returncode == 1 and run.returncode == 1, run.stderr
    assert "warning: game.solver = 'coupled': the network's loop sampled at dt = 0.5 is unstable" in sim.stderr
    ms = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    mr = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert ms["complete"] is False and mr["complete"] is False
    assert "not finite at step 895" in ms["reason"] and ms["reason"] == mr["reason"]  # agent and step named
    assert ms["complete_to_step"] == mr["complete_to_step"] == 894
    assert "stopped: agents 3, 4: control or state not finite at step 895" in sim.stderr
    assert "steps 0..894 of every agent" in run.stderr
    _same_rows(tmp_path / "run", tmp_path / "sim", 894)
    assert "t_conv" not in mr and "e_final" not in ms  # no convergence figures for a run that did not happen
    assert wait_no_hosts() == []


def _interrupt(tmp_path, how: str):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", SCENARIO, "--out", str(out), "--no-record"]
    cmd += ["--set", f"t_final={T_FINAL[how]}", *QUIET]
    if how == "timeout":
        cmd += ["--timeout", "10"]  # from the spawn: the run itself would take a minute or more
    if how == "kill-agent":
        cmd += ["--on-agent-loss", "stop"]
    err_path = tmp_path / "run.stderr"
    with open(err_path, "w") as err_file:
        launcher = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file)
    try:
        deadline = time.monotonic() + 60
        past = PAST  # the leader's progress
        while not stepping(err_path.read_text(), past) and time.monotonic() < deadline and launcher.poll() is None:
            time.sleep(0.1)
        assert stepping(err_path.read_text(), past), err_path.read_text()
        time.sleep(2.0)  # a few batches of rows
        if how == "sigterm":
            launcher.send_signal(signal.SIGTERM)
        elif how == "kill-agent":
            (pid,) = [int(h.split()[0]) for h in hosts_running() if "--agents 3 " in h]
            os.kill(pid, signal.SIGKILL)
        launcher.wait(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    return launcher.returncode, err_path.read_text(), json.loads((out / "metrics.json").read_text())


@pytest.mark.parametrize("how", ["kill-agent", "sigterm", "timeout"])
def test_a_run_ended_early_keeps_every_completed_step(tmp_path, how):
    rc, err, m = _interrupt(tmp_path, how)
    assert rc == 1, err
    why = {"kill-agent": "agent process for 3 exited", "sigterm": "interrupted", "timeout": "timeout"}[how]
    assert m["complete"] is False and why in m["reason"]
    last = m["complete_to_step"]
    # the slowest agent's last batch of rows; the leader (no in-neighbours) runs far ahead
    K = round(T_FINAL[how] / 0.01) + 1
    assert 0 < last == min(m["agent_steps"].values()) <= max(m["agent_steps"].values()) <= K - 1, m["agent_steps"]
    assert f"steps 0..{last} of every agent" in err
    # the simulation only as far as the run got (its first steps do not depend on t_final), and at
    # least past the scenario's scheduled event at 2.5 s
    sim = hanes(
        "simulate",
        SCENARIO,
        "--out",
        str(tmp_path / "sim"),
        "--set",
        f"t_final={max(3.0, (last + 1) / 100):.2f}",
        *QUIET,
    )
    assert sim.returncode == 0, sim.stderr
    same_to = last
    if how == "kill-agent":  # from where its neighbours noticed the loss (emergency mode), it is another run
        mode = np.load(tmp_path / "run" / "trajectory.npz")["mode"][: last + 1]
        same_to = int(np.argmax(mode.any(axis=1))) - 1 if mode.any() else last
        assert same_to > 0
    _same_rows(tmp_path / "run", tmp_path / "sim", same_to)
    assert wait_no_hosts() == []
