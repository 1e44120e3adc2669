"""Rows that outlive the bus, with real processes on 127.0.0.1: an agent process killed by
SIGKILL keeps every step it completed, and hosts on "another machine" (started by hand, their
spools in their own directory) are collected into a run whose router died for good."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
from runtime_helpers import hanes, hosts_running, stepping, wait_no_hosts

from hanes_agents.runtime.spool import SpoolWriter
from hanes_agents.scenario import load_scenario
from hanes_bus.session import free_port

CLI = [sys.executable, "-m", "hanes_agents.cli"]
LONG = ("--set", "t_final=100")  # 10 001 lockstep steps: seconds, so a kill lands mid-run


def _shown(stderr: str) -> int:
    """The furthest step the run's progress lines showed."""
    return max((int(k) for k in re.findall(r"hanes run: step (\d+)/", stderr)), default=-1)


def _wait_for(cond, what: str, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def _host_pid(agent: str) -> int:
    lines = hosts_running(f"hanes_agents.cli host .* --agents {agent} ")
    assert len(lines) == 1, lines
    return int(lines[0].split()[0])


def _kill(p: subprocess.Popen | None, sig=signal.SIGKILL) -> None:
    if p is not None and p.poll() is None:
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:  # it left its group: the process itself
            p.send_signal(sig)
        p.wait()


def _kept(m: dict, hosts: list[str]) -> dict[str, int]:
    """Each listed host's spool: the last step it completed."""
    done = {s["host"]: s["done_to"] for s in m["spools"]["merged"] if s["life"] == 0}
    assert sorted(done) == sorted(hosts), m["spools"]
    return done


def test_an_agent_killed_by_sigkill_keeps_every_step_it_completed(tmp_path):
    err = tmp_path / "run.stderr"
    with open(err, "w") as fh:
        run = subprocess.Popen(
            [*CLI, "run", "scenarios/leader_follower.toml", *LONG, "--no-record", "--out", str(tmp_path / "run")],
            stdout=subprocess.DEVNULL,
            stderr=fh,
            start_new_session=True,
        )
    try:
        _wait_for(lambda: stepping(err.read_text(), 1500) or run.poll() is not None, "the run never passed step 1500")
        shown = _shown(err.read_text())
        os.kill(_host_pid("3"), signal.SIGKILL)
        assert run.wait(timeout=60) == 1
    finally:
        _kill(run)
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "agent process for 3 exited with status -9" in m["reason"]
    done = _kept(m, ["1", "2", "3", "4"])
    assert m["agent_steps"] == done  # every step each process completed, the killed one's too
    assert done["3"] >= shown - 1 and done["3"] < 10_000, (done, shown)
    last = min(done.values())
    assert m["complete_to_step"] == last
    x = np.load(tmp_path / "run" / "trajectory.npz")["x"]
    assert np.isfinite(x[: last + 1]).all() and np.isnan(x[last + 1 :]).all()
    kept = sorted(p.name for p in (tmp_path / "run" / "spool").iterdir())
    assert kept == ["launcher.msgpack", "launcher.spool", "run.json"]  # the processes' spools are in it now
    assert wait_no_hosts() == []


def test_spools_of_hosts_elsewhere_are_collected_into_a_run_whose_router_died(tmp_path):
    """Agents 1 and 2 started by the launcher, 3 and 4 by hand in another directory (another
    machine's disk).  The router dies for good: the launcher keeps what it had; `hanes
    collect` adds the far hosts' spools, up to the last step all four completed."""
    scenario = tmp_path / "lf.toml"
    shutil.copy("scenarios/leader_follower.toml", scenario)
    ep = f"tcp/127.0.0.1:{free_port()}"
    far = tmp_path / "far"
    far.mkdir()
    procs: list[subprocess.Popen] = []
    err = tmp_path / "run.stderr"

    def start(args: list[str], cwd=None, out=subprocess.DEVNULL) -> subprocess.Popen:
        p = subprocess.Popen([*CLI, *args], cwd=cwd, stdout=out, stderr=out, start_new_session=True)
        procs.append(p)
        return p

    try:
        router = start(["router", "--listen", ep])
        time.sleep(1.0)
        for a in ("3", "4"):
            with open(far / f"host-{a}.log", "w") as fh:
                start(["host", str(scenario), "--agents", a, "--run", "far1", "--connect", ep, *LONG], far, fh)
        with open(err, "w") as fh:
            at = ["--connect", ep, "--spawn", "1,2", "--run", "far1", "--router-grace", "3"]
            run = start(["run", str(scenario), *at, *LONG, "--no-record", "--out", str(tmp_path / "run")], out=fh)
        _wait_for(lambda: stepping(err.read_text(), 1500) or run.poll() is not None, "the run never passed step 1500")
        shown = _shown(err.read_text())
        _kill(router)
        assert run.wait(timeout=60) == 1
        for p in procs[1:3]:  # the far hosts: stopped as their operator would
            _kill(p, signal.SIGTERM)
    finally:
        for p in procs:
            _kill(p)
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "lost the Zenoh router" in m["reason"]
    before = m["complete_to_step"]
    spools = sorted((far / "hanes-spool" / "far1").glob("*.spool"))
    assert [p.name for p in spools] == ["3.spool", "4.spool"]
    for a in ("3", "4"):
        assert "kept in" in (far / f"host-{a}.log").read_text()  # the host says where its rows are

    c = hanes("collect", str(tmp_path / "run"), str(far / "hanes-spool" / "far1"))
    assert c.returncode == 0, c.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    done = {s["host"]: s["done_to"] for s in m["collected"]["merged"] if s["host"] != "launcher"}
    assert sorted(done) == ["3", "4"]
    assert m["agent_steps"]["3"] == done["3"] and m["agent_steps"]["4"] == done["4"]
    last = m["complete_to_step"]
    assert last == min(m["agent_steps"].values()) >= shown - 1 and last >= before
    assert m["collected"]["complete_to_before"] == before
    assert f"complete to step {last} (was {before})" in c.stdout
    x = np.load(tmp_path / "run" / "trajectory.npz")["x"]
    assert np.isfinite(x[: last + 1]).all() and np.isnan(x[last + 1 :]).all()

    # a spool of another run, and a scenario edited since the run: one line each, nothing written
    sc = load_scenario(scenario, ["t_final=100"])
    SpoolWriter(tmp_path / "other.spool", sc, "another-run", "3", ["3"]).done(5)
    bad = hanes("collect", str(tmp_path / "run"), str(tmp_path / "other.spool"))
    assert bad.returncode == 2 and "other.spool: a spool of run 'another-run', not of 'far1'" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    scenario.write_text(scenario.read_text() + "\n# edited\n")
    bad = hanes("collect", str(tmp_path / "run"))
    assert bad.returncode == 2 and "changed since the run" in bad.stderr
    assert json.loads((tmp_path / "run" / "metrics.json").read_text()) == m
    nodir = hanes("collect", str(tmp_path / "far"))
    assert nodir.returncode == 2 and "spool/run.json: missing" in nodir.stderr
    assert wait_no_hosts() == []


def test_hosts_started_by_hand_leave_no_spool_once_the_launcher_has_every_result(tmp_path):
    """Two hosts spool into the same default hanes-spool/RUN; the run completes, the launcher's
    stop says it has every result, and both files and the directories go."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    far = tmp_path / "far"
    far.mkdir()
    procs: list[subprocess.Popen] = []
    try:
        procs.append(
            subprocess.Popen([*CLI, "router", "--listen", ep], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        )
        time.sleep(1.0)
        scenario = str(os.path.abspath("scenarios/leader_follower.toml"))
        for a in ("3", "4"):
            procs.append(
                subprocess.Popen(
                    [*CLI, "host", scenario, "--agents", a, "--run", "tidy1", "--connect", ep],
                    cwd=far,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
        at = ["--connect", ep, "--spawn", "1,2", "--run", "tidy1", "--out", str(tmp_path / "run")]
        run = hanes("run", scenario, *at, "--no-record", "--quiet")
        run_out = run.stdout + run.stderr
        assert run.returncode == 0, run_out
        for p in procs[1:]:
            assert p.wait(timeout=30) == 0
    finally:
        for p in procs:
            _kill(p)
    assert list(far.iterdir()) == []
    assert wait_no_hosts() == []
