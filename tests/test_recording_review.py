"""What a reviewer sees: the partition run's recording, read back from the file (a real
run: agent processes, the Zenoh router, the recorder) and checked view by view."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import PARTITION, PARTITION_SETS

from hanes_agents.agent import reference
from hanes_agents.recording import layout as L
from hanes_agents.recording import read_rrd
from hanes_agents.scenario import load_scenario


@pytest.fixture(scope="module")
def run(partition_run):
    """The session's partition run (conftest.py): its scenario, recording and metrics."""
    root, _, m = partition_run
    sc = load_scenario(PARTITION, PARTITION_SETS)
    return sc, read_rrd(root / "run" / "run.rrd"), m


def _style(rec, path, component):
    return rec.static(path, component)


def test_piecewise_constant_series_are_steps_and_the_outage_is_a_box(run):
    sc, rec, _ = run
    for path in [*L.link_paths(sc, "state"), *L.link_paths(sc, "dropped"), *L.agent_paths(sc, "mode")]:
        assert _style(rec, path, "SeriesLines:interpolation_mode") == 2, path  # StepAfter, not Linear (1)
    steps, state = rec.scalars(L.link_path(sc, 1, 2, "state"))  # 2 -> 3 crosses the partition {1, 2} | {3, 4}
    at = dict(zip(steps.tolist(), state[:, 0].tolist(), strict=True))
    # lossy, down from 4 s, lossy again once agent 3 hears 2 again (its mode switch back)
    m = run[2]
    back = next(s["step"] for s in m["mode_switches"] if s["agent"] == "3" and s["mode_after"] == "normal")
    assert at[0] == 1.0 and at[400] == 2.0 and at[back] == 1.0 and 800 <= back <= 805
    assert all(v == 2.0 for s, v in at.items() if 400 <= s < back)
    assert at[max(k for k in at if k < 400)] == 1.0
    # the links that carry messages only: none into the leader
    assert L.message_links(sc) == [(1, 0), (1, 2), (3, 2), (1, 3), (2, 3)]
    assert not [p for p in rec.entities() if p.startswith("/links/") and "->2" in p.replace("\\", "")]


def test_one_colour_and_label_per_agent_in_every_view(run):
    sc, rec, _ = run
    colours = []
    for a in sc.agents:
        seen = {
            int(np.ravel(_style(rec, L.agent_path(a.id, leaf), "SeriesLines:colors"))[0])
            for leaf in ("x", "u", "e_norm", "V", "mode")
        }
        assert len(seen) == 1, a.id
        colours.append(seen.pop())
        assert _style(rec, L.agent_path(a.id, "x"), "SeriesLines:names") == f"{a.id} ({a.role})"
    assert len(set(colours)) == sc.N
    assert _style(rec, L.agent_path("2", "V"), "SeriesLines:names") == "2 (leader)"


def test_the_recording_says_what_it_is(run):
    sc, rec, _m = run
    assert rec.application_id == "hanes-leader_follower_partition"
    props = rec.properties()
    assert props["name"].startswith("leader_follower_partition")
    for key in ("scenario_sha256", "seed", "solver", "mode", "git_revision", "host", "start_time", "hanes_version"):
        assert key in props, key
    assert props["scenario"] == sc.name and props["seed"] == sc.seed and props["mode"] == "lockstep"
    assert props["solver"] == "coupled" and len(props["scenario_sha256"]) == 64


def test_reference_guides_and_jump_marks(run):
    sc, rec, _m = run
    steps, ref = rec.scalars(L.REFERENCE_PATH)
    assert np.array_equal(steps, np.arange(sc.steps))
    want = np.array([reference(sc, k * sc.dt, sc.n)[0] for k in steps])
    assert np.abs(ref - want).max() < 1e-12
    _, mu = rec.scalars(L.THRESHOLD_PATH)
    _, band = rec.scalars(L.BAND_PATH)
    _, tol = rec.scalars(L.TOLERANCE_PATH)
    assert np.all(mu == 1.0) and np.allclose(band, [0.95, 1.05]) and np.all(tol == sc.tolerance)
    steps, marks = rec.scalars(L.agent_path("2", "jumps"))  # the leader's jump at 2.5 s: before and after
    assert list(steps) == [250] and marks.shape == (1, 2)
    assert _style(rec, L.agent_path("2", "jumps"), "SeriesPoints:markers") is not None


def test_the_jump_timeline_counts_jumps_only(run):
    _sc, rec, m = run
    jumps = [e for e in rec.events(L.agent_path("2", "events")) if e["kind"] == "jump"]
    modes = [e for p in rec.event_entities() for e in rec.events(p) if e["kind"] == "mode"]
    assert len(jumps) == len(m["jumps"]) == 1 and len(modes) >= 2  # the partition switches modes
    j = rec.index(L.agent_path("3", "x"), "jump")
    assert j.max() == 1 and j[249] == 0 and j[250] == 1
    z = np.load(rec.path.parent / "trajectory.npz")  # and the run's own j, in the simulator too
    assert np.array_equal(z["j"], j) and np.load(rec.path.parent.parent / "sim" / "trajectory.npz")["j"][-1] == 1


def test_every_entity_carries_wall_time(run):
    sc, rec, _ = run
    for path in [L.agent_path("1", "x"), L.agent_path("1", "e_true"), L.link_path(sc, 1, 2, "state"), L.REFERENCE_PATH]:
        w = rec.index(path, "wall_time")
        assert np.all(np.isfinite(w)) and np.all(np.diff(w) >= -1e-6), path
    assert len(rec.index(L.FAULTS_PATH, "wall_time", component="TextLog:text")) >= 2
    assert len(rec.index(L.GRAPH_PATH, "wall_time", component="GraphNodes:node_ids")) >= 2


def test_text_is_text_and_events_sit_with_their_agent(run):
    _sc, rec, _ = run
    md = rec.static("/run/scenario", "TextDocument:text")
    assert (
        md.startswith("# leader_follower_partition")
        and "```toml\n" in md
        and 'name = "leader_follower_partition"' in md
    )
    assert rec.static("/run/scenario", "TextDocument:media_type") == "text/markdown"
    for doc in ("/run/nash", "/run/messages", "/run/recorder"):
        text = rec.static(doc, "TextDocument:text")
        assert text.startswith("# ") and "|---|" in text and not text.lstrip().startswith("{"), doc
    # the Nash document says what the network check proves for this run's loop: it has faults
    # (an outage), so nothing is proven, and the document says why
    nash = rec.static("/run/nash", "TextDocument:text")
    assert "Network loop: **necessary only**: " in nash and "faults" in nash, nash[:400]
    for entity in rec.event_entities():
        for e in rec.events(entity):
            assert "{" not in e["text"] and e["level"] in ("INFO", "WARN", "ERROR", "DEBUG")
            if entity.startswith("/agents/"):
                assert entity == L.agent_path(str(e["data"]["agent"]), "events")
    outages = [e for e in rec.events(L.FAULTS_PATH) if e["kind"] == "outage"]
    assert [(e["step"], e["level"]) for e in outages] == [(400, "ERROR"), (800, "INFO")]


def test_the_graph_has_a_fixed_layout_and_only_message_links(run):
    sc, rec, _ = run
    pos = rec.static(L.GRAPH_PATH, "GraphNodes:positions")
    assert np.allclose(np.array(pos, dtype=float), L.graph_positions(sc))
    _, edges = rec.graph(L.GRAPH_PATH, step=0)
    assert set(edges) == {("2", "1"), ("2", "3"), ("4", "3"), ("2", "4"), ("3", "4")}
    _, cut = rec.graph(L.GRAPH_PATH, step=500)  # inside the partition: nothing crosses it
    assert ("2", "3") not in cut and ("2", "4") not in cut and ("4", "3") in cut


def test_the_report_reads_the_new_layout(run, tmp_path):
    _sc, rec, m = run
    from hanes_agents.recording import report

    r = report(rec.path)
    assert r["jump_count"] == len(m["jumps"]) and r["t_conv"] == m["t_conv"]
    assert r["messages"]["sent"] == m["messages"]["sent"] and r["recorder"]["missing"] == 0
    assert r["faults"]["executed"] == [] and r["faults"] == m["faults"]


def test_report_json_carries_every_metric_the_file_determines(run):
    """Every key of metrics.json is in `hanes report --json` with the same value, except
    those about the launcher and the machine (NOT_IN_RECORDING), which the file cannot say."""
    from hanes_agents.recording import report
    from hanes_agents.recording.report import NOT_IN_RECORDING
    from hanes_agents.results import jsonable

    _sc, rec, m = run
    r = json.loads(json.dumps(report(rec.path), default=jsonable))  # what --json prints
    timing = ("solve_s", "gap_s")  # wall times of the launcher's own solve
    for key in sorted(set(m) - set(NOT_IN_RECORDING)):
        assert key in r, key
        mine, theirs = r[key], m[key]
        if key == "nash":
            mine, theirs = ({k: v for k, v in d.items() if k not in timing} for d in (mine, theirs))
        if key == "record":
            mine, theirs = Path(mine).resolve(), Path(theirs).resolve()
        assert mine == theirs, key


def test_report_compares_two_recordings_side_by_side(run, tmp_path):
    import shutil

    _sc, rec, m = run
    other = tmp_path / "again" / "run.rrd"  # the same run under another name: equal columns
    other.parent.mkdir()
    shutil.copy(rec.path, other)
    from hanes_agents.recording import compare, format_comparison

    lines = format_comparison(compare([rec.path, other], plot=tmp_path / "overlay.png")).splitlines()
    assert lines[0].split()[-2:] == ["run", "again"]
    row = {ln.split("  ")[0].strip(): ln.split()[-2:] for ln in lines[1:] if "  " in ln}
    assert row["jumps"] == [str(len(m["jumps"]))] * 2 and row["dropped"] == [str(m["messages"]["dropped"])] * 2
    assert (tmp_path / "overlay.png").stat().st_size > 10_000


def test_each_process_logs_and_its_lines_are_recorded(run):
    sc, rec, _ = run
    lines = [e for p in rec.event_entities() for e in rec.events(p) if e["kind"] == "log"]
    for a in sc.agents:  # one process per agent: its start-up and its finish
        mine = [e["text"] for e in lines if e["data"]["agent"] == a.id]
        assert any("strategy in" in t for t in mine) and any(t.startswith("finished") for t in mine), a.id
    logs = sorted((rec.path.parent / "logs").glob("host-*.log"))
    assert len(logs) == sc.N and all("finished" in p.read_text() for p in logs)  # no longer empty


def test_held_values_are_what_each_agent_used_of_its_neighbours(run):
    """/agents/<i>/held: per in-neighbour j the value x_hat_ij that agent i's error was made of,
    /agents/<i>/held_age its age.  In normal mode a held value is j's state at the step it was
    sent, bit for bit; across the partition agent 3's value of the leader 2 only ages."""
    sc, rec, m = run
    x = {a.id: rec.scalars(L.agent_path(a.id, "x"))[1] for a in sc.agents}
    checked = 0
    for i, a in enumerate(sc.agents):
        nbrs = [sc.agents[j].id for j in L.in_neighbours(sc, i)]
        if not nbrs:
            assert L.agent_path(a.id, "held") not in rec.entities()  # the leader holds nobody
            continue
        steps, held = rec.scalars(L.agent_path(a.id, "held"))
        steps_a, age = rec.scalars(L.agent_path(a.id, "held_age"))
        _, mode = rec.scalars(L.agent_path(a.id, "mode"))
        assert np.array_equal(steps, np.arange(sc.steps)) and np.array_equal(steps_a, steps)
        assert held.shape == (sc.steps, sc.n * len(nbrs)) and age.shape == (sc.steps, len(nbrs))
        assert (age >= 0).all()
        for q, b in enumerate(nbrs):
            sent = (steps - age[:, q]).astype(int)
            ok = (mode[:, 0] == 0) & (sent >= 0)  # in emergency a lost leader's value is extrapolated
            assert np.array_equal(held[ok, q * sc.n : (q + 1) * sc.n], x[b][sent[ok]]), (a.id, b)
            checked += int(ok.sum())
    assert checked > 3 * sc.steps
    back = next(s["step"] for s in m["mode_switches"] if s["agent"] == "3" and s["mode_after"] == "normal")
    _, age = rec.scalars(L.agent_path("3", "held_age"))
    of_leader = age[:, [sc.agents[j].id for j in L.in_neighbours(sc, 2)].index("2")]
    # nothing from 2 across the cut; the first state after it lands a step before 3 switches back
    assert np.array_equal(np.diff(of_leader[400 : back - 1]), np.ones(back - 402))
    assert of_leader[back - 2] > 400 and of_leader[back - 1] <= 2
    views = rec.blueprint_views()
    assert "Held values x_hat_ij (what i uses of j)" in views and "Age of held values (steps)" in views


def test_a_recorded_run_says_how_its_processes_started_and_when(run):
    """Forked from the fork server, and the start-up milestones in their order: the agents
    take no step before the recorder's token is up (seen by the launcher's own session, so
    within a few ms of the agents' sessions)."""
    _sc, _rec, m = run
    up = m["startup"]
    assert m["forked"] is True
    assert 0 < up["run_s"] <= up["spawned_s"] <= up["loop_start_s"] <= up["loop_end_s"] <= up["written_s"]
    assert up["run_s"] <= up["recorder_up_s"] <= up["loop_start_s"] + 0.05
