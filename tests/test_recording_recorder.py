"""``hanes run --record``: a live recorder process streams the run into a real .rrd file."""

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

from hanes_agents.recording import read_rrd


def test_recorded_run_holds_every_sample(tmp_path):
    out = tmp_path / "lf"
    rrd = out / "run.rrd"
    # records by default; stall 30 s: on a loaded machine a slow neighbour must not become a mode switch here
    sets = ["--set", "faults.default.loss=0.2", "--set", "emergency.stall=30", "--set", "t_final=10"]
    run = hanes("run", "scenarios/leader_follower.toml", "--out", str(out), "--quiet", *sets)
    assert run.returncode == 0, run.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["recorder"]["missing"] == 0 and m["recorder"]["received"] > 0
    z = np.load(out / "trajectory.npz")
    K = z["t"].shape[0]
    rec = read_rrd(rrd)
    assert rec.has_footer and rec.has_blueprint()
    ids = ["1", "2", "3", "4"]
    for i, a in enumerate(ids):
        for name, arr in (("x", z["x"][:, i]), ("u", z["u"][:, i]), ("e", z["e"][:, i]), ("V", z["V"][:, i, None])):
            steps, values = rec.scalars(f"/agents/{a}/{name}")
            assert np.array_equal(steps, np.arange(K))  # steps x agents samples, in order
            assert np.array_equal(values, arr)  # bit for bit
    events = [e for e in rec.events("/agents/2/events") if e["kind"] == "jump"]  # beside a declined one, log lines
    assert [(e["step"], e["kind"]) for e in events] == [(250, "jump")] and events[0]["data"]["agent"] == "2"
    declined = [e for a in ids for e in rec.events(f"/agents/{a}/events") if e["kind"] == "declined"]
    assert {e["data"]["agent"]: 1 for e in declined} == m["declined_jumps"]  # each agent declines once
    # every dropped message is on its link's timeline: the cumulative count ends at the agent's own tally
    from hanes_agents.recording import link_path
    from hanes_agents.scenario import load_scenario

    sc = load_scenario("scenarios/leader_follower.toml")
    steps, dropped = rec.scalars(f"{link_path(sc, 1, 0)}/dropped")  # agent 2 -> agent 1
    assert dropped[-1, 0] == m["agents"]["1"]["links"]["1->0"]["dropped"] > 0
    assert np.all(np.diff(dropped[:, 0]) == 1) and np.all(np.diff(steps) > 0)
    nodes, edges = rec.graph("/comm")
    assert len(nodes) == 4 and len(edges) == 5  # the paper's A_topo has 8 directed links, 3 of them into the leader
    assert wait_no_hosts() == []

    # the report recomputes the run's metrics from the recording alone
    rep = hanes("report", str(rrd), "--json", "--plot", str(out / "report.png"))
    assert rep.returncode == 0, rep.stderr
    assert (out / "report.png").stat().st_size > 10_000
    r = json.loads(rep.stdout)
    for key in ("t_conv", "e_final", "jumps", "jump_count"):
        assert r[key] == m[key]
    assert {k: r["messages"][k] for k in ("sent", "delivered", "dropped")} == {
        k: m["messages"][k] for k in ("sent", "delivered", "dropped")
    }
    assert r["recorder"]["missing"] == 0 and r["complete"]


def test_no_record(tmp_path):
    out = tmp_path / "pe"
    run = hanes("run", "scenarios/pursuit_evasion.toml", "--out", str(out), "--quiet", "--no-record")
    assert run.returncode == 0, run.stderr
    assert not (out / "run.rrd").exists() and "recorder" not in json.loads((out / "metrics.json").read_text())


TIME_SCALE = 0.25  # wall seconds per simulated second of the runs whose recorder is killed


def _run_and_kill_recorder(out, t_final, min_bytes, *extra):
    """Start a recorded run, SIGKILL its recorder once FILE.rrd has ``min_bytes``.

    Returns (launcher process, the recorder's command line) with the launcher still running.
    """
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
    cmd += ["--set", f"t_final={t_final}", "--set", "game.solver=decoupled", *extra]
    # paced by the wall clock (a quarter of real time): the file grows flush by flush while the
    # agents run, however fast the machine steps a lockstep run (seconds for all of it)
    cmd += ["--mode", "realtime", "--time-scale", str(TIME_SCALE)]
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rrd = out / "run.rrd"
    victim, argv, deadline = None, None, time.monotonic() + 60
    while victim is None and time.monotonic() < deadline:
        for line in hosts_running():
            if "cli record" in line and str(rrd) in line:
                victim, argv = int(line.split()[0]), line.split()[1:]
        time.sleep(0.1)
    assert victim is not None, "the recorder never started"
    while (not rrd.exists() or rrd.stat().st_size < min_bytes) and time.monotonic() < deadline:
        time.sleep(0.1)  # some flushed chunks on disk
    os.kill(victim, signal.SIGKILL)
    return launcher, argv


def test_a_recorder_killed_just_before_the_end_loses_nothing(tmp_path):
    """kill -9 the recorder once the run's progress line shows 90 % of its steps: the new
    recorder still finds every sample in the agents' caches (they wait for it before stop)."""
    out = tmp_path / "lf"
    steps = 3001
    err_path = tmp_path / "run.stderr"
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", "scenarios/leader_follower.toml", "--out", str(out)]
    cmd += ["--set", "t_final=30", "--set", "game.solver=decoupled"]
    with open(err_path, "w") as fh:
        launcher = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=fh, text=True)
    try:
        deadline = time.monotonic() + 120
        while not stepping(err_path.read_text(), int(0.9 * steps)) and time.monotonic() < deadline:
            assert launcher.poll() is None, err_path.read_text()
            time.sleep(0.02)
        [victim] = [int(ln.split()[0]) for ln in hosts_running() if "cli record" in ln and str(out) in ln]
        os.kill(victim, signal.SIGKILL)
        launcher.wait(timeout=180)
    finally:
        _reap(launcher)
    err = err_path.read_text()
    assert launcher.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    [death] = m["recorder_deaths"]
    assert death["status"] == -9 and death["restarted"] and death["step"] >= 0.9 * steps - 1, death
    _every_sample_recovered(out, steps)
    assert wait_no_hosts() == []


def _every_sample_recovered(out, steps: int) -> None:
    """The restarted recorder's file holds every agent's every step, bit for bit the run's, part
    of it from the agents' caches (its ledger: every sample, none missing, some recovered)."""
    ledger = json.loads((out / "run.rrd.ledger.json").read_text())
    assert ledger["samples"] == 4 * steps and ledger["missing"] == 0 and ledger["recovered"] > 0, ledger
    z = np.load(out / "trajectory.npz")
    rec = read_rrd(out / "run.rrd")
    for i, a in enumerate(["1", "2", "3", "4"]):
        at, values = rec.scalars(f"/agents/{a}/x")
        assert np.array_equal(at, np.arange(steps)) and np.array_equal(values[:, 0], z["x"][:, i, 0])


def _reap(*procs):
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait()


def test_killed_recorder_leaves_a_repairable_file(tmp_path):
    out = tmp_path / "lf"
    rrd = out / "run.rrd"
    launcher = None
    try:
        launcher, _ = _run_and_kill_recorder(out, 12, 600_000, "--recorder-restarts", "0")  # past the static styles
        _, err = launcher.communicate(timeout=120)
    finally:
        _reap(launcher)
    assert launcher.returncode == 0  # the run itself is not harmed by losing its recorder
    assert "the recorder exited with status -9" in err and "not started again" in err
    deaths = json.loads((out / "metrics.json").read_text())["recorder_deaths"]
    assert [(d["status"], d["restarted"]) for d in deaths] == [(-9, False)]
    fix = hanes("record", "--repair", str(rrd))
    assert fix.returncode == 0, fix.stderr
    rec = read_rrd(rrd)
    assert rec.has_footer
    # each agent's telemetry on disk is a prefix of the run, value for value; the leader (no in-neighbours)
    # may run ahead to the end, the followers cannot all have finished when the recorder was killed
    z = np.load(out / "trajectory.npz")
    K = z["t"].shape[0]
    r = json.loads(hanes("report", str(rrd), "--json").stdout)
    assert r["complete"] is False
    total = 0
    for i, a in enumerate(["1", "2", "3", "4"]):
        try:
            steps, values = rec.scalars(f"/agents/{a}/x")
        except KeyError:  # none of this agent's chunks was flushed before the kill: an empty prefix
            assert r["samples"].get(a, 0) == 0
            continue
        assert np.array_equal(steps, np.arange(len(steps)))
        assert np.array_equal(values[:, 0], z["x"][steps, i, 0])  # exactly the run's values
        assert r["samples"][a] == len(steps)
        total += len(steps)
    assert 0 < total < 4 * K  # what was flushed before the kill, and no more
    assert wait_no_hosts() == []


def test_restarted_recorder_recovers_every_sample(tmp_path):
    """kill -9 the recorder mid-run: the launcher starts a new one, which gets the history from the
    publishers' caches, and the recording ends complete."""
    out = tmp_path / "lf"
    launcher = None
    try:
        # long enough that the agents (whose caches the new recorder reads) outlive its start-up
        launcher, _ = _run_and_kill_recorder(out, 20, 100_000)
        _, err = launcher.communicate(timeout=180)
    finally:
        _reap(launcher)
    assert launcher.returncode == 0, err
    assert "the recorder exited with status -9" in err and "starting it again" in err
    m = json.loads((out / "metrics.json").read_text())
    assert [(d["status"], d["restarted"]) for d in m["recorder_deaths"]] == [(-9, True)]
    z = np.load(out / "trajectory.npz")
    rec = read_rrd(out / "run.rrd")
    assert rec.has_footer
    for i, a in enumerate(["1", "2", "3", "4"]):
        steps, values = rec.scalars(f"/agents/{a}/x")
        assert np.array_equal(steps, np.arange(z["t"].shape[0])) and np.array_equal(values[:, 0], z["x"][:, i, 0])
    ledger = json.loads((out / "run.rrd.ledger.json").read_text())
    assert ledger["missing"] == 0 and ledger["recovered"] > 0  # part of it came from the caches
    assert ledger["ended"] == "results" and ledger["results"] == 4
    assert (out / "logs" / "recorder-restart1.log").exists()
    assert wait_no_hosts() == []


@pytest.mark.parametrize("t_final, min_bytes", [(20, 1_200_000), (30, 2_800_000)], ids=["mid-run", "late"])
def test_a_recorder_killed_later_in_the_run_loses_nothing(tmp_path, t_final, min_bytes):
    """kill -9 the recorder mid-run and late (its file at ~35 % of its final 3.4 MB, and at ~55 %
    of 5.1 MB: a longer run, so that flushes are still to come after the kill, not only the
    final one): the new recorder writes its own file from the agents' caches, the dead one's
    file is kept until the new one holds every sample, and what the run says of it is true."""
    out = tmp_path / "lf"
    steps = round(t_final / 0.01) + 1
    launcher = None
    try:
        launcher, _ = _run_and_kill_recorder(out, t_final, min_bytes)
        _, err = launcher.communicate(timeout=180)
    finally:
        _reap(launcher)
    assert launcher.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    [death] = m["recorder_deaths"]  # (none: the recorder had finished before the kill)
    assert death["restarted"] and death["previous_file"].endswith("run.rrd.before-restart1")
    _every_sample_recovered(out, steps)
    assert not death["previous_file_kept"] and not list(out.glob("run.rrd.before-restart*"))  # superseded
    assert any(f"a new one recorded {4 * steps} samples from the agents' caches" in d for d in m["degraded"]), m[
        "degraded"
    ]
    assert wait_no_hosts() == []


def test_a_killed_launcher_takes_its_children_with_it(tmp_path):
    """SIGKILL the launcher: its agents and recorder get the parent-death signal and leave at once,
    the recorder after writing its footer."""
    out = tmp_path / "lf"
    launcher = None
    try:
        cmd = [sys.executable, "-m", "hanes_agents.cli", "run", "scenarios/leader_follower.toml", "--out", str(out)]
        err_path = tmp_path / "run.stderr"
        with open(err_path, "w") as err_file:
            launcher = subprocess.Popen(
                [*cmd, "--set", "t_final=100", "--set", "game.solver=decoupled"],
                stdout=subprocess.DEVNULL,
                stderr=err_file,
            )
        deadline = time.monotonic() + 60
        while not stepping(err_path.read_text()) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)  # some telemetry recorded
        assert len([h for h in hosts_running() if "cli host" in h or "cli record" in h]) == 5
        launcher.kill()
        launcher.wait()
        t_kill = time.monotonic()
        assert wait_no_hosts(timeout=10) == []
        took = time.monotonic() - t_kill
    finally:
        _reap(launcher)
    assert took < 5  # not the hour of the recorder's own timeout
    rec = read_rrd(out / "run.rrd")
    assert rec.has_footer and len(rec.scalars("/agents/2/x")[0]) > 0
    assert json.loads((out / "run.rrd.ledger.json").read_text())["ended"] == "sigterm"


def test_serve_web_viewer_on_loopback_only(tmp_path):
    """`hanes run --serve`: the recorder tees into a Rerun web viewer bound to 127.0.0.1."""
    import re
    import urllib.request

    out = tmp_path / "lf"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hanes_agents.cli",
            "run",
            "scenarios/leader_follower.toml",
            "--out",
            str(out),
            "--serve",
            "--linger",
            "1",
            "--quiet",
            "--set",
            "t_final=10",
            "--set",
            "game.solver=decoupled",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        url_file = out / "run.rrd.viewer-url"
        deadline = time.monotonic() + 60
        while not url_file.exists() and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        url = url_file.read_text().strip()
        web_port, grpc_port = (int(v) for v in re.findall(r"127\.0\.0\.1(?::|%3A)(\d+)", url))
        assert urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=5).status == 200
        listening = subprocess.run(["ss", "-Hltn"], capture_output=True, text=True).stdout
        for port in (web_port, grpc_port):  # bound to loopback, not to every interface
            binds = [line.split()[3] for line in listening.splitlines() if line.split()[3].endswith(f":{port}")]
            assert binds == [f"127.0.0.1:{port}"], binds
        _, err = p.communicate(timeout=120)
    finally:
        _reap(p)
    assert p.returncode == 0, err
    assert "still serving http://127.0.0.1:" in err and "for 1 s" in err  # after the run, for --linger
    assert read_rrd(out / "run.rrd").has_footer  # the file sink is not disturbed by the viewer sink
    assert (
        subprocess.run(["pgrep", "-f", f"rerun --bind 127.0.0.1 --port {grpc_port}"], capture_output=True).returncode
        == 1
    )  # the viewer was stopped
    assert wait_no_hosts() == []
