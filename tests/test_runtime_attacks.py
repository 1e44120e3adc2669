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
from runtime_helpers import hanes, hosts_running, max_diff, wait_no_hosts

from hanes_bus.auth import load_credentials
from hanes_bus.codec import encode
from hanes_bus.keys import RunKeys
from hanes_bus.session import client_config, open_session

SETS = ["--set", "t_final=8", "--set", "game.solver=decoupled"]


def _attacks(k: RunKeys) -> list[tuple[str, bytes]]:
    x = np.array([[9.0]])
    return [
        (k.control("start"), encode("start", "launcher", 1, 0, 0.0, {})),  # no t0
        (k.control("stop"), encode("stop", "2", 1, 0, 0.0, {})),  # a stop that is not the launcher's
        (k.control("stop"), b"\x00garbage"),
        (k.host("2"), encode("step", "2", 5, 5, 0.05, {})),  # no fields
        (k.host("2"), encode("step", "2", 6, 6, 0.06, {"ids": ["2"], "bc": [True], "x": np.zeros((1, 3))})),
        (k.host("2"), encode("step", "2", 7, 7, 0.07, {"ids": ["2"], "bc": [True, True], "x": x})),  # bc vs ids
        (k.host("2"), encode("step", "2", 8, 8, 0.08, {"ids": ["2"], "bc": [True], "x": np.array([[np.inf]])})),
        (k.host("2"), encode("step", "2", 9, 10**8, 1e6, {"ids": ["2"], "bc": [True], "x": x})),  # far future
        (k.host("4"), encode("step", "4", 9, 300, 3.0, {"ids": ["2"], "bc": [True], "x": x})),  # 4 speaks for 2
        (k.host("4"), encode("step", "2", 9, 300, 3.0, {"ids": ["2"], "bc": [True], "x": x})),  # 2 on 4's key
        (k.agent("1", "status"), encode("ready", "1", 3, 0, 0.0, {})),
        (
            k.agent("4", "status"),
            encode("fault", "4", 4, 200, 2.0, {"agents": ["3"], "kind": "restart", "duration": 1.0}),
        ),
        (
            k.agent("3", "status"),
            encode("fault", "4", 4, 200, 2.0, {"agents": ["3"], "kind": "crash", "duration": 0.0}),
        ),
        (k.agent("1", "result"), encode("result", "2", 1, 801, 8.0, {"index": 0})),
        (k.agent("2", "result"), encode("result", "2", 1, 801, 8.0, {"index": 0, "x": np.full((801, 1), 7.0)})),
        (k.agent("2", "nash"), encode("nash", "2", 1, 0, 0.0, {"round": 1, "P": np.zeros((2, 2)), "delta": 0.0})),
        (k.agent("2", "hello"), encode("hello", "2", 1, 0, 0.0, {"host": "no-such-agent", "heard": [], "ready": True})),
        (k.host("2", "record"), encode("record", "2", 999_999_999, 5, 0.05, {"ids": ["2"]})),  # ledger poison
        (k.agent("2", "event"), encode("jump", "2", 10**9, 5, 0.05, {"step": 5, "agent": "2"})),
    ]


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
            line = next((h for h in hosts_running() if "--auth-file" in h and "t_final=8" in h), None)
            time.sleep(0.05)
        assert line is not None, "the agents never started"
        run_id = re.search(r"--run (\S+)", line).group(1)  # type: ignore[union-attr]
        endpoint = re.search(r"--connect (\S+)", line).group(1)  # type: ignore[union-attr]
        cred = load_credentials(re.search(r"--auth-file (\S+)", line).group(1))  # type: ignore[union-attr]
        s = open_session(client_config([endpoint], auth=cred))
        try:
            attacks = _attacks(RunKeys(run_id))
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
    assert wait_no_hosts() == []


def test_a_garbage_flood_does_not_starve_the_heartbeats(tmp_path):
    """100 k garbage samples on keys every process hears, from inside the run, while it steps: they
    are dropped before they queue behind the real messages, so no barrier stalls into emergency
    mode and the run equals the simulation.  (Stall 3 s, not the default 1 s: this 2-core machine,
    loaded by the other processes, must not make the test fail without any garbage.)"""
    sets = ["--set", "t_final=200", "--set", "game.solver=decoupled", "--set", "emergency.stall=3"]
    sim, out = tmp_path / "sim", tmp_path / "run"
    assert hanes("simulate", "scenarios/leader_follower.toml", "--out", str(sim), *sets).returncode == 0
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", "scenarios/leader_follower.toml", "--out", str(out)]
    err_path = tmp_path / "run.stderr"
    with open(err_path, "w") as err_file:
        launcher = subprocess.Popen([*cmd, *sets, "--no-record"], stdout=subprocess.DEVNULL, stderr=err_file)
    try:
        line, deadline = None, time.monotonic() + 60
        while (line is None or "hanes run: step" not in err_path.read_text()) and time.monotonic() < deadline:
            line = next((h for h in hosts_running() if "--auth-file" in h and "t_final=200" in h), None)
            time.sleep(0.05)
        assert line is not None, "the agents never started"
        run_id = re.search(r"--run (\S+)", line).group(1)  # type: ignore[union-attr]
        endpoint = re.search(r"--connect (\S+)", line).group(1)  # type: ignore[union-attr]
        cred = load_credentials(re.search(r"--auth-file (\S+)", line).group(1))  # type: ignore[union-attr]
        s = open_session(client_config([endpoint], auth=cred))
        try:
            k = RunKeys(run_id)
            # keys every process subscribes to, and the leader's step messages
            block = zenoh.CongestionControl.BLOCK  # every sample leaves (the default drops on a full queue)
            keys = (k.host("2"), k.control("stop"), k.agent("3", "hello"))
            pubs = [s.declare_publisher(key, congestion_control=block) for key in keys]
            junk = bytes(range(256)) * 2
            for i in range(100_000):
                pubs[i % 3].put(junk[i % 256 : i % 256 + 200])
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
    garbage = sum(r["codec"]["garbage"] for r in m["agents"].values())
    assert garbage > 50_000, garbage  # counted where it was dropped (agents 1, 3 and 4 hear the leader)
    assert wait_no_hosts() == []
