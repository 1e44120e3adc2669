"""Scenario loader: the shipped scenarios load, and every kind of bad input is reported precisely."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from hanes_agents.scenario import ScenarioError, load_scenario, load_scenario_text
from hanes_bus.faults import LinkFault

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
FILE = "tiny.toml"

# A small valid graphical scenario: double integrators, leader L -> f1 -> f2.
BASE = """\
name = "tiny"
dt = 0.1
t_final = 1.0

[defaults]
A = [[0.0, 1.0], [0.0, 0.0]]
B = [[0.0], [1.0]]

[[agents]]
id = "L"
role = "leader"

[[agents]]
id = "f1"
x0 = [1.0, 0.0]
Q = [[1.0, 0.0], [0.0, 1.0]]

[[agents]]
id = "f2"

[graph]
adjacency = [[0, 0, 0],
             [1, 0, 0],
             [0, 1, 0]]

[[events]]
t = 0.5
kind = "disturbance"
agent = "f1"
dx = [0.1, 0.0]

[faults.default]
delay = 1
loss = 0.1

[[faults.links]]
from = "L"
to = "f1"
loss = 0.5
"""

PURSUIT = (SCENARIOS / "pursuit_evasion.toml").read_text()
EDGES_BASE_GRAPH = """[graph]
adjacency = [[0, 0, 0],
             [1, 0, 0],
             [0, 1, 0]]
"""


def edit(text: str, old: str, new: str) -> str:
    """``text`` with the one occurrence of ``old`` replaced (fails loudly if the fixture drifted)."""
    assert text.count(old) == 1, f"fixture does not contain exactly one {old!r}"
    return text.replace(old, new)


def fail(text: str, *expected: str, overrides: tuple[str, ...] = ()) -> ScenarioError:
    """Load ``text`` expecting a ScenarioError whose message contains the file and ``expected``."""
    with pytest.raises(ScenarioError) as info:
        load_scenario_text(text, FILE, overrides)
    msg = str(info.value)
    assert msg.startswith(FILE + ": ") and "\n" not in msg
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"
    return info.value


# -- the shipped scenarios ----------------------------------------------------------------
def test_leader_follower_loads():
    s = load_scenario(SCENARIOS / "leader_follower.toml")
    assert (s.name, s.N, s.n, s.m, s.dt, s.t_final, s.steps) == ("leader_follower", 4, 1, 1, 0.01, 25.0, 2501)
    assert np.flatnonzero(s.leaders).tolist() == [1] and s.index("2") == 1
    np.testing.assert_array_equal(s.graph.pinning, [0, 1, 0, 0])
    assert s.faults.default == LinkFault(delay=0, loss=0.0) and s.faults.is_perfect
    assert s.game.Q_team.shape == (4, 4) and s.game.Q_team[0, 1] == 0.3
    assert (s.game.type, s.game.solver) == ("graphical", "local_nash")
    np.testing.assert_allclose(s.game.critic.rates, [0.8, 0.9, 0.85, 0.75])
    assert s.reference.kind == "damped_cosine" and s.reference.decay == 0.3
    assert all(a.jump_weight == 0.4 and a.A[0, 0] == -1.0 for a in s.agents)
    c = s.hybrid.constraints[0]
    assert (c.level, c.kind, c.set, dict(c.params)) == ("agent", "threshold", "jump", {"mu": 1.0, "band": 0.05})
    assert s.events[0].agent == 1 and s.events[0].kind == "jump" and s.events[0].force
    assert s.tolerance == 0.05 and s.path.endswith("leader_follower.toml")


def test_pursuit_evasion_loads():
    s = load_scenario(str(SCENARIOS / "pursuit_evasion.toml"))
    assert (s.N, s.n, s.dt, s.steps) == (4, 1, 0.01, 301)
    assert not s.leaders.any()
    assert (s.game.type, s.game.solver, s.game.critic) == ("zero_sum", "saddle", None)
    assert [a.sign for a in s.agents] == [1, 1, -1, -1]
    assert s.game.Q_team.shape == (4, 4) and s.faults.default == LinkFault()
    np.testing.assert_array_equal(s.graph.pinning, np.zeros(4))
    np.testing.assert_array_equal(s.reference.value_at(1.0)[0], [0.0])


def test_base_fixture_defaults_and_faults():
    s = load_scenario_text(BASE, FILE)
    assert s.name == "tiny" and s.seed == 0 and s.trigger.rule == "periodic"
    np.testing.assert_array_equal(s.agents[0].x0, [0.0, 0.0])
    np.testing.assert_array_equal(s.agents[2].R, [[1.0]])
    np.testing.assert_array_equal(s.game.Q_team, np.eye(6))  # block-diag of the agents' Q
    assert s.faults.link(0, 1) == LinkFault(delay=1, loss=0.5)  # delay inherited from [faults.default]
    assert s.faults.link(1, 2) == LinkFault(delay=1, loss=0.1)
    np.testing.assert_array_equal(s.events[0].dx, [0.1, 0.0])
    assert load_scenario_text(edit(BASE, 'name = "tiny"\n', ""), "dir/tiny.toml").name == "tiny"


def test_optional_tables_and_shorthands():
    text = edit(BASE, 'id = "f2"\n', "id = 7\nR = 2\nR_others = { L = 0.5 }\n")  # int id, scalar 1x1 matrices
    text = edit(text, 'agent = "f1"', "agent = 7")
    text += """
[game]
gain_source = "critic"

[hybrid]
roles = ["follower"]

[[hybrid.constraints]]
level = "global"
kind = "value_budget"
set = "flow"
budget = 4
"""
    s = load_scenario_text(text, FILE)
    f2 = s.agents[2]
    assert f2.id == "7" and s.events[0].agent == 2
    np.testing.assert_array_equal(f2.R, [[2.0]])
    assert list(f2.R_others) == [0] and f2.R_others[0][0, 0] == 0.5  # keyed by agent index
    np.testing.assert_array_equal(s.game.critic.rates, [0.5, 0.5, 0.5])  # gain_source critic -> defaults
    first, user = s.hybrid.constraints
    assert first.kind == "threshold" and first.roles == ("follower",)
    assert (user.level, user.set, dict(user.params)) == ("global", "flow", {"budget": 4.0, "share": 1 / 3})


# -- bad inputs -----------------------------------------------------------------------------
AGENT_F1 = 'id = "f1"\n'
CASES = {
    "shape B": (edit(BASE, "B = [[0.0], [1.0]]", "B = [[0.0, 1.0]]"), "defaults.B", "wrong shape"),
    "shape Q": (edit(BASE, "Q = [[1.0, 0.0], [0.0, 1.0]]", "Q = [[1.0]]"), 'agents[1] (id "f1").Q', "wrong shape"),
    "shape x0": (edit(BASE, "x0 = [1.0, 0.0]", "x0 = [1.0]"), 'agents[1] (id "f1").x0', "wrong length"),
    "flat matrix": (edit(BASE, "B = [[0.0], [1.0]]", "B = [0.0, 1.0]"), "defaults.B", "flat list"),
    "nonsymmetric Q": (
        edit(BASE, "Q = [[1.0, 0.0], [0.0, 1.0]]", "Q = [[1.0, 0.5], [0.0, 1.0]]"),
        'agents[1] (id "f1").Q',
        "not symmetric: max |Q - Q^T| = 0.5",
    ),
    "indefinite Q": (
        edit(BASE, "Q = [[1.0, 0.0], [0.0, 1.0]]", "Q = [[1.0, 0.0], [0.0, -2.0]]"),
        'agents[1] (id "f1").Q',
        "not positive semidefinite: smallest eigenvalue -2",
    ),
    "singular R": (edit(BASE, AGENT_F1, AGENT_F1 + "R = [[0.0]]\n"), 'agents[1] (id "f1").R', "singular"),
    "negative R minimiser": (
        edit(BASE, AGENT_F1, AGENT_F1 + "R = -1.0\n"),
        'agents[1] (id "f1").R',
        "positive definite",
    ),
    "positive R evader": (edit(PURSUIT, "R = [[-4.0]]", "R = [[4.0]]"), 'agents[2] (id "e1").R', "negative definite"),
    "unknown key": (edit(BASE, "dt = 0.1", "dt = 0.1\nt_finl = 2.0"), "t_finl", "did you mean 't_final'?"),
    "unknown nested key": (
        BASE + "[game.coupled]\nrelaxtion = 0.3\n",
        "game.coupled.relaxtion",
        "did you mean 'relaxation'?",
    ),
    "unknown agent key": (
        edit(BASE, AGENT_F1, AGENT_F1 + "jump_wieght = 1.0\n"),
        'agents[1] (id "f1").jump_wieght',
        "did you mean 'jump_weight'?",
    ),
    "no spanning tree": (
        edit(BASE, "[0, 1, 0]]", "[0, 0, 0]]"),
        "graph: no spanning tree rooted at the leader/reference",
        "agent 'f2' is unreachable",
    ),
    "no reference at all": (edit(BASE, 'role = "leader"', 'role = "follower"'), "graph.pinning", "reference"),
    "not stabilisable": (
        edit(BASE, "A = [[0.0, 1.0], [0.0, 0.0]]", "A = [[1.0, 0.0], [0.0, -1.0]]"),
        "defaults.B",
        "not stabilisable: mode lambda = 1 ",
    ),
    "heterogeneous graphical": (
        edit(BASE, AGENT_F1, AGENT_F1 + "A = [[0.0, 1.0], [0.0, -1.0]]\n"),
        'agents[1] (id "f1").A',
        "zero_sum",
    ),
    "mixed n": (
        edit(BASE, 'id = "f2"\n', 'id = "f2"\nA = [[0.0]]\nB = [[1.0]]\n'),
        'agents[2] (id "f2").A',
        "must share n",
    ),
    "Zeno": (
        BASE + "[hybrid]\npost_jump = [0.9, 1.2]\n",
        "hybrid.post_jump",
        "[0.9, 1.2] overlaps the jump set |x - mu| <= band",
        "(Zeno)",
    ),
    "Zeno user constraint": (
        BASE + "[hybrid]\n[[hybrid.constraints]]\nlevel = 'agent'\nkind = 'threshold'\n"
        "set = 'jump'\nmu = 0.4\nband = 0.01\n",
        "hybrid.post_jump",
        "Zeno",
    ),
    "constraint level": (
        BASE + "[[hybrid.constraints]]\nlevel = 'agent'\nkind = 'max_gap'\nset = 'flow'\nbound = 1.0\n",
        "hybrid.constraints[0].level",
        "pair-level",
    ),
    "post_jump order": (BASE + "[hybrid]\npost_jump = [0.5, 0.3]\n", "hybrid.post_jump", "lo < hi"),
    "negative delay": (edit(BASE, "delay = 1", "delay = -1"), "faults.default.delay", "must be >= 0"),
    "delay in steps and seconds": (
        edit(BASE, "delay = 1", "delay = 1\ndelay_s = 0.1"),
        "faults.default.delay_s",
        "not both",
    ),
    "negative jitter": (edit(BASE, "delay = 1", "delay = 1\njitter = -0.5"), "faults.default.jitter", "must be >= 0"),
    "loss and burst": (
        edit(BASE, "loss = 0.5", "loss = 0.5\nburst = {p = 0.1, r = 0.5}"),
        "faults.links[0].burst",
        "either loss",
    ),
    "burst without r": (edit(BASE, "loss = 0.5", "burst = {p = 0.1}"), "faults.links[0].burst.r", "required"),
    "bad jitter kind": (
        edit(BASE, "delay = 1", 'delay = 1\njitter_dist = "cauchy"'),
        "faults.default.jitter_dist",
        "uniform",
    ),
    "outage both": (
        BASE + '[[faults.outages]]\nstart = 0.1\nend = 0.5\nlinks = [["L", "f1"]]\ngroups = [["L"], ["f1"]]\n',
        "faults.outages[0]",
        "exactly one",
    ),
    "outage reversed": (
        BASE + '[[faults.outages]]\nstart = 0.5\nend = 0.1\nlinks = [["L", "f1"]]\n',
        "faults.outages[0].end",
        "must be > start",
    ),
    "outage unknown agent": (
        BASE + '[[faults.outages]]\nstart = 0.1\nend = 0.5\nlinks = [["L", "zz"]]\n',
        "faults.outages[0].links[0]",
        "no agent with id 'zz'",
    ),
    "partition cuts nothing": (
        BASE + '[[faults.outages]]\nstart = 0.1\nend = 0.5\ngroups = [["L", "f1", "f2"], []]\n',
        "faults.outages[0].groups",
        "at least two",
    ),
    "pause without duration": (
        BASE + '[[faults.agents]]\nagent = "f1"\nkind = "pause"\nt = 0.5\n',
        "faults.agents[0].duration",
        "required",
    ),
    "crash with duration": (
        BASE + '[[faults.agents]]\nagent = "f1"\nkind = "crash"\nt = 0.5\nduration = 1\n',
        "faults.agents[0].duration",
        "not for a crash",
    ),
    "silence below delay": (BASE + "[emergency]\nsilence = 0.05\n", "emergency.silence", "slowest link delay"),
    "loss above 1": (edit(BASE, "loss = 0.5", "loss = 1.5"), "faults.links[0].loss", "must lie in [0, 1]"),
    "loss below 0": (edit(BASE, "loss = 0.1", "loss = -0.1"), "faults.default.loss", "must lie in [0, 1]"),
    "link not in graph": (
        edit(BASE, 'from = "L"\nto = "f1"', 'from = "f2"\nto = "L"'),
        "faults.links[0]",
        "agent 'L' does not hear agent 'f2'",
    ),
    "unknown event agent": (edit(BASE, 'agent = "f1"', 'agent = "f9"'), "events[0].agent", "no agent with id 'f9'"),
    "unknown link agent": (edit(BASE, 'to = "f1"', 'to = "zz"'), "faults.links[0].to", "no agent with id 'zz'"),
    "unknown R_others agent": (
        edit(BASE, AGENT_F1, AGENT_F1 + "R_others = { f3 = [[0.5]] }\n"),
        'agents[1] (id "f1").R_others.f3',
        "no agent with id 'f3'",
    ),
    "R_others self": (
        edit(BASE, AGENT_F1, AGENT_F1 + "R_others = { f1 = [[0.5]] }\n"),
        'agents[1] (id "f1").R_others.f1',
        "own input weight",
    ),
    "duplicate id": (edit(BASE, 'id = "f2"', 'id = "f1"'), "agents[2].id", "duplicate id 'f1'"),
    "bad id": (edit(BASE, 'id = "f2"', 'id = "f 2"'), "agents[2].id", "may hold only letters, digits"),
    "id with a newline": (edit(BASE, 'id = "f2"', 'id = "f2\\n"'), "agents[2].id", "may hold only letters, digits"),
    "id starting with -": (edit(BASE, 'id = "f2"', 'id = "-f2"'), "agents[2].id", "must not start with '-'"),
    "reserved id": (edit(BASE, 'id = "f2"', 'id = "recorder"'), "agents[2].id", "reserved"),
    "bool for number": (edit(BASE, "dt = 0.1", "dt = true"), "dt", "expected a number, got boolean true"),
    "bool in matrix": (
        edit(BASE, "B = [[0.0], [1.0]]", "B = [[0.0], [true]]"),
        "defaults.B[1][0]",
        "expected a number, got boolean",
    ),
    "bool for delay": (
        edit(BASE, "delay = 1", "delay = true"),
        "faults.default.delay",
        "expected a number, got boolean",
    ),
    "bad choice": (BASE + "[game]\nsolver = 'coupeld'\n", "game.solver", "did you mean 'coupled'?"),
    "saddle in graphical": (BASE + "[game]\nsolver = 'saddle'\n", "game.solver", "zero_sum game only"),
    "coupled in zero_sum": (edit(PURSUIT, 'solver = "saddle"', 'solver = "coupled"'), "game.solver", "'saddle' only"),
    "leader in zero_sum": (
        edit(PURSUIT, 'role = "evader"\nA = [[-2.0]]             # [paper] a = -2', 'role = "leader"\nA = [[-2.0]]'),
        'agents[2] (id "e1").role',
        "not allowed",
    ),
    "reference in zero_sum": (PURSUIT + "\n[reference]\nvalue = 1.0\n", "reference", "origin"),
    "landing outside the flow set": (
        BASE + "[[hybrid.constraints]]\nlevel = 'agent'\nkind = 'threshold'\nset = 'flow'\nmu = 0.0\nband = 0.4\n",
        "hybrid.post_jump",
        "[0.3, 0.5] leaves the flow set |x - mu| <= band (mu = 0, band = 0.4): every landing point must lie in C",
    ),
    "incomplete zero_sum graph": (
        edit(PURSUIT, "[0.0, 0.5, 0.9, 0.5]", "[0.0, 0.0, 0.9, 0.5]"),
        "graph.adjacency",
        "agent 'p1' does not hear agent 'p2' (adjacency[0][1] = 0): the zero-sum game is played on the team state z",
    ),
    "zero_sum without team_Q": (edit(PURSUIT, "[cost]\nteam_Q", "[cost]\nteam_Qx"), "cost.team_Qx", "unknown key"),
    "wrong reference param": (
        BASE + "[reference]\nkind = 'constant'\nomega = 1.0\n",
        "reference.omega",
        "allowed: value",
    ),
    "jump event with dx": (edit(BASE, 'kind = "disturbance"', 'kind = "jump"'), "events[0].dx", "not allowed"),
    "event after t_final": (edit(BASE, "t = 0.5", "t = 5.0"), "events[0].t", "t_final"),
    "t_final below dt": (edit(BASE, "t_final = 1.0", "t_final = 0.05"), "t_final", "must be >= dt"),
    "critic rates length": (BASE + "[game.critic]\nrates = [0.5, 0.5]\n", "game.critic.rates", "wrong length"),
    "no agents": ("dt = 0.1\n", "agents", "required"),
    # the sparse form of the graph: [listener, speaker, weight]
    "edges and adjacency": (
        edit(BASE, "[graph]\n", '[graph]\nedges = [["f1", "L"]]\n'),
        "graph.edges",
        "adjacency or as edges, not both",
    ),
    "edge to an unknown agent": (
        edit(BASE, EDGES_BASE_GRAPH, '[graph]\nedges = [["f1", "L"], ["f2", "f3"]]\n'),
        "graph.edges",
        "edges[1]: no agent with id 'f3'",
    ),
    "edge of three ids": (
        edit(BASE, EDGES_BASE_GRAPH, '[graph]\nedges = [["f1", "L", "f2"]]\n'),
        "graph.edges[0][2]",
        "expected a number, got string",
    ),
    "edge not a pair": (edit(BASE, EDGES_BASE_GRAPH, '[graph]\nedges = ["f1"]\n'), "graph.edges", "edges[0]: expected"),
    "edge twice": (
        edit(BASE, EDGES_BASE_GRAPH, '[graph]\nedges = [["f1", "L"], ["f2", "f1"], ["f1", "L", 2.0]]\n'),
        "graph.edges",
        "edges[2]: agent 'f1' hears 'L' twice (also edges[0])",
    ),
    "edge weight zero": (
        edit(BASE, EDGES_BASE_GRAPH, '[graph]\nedges = [["f1", "L", 0.0]]\n'),
        "graph.edges",
        "edges[0]: the weight must be > 0",
    ),
    "edge self-loop": (
        edit(BASE, EDGES_BASE_GRAPH, '[graph]\nedges = [["f1", "L"], ["f2", "f2"]]\n'),
        "graph.edges",
        "edges[1]: agent 'f2' hears itself",
    ),
    "edges leave an agent unreachable": (
        edit(BASE, EDGES_BASE_GRAPH, '[graph]\nedges = [["f1", "L"]]\n'),
        "graph",
        "agent 'f2' is unreachable",
    ),
}


@pytest.mark.parametrize("name", CASES)
def test_bad_input(name):
    text, *expected = CASES[name]
    fail(text, *expected)


def test_error_attributes_and_pickle():
    err = fail(edit(BASE, "delay = 1", "delay = -1"))
    assert (err.file, err.field) == (FILE, "faults.default.delay") and err.reason.startswith("must be >= 0")
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) and again.field == err.field


def test_zero_sum_requires_team_q():
    text = PURSUIT.split("[cost]")[0] + "[graph]" + PURSUIT.split("[graph]")[1]
    fail(text, "cost.team_Q", "required")


def test_invalid_toml():
    err = fail("dt = = 1\n", "invalid TOML")
    assert err.field == ""


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(missing)
    assert str(info.value) == f"{missing}: no such file" and info.value.field == ""


# -- --set overrides ------------------------------------------------------------------------
def test_override_changes_values():
    s = load_scenario_text(
        BASE,
        FILE,
        ["dt=0.05", "game.solver=exact", "game.coupled.relaxation=0.25", "faults.links.0.delay=3", "events.0.t=0.2"],
    )
    assert s.dt == 0.05 and s.steps == 21
    assert s.game.solver == "exact"  # unquoted: falls back to a plain string
    assert s.game.coupled.relaxation == 0.25  # [game] and [game.coupled] did not exist: created
    assert s.faults.link(0, 1) == LinkFault(delay=3, loss=0.5) and s.events[0].t == 0.2


def test_override_agent_by_id():
    s = load_scenario_text(BASE, FILE, ["agents.f2.x0=[2.0, -1.0]", 'agents.f1.role="follower"'])
    np.testing.assert_array_equal(s.agents[2].x0, [2.0, -1.0])


def test_override_on_shipped_scenario():
    s = load_scenario(SCENARIOS / "leader_follower.toml", ["agents.3.x0=[0.5]", "faults.default.loss=0.2"])
    assert s.agents[2].x0[0] == 0.5 and s.faults.default.loss == 0.2


@pytest.mark.parametrize(
    "item, expected",
    [
        ("trigger.period=0", ("trigger.period", "must be >= 1", "(from --set trigger.period=0)")),
        ("dt=true", ("dt", "boolean", "from --set dt=true")),
        ("game.slover=exact", ("game.slover", "did you mean 'solver'?", "from --set")),
        ("agents.f1.x0=[1.0]", ('agents[1] (id "f1").x0', "wrong length", "from --set")),
        ("agents.zz.x0=[1.0]", ("agents.zz.x0", "no agent with id 'zz'", "from --set")),
        ("events.4.t=0.1", ("events.4.t", "not an index", "from --set")),
        ("dt.x=1", ("dt.x", "not a table", "from --set")),
        ("dt", ("--set", "expected dotted.key=VALUE")),
        ("=3", ("--set", "expected dotted.key=VALUE")),
        ("game..solver=exact", ("--set", "expected dotted.key=VALUE")),
    ],
)
def test_bad_override(item, expected):
    fail(BASE, *expected, overrides=(item,))


def test_error_not_blamed_on_unrelated_override():
    err = fail(edit(BASE, "delay = 1", "delay = -1"), overrides=("dt=0.05",))
    assert "--set" not in str(err)


def test_documented_minimal_example_loads():
    doc = (Path(__file__).resolve().parent.parent / "docs" / "scenario-format.md").read_text()
    example = doc.split("## Minimal example")[1].split("```toml\n")[1].split("```")[0]
    s = load_scenario_text(example, "minimal.toml")
    assert (s.N, s.n, s.steps, s.name) == (2, 1, 501, "minimal")


def test_edges_give_the_same_graph_as_the_adjacency_matrix():
    dense = load_scenario_text(BASE)
    sparse = load_scenario_text(BASE.replace(EDGES_BASE_GRAPH, '[graph]\nedges = [["f1", "L"], ["f2", "f1", 1.0]]\n'))
    assert np.array_equal(dense.graph.adjacency, sparse.graph.adjacency)
    weighted = load_scenario_text(
        BASE.replace(EDGES_BASE_GRAPH, '[graph]\nedges = [["f1", "L", 0.25], ["f2", "f1"]]\n')
    )
    assert weighted.graph.adjacency[1, 0] == 0.25 and weighted.graph.adjacency[2, 1] == 1.0
