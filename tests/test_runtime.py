"""Distributed runtime: real agent processes over a real Zenoh router on 127.0.0.1.

Lockstep runs must equal the single-process reference simulator bit for bit (the
issue allows 1e-12); a killed agent must end the run cleanly, with nothing left behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from runtime_helpers import (
    hanes,
    hosts_running,
    max_diff,
    random_graph_scenario,
    stepping,
    wait_no_hosts,
)

from hanes_agents.agent import build_plant
from hanes_agents.scenario import load_scenario

CASES = {
    "lf": ("scenarios/leader_follower.toml", ["t_final=10.0"]),  # the jump at 2.5 s and t_conv (8.17 s)
    "lf-faults": (
        "scenarios/leader_follower.toml",
        ["faults.default.loss=0.3", "faults.default.delay=3", "trigger.rule=static", "t_final=10.0"],
    ),
    # pursuit-evasion: its jumps at the instant the flow reaches the threshold, inside a step
    "pe": ("scenarios/pursuit_evasion.toml", []),
    # five agents, each with its own B_i (agent 2 with two inputs, agent 1's weight on them
    # 2 x 2), tracking a command generator (2 s: t_conv is 2.54 s)
    "gg5": (
        "scenarios/graphical_game_five_agents.toml",
        [
            "t_final=2.0",
            "agents.2.B=[[2.0, 0.0], [3.0, 1.0]]",
            "agents.2.R=[[9.0, 0.0], [0.0, 4.0]]",
            "agents.1.R_others.2=[[1.0, 0.0], [0.0, 2.0]]",
        ],
    ),
    # ... and at the first sample in the band, with link faults
    "pe-faults": (
        "scenarios/pursuit_evasion.toml",
        ["faults.default.loss=0.2", "faults.default.delay=2", "hybrid.timing=sample"],
    ),
    # every link fault at once: jitter, Gilbert-Elliott bursts, duplicates, reordering
    "lf-all-faults": (
        "scenarios/leader_follower.toml",
        [
            "faults.default.delay=3",
            "faults.default.jitter=2.5",
            "faults.default.burst.p=0.05",
            "faults.default.burst.r=0.3",
            "faults.default.duplicate=0.2",
            "faults.default.reorder=0.1",
            "t_final=8.0",
            "game.solver=decoupled",
            "trigger.predict=model",  # delayed values moved on along their sender's drift
        ],
    ),
}


def _sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


@pytest.mark.parametrize("case", list(CASES))
def test_lockstep_run_equals_simulate(tmp_path, case):
    path, overrides = CASES[case]
    # Equality is the point here, not loss detection: the barrier's wall-clock stall
    # (default 5 s) can fire on a loaded 2-core machine and rightly change the run.
    overrides = [*overrides, "emergency.stall=30"]
    sim = hanes("simulate", path, "--out", str(tmp_path / "sim"), *_sets(overrides))
    assert sim.returncode == 0, sim.stderr
    # --no-record: the recording is tests/test_recording_recorder.py's subject (it adds seconds here)
    # the agent processes are forked from the fork server (runtime/prestart.py); one case exec's them
    exec_ed = case == "pe"
    env = {"HANES_PRESTART": "0"} if exec_ed else None
    run = hanes("run", path, "--out", str(tmp_path / "run"), "--quiet", "--no-record", *_sets(overrides), env=env)
    assert run.returncode == 0, run.stderr + (tmp_path / "run" / "logs").as_posix()
    assert max_diff(tmp_path / "sim", tmp_path / "run") <= 1e-12
    ms = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    mr = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert mr["complete"] and mr["processes"] == len(load_scenario(path).agents)
    assert mr["forked"] is not exec_ed
    up = mr["startup"]  # the milestones, seconds since the launcher started, in their order
    marks = [up[k] for k in ("run_s", "spawned_s", "loop_start_s", "loop_end_s", "written_s")]
    assert up["recorder_up_s"] is None and marks == sorted(marks) and marks[0] > 0
    for key in ("t_conv", "e_final", "jumps"):
        assert mr[key] == ms[key]
    # perfect links: every listening process read its neighbours' messages by a fast lane; faulty: none
    sc = load_scenario(path)
    plant = build_plant(sc)
    hears = {a.id for i, a in enumerate(sc.agents) if len(plant.in_links(i))}
    lanes = [r["profile"]["lane_messages"] for a, r in mr["agents"].items() if a in hears]
    faulty = any(o.startswith("faults.") for o in overrides)
    assert lanes and all((v == 0) if faulty else (v > 0) for v in lanes), lanes
    assert {k: mr["messages"][k] for k in ("sent", "delivered", "dropped")} == {
        k: ms["messages"][k] for k in ("sent", "delivered", "dropped")
    }
    assert wait_no_hosts() == []


def test_random_16_agent_graph_hosted(tmp_path):
    scen = tmp_path / "random16.toml"
    scen.write_text(random_graph_scenario(16, t_final=1.0))
    for overrides in ([], ["faults.default.loss=0.25", "faults.default.delay=2"]):
        out_s, out_r = tmp_path / f"sim{len(overrides)}", tmp_path / f"run{len(overrides)}"
        assert hanes("simulate", str(scen), "--out", str(out_s), *_sets(overrides)).returncode == 0
        run = hanes(
            "run",
            str(scen),
            "--out",
            str(out_r),
            "--agents-per-process",
            "4",
            "--quiet",
            "--no-record",
            *_sets(overrides),
        )
        assert run.returncode == 0, run.stderr
        assert max_diff(out_s, out_r) <= 1e-12
        m = json.loads((out_r / "metrics.json").read_text())
        assert m["processes"] == 4 and m["nash"]["distributed"] and m["nash"]["iterations"] > 1
    assert wait_no_hosts() == []


def test_processes_of_more_than_few_agents_are_bit_identical_to_simulate(tmp_path):
    """Two processes of 40 agents: more than ``step_message.FEW``, so their fast lanes read the
    jump counts as arrays (``KnownSender``) and land them through ``Lanes.due``.  Two agents
    jump, and the critic's estimates depend on which neighbours jumped (their counts)."""
    text = random_graph_scenario(80, seed=4, t_final=0.3).replace(
        'solver = "coupled"', 'solver = "coupled"\ngain_source = "critic"'
    )
    for t, a in ((0.1, "a5"), (0.15, "a50")):  # one in each process
        text += f'\n[[events]]\nt = {t}\nkind = "jump"\nagent = "{a}"\n'
    scen = tmp_path / "random80.toml"
    scen.write_text(text)
    out_s, out_r = tmp_path / "sim", tmp_path / "run"
    assert hanes("simulate", str(scen), "--out", str(out_s)).returncode == 0
    run = hanes("run", str(scen), "--out", str(out_r), "--agents-per-process", "40", "--quiet", "--no-record")
    assert run.returncode == 0, run.stderr
    assert max_diff(out_s, out_r) == 0.0
    m = json.loads((out_r / "metrics.json").read_text())
    lanes = [r["profile"]["lane_messages"] for r in m["agents"].values() if r.get("profile")]
    assert m["processes"] == 2 and m["jump_count"] == 2 and lanes and all(v > 0 for v in lanes), lanes
    assert wait_no_hosts() == []


def _run_and_kill_agent_3(out, t_final, *extra, sig=signal.SIGKILL):
    """Start a run, SIGKILL agent 3's process once it is stepping; (returncode, stderr, seconds to exit)."""
    # decoupled gains: no distributed Nash rounds.  The launcher's progress line at 10 % says
    # the agents are stepping (start-up takes seconds on a loaded machine: no fixed sleep).
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", "scenarios/leader_follower.toml", "--out", str(out)]
    cmd += ["--set", f"t_final={t_final}", "--set", "game.solver=decoupled", *extra]
    err_path = out.parent / f"{out.name}.stderr"
    with open(err_path, "w") as err_file:
        launcher = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file, text=True)
    try:
        victim = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (victim is None or not stepping(err_path.read_text())):
            for line in hosts_running():
                if "--agents 3" in line and f"t_final={t_final}" in line:
                    victim = int(line.split()[0])
            time.sleep(0.2)
        assert victim is not None, "agent 3 never started"
        assert stepping(err_path.read_text()), "the agents never started stepping"
        t_kill = time.monotonic()
        os.kill(victim, sig)
        launcher.wait(timeout=120)
        return launcher.returncode, err_path.read_text(), time.monotonic() - t_kill
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()


def test_killed_agent_ends_the_run_cleanly(tmp_path):
    out = tmp_path / "kill"
    rc, err, elapsed = _run_and_kill_agent_3(out, 600)
    assert rc == 1
    assert "incomplete" in err and ("3" in err)
    assert elapsed < 20
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False and "3" in m["reason"]
    assert wait_no_hosts() == []


def test_killed_agent_with_continue_lets_the_others_finish(tmp_path):
    out = tmp_path / "continue"
    # long enough to be stepping when the kill comes, on a fast machine too (3 k steps/s)
    rc, err, _ = _run_and_kill_agent_3(out, 100, "--on-agent-loss", "continue", "--no-record")
    assert rc == 1 and "the others continued" in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False and m["missing_agents"] == ["3"]
    assert sorted(m["agents"]) == ["1", "2", "4"]  # the survivors ran to the end
    assert wait_no_hosts() == []


def test_router_port_is_released(tmp_path):
    import socket

    out = tmp_path / "port"
    run = hanes("run", "scenarios/pursuit_evasion.toml", "--out", str(out), "--quiet", "--set", "t_final=0.5")
    assert run.returncode == 0, run.stderr
    endpoint = json.loads((out / "metrics.json").read_text())["router"]
    assert endpoint.startswith("tcp/127.0.0.1:")
    port = int(endpoint.rsplit(":", 1)[1])
    with socket.socket() as s:
        # SO_REUSEADDR: closed connections may linger in TIME_WAIT; only a listener fails this
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        s.listen()
    assert wait_no_hosts() == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_launcher_stops_every_child(tmp_path, sig):
    out = tmp_path / "int"
    cmd = [
        sys.executable,
        "-m",
        "hanes_agents.cli",
        "run",
        "scenarios/leader_follower.toml",
        "--out",
        str(out),
        "--quiet",
    ]
    cmd += ["--set", "t_final=600", "--set", "game.solver=decoupled"]
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while len([h for h in hosts_running() if "t_final=600" in h]) < 4 and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(1.0)
        launcher.send_signal(sig)
        _, err = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 1 and "interrupted" in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False and "interrupted" in m["reason"]
    assert wait_no_hosts() == []


def test_leftover_check_counts_only_this_sessions_processes():
    """An experiment beside the suite (no HANES_TEST_SESSION of ours) is not a leftover of a test."""
    code = "import time; time.sleep(30)"
    fake = [sys.executable, "-c", code, "hanes_agents.cli", "host", "--agents", "leftover-probe"]
    env = {k: v for k, v in os.environ.items() if k != "HANES_TEST_SESSION"}
    theirs = subprocess.Popen(fake, env=env)
    mine = subprocess.Popen([*fake[:-1], "leftover-probe-mine"])
    try:
        deadline = time.monotonic() + 10
        seen: list[str] = []
        while time.monotonic() < deadline and not any("leftover-probe-mine" in h for h in seen):
            seen = hosts_running()
            time.sleep(0.05)
        assert any("leftover-probe-mine" in h for h in seen)
        assert not any(h.endswith("leftover-probe") for h in seen)
    finally:
        for p in (theirs, mine):
            p.kill()
            p.wait()


def test_lead_window_bounds_how_far_a_leader_runs_ahead(tmp_path):
    """The leader waits for nobody's values; with --lead-window W no message of it reaches a
    listener more than W steps ahead of that listener, and the run is still simulate's."""
    path = "scenarios/leader_follower.toml"
    sets = _sets(["t_final=20", "emergency.stall=30"])
    assert hanes("simulate", path, "--out", str(tmp_path / "sim"), *sets).returncode == 0
    run = hanes("run", path, "--out", str(tmp_path / "run"), "--quiet", "--no-record", "--lead-window", "16", *sets)
    assert run.returncode == 0, run.stderr
    assert max_diff(tmp_path / "sim", tmp_path / "run") <= 1e-12
    agents = json.loads((tmp_path / "run" / "metrics.json").read_text())["agents"]
    ahead = {a: r["profile"]["max_ahead"] for a, r in agents.items() if a != "2"}  # agent 2 leads, hears nobody
    assert ahead and all(0 <= v <= 16 for v in ahead.values()), ahead
    assert wait_no_hosts() == []
