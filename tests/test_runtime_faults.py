"""Faults in real multi-process runs: partition, crash, pause and restart of an agent.

Every run is real: agent processes, the embedded Zenoh router on 127.0.0.1, the recorder
writing a real .rrd that is read back.  The remaining agents must keep running in every
case, each loss must be a recorded mode switch, and nothing may be left behind.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from runtime_helpers import hanes, max_diff, wait_no_hosts

from hanes_agents.recording import link_path, read_rrd
from hanes_agents.recording.layout import LINK_STATES
from hanes_agents.scenario import load_scenario

LF = Path("scenarios/leader_follower.toml")
PARTITION = "scenarios/leader_follower_partition.toml"


def _lf_with(tmp_path: Path, extra: str, t_final: float) -> Path:
    """The leader-follower scenario, shorter, with extra TOML tables appended; decoupled gains
    (these runs are about faults: no distributed Nash rounds at start-up)."""
    text = LF.read_text().replace("t_final = 25.0     # [paper]", f"t_final = {t_final}")
    text = text.replace('solver = "local_nash"', 'solver = "decoupled"')
    path = tmp_path / "scenario.toml"
    path.write_text(text + "\n" + extra)
    return path


def _switches(m, agent):
    return [(s["step"], s["mode_after"], s["lost"], s["rejoined"]) for s in m["mode_switches"] if s["agent"] == agent]


def test_partition_splits_the_graph_and_heals(partition_run):
    tmp_path, ms, mr = partition_run  # conftest.py: simulated and run once for the session
    # the same seeded faults and the same emergency logic: lockstep equals the simulator
    assert max_diff(tmp_path / "sim", tmp_path / "run") == 0.0
    assert {k: mr["messages"][k] for k in ("sent", "delivered", "dropped")} == {
        k: ms["messages"][k] for k in ("sent", "delivered", "dropped")
    }
    assert [(s["agent"], s["step"], s["mode_after"]) for s in mr["mode_switches"]] == [
        (s["agent"], s["step"], s["mode_after"]) for s in ms["mode_switches"]
    ]
    sc = load_scenario(PARTITION)
    silence = round(sc.emergency.silence / sc.dt)
    start, end = 400, 800  # the partition: t = 4 s .. 8 s
    for a in ("3", "4"):  # cut off from the leader: emergency after the silence, back after the heal
        sw = _switches(mr, a)
        assert sw[0][:3] == (start + silence + 1, "emergency", ["2"])
        assert sw[1][1] == "normal" and end <= sw[1][0] <= end + 5 and sw[1][3] == ["2"]
    assert _switches(mr, "1") == []  # on the leader's side, nothing was lost
    z = np.load(tmp_path / "run" / "trajectory.npz")
    x, e_true = z["x"][:, :, 0], np.linalg.norm(z["e_true"], axis=2)
    cut = slice(start + 50, end)
    # no consensus across the cut: the cut-off pair settles on the leader's held last value
    # while the leader goes on tracking the reference
    assert np.abs(x[end - 1, 2] - x[end - 100, 2]) < 0.005 and np.abs(x[end - 1, 1] - x[end - 100, 1]) > 0.05
    assert np.abs(x[end - 1, 2] - x[end - 1, 3]) < 0.005  # the cut-off pair agrees with itself
    assert np.abs(x[end - 1, 2] - x[end - 1, 1]) > 0.04
    assert e_true[cut].max() < 2.0  # bounded
    assert mr["t_conv"] is not None and mr["t_conv"] > 8.0 and mr["e_final"] < sc.tolerance  # recovered
    # the recording holds the link states, the modes and the events at the right steps
    rec = read_rrd(tmp_path / "run" / "run.rrd")
    steps, state = rec.scalars(f"{link_path(sc, 1, 2)}/state")  # leader 2 -> agent 3
    at = dict(zip(steps.tolist(), state[:, 0].tolist(), strict=True))
    assert at[0] == 1 and at[start] == 2 and at[sw[1][0]] == 1  # lossy, down, lossy again
    s3, m3 = rec.scalars("/agents/3/mode")
    assert np.array_equal(s3, np.arange(sc.steps))
    assert set(np.flatnonzero(m3[:, 0] == 1)) == set(range(start + silence + 1, _switches(mr, "3")[1][0]))
    # the five links messages flow on (none into the leader); in the partition 2 -> 3 and 2 -> 4 are cut
    assert len(rec.graph("/comm", step=0)[1]) == 5 and len(rec.graph("/comm", step=600)[1]) == 3
    events = [e for p in rec.event_entities() for e in rec.events(p)]
    assert sum(e["kind"] == "outage" for e in events) == 2 and sum(e["kind"] == "mode" for e in events) == 4
    assert rec.blueprint_views() == [
        "Age of held values (steps)",
        "Broadcasts (agent i at height i)",
        "Communication graph (red: emergency mode)",
        "Controls u_i (held over each step)",
        "Delay per state (steps)",
        "Dropped per link (count)",
        "Events",
        "Held values x_hat_ij (what i uses of j)",
        f"Link states ({LINK_STATES})",
        "Messages",
        "Modes (0 normal, 1 emergency)",
        "Nash",
        "Recorder",
        "Scenario",
        "States x_i (white: reference x_0) (grey: threshold mu +- band; jumps * before, o after)",
        "True local error |e_i| (grey: tolerance)",
        "Value functions V_i",
    ]
    rep = json.loads(hanes("report", str(tmp_path / "run" / "run.rrd"), "--json").stdout)
    assert rep["mode_switch_count"] == 4 and rep["t_conv"] == mr["t_conv"]
    assert wait_no_hosts() == []


def test_crash_of_an_agent_sends_its_neighbour_into_emergency(tmp_path):
    path = _lf_with(tmp_path, '[[faults.agents]]\nagent = "4"\nkind = "crash"\nt = 2.0\n', 6.0)
    run = hanes("run", str(path), "--out", str(tmp_path / "run"), "--quiet")
    assert run.returncode == 0, run.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["complete"] and m["crashed_agents"] == ["4"]
    (ex,) = m["faults"]["executed"]
    assert ex["kind"] == "crash" and ex["step"] == 200
    sw = _switches(m, "3")  # agent 3 hears 4: it drops it, its d_i goes from 2 to 1
    assert sw[0][1:3] == ("emergency", ["4"]) and 200 < sw[0][0] <= 205
    assert [s["s"] for s in m["mode_switches"] if s["agent"] == "3"] == [1.0]
    z = np.load(tmp_path / "run" / "trajectory.npz")
    assert np.isfinite(z["x"][:200, 3]).all() and np.isnan(z["x"][201:, 3]).all()  # its telemetry, up to the crash
    assert np.isfinite(z["x"][:, :3]).all() and np.abs(z["x"][-1, :3]).max() < 1.0  # the others go on, stable
    assert m["e_final"] is not None and np.isfinite(m["e_final"])
    rec = read_rrd(tmp_path / "run" / "run.rrd")
    assert any(e["data"]["what"] == "crash" for e in rec.events("/faults"))
    assert wait_no_hosts() == []


def test_pause_in_real_time_is_detected_by_silence_and_rejoins(tmp_path):
    path = _lf_with(tmp_path, '[[faults.agents]]\nagent = "4"\nkind = "pause"\nt = 2.0\nduration = 1.5\n', 8.0)
    run = hanes("run", str(path), "--mode", "realtime", "--out", str(tmp_path / "run"), "--quiet", "--no-record")
    assert run.returncode == 0, run.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["complete"]
    (ex,) = m["faults"]["executed"]
    assert ex["kind"] == "pause" and ex["resumed_wall"] - ex["wall"] == pytest.approx(1.5, abs=0.2)
    sw = _switches(m, "3")
    silence = 50  # emergency.silence = 0.5 s at dt = 0.01
    assert sw[0][1:3] == ("emergency", ["4"]) and 200 + silence <= sw[0][0] <= 200 + silence + 15  # detection latency
    assert sw[1][1] == "normal" and sw[1][3] == ["4"]  # it came back
    assert m["agents"]["4"]["timing"]["coasted"] > 100  # the paused agent's plant flowed on, open loop
    assert _switches(m, "4") == []  # the paused agent itself lost no one
    assert m["e_final"] < 0.1  # re-stabilised
    assert wait_no_hosts() == []


def test_restart_in_real_time_rejoins_from_the_held_state(tmp_path):
    # t_final 12: a respawned process needs seconds to import and rejoin on a loaded machine
    path = _lf_with(tmp_path, '[[faults.agents]]\nagent = "4"\nkind = "restart"\nt = 2.0\nduration = 1.0\n', 12.0)
    run = hanes("run", str(path), "--mode", "realtime", "--out", str(tmp_path / "run"), "--quiet", "--no-record")
    assert run.returncode == 0, run.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["complete"] and m["missing_agents"] == []
    (ex,) = m["faults"]["executed"]
    assert ex["kind"] == "restart" and ex["new_pid"] != ex["pid"]
    sw = _switches(m, "3")
    # the socket closed: liveliness (milliseconds; on a loaded machine the switch came at step 216-223)
    assert sw[0][1:3] == ("emergency", ["4"]) and 200 < sw[0][0] <= 240
    assert sw[1][1] == "normal" and sw[1][3] == ["4"]
    z = np.load(tmp_path / "run" / "trajectory.npz")
    gap = np.flatnonzero(np.isnan(z["x"][:, 3, 0]))
    assert gap[0] > 195 and gap.size > 50  # down for about the restart's second
    before, after = z["x"][gap[0] - 1, 3, 0], z["x"][gap[-1] + 1, 3, 0]
    assert abs(after - before) < 0.05  # restarted from the last state its neighbours held, not from x0
    assert abs(after - load_scenario(path).agents[3].x0[0]) > 0.5
    assert m["e_final"] < 0.1  # re-stabilised
    assert wait_no_hosts() == []
