"""A process inside a run (it holds the run's credentials) sends everything a careless or hostile
peer could: bodies that do not fit, far-future steps, other agents' identities, forged stops.

The run must finish, unchanged: the same trajectory as ``hanes simulate``, bit for bit, no
process killed or restarted, the recording complete, and every refused message counted.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh
from runtime_helpers import hanes, hosts_running, max_diff, stepping, wait_no_hosts

from hanes_agents.runtime import step_message
from hanes_bus.auth import load_credentials
from hanes_bus.codec import encode
from hanes_bus.keys import RunKeys
from hanes_bus.session import client_config, open_session

# stall 30 s: the run is compared with the simulation; a flood on a loaded machine must not
# turn a slow barrier into a loss
SETS = ["--set", "t_final=8", "--set", "game.solver=decoupled", "--set", "emergency.stall=30"]


def _step(seq: int, step: int, agents: list[int], x: list[float]) -> bytes:
    """A step message (agent indices; every agent broadcasts; n = 1 unless ``x`` says otherwise)."""
    G = len(agents)
    return step_message.encode(
        seq, step, 0.0, np.array(agents), np.ones(G, bool), np.zeros(G, int), np.array(x).reshape(G, -1)
    )


def _attacks(k: RunKeys) -> list[tuple[str, bytes]]:
    """What agent 4's process could send: on its own keys (the router passes them, the receivers
    must refuse them) and on others' keys (the router refuses them)."""
    return [
        (k.control("start"), encode("start", "launcher", 1, 0, 0.0, {})),  # not its key: the router refuses
        (k.control("stop"), encode("stop", "4", 1, 0, 0.0, {})),
        (k.host("2"), _step(9, 300, [1], [9.0])),  # the leader's key
        (k.host("2", "result"), encode("result", "2", 1, 801, 8.0, {"index": 1})),  # not its key
        (k.host("4"), b"\x00garbage"),
        (k.host("4"), _step(5, 5, [3], [0.0])[:40]),  # cut short
        (k.host("4"), _step(6, 6, [3], [0.0, 0.0, 0.0])),  # a state of the wrong order
        (k.host("4"), _step(7, 7, [3], [np.inf])),
        (k.host("4"), _step(8, 8, [3], [np.nan])),
        (k.host("4"), _step(9, 10**8, [3], [9.0])),  # far future
        (k.host("4"), _step(10, 300, [1], [9.0])),  # 4 speaks for 2
        (k.host("4"), _step(11, 300, [1, 3], [9.0, 9.0])),  # 4 speaks for 2 and itself
        (k.host("4"), _step(12, 300, [3, 1], [9.0, 9.0])),  # not ascending
        (k.host("4"), _step(0, 300, [3], [9.0])),  # sequence number 0
        (k.agent("4", "status"), encode("ready", "4", 3, 0, 0.0, {})),
        (
            k.agent("4", "status"),
            encode("fault", "4", 4, 200, 2.0, {"agents": ["3"], "kind": "restart", "duration": 1.0}),
        ),
        (k.agent("4", "status"), encode("stopped", "4", 5, 200, 2.0, {"agents": ["2"], "reason": "forged"})),
        (k.host("4", "result"), encode("result", "4", 1, 801, 8.0, {"index": 1})),  # agent 2's index
        (k.host("4", "result"), encode("result", "4", 1, 801, 8.0, {"index": 3, "x": np.full((801, 1), 7.0)})),
        (k.agent("4", "nash"), encode("nash", "4", 1, 0, 0.0, {"round": 1, "P": np.zeros((2, 2)), "delta": 0.0})),
        # a round of the distributed Nash phase for agent 2; one with a P missing
        (
            k.host("4", "nash"),
            encode("nash", "4", 1, 0, 0.0, {"round": 1, "ids": ["2"], "P": np.zeros((1, 2, 2)), "delta": 0.0}),
        ),
        (
            k.host("4", "nash"),
            encode("nash", "4", 2, 0, 0.0, {"round": 1, "ids": ["4"], "P": np.zeros((0, 2, 2)), "delta": 0.0}),
        ),
        (k.agent("4", "hello"), encode("hello", "4", 1, 0, 0.0, {"host": "no-such-agent", "heard": [], "ready": True})),
        (k.host("4", "record"), encode("record", "4", 999_999_999, 5, 0.05, {"ids": ["4"]})),  # ledger poison
        (k.host("4", "rows"), encode("rows", "4", 1, 5, 0.05, {"ids": ["2"], "first": 0})),
        (k.host("4", "event"), encode("jump", "4", 10**9, 5, 0.05, {"step": 5, "agent": "4"})),
        (k.host("4", "event"), encode("jump", "4", 1, 5, 0.05, {"step": 5, "agent": "2"})),  # 4 speaks for 2
    ]


def _join_as(line: str) -> tuple[RunKeys, zenoh.Session]:
    """A session of the run under the identity of the agent process whose command line is ``line``
    (its run id, router and credentials file), as an attacker inside that process would have it."""
    run_id = re.search(r"--run (\S+)", line).group(1)  # type: ignore[union-attr]
    endpoint = re.search(r"--connect (\S+)", line).group(1)  # type: ignore[union-attr]
    cred = load_credentials(re.search(r"--auth-file (\S+)", line).group(1))  # type: ignore[union-attr]
    assert cred.user == "agent-4"
    return RunKeys(run_id), open_session(client_config([endpoint], auth=cred))


def test_a_run_survives_its_insiders_bad_messages(tmp_path):
    sim, out = tmp_path / "sim", tmp_path / "run"
    assert hanes("simulate", "scenarios/leader_follower.toml", "--out", str(sim), *SETS).returncode == 0
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", "scenarios/leader_follower.toml", "--out", str(out)]
    err_path = tmp_path / "run.stderr"
    with open(err_path, "w") as err_file:
        launcher = subprocess.Popen([*cmd, *SETS], stdout=subprocess.DEVNULL, stderr=err_file, text=True)
    sent = 0
    try:
        line, deadline = None, time.monotonic() + 60
        while (line is None or "hanes run: step" not in err_path.read_text()) and time.monotonic() < deadline:
            line = next((h for h in hosts_running() if "--agents 4 " in h and "t_final=8" in h), None)
            time.sleep(0.05)
        assert line is not None, "the agents never started"
        k, s = _join_as(line)
        try:
            attacks = _attacks(k)
            t_end = time.monotonic() + 30  # from the first step to the end of the run
            while time.monotonic() < t_end and launcher.poll() is None:
                for key, payload in attacks:
                    s.put(key, payload)
                    sent += 1
                time.sleep(0.05)
        finally:
            s.close()
        launcher.wait(timeout=120)
        err = err_path.read_text()
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, err
    assert sent > 100
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["faults"]["executed"] == []  # nobody was killed or restarted
    assert max_diff(sim, out) == 0.0  # the run did not change
    assert m["launcher_codec"]["invalid"] > 0 and m["launcher_handler_errors"] == 0
    assert all(r["codec"]["handler_errors"] == 0 for r in m["agents"].values())
    assert sum(r["codec"]["invalid"] for r in m["agents"].values()) > 0  # refused, not believed
    ledger = json.loads(Path(str(out / "run.rrd") + ".ledger.json").read_text())
    assert ledger["missing"] == 0 and ledger["handler_errors"] == 0 and ledger["codec"]["invalid"] > 0
    assert "999999999" not in json.dumps(ledger["publishers"])
    # what it sent on other processes' keys never arrived: every refusal names agent 4's process
    sources = [src for r in m["agents"].values() for src in r["codec"]["rejected"]]
    sources += list(m["launcher_rejected"]["by_source"])
    assert sources and all(src.split("/")[0] in ("4", "2") for src in sources), sources
    assert not any(src.startswith("launcher/") or src.endswith("/stop") for src in sources), sources
    assert wait_no_hosts() == []


def test_a_garbage_flood_does_not_starve_the_heartbeats(tmp_path):
    """100 k garbage samples from agent 4's process (its credentials) on the leader's step key and
    the control key while the run steps: the router refuses them (agent 4 may speak only on its
    own keys), so nobody spends time on them, no barrier stalls into emergency mode and the run
    equals the simulation.  Garbage on agent 4's own step key reaches its listener, agent 3, which
    counts it and drops it before it queues.  (A flood of a process's *own* key still costs its
    listeners a Zenoh callback per sample (docs/bus.md): with these 2 560 on this loaded 2-core
    machine, agent 3 was seen waiting more than 3 s for agent 4, so the stall here is 10 s.)"""
    sets = ["--set", "t_final=40", "--set", "game.solver=decoupled", "--set", "emergency.stall=10"]
    sim, out = tmp_path / "sim", tmp_path / "run"
    assert hanes("simulate", "scenarios/leader_follower.toml", "--out", str(sim), *sets).returncode == 0
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", "scenarios/leader_follower.toml", "--out", str(out)]
    err_path = tmp_path / "run.stderr"
    with open(err_path, "w") as err_file:
        launcher = subprocess.Popen([*cmd, *sets, "--no-record"], stdout=subprocess.DEVNULL, stderr=err_file)
    try:
        deadline = time.monotonic() + 60
        while not stepping(err_path.read_text()) and time.monotonic() < deadline and launcher.poll() is None:
            time.sleep(0.05)
        assert stepping(err_path.read_text()), err_path.read_text()
        k, s = _join_as(next(h for h in hosts_running() if "--agents 4 " in h and "t_final=40" in h))
        try:
            block = zenoh.CongestionControl.BLOCK  # every sample leaves (the default drops on a full queue)
            foreign = [s.declare_publisher(key, congestion_control=block) for key in (k.host("2"), k.control("stop"))]
            own = s.declare_publisher(k.host("4"), congestion_control=block)
            junk = bytes(range(256)) * 2
            for i in range(2_560):  # first: agent 3 must still be stepping when these arrive
                own.put(junk[i % 256 : i % 256 + 200])
            for i in range(100_000):
                foreign[i % 2].put(junk[i % 256 : i % 256 + 200])
            time.sleep(1.0)  # sent, before the session closes
        finally:
            s.close()
        launcher.wait(timeout=120)
        err = err_path.read_text()
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["mode_switch_count"] == 0, m["mode_switches"]
    assert max_diff(sim, out) == 0.0
    dropped = {a: r["codec"]["garbage"] + r["codec"]["malformed"] for a, r in m["agents"].items()}
    # none of the 100 k reached anyone; agent 3 alone hears agent 4's own key, and got those 2 560
    assert dropped == {"1": 0, "2": 0, "3": 2_560, "4": 0}, dropped
    assert m["agents"]["3"]["codec"]["malformed"] == 2_560  # not one of them is a step message
    assert wait_no_hosts() == []
