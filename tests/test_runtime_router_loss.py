"""Router loss: agents connected to an external `hanes router` that is killed mid-run.

Real processes on 127.0.0.1: a router, a launcher using it (`hanes run --connect`) and
its agents in real time.  The agents must go into emergency mode rather than hang, and
recover when the router returns; if it does not return, the launcher says so clearly.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
from runtime_helpers import stepping, wait_no_hosts

from hanes_agents.recording import report
from hanes_bus.session import free_port


def _router(ep: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "hanes_agents.cli", "router", "--listen", ep],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _kill(p: subprocess.Popen | None, sig=signal.SIGKILL) -> None:
    if p is not None and p.poll() is None:
        os.killpg(p.pid, sig)
        p.wait()


def _run_and_kill_router(tmp_path, restart_after: float | None, *extra: str):
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = _router(ep)
    run = second = None
    err_path = tmp_path / "run.stderr"
    try:
        time.sleep(1.0)
        cmd = [sys.executable, "-m", "hanes_agents.cli", "run", "scenarios/leader_follower.toml"]
        cmd += [*(extra or ("--set", "t_final=10", "--mode", "realtime", "--no-record"))]
        cmd += ["--connect", ep, "--out", str(tmp_path / "run")]
        cmd += ["--router-grace", "8"]  # the agents' reconnect takes seconds on a loaded machine
        with open(err_path, "w") as err_file, open(tmp_path / "run.stdout", "w") as out_file:
            run = subprocess.Popen(cmd, stdout=out_file, stderr=err_file, text=True)
        # the router goes once the run is past step 100 and every agent process is past its
        # handshake (start-up and the Nash rounds take seconds, more on a loaded machine: no
        # fixed sleep).  The progress line shows the leader's step, and a leader alone runs
        # thousands of steps a second: its step says nothing of the followers' handshakes.
        deadline = time.monotonic() + 60
        logs = tmp_path / "run" / "logs"

        def all_started() -> bool:
            started = [f for f in logs.glob("host-*.log") if "strategy in" in f.read_text()]
            return len(started) == 4

        while not (stepping(err_path.read_text(), 100) and all_started()) and time.monotonic() < deadline:
            if run.poll() is not None:
                break
            time.sleep(0.05)
        assert stepping(err_path.read_text(), 100) and all_started(), err_path.read_text()
        (tmp_path / "at-kill.stderr").write_text(err_path.read_text())  # the progress the run had shown
        _kill(router)
        t_kill = time.monotonic()
        if restart_after is not None:
            time.sleep(restart_after)
            second = _router(ep)  # the same endpoint
        run.wait(timeout=120)
        return run.returncode, err_path.read_text(), time.monotonic() - t_kill
    finally:
        _kill(run)
        _kill(router)
        _kill(second, signal.SIGTERM)


def _kept_every_completed_step(tmp_path) -> dict:
    """The run ended without its router: every step each agent completed (its spool's
    ``done_to``) is in ``trajectory.npz``, up to the last step all of them completed, and that
    is no earlier than the progress the run showed before the kill."""
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    shown = max(int(k) for k in re.findall(r"hanes run: step (\d+)/", (tmp_path / "at-kill.stderr").read_text()))
    done = {a: s["done_to"] for s in m["spools"]["merged"] for a in ([s["host"]] if s["life"] == 0 else [])}
    assert sorted(done) == ["1", "2", "3", "4"], m["spools"]
    assert m["agent_steps"] == done  # the spools hold what each completed; the launcher kept all of it
    last = min(done.values())
    assert m["complete_to_step"] == last >= shown - 1, (last, shown)
    x = np.load(tmp_path / "run" / "trajectory.npz")["x"]
    assert np.isfinite(x[: last + 1]).all() and np.isnan(x[last + 1 :]).all()
    assert m["spools"]["kept"] == str(tmp_path / "run" / "spool")  # for hanes collect
    return m


def test_agents_ride_out_a_router_restart(tmp_path):
    rc, err, _ = _run_and_kill_router(tmp_path, restart_after=1.5)
    assert rc == 0, err
    assert "lost the Zenoh router" in err  # said while it happened
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["complete"] and len(m["router_outages"]) == 1 and m["router_outages"][0]["down_s"] > 1.0
    for a in ("1", "3", "4"):  # every follower lost its neighbours with the router, and got them back
        modes = [s["mode_after"] for s in m["mode_switches"] if s["agent"] == a]
        assert modes[0] == "emergency" and modes[-1] == "normal", (a, modes)
    assert m["e_final"] < 0.1  # re-stabilised
    assert wait_no_hosts() == []


def test_launcher_reports_a_router_that_does_not_return(tmp_path):
    rc, err, took = _run_and_kill_router(tmp_path, restart_after=None)
    assert rc == 1
    assert "lost the Zenoh router at tcp/127.0.0.1:" in err and "for more than 8 s" in err
    assert took < 20  # the grace, not a hang
    m = _kept_every_completed_step(tmp_path)
    assert m["complete"] is False and "lost the Zenoh router" in m["reason"]
    assert wait_no_hosts() == []


LOCKSTEP = ("--set", "t_final=30", "--set", "game.solver=decoupled")  # records by default


def test_lockstep_run_through_a_router_outage_says_it_was_degraded(tmp_path):
    """The leader (no in-neighbours) runs on while the router is away and may finish; its
    followers then never hear it again.  The run completes, but must not look undisturbed."""
    rc, err, _ = _run_and_kill_router(tmp_path, 2.0, *LOCKSTEP)
    assert rc == 0, err
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["complete"] and len(m["router_outages"]) == 1
    outage = m["router_outages"][0]
    assert outage["returned"] and outage["seen_by"] == "launcher" and outage["to_step"] >= outage["step"]
    # the recording says the same: the launcher told the recorder once the router was back
    assert report(tmp_path / "run" / "run.rrd")["router_outages"] == m["router_outages"]
    assert any("router was away" in d for d in m["degraded"])
    mode = np.load(tmp_path / "run" / "trajectory.npz")["mode"]
    stuck = [a for i, a in enumerate(["1", "2", "3", "4"]) if mode[-1, i]]
    if stuck:  # those that end in emergency mode are named
        assert any(f"{', '.join(stuck)} end the run in emergency mode" in d for d in m["degraded"]), m["degraded"]
    assert "degraded: the Zenoh router was away" in (tmp_path / "run.stdout").read_text()
    assert wait_no_hosts() == []


def test_a_lockstep_run_fails_within_the_grace_when_the_router_stays_away(tmp_path):
    rc, err, took = _run_and_kill_router(tmp_path, None, *LOCKSTEP)
    assert rc == 1 and "for more than 8 s" in err
    assert took < 8 + 8  # the grace, then the children and the recorder stopped: not 45 s
    m = _kept_every_completed_step(tmp_path)
    assert m["complete"] is False and m["recorder"]["ended"] == "sigterm"
    # one outage that did not end, in metrics.json (the launcher's view) and in the recording
    # (the recorder's: nobody else could tell it); from about the same step
    [mine] = m["router_outages"]
    assert not mine["returned"] and mine["seen_by"] == "launcher" and mine["down_s"] > 8
    [theirs] = report(tmp_path / "run" / "run.rrd")["router_outages"]
    # the recorder notices on its own (it looks every 0.1 s) and is stopped once the launcher's
    # grace is over, so its outage is the same one, seen a little later and cut a little shorter
    assert not theirs["returned"] and theirs["seen_by"] == "recorder"
    assert abs(theirs["wall"] - mine["wall"]) < 2 and theirs["down_s"] > 8 - 2
    # each from the slowest agent's step as it last heard (the launcher: the progress it showed)
    shown = max(int(k) for k in re.findall(r"hanes run: step (\d+)/", (tmp_path / "at-kill.stderr").read_text()))
    assert shown - 1 <= mine["step"] <= m["complete_to_step"] + 1, (mine, shown, m["complete_to_step"])
    assert theirs["step"] <= m["complete_to_step"] + 1, (theirs, m["complete_to_step"])
    assert wait_no_hosts() == []
