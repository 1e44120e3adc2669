"""Hybrid core: hierarchical sets, jump quadratic/decision, seeded jump draws."""

import numpy as np
import pytest

from hanes_agents.hybrid import flow_and_jump_sets, jump
from hanes_agents.scenario import ROLES, Constraint

THRESH = Constraint("agent", "threshold", "jump", {"mu": 1.0, "band": 0.05})


def _setup(x, held=None):
    x = np.asarray(x, dtype=float).reshape(-1, 1)
    N = x.shape[0]
    held = np.tile(x[None], (N, 1, 1)) if held is None else np.asarray(held, dtype=float)
    nb = ~np.eye(N, dtype=bool)
    return x, held, nb


def test_threshold_jump_set_membership():
    x, held, nb = _setup([1.04, 1.06, 0.96, 2.0])
    C, D = flow_and_jump_sets([THRESH], ["follower"] * 4, x, held, nb, np.zeros(4), 0)
    assert D.tolist() == [True, False, True, False]
    assert C.all()  # no flow constraints: flowing is always allowed


def test_roles_restrict_a_constraint():
    con = Constraint("agent", "threshold", "jump", {"mu": 1.0, "band": 0.05}, roles=("pursuer",))
    x, held, nb = _setup([1.0, 1.0])
    _, D = flow_and_jump_sets([con], ["pursuer", "evader"], x, held, nb, np.zeros(2), 0)
    assert D.tolist() == [True, False]


def test_pairwise_flow_constraint_uses_held_values():
    # agent 0 holds a stale value 3.0 of agent 1: the gap bound is violated from its view
    x = np.array([[1.0], [1.2], [1.1]])
    held = np.tile(x[None], (3, 1, 1))
    held[0, 1] = [3.0]
    nb = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=bool)
    gap = Constraint("pair", "max_gap", "flow", {"bound": 0.5})
    C, D = flow_and_jump_sets([gap], ["follower"] * 3, x, held, nb, np.zeros(3), 0)
    assert C.tolist() == [False, True, True]
    assert not D.any()


def test_global_budget_is_split_into_local_shares():
    budget = Constraint("global", "value_budget", "flow", {"budget": 3.0, "share": 1 / 3})
    x, held, nb = _setup([0.0, 0.0, 0.0])
    V = np.array([0.5, 1.5, 0.99])
    C, _ = flow_and_jump_sets([budget], ["follower"] * 3, x, held, nb, V, 0)
    assert C.tolist() == [True, False, True]
    # every agent within its share => the global objective holds
    assert V[C].sum() <= 3.0


def test_composition_union_of_jump_and_intersection_of_flow():
    cons = [
        THRESH,
        Constraint("global", "value_budget", "jump", {"budget": 1.0, "share": 1.0}),  # small value => may jump
        Constraint("pair", "max_gap", "flow", {"bound": 0.5}),
        Constraint("global", "value_budget", "flow", {"budget": 10.0, "share": 1.0}),
    ]
    x = np.array([[1.0], [3.0], [1.2]])
    held = np.tile(x[None], (3, 1, 1))
    nb = np.array([[0, 0, 1], [0, 0, 1], [1, 0, 0]], dtype=bool)
    V = np.array([5.0, 0.5, 20.0])
    C, D = flow_and_jump_sets(cons, ["follower"] * 3, x, held, nb, V, 0)
    assert D.tolist() == [True, True, False]  # threshold | small value
    assert C.tolist() == [True, False, False]  # gap ok & value ok


def test_jump_quadratic_matches_direct_evaluation():
    rng = np.random.default_rng(0)
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    e = rng.normal(size=2)
    s, w, c = 2.0, 0.4, 0
    for g in (0.3, 0.41, 0.5):
        delta = g - 1.0
        e_plus = e.copy()
        e_plus[c] += s * delta
        direct = w * e_plus @ e_plus + e_plus @ P @ e_plus
        v = np.zeros(2)
        v[c] = s
        a, b, gam = jump.jump_quadratic(s, w, e[c], e @ e, v @ P @ v, v @ P @ e, e @ P @ e)
        assert a * delta**2 + b * delta + gam == pytest.approx(direct, rel=1e-12)


def test_worst_and_mean_over_interval_closed_forms():
    # J(delta) = delta^2 with x[c] = 1, interval [0.3, 0.5]: delta in [-0.7, -0.5]
    a, b, g = np.array([1.0]), np.array([0.0]), np.array([0.0])
    worst_min = jump.jump_value(a, b, g, np.array([1.0]), 0.3, 0.5, np.array([1]), "worst")
    worst_max = jump.jump_value(a, b, g, np.array([1.0]), 0.3, 0.5, np.array([-1]), "worst")
    mean = jump.jump_value(a, b, g, np.array([1.0]), 0.3, 0.5, np.array([1]), "mean")
    assert worst_min[0] == pytest.approx(0.49)
    assert worst_max[0] == pytest.approx(0.25)
    # E[delta^2] for delta ~ U[-0.7, -0.5] = (0.7^3 - 0.5^3) / (3 * 0.2)
    assert mean[0] == pytest.approx((0.7**3 - 0.5**3) / 0.6)
    # vertex inside the interval is the maximiser's worst case
    v = jump.jump_value(
        np.array([1.0]), np.array([1.2]), np.array([0.0]), np.array([1.0]), 0.3, 0.5, np.array([-1]), "worst"
    )
    assert v[0] == pytest.approx(-0.36)  # min of d^2 + 1.2 d at d = -0.6


def test_decision_minimiser_vs_maximiser():
    J = np.array([1.0, 1.0])
    V = np.array([2.0, 2.0])
    assert jump.decide(J, V, np.array([1, -1]), "worst").tolist() == [True, False]
    assert jump.decide(J, V, np.array([1, -1]), "always").tolist() == [True, True]
    # the jump set is closed: a tie jumps, for either side; a hair beyond it does not
    assert jump.decide(V, V, np.array([1, -1]), "worst").tolist() == [True, True]
    assert jump.decide(V + 1e-15, V, np.array([1, 1]), "worst").tolist() == [False, False]
    assert jump.decide(V - 1e-15, V, np.array([-1, -1]), "worst").tolist() == [False, False]


def test_jump_draws_are_seeded_and_in_interval():
    a = jump.draw(7, np.arange(50), 120, 0.3, 0.5)
    b = jump.draw(7, np.arange(50), 120, 0.3, 0.5)
    c = jump.draw(8, np.arange(50), 120, 0.3, 0.5)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert ((a >= 0.3) & (a <= 0.5)).all()
    assert jump.draw(7, 3, 120, 0.3, 0.5) == a[3]  # scalar and vector draws agree bit for bit


def test_roles_default_is_all():
    assert THRESH.roles == ROLES


def test_choose_lands_at_the_arg_inf_of_the_post_jump_cost():
    rng = np.random.default_rng(5)
    alpha, beta, gamma = rng.uniform(0.1, 2, 50), rng.normal(size=50), rng.normal(size=50)
    v, lo, hi = rng.uniform(-1, 2, 50), 0.3, 0.5
    sign = np.where(rng.uniform(size=50) < 0.5, 1, -1)
    g = jump.choose_landing(alpha, beta, gamma, v, lo, hi, sign)
    grid = np.linspace(lo, hi, 20001)
    J = (alpha[:, None] * (grid - v[:, None]) + beta[:, None]) * (grid - v[:, None]) + gamma[:, None]
    best = np.where(sign > 0, J.min(axis=1), J.max(axis=1))
    got = (alpha * (g - v) + beta) * (g - v) + gamma
    assert ((g >= lo) & (g <= hi)).all()
    assert np.all(sign * (got - best) <= 1e-12)  # no grid point does better (a minimiser: lower)


def test_choose_on_pursuit_evasion_is_eq_17_as_written(tmp_path):
    from hanes_agents.nash import solve
    from hanes_agents.scenario import load_scenario
    from hanes_agents.simulate import simulate

    sc = load_scenario("scenarios/pursuit_evasion.toml", ["hybrid.decision=choose"])
    res = simulate(sc, solve(sc))
    # every agent that enters the jump set jumps (no declines), the pursuers to the interval's
    # lower end 0.3 (the inf of their cost), the evaders to its upper end 0.5 (the sup of theirs)
    assert sorted(j["agent"] for j in res.jumps) == ["e1", "e2", "p1", "p2"]
    assert all(j["x_after"][0] == (0.3 if j["agent"][0] == "p" else 0.5) for j in res.jumps)
    assert int(res.declined.sum()) == 0
    x = np.abs(res.x[:, :, 0]).max(axis=1)
    assert res.t[np.flatnonzero(x >= 0.2)[-1] + 1] == pytest.approx(0.79, abs=1e-9)  # measured 0.79 s (crossing)


# -- jumps at the crossing ----------------------------------------------------------------


def test_the_crossing_time_is_the_scalar_closed_form():
    from hanes_agents.hybrid import crossing_time

    a, b, x, u, mu, dt = -1.3, 0.7, 1.2, -0.4, 1.0, 0.5
    c_ = b * u / a  # x(t) = (x + c) e^{a t} - c
    exact = np.log((mu + c_) / (x + c_)) / a
    got = crossing_time(np.array([[a]]), np.array([[b]]), np.array([x]), np.array([u]), 0, mu, dt, np.array([0.0]))
    assert got == pytest.approx(exact, abs=1e-15)
    # no sign change over the step: no crossing
    assert (
        crossing_time(np.array([[a]]), np.array([[b]]), np.array([x]), np.array([u]), 0, 0.1, 0.01, np.array([1.1]))
        is None
    )


def test_pursuit_evasion_jumps_where_the_flow_reaches_the_threshold(tmp_path):
    from hanes_agents.results import run_reference
    from hanes_agents.scenario import load_scenario

    sc = load_scenario("scenarios/pursuit_evasion.toml", ["hybrid.timing=crossing"])
    m = run_reference(sc, tmp_path)
    z = np.load(tmp_path / "trajectory.npz")
    assert sorted(j["agent"] for j in m["jumps"]) == ["p1", "p2"]
    assert len(z["jump_t"]) == 2 and (z["x_pre"][:, 0] == 1.0).all()  # x(t, j) on the threshold
    for jp, t, i, k, pre, post in zip(
        m["jumps"], z["jump_t"], z["jump_agent"], z["jump_step"], z["x_pre"], z["x_post"], strict=True
    ):
        a, b = float(sc.agents[i].A[0, 0]), float(sc.agents[i].B[0, 0])
        x, u = float(z["x"][k - 1, i, 0]), float(z["u"][k - 1, i, 0])  # the step whose flow crossed
        c_ = b * u / a
        analytic = (k - 1) * sc.dt + np.log((1.0 + c_) / (x + c_)) / a
        assert abs(t - analytic) < 1e-9 and abs(jp["t"] - t) == 0.0
        assert (k - 1) * sc.dt < t <= k * sc.dt
        assert 0.3 <= post[0] <= 0.5 and pre[0] == 1.0
        # the sample after the jump: the rest of the step flowed from the landing point
        rest = k * sc.dt - t
        assert z["x"][k, i, 0] == pytest.approx((post[0] + c_) * np.exp(a * rest) - c_, abs=1e-12)
    assert m["declined_jumps"]["e1"] >= 1 and m["declined_jumps"]["e2"] >= 1  # decided at their crossing too
    # the figures the README's claims table quotes
    assert [(j["agent"], round(j["t"], 4)) for j in m["jumps"]] == [("p2", 0.4313), ("p1", 0.4944)]


def test_the_dwell_timer_is_a_state_of_the_arc(tmp_path):
    from hanes_agents.results import run_reference
    from hanes_agents.scenario import load_scenario

    sc = load_scenario("scenarios/pursuit_evasion.toml", ["hybrid.timing=crossing"])
    run_reference(sc, tmp_path)
    z = np.load(tmp_path / "trajectory.npz")
    tau, t = z["tau"], z["t"]
    assert tau[0] == pytest.approx(np.full(4, sc.hybrid.dwell))  # ready to jump at t = 0
    for jt, i, k in zip(z["jump_t"], z["jump_agent"], z["jump_step"], strict=True):
        assert tau[k, i] == pytest.approx(t[k] - jt, abs=1e-12) and tau[k, i] < sc.dt  # reset at the jump
        assert np.diff(tau[k:, i]) == pytest.approx(np.full(len(t) - k - 1, sc.dt))  # tau' = 1 after it
        # no jump of this agent while its timer is below the dwell (D n {tau >= dwell})
        later = z["jump_t"][(z["jump_agent"] == i) & (z["jump_t"] > jt)]
        assert (later - jt >= sc.hybrid.dwell - 1e-12).all()


def test_the_figures_draw_the_hybrid_arc():
    from hanes_agents.results.plots import hybrid_arc_line

    t = np.array([0.0, 0.1, 0.2, 0.3])
    x = np.array([[2.0], [1.5], [0.45], [0.4]])
    jp = {"t": 0.13, "x_before": [1.0], "x_after": [0.5]}  # inside the second step
    ts, xs = hybrid_arc_line(t, x, [jp], 0)
    assert ts.tolist() == [0.0, 0.1, 0.13, 0.13, 0.2, 0.3]  # flow, the jump at its instant, flow on
    assert xs.tolist() == [2.0, 1.5, 1.0, 0.5, 0.45, 0.4]


def test_jumps_within_a_step_are_numbered_by_their_instant():
    """A threshold crossing at 0.4313 s and a jump scheduled at 0.4400 s both first show in the
    sample of step 44: hybrid time j follows the instants (the crossing is j = 1), not the
    agents' order; a mode switch of that step comes first and carries the j before them."""
    from hanes_agents.simulate import number_jumps

    jumps = [
        {"agent": "p1", "step": 44, "t": 0.44, "kind": "scheduled"},
        {"agent": "p2", "step": 44, "t": 0.4313, "kind": "threshold"},
        {"agent": "p1", "step": 50, "t": 0.495},
    ]
    switches = [{"agent": "p2", "step": 44, "t": 0.44, "kind": "mode"}]
    out, sw = number_jumps(jumps, switches, {"p1": 0, "p2": 1})
    assert [(jp["agent"], jp["t"], jp["j"]) for jp in out] == [("p2", 0.4313, 1), ("p1", 0.44, 2), ("p1", 0.495, 3)]
    assert sw[0]["j"] == 0
