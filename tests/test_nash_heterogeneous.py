"""Graphical games with each agent's own B_i: every solver, against computations written
independently of the solvers (the scalar closed form, the loop in state coordinates, a
derivative-free optimiser), and the simulator tracking the command generator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import minimize

from hanes_agents.nash import (
    GraphicalGame,
    closed_loop,
    coupled_update,
    graphical_game,
    local_gaps,
    nash_gaps,
    network_stability,
    solve,
    solve_decoupled,
)
from hanes_agents.scenario import ScenarioError, load_scenario, load_scenario_text
from hanes_agents.simulate import simulate

FIVE = "scenarios/graphical_game_five_agents.toml"
LOCAL = ("decoupled", "coupled", "fixed", "cooperative", "local_nash")


@pytest.fixture(scope="module")
def five():
    sc = load_scenario(FIVE)
    return sc, graphical_game(sc)


def _state_loop(sc, K) -> np.ndarray:
    """The loop in state coordinates, built from the agents' own (A, B_i):
    x' = blkdiag(A) x + blkdiag(B_i) u, u_i = -K_i e_i, e = (M kron I) x (x_0 = 0)."""
    n = sc.n
    M = graphical_game(sc).M  # the error matrix itself is checked in tests/test_scenario.py
    Ax = sla.block_diag(*[a.A for a in sc.agents])
    Bx = sla.block_diag(*[a.B for a in sc.agents])
    return Ax - Bx @ sla.block_diag(*K) @ np.kron(M, np.eye(n))


def test_the_scenario_has_different_input_matrices(five):
    sc, game = five
    assert not game.homogeneous and len({a.B.tobytes() for a in sc.agents}) == 5
    assert game.B.shape == (5, 2, 1)


def test_decoupled_scalar_closed_form_per_agent():
    # three scalar agents on a chain, each with its own b_i: p_i = r (a + sqrt(a^2 + s^2 b^2 q / r)) / (s^2 b^2)
    a, q, r = 0.4, 2.0, 0.5
    b = np.array([1.0, -2.5, 0.3])
    M = np.array([[1.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [0.0, -1.0, 2.0]])  # s = (1, 1, 2)
    game = GraphicalGame(
        A=np.array([[a]]),
        B=b.reshape(3, 1, 1),
        M=M,
        Q=np.full((3, 1, 1), q),
        R=np.full((3, 1, 1), r),
        R_cross=np.zeros((3, 3, 1, 1)),
        leaders=np.array([True, False, False]),
    )
    s = np.diag(M)
    p = r * (a + np.sqrt(a**2 + s**2 * b**2 * q / r)) / (s**2 * b**2)
    st = solve_decoupled(game)
    assert st.P.ravel() == pytest.approx(p, rel=1e-12)
    assert st.K.ravel() == pytest.approx(s * b * p / r, rel=1e-12)


@pytest.mark.parametrize("solver", LOCAL)
def test_every_local_solver_runs_the_loop_of_the_agents_own_inputs(five, solver):
    sc, game = five
    st = solve(sc, solver)
    mine = np.sort_complex(np.linalg.eigvals(closed_loop(game, st.K, local=True)))
    theirs = np.sort_complex(np.linalg.eigvals(_state_loop(sc, st.K)))
    assert mine == pytest.approx(theirs, abs=1e-9)  # similar matrices: (M kron I) is invertible
    ns = network_stability(game, st, sc.dt)
    assert ns.stable and ns.rightmost.real == pytest.approx(theirs.real.max(), abs=1e-9)
    if solver == "cooperative":
        assert st.info["theorem"] is False  # different B_i: the coupling-gain theorem does not apply


def test_coupled_is_each_agents_update_with_its_neighbours_inputs(five):
    sc, game = five
    st = solve(sc, "coupled")
    assert st.residual < 1e-9
    for i in range(game.N):
        nbrs = [
            (-game.M[i, j], game.s[j], game.B[j], game.R[j], st.P[j], game.R_cross[i, j]) for j in game.in_neighbours(i)
        ]
        P_i = coupled_update(game.A, game.B[i], game.Q[i], game.R[i], game.s[i], nbrs)
        assert P_i == pytest.approx(st.P[i], rel=1e-8, abs=1e-10)


def test_exact_gains_are_each_agents_best_response(five):
    sc, game = five
    st = solve(sc, "exact")
    gaps = nash_gaps(sc, st)
    assert max(abs(g["rel"]) for g in gaps) < 1e-9
    # each K_i against the LQR of agent i on the others' loop, stacked here from the agents' own
    # (A, B_i) and solved by scipy's CARE (not the solver's Lyapunov iteration)
    N, n = game.N, game.n
    Ab = np.kron(np.eye(N), game.A)
    Bb = [np.kron(game.M[:, [j]], sc.agents[j].B) for j in range(N)]
    for i in range(N):
        A_i = Ab - sum(Bb[j] @ st.K[j] for j in range(N) if j != i)
        E = np.zeros((n, N * n))
        E[:, i * n : (i + 1) * n] = np.eye(n)
        Q_i = E.T @ game.Q[i] @ E + sum(st.K[j].T @ game.R_cross[i, j] @ st.K[j] for j in range(N) if j != i)
        P = sla.solve_continuous_are(A_i, Bb[i], Q_i, game.R[i])
        K_br = np.linalg.solve(game.R[i], Bb[i].T @ P)
        assert np.abs(st.K[i] - K_br).max() < 1e-9, i


def test_local_nash_no_agent_gains_by_changing_its_own_gain(five):
    sc, game = five
    st = solve(sc, "local_nash")
    n = sc.n
    M = game.M

    def cost(K, i) -> float:  # E tr P_i in state coordinates, written out here
        X = _state_loop(sc, K)
        if np.linalg.eigvals(X).real.max() >= 0:
            return np.inf
        T = np.kron(M, np.eye(n))  # e = T x, e0 ~ N(0, I): x0 ~ N(0, T^-1 T^-T)
        Ei = T[i * n : (i + 1) * n]
        C = Ei.T @ game.Q[i] @ Ei
        for j in range(game.N):
            W = game.R[i] if j == i else game.R_cross[i, j]
            KjEj = K[j] @ T[j * n : (j + 1) * n]
            C = C + KjEj.T @ W @ KjEj
        P = sla.solve_continuous_lyapunov(X.T, -C)
        Ti = np.linalg.inv(T)
        return float(np.trace(Ti.T @ P @ Ti))

    for i in range(game.N):
        J = cost(st.K, i)

        def f(k, i=i):
            K = st.K.copy()
            K[i] = k.reshape(K[i].shape)
            return cost(K, i)

        best = minimize(f, st.K[i].ravel(), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
        assert (J - best.fun) / J < 1e-8, i
    assert max(g["rel"] for g in local_gaps(game, st.K)) < 1e-9


def test_the_followers_track_the_command_generator(five):
    sc, _ = five
    res = simulate(sc, solve(sc))
    gap = np.abs(res.x - res.ref[:, None, :]).max(axis=(1, 2))  # every follower against x_0(t)
    assert gap[0] > 1.0 and gap[-1] < 1e-5
    err = np.linalg.norm(res.e_true, axis=2).max(axis=1)  # the worst local error
    assert err[res.t >= 0.5 * sc.t_final].max() < sc.tolerance


def test_different_drifts_are_refused_with_the_reason():
    text = Path(FIVE).read_text().replace('id = "4"\n', 'id = "4"\nA = [[-1.0, 1.0], [-4.0, -1.0]]\n', 1)
    with pytest.raises(ScenarioError) as err:
        load_scenario_text(text, "five.toml")
    msg = str(err.value)
    assert 'agents[3] (id "4").A' in msg and "one drift A" in msg and "B may differ" in msg


# -- agents with different numbers of inputs -----------------------------------------------
# agent "2" gets a second input (m_2 = 2), so agent "1"'s weight on it is 2 x 2
WIDE = [
    "agents.2.B=[[2.0, 0.0], [3.0, 1.0]]",
    "agents.2.R=[[9.0, 0.0], [0.0, 4.0]]",
    "agents.1.R_others.2=[[1.0, 0.0], [0.0, 2.0]]",
]
ALL = (*LOCAL, "exact")


@pytest.fixture(scope="module")
def wide():
    sc = load_scenario(FIVE, WIDE)
    return sc, graphical_game(sc)


def test_mixed_widths_are_padded_with_inputs_that_move_nothing(wide):
    sc, game = wide
    assert [a.m_own for a in sc.agents] == [1, 2, 1, 1, 1] and game.m == 2
    a1 = sc.agents[0]
    assert np.all(a1.B[:, 1] == 0) and a1.R[1, 1] == 1.0 and a1.R[0, 1] == 0.0
    assert a1.R_others[1] == pytest.approx(np.diag([1.0, 2.0]))  # agent 2's own width, not padded
    assert sc.agents[3].R_others[0].shape == (2, 2) and sc.agents[3].R_others[0][1, 1] == 0.0


def test_a_neighbour_weight_has_the_neighbours_width():
    bad = [*WIDE[:2], "agents.1.R_others.2=[[1.0]]"]
    with pytest.raises(ScenarioError) as err:
        load_scenario(FIVE, bad)
    assert "R_others.2" in str(err.value) and "m_j = 2" in str(err.value)


@pytest.mark.parametrize("solver", ALL)
def test_every_solver_gives_padded_inputs_a_zero_gain(wide, solver):
    sc, game = wide
    st = solve(sc, solver)
    for i, a in enumerate(sc.agents):  # local (N, m, n) or global (N, m, N n) gains alike
        assert np.abs(st.K[i, a.m_own :]).max(initial=0.0) < 1e-12, (solver, i)
    assert network_stability(game, st, sc.dt).stable


def test_decoupled_gains_of_mixed_widths_against_scipy(wide):
    sc, game = wide
    st = solve_decoupled(game)
    for i, a in enumerate(sc.agents):
        mi = a.m_own
        B = game.s[i] * a.B[:, :mi]  # the agent's own inputs, unpadded
        P = sla.solve_continuous_are(game.A, B, a.Q, a.R[:mi, :mi])
        assert st.P[i] == pytest.approx(P, rel=1e-10)
        assert st.K[i, :mi] == pytest.approx(np.linalg.solve(a.R[:mi, :mi], B.T @ P), rel=1e-10)


def test_exact_gains_of_mixed_widths_are_best_responses_with_the_own_inputs(wide):
    sc, game = wide
    st = solve(sc, "exact")
    N, n = game.N, game.n
    w = [a.m_own for a in sc.agents]
    Ab = np.kron(np.eye(N), game.A)
    Bb = [np.kron(game.M[:, [j]], sc.agents[j].B[:, : w[j]]) for j in range(N)]  # unpadded
    K = [st.K[j, : w[j]] for j in range(N)]
    for i in range(N):
        A_i = Ab - sum(Bb[j] @ K[j] for j in range(N) if j != i)
        E = np.zeros((n, N * n))
        E[:, i * n : (i + 1) * n] = np.eye(n)
        Rij = [game.R_cross[i, j][: w[j], : w[j]] for j in range(N)]
        Q_i = E.T @ game.Q[i] @ E + sum(K[j].T @ Rij[j] @ K[j] for j in range(N) if j != i)
        R_i = game.R[i][: w[i], : w[i]]
        P = sla.solve_continuous_are(A_i, Bb[i], Q_i, R_i)
        assert np.abs(K[i] - np.linalg.solve(R_i, Bb[i].T @ P)).max() < 1e-9, i


def test_padded_inputs_stay_exactly_zero_in_the_simulation(wide):
    # the runtime with these widths equals simulate bit for bit: tests/test_runtime.py, case gg5
    sc, _ = wide
    short = load_scenario(FIVE, [*WIDE, "t_final=0.5"])
    sim = simulate(short, solve(short))
    for i, a in enumerate(sc.agents):
        assert np.all(sim.u[:, i, a.m_own :] == 0.0)
    assert np.abs(sim.u[:, 1, 1]).max() > 1e-3  # agent 2's second input is used
