"""Round-trip tests for the .rrd recorder (real files, real rerun-sdk 0.41, no mocks)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb

from hanes_agents.recording import (
    RunRecording,
    read_rrd,
    repair_rrd,
    rerun_cli,
    write_trajectory,
)

REPO = Path(__file__).resolve().parents[1]
IDS = ["1", "p2", "p3"]
K, N, n, m = 500, 3, 2, 1
JUMP_STEPS = (120, 333)  # samples JUMP_STEPS[i] - 1 and JUMP_STEPS[i] share sim_time


def _synthetic_run():
    rng = np.random.default_rng(42)
    t = np.zeros(K)
    dt = 0.01
    for k in range(1, K):
        t[k] = t[k - 1] if k in JUMP_STEPS else t[k - 1] + dt  # jump: same t, new step
    x = rng.standard_normal((K, N, n))
    u = rng.standard_normal((K, N, m))
    e = rng.standard_normal((K, N, n))
    V = rng.standard_normal((K, N))
    j = np.zeros(K, dtype=np.int64)
    jumps = []
    for c, (s, agent) in enumerate(zip(JUMP_STEPS, (0, 2), strict=True), start=1):
        j[s:] = c
        jumps.append(
            {
                "agent": IDS[agent],
                "t": float(t[s]),
                "step": s,
                "j": c,
                "x_before": x[s - 1, agent].copy(),
                "x_after": x[s, agent].copy(),
                "reason": f"reset{c}",
            }
        )
    adjacency = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=float)  # path 1 - p2 - p3
    return {"t": t, "x": x, "u": u, "e": e, "V": V, "j": j, "jumps": jumps, "adjacency": adjacency}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    data = _synthetic_run()
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    write_trajectory(
        path,
        data["t"],
        data["x"],
        data["u"],
        data["e"],
        data["V"],
        data["j"],
        data["jumps"],
        IDS,
        data["adjacency"],
        recording_id="run-under-test",
    )
    return path, data, read_rrd(path)


def _verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)


def test_entities_and_ids(run):
    _path, _, rec = run
    expected = {f"/agents/{a}/{leaf}" for a in IDS for leaf in ("x", "u", "e", "V")} | {"/comm"}
    expected |= {"/agents/1/events", "/agents/p3/events"}  # the two agents that jump
    assert expected <= set(rec.entities())
    assert rec.application_id == "hanes"
    assert rec.recording_id == "run-under-test"


def test_scalars_bit_exact_in_step_order(run):
    _, d, rec = run
    for i, a in enumerate(IDS):
        for leaf, arr in (("x", d["x"]), ("u", d["u"]), ("e", d["e"]), ("V", d["V"][..., None])):
            steps, vals = rec.scalars(f"/agents/{a}/{leaf}")
            assert steps.dtype == np.int64 and vals.dtype == np.float64
            assert len(steps) == K and vals.shape == (K, arr.shape[2])
            np.testing.assert_array_equal(steps, np.arange(K))
            assert np.array_equal(vals, arr[:, i, :])  # exact float64
            assert vals.tobytes() == np.ascontiguousarray(arr[:, i, :]).tobytes()


def test_timelines_and_same_time_jump_samples(run):
    _, d, rec = run
    sim = rec.index("/agents/p2/x", "sim_time")
    np.testing.assert_allclose(sim, d["t"], rtol=0, atol=1e-9)  # duration stored in ns
    np.testing.assert_array_equal(rec.index("/agents/p2/x", "jump"), d["j"])
    steps, vals = rec.scalars("/agents/p2/x")
    for s in JUMP_STEPS:
        assert sim[s] == sim[s - 1]  # same sim_time ...
        assert steps[s] == steps[s - 1] + 1  # ... still two rows, told apart by step
        assert np.array_equal(vals[s - 1], d["x"][s - 1, 1]) and np.array_equal(vals[s], d["x"][s, 1])


def test_jump_events(run):
    _, d, rec = run
    events = rec.events("/agents/1/events") + rec.events("/agents/p3/events")
    assert [e["step"] for e in events] == list(JUMP_STEPS)
    for e, jump in zip(events, d["jumps"], strict=True):
        assert e["kind"] == "jump" and e["level"] == "INFO" and "{" not in e["text"]  # a line to read, not JSON
        payload = e["data"]  # the fields, as a component beside the line
        assert payload["step"] == e["step"] == jump["step"]
        assert payload["agent"] == jump["agent"] and payload["j"] == jump["j"]
        assert payload["reason"] == jump["reason"]
        assert np.array_equal(payload["x_before"], jump["x_before"])
        assert np.array_equal(payload["x_after"], jump["x_after"])
    assert np.array_equal(rec.index("/agents/1/events", "jump", component="TextLog:text"), [1])
    assert np.array_equal(rec.index("/agents/p3/events", "jump", component="TextLog:text"), [2])


def test_comm_graph(run):
    _, _, rec = run
    nodes, edges = rec.graph("/comm")
    assert nodes == IDS
    # adjacency[i, j] > 0 -> edge j -> i
    assert set(edges) == {("p2", "1"), ("1", "p2"), ("p3", "p2"), ("p2", "p3")}


def test_blueprint_and_footer(run):
    path, _, rec = run
    assert not rec.has_blueprint()  # write_trajectory gives none: the recorder's is tested on real runs
    assert rec.has_footer
    res = _verify(path)
    assert res.returncode == 0, res.stderr[-1500:]


def test_run_recording_api(tmp_path):
    path = tmp_path / "api.rrd"
    steps = np.arange(10)
    sim = steps * 0.5
    wall = 1.7e9 + steps * 0.25
    bp = rrb.Blueprint(rrb.TimeSeriesView(name="s", origin="/s"))
    with RunRecording(path, application_id="hanes-test", blueprint=bp, name="api run", properties={"seed": 3}) as rec:
        rec.scalars("/s", steps, sim, np.zeros(10), np.arange(10.0), wall_time_s=wall)
        # out of order on purpose: the reader sorts by step
        rec.scalars("/m", steps[::-1], sim[::-1], np.zeros(10), np.c_[steps[::-1], -steps[::-1]])
        rec.events("/log", [2, 7], [1.0, 3.5], [0, 1], ["a", "b"], ["INFO", "WARN"], kind="k", data=['{"v": 1}', "{}"])
        rec.document("/doc", "# title", data='{"x": 2}')
        rec.flush()
    with pytest.raises(RuntimeError):
        rec.scalars("/s", steps, sim, np.zeros(10), np.arange(10.0))
    r = read_rrd(path)
    assert r.application_id == "hanes-test" and r.has_blueprint() and r.has_footer
    s, v = r.scalars("/s")
    assert v.shape == (10, 1) and np.array_equal(v[:, 0], np.arange(10.0))
    np.testing.assert_allclose(r.index("/s", "wall_time"), wall, rtol=0, atol=1e-6)
    s, v = r.scalars("/m")
    assert np.array_equal(s, steps) and np.array_equal(v, np.c_[steps, -steps].astype(float))
    assert r.texts("/log") == [(2, "a"), (7, "b")]
    ev = r.events("/log")
    assert [(e["step"], e["level"], e["kind"], e["data"]) for e in ev] == [
        (2, "INFO", "k", {"v": 1}),
        (7, "WARN", "k", {}),
    ]
    assert r.static("/doc", "TextDocument:text") == "# title" and r.static("/doc", "data") == '{"x": 2}'
    assert r.properties() == {"name": "api run", "seed": 3}


CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    sys.path.insert(0, {repo!r})
    from hanes_agents.recording import RunRecording
    rec = RunRecording(sys.argv[1], recording_id="killed")
    B = 1000
    def batch(b):
        s = np.arange(b * B, (b + 1) * B)
        rec.scalars("/agents/1/x", s, s * 1e-3, np.zeros(B), np.c_[s, 2.0 * s, 0.5 * s])
    for b in range(20):
        batch(b)
    rec.flush()
    print("FLUSHED", 20 * B, flush=True)
    b = 20
    while True:  # keep writing (unflushed) until killed
        batch(b); b += 1
        time.sleep(0.01)
    """
)


def test_killed_writer_is_readable_or_repairable(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD.format(repo=str(REPO)))
    path = tmp_path / "killed.rrd"
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("FLUSHED"), line
        n_flushed = int(line.split()[1])
        time.sleep(0.3)  # mid-run: the child is still writing
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL

    res = _verify(path)
    assert res.returncode != 0  # no footer: the writer never finalised the file

    def check(rec):
        steps, vals = rec.scalars("/agents/1/x")
        assert len(np.unique(steps)) == len(steps) >= n_flushed
        np.testing.assert_array_equal(steps[:n_flushed], np.arange(n_flushed))
        s = steps.astype(float)
        assert np.array_equal(vals, np.c_[s, 2.0 * s, 0.5 * s])
        assert rec.recording_id == "killed"

    as_is = read_rrd(path)  # 0.41 streams footer-less files
    assert not as_is.has_footer
    check(as_is)

    repaired = repair_rrd(path, tmp_path / "repaired.rrd")
    rec = read_rrd(repaired)
    assert rec.has_footer
    check(rec)
    assert _verify(repaired).returncode == 0


def test_file_cut_mid_message_is_repaired(run, tmp_path):
    path, d, _ = run
    data = path.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: len(data) // 2 + 7])  # almost surely inside a message
    with contextlib.suppress(RuntimeError):  # 0.41: "Failed to decode frame: Message payload ... exceeds file size"
        read_rrd(cut)
    rec = read_rrd(cut, repair=True)
    assert rec.has_footer and rec.recording_id == "run-under-test"
    present = [p for p in rec.entities() if p.startswith("/agents/")]
    assert present  # the first half of the file survived
    for p in present:
        _, a, leaf = p.strip("/").split("/")
        arr = {"x": d["x"], "u": d["u"], "e": d["e"], "V": d["V"][..., None]}[leaf]
        steps, vals = rec.scalars(p)
        assert np.array_equal(steps, np.arange(K)) and np.array_equal(vals, arr[:, IDS.index(a), :])
