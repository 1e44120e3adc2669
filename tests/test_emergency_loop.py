"""The network loop after emergency reconfigurations, checked as a whole (each agent checks only its own)."""

from __future__ import annotations

import json

import numpy as np

CUT = """name = "cut"
dt = 0.01
t_final = 6.0
seed = 1
[game]
solver = "decoupled"
[defaults]
A = [[0.0]]
B = [[1.0]]
[[agents]]
id = "L"
role = "leader"
x0 = [0.0]
[[agents]]
id = "m"
role = "follower"
x0 = [0.5]
[[agents]]
id = "a"
role = "follower"
x0 = [2.0]
[[agents]]
id = "b"
role = "follower"
x0 = [3.0]
[graph]
edges = [["m", "L"], ["a", "m"], ["a", "b"], ["b", "a"], ["b", "m"]]
[reference]
kind = "constant"
value = 1.0
[hybrid]
enabled = false
[[faults.outages]]
name = "cut"
start = 1.0
end = 6.0
groups = [["L", "m"], ["a", "b"]]
[emergency]
silence = 0.2
"""


def test_a_group_cut_off_by_dropped_links_is_said_and_its_zero_eigenvalue_found(tmp_path, capsys):
    """Integrators L -> m -> {a, b}, a <-> b; an outage cuts {a, b} off m from t = 1 s.  Each of a
    and b drops m (its own loop stays stable), but together they only hear each other: the
    pair's loop [[-k, k], [k, -k]] has the eigenvalues 0 and -2k (closed form), so the group
    agrees with itself and drifts from the reference.  The run says so (metrics.json
    emergency_loops and degraded), and the trajectory shows it."""
    from hanes_agents.cli import main

    path = tmp_path / "cut.toml"
    path.write_text(CUT)
    assert main(["simulate", str(path), "--out", str(tmp_path / "sim")]) == 0
    m = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    [lp] = m["emergency_loops"]
    assert lp["lost"] == {"a": ["m"], "b": ["m"]} and lp["cut_off"] == ["a", "b"] and not lp["stable"]
    assert abs(lp["max_re"]) < 1e-12  # the closed form's zero
    assert any(
        "agents a, b are cut off from the reference" in d and "not asymptotically stable" in d for d in m["degraded"]
    )
    x = np.load(tmp_path / "sim" / "trajectory.npz")["x"][:, :, 0]
    assert abs(x[-1, 2] - x[-1, 3]) < 1e-5 and abs(x[-1, 2] - 1.0) > 0.04  # together, off the reference
    assert "cut off from the reference" in capsys.readouterr().out


def test_a_partition_that_holds_the_leader_is_said_with_the_held_value(partition_run):
    """The shipped partition: agents 3 and 4 lose the leader and hold its value from step 421 to 801."""
    _root, sim, run = partition_run
    for m in (sim, run):
        first = m["emergency_loops"][0]
        assert first["cut_off"] == ["3", "4"] and first["holding_leader"] == ["3", "4"] and first["stable"]
        assert any(d.startswith("from step 421 to step 801") for d in m["degraded"]), m["degraded"]
    # and the recording says it where the faults are, from the mode switches it recorded
    from hanes_agents.recording import layout as L
    from hanes_agents.recording import read_rrd

    loops = [e for e in read_rrd(_root / "run" / "run.rrd").events(L.FAULTS_PATH) if e["kind"] == "loop"]
    assert loops and loops[0]["step"] == 421 and loops[0]["level"] == "ERROR"
    assert loops[0]["data"]["cut_off"] == ["3", "4"] and "3, 4 cut off from the reference" in loops[0]["text"]
