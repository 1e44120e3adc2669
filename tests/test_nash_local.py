"""Solver ``local_nash``: the Nash equilibrium among local-error strategies u_i = -K_i e_i.

Cross-checked against an independent optimiser (scipy's Nelder-Mead on each agent's own
gain, with the costs from a dense Lyapunov solve), finite differences of the cost, and the
leader's closed form (its error sees only its own control: its best response is its LQR).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import minimize

from hanes_agents.nash import (
    graphical_game,
    local_costs,
    local_gaps,
    nash_gaps,
    solve,
    solve_decoupled,
    solve_local_nash,
)
from hanes_agents.nash.local_nash import _Costs
from hanes_agents.scenario import load_scenario, random_graph_scenario


def _cost(game, K, i, X0=None) -> float:
    """J_i = tr(P_i X0) (X0 = I by default) from the stacked loop, written out independently of the solver's code."""
    N, n = game.N, game.n
    Ab, Bb = game.global_system()
    KE = np.zeros((N, game.m, N * n))
    for j in range(N):
        KE[j, :, j * n : (j + 1) * n] = K[j]
    Acl = Ab - sum(Bb[j] @ KE[j] for j in range(N))
    if np.linalg.eigvals(Acl).real.max() >= 0:
        return np.inf
    E = game.selector(i)
    C = E.T @ game.Q[i] @ E + KE[i].T @ game.R[i] @ KE[i]
    C += sum(KE[j].T @ game.R_cross[i, j] @ KE[j] for j in range(N) if j != i)
    P = sla.solve_continuous_lyapunov(Acl.T, -C)
    return float(np.trace(P) if X0 is None else np.sum(P * X0))


@pytest.fixture(scope="module")
def lf():
    game = graphical_game(load_scenario("scenarios/leader_follower.toml"))
    return game, solve_local_nash(game)


def test_no_agent_gains_by_changing_its_own_gain(lf):
    game, st = lf
    for i in range(game.N):
        J = _cost(game, st.K, i)

        def f(k, i=i):
            K = st.K.copy()
            K[i] = k.reshape(K[i].shape)
            return _cost(game, K, i)

        best = minimize(f, st.K[i].ravel(), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
        assert (J - best.fun) / J < 1e-9, i  # the local gap, by an independent optimiser
    assert max(g["rel"] for g in local_gaps(game, st.K)) < 1e-9
    assert local_costs(game, st.K) == pytest.approx([_cost(game, st.K, i) for i in range(game.N)], rel=1e-12)


def test_the_gradient_is_that_of_the_cost():
    game = graphical_game(load_scenario("scenarios/leader_follower.toml"))
    K = np.array(solve_decoupled(game).K)
    c = _Costs(game)
    for i in range(game.N):
        _, G, _ = c.gradient(i, K)
        h = 1e-6
        Kp, Km = K.copy(), K.copy()
        Kp[i] += h
        Km[i] -= h
        fd = (_cost(game, Kp, i) - _cost(game, Km, i)) / (2 * h)
        assert G.ravel()[0] == pytest.approx(fd, rel=1e-6, abs=1e-9)


def test_the_leader_keeps_its_lqr_gain_and_the_full_gap_is_reported(lf):
    game, st = lf
    lead = int(np.flatnonzero(game.leaders)[0])
    assert st.K[lead] == pytest.approx(solve_decoupled(game).K[lead], rel=1e-9)  # its error hears only itself
    full = nash_gaps(game, st, np.ones(game.N * game.n))
    assert all(g["abs"] >= -1e-12 for g in full)  # a deviation over all of e may still gain


def test_local_nash_on_a_random_graph_with_two_states(tmp_path):
    path = tmp_path / "r8.toml"
    path.write_text(random_graph_scenario(8))
    sc = load_scenario(path)
    st = solve(sc, "local_nash")
    game = graphical_game(sc)
    assert st.residual < 1e-9 and max(g["rel"] for g in local_gaps(game, st.K)) < 1e-9
    # no agent of the decoupled profile is better placed than at the local equilibrium
    dec = local_gaps(game, solve(sc, "decoupled").K)
    assert all(d["rel"] >= -1e-12 for d in dec) and max(d["rel"] for d in dec) >= st.residual
    assert np.isfinite(local_costs(game, st.K)).all()


def test_local_nash_refuses_a_game_too_large_for_it():
    """Its best responses hold an (N n) x (N n) cost matrix per agent: at N = 512, n = 2 that
    is 4 GiB, so it says so and what to use, instead of running into the OOM killer."""
    from hanes_agents.nash import SolverError, solve
    from hanes_agents.scenario import load_scenario_text

    sc = load_scenario_text(random_graph_scenario(512, t_final=0.1), overrides=["game.solver=local_nash"])
    with pytest.raises(
        SolverError, match=r"N = 512 cost matrices of size N n = 1024 \(4 GiB\).*'coupled' or 'decoupled'"
    ):
        solve(sc, eigenvalues=False)


def test_the_local_gap_at_the_scenarios_own_initial_error():
    """Beside the expectation, what each agent gains from the scenario's own e0 (X0 = e0 e0'):
    checked by Nelder-Mead on agent 4's gain with the independent cost above.  The leader
    starts on the reference (e_2(0) = 0, and it hears nobody): nothing to gain."""
    from hanes_agents.nash import compare

    sc = load_scenario("scenarios/leader_follower.toml")
    result = compare(sc)["solvers"]["local_nash"]
    at_e0 = [g["rel"] for g in result["local_gaps_at_e0"]]
    game = graphical_game(sc)
    K = np.asarray(result["K"], dtype=float)
    from hanes_agents.nash import initial_error

    e0 = initial_error(sc)
    X0 = np.outer(e0, e0)

    def f(k):
        K4 = K.copy()
        K4[3] = k.reshape(K4[3].shape)
        return _cost(game, K4, 3, X0)

    J = f(K[3].ravel())
    best = minimize(f, K[3].ravel(), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
    assert at_e0[3] == pytest.approx((J - best.fun) / J, rel=1e-4)
    assert at_e0[3] == pytest.approx(0.029, abs=0.002)  # measured: 2.9 %, with the gain moving to ~0.9
    assert abs(at_e0[1]) < 1e-12  # the leader


def test_the_expected_cost_takes_the_covariance_x0_induces():
    """game.covariance = "state": e0 ~ N(0, (M kron I)(M kron I)'), what x0 ~ N(0, I) induces; its
    equilibrium is the one of that cost (Nelder-Mead finds no better own gain) and not the default's."""
    sc = load_scenario("scenarios/leader_follower.toml", ["game.covariance=state"])
    st = solve(sc)
    game = graphical_game(sc)
    Mn = np.kron(game.M, np.eye(game.n))
    X0 = Mn @ Mn.T
    assert "x0 - 1 x_ref ~ N(0, I)" in st.info["criterion"]
    for i in range(game.N):

        def f(k, i=i):
            K = st.K.copy()
            K[i] = k.reshape(K[i].shape)
            return _cost(game, K, i, X0)

        J = f(st.K[i].ravel())
        best = minimize(f, st.K[i].ravel(), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
        assert best.fun >= J * (1 - 1e-9)
    default = solve(load_scenario("scenarios/leader_follower.toml"))
    assert np.abs(st.K - default.K).max() > 1e-3
