"""Solver ``neighbour_nash``: the Nash equilibrium among strategies on own and in-neighbours'
errors.  Cross-checked against the full-information equilibrium (``exact``) where the class
contains it, and against scipy's Nelder-Mead on each agent's own gains, with costs written
in state coordinates independently of the solver.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

from hanes_agents.cli import main
from hanes_agents.nash import graphical_game, nash_gaps, neighbour_blocks, pattern_gaps, solve
from hanes_agents.scenario import load_scenario

LF, FIVE = "scenarios/leader_follower.toml", "scenarios/graphical_game_five_agents.toml"


def test_on_the_leader_follower_graph_it_finds_the_exact_equilibrium():
    sc = load_scenario(LF)
    nb, ex = solve(sc, "neighbour_nash"), solve(sc, "exact")
    game = graphical_game(sc)
    # exact's gains read only each agent's own and in-neighbours' errors here ...
    for i, b in enumerate(neighbour_blocks(game)):
        outside = np.delete(ex.K[i], [j * game.n + q for j in b for q in range(game.n)], axis=1)
        assert np.abs(outside).max(initial=0.0) < 1e-12
    # ... so the class contains it, and the sweeps reach it: to 1e-9 in every agent's cost, and
    # so to about its square root in the gains (a cost is quadratic about its minimum)
    assert np.abs(nb.K - ex.K).max() < 1e-7
    assert max(abs(g["trace_rel"]) for g in nash_gaps(sc, nb)) < 1e-9


def test_no_agent_gains_by_changing_its_own_gains_on_the_five_agent_game():
    sc = load_scenario(FIVE)
    game, st = graphical_game(sc), solve(sc, "neighbour_nash")
    n, M = sc.n, game.M
    T = np.kron(M, np.eye(n))  # e = T x (x_0 = 0), e0 ~ N(0, I): x0 ~ N(0, T^-1 T^-T)
    Ti = np.linalg.inv(T)
    Ax = sla.block_diag(*[a.A for a in sc.agents])
    Bx = sla.block_diag(*[a.B for a in sc.agents])

    def cost(K, i) -> float:  # E tr P_i of u = -K e, in state coordinates
        X = Ax - Bx @ np.vstack(list(K)) @ T
        if np.linalg.eigvals(X).real.max() >= 0:
            return np.inf
        Ei = T[i * n : (i + 1) * n]
        C = Ei.T @ game.Q[i] @ Ei
        for j in range(game.N):
            W = game.R[i] if j == i else game.R_cross[i, j]
            C = C + (K[j] @ T).T @ W @ (K[j] @ T)
        P = sla.solve_continuous_lyapunov(X.T, -C)
        return float(np.trace(Ti.T @ P @ Ti))

    blocks = neighbour_blocks(game)
    for i, b in enumerate(blocks):
        cols = [j * n + q for j in b for q in range(n)]
        J = cost(st.K, i)

        def f(k, i=i, cols=cols):
            K = st.K.copy()
            K[i][:, cols] = k.reshape(K[i][:, cols].shape)
            return cost(K, i)

        best = minimize(f, st.K[i][:, cols].ravel(), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
        assert (J - best.fun) / J < 1e-8, i
        assert np.abs(np.delete(st.K[i], cols, axis=1)).max() == 0.0  # nothing outside its blocks
    F = [st.K[i][:, [j * n + q for j in b for q in range(n)]] for i, b in enumerate(blocks)]
    assert max(g["rel"] for g in pattern_gaps(game, blocks, F)) < 1e-9
    # the wider class does no worse than local_nash in the full-information gap
    loc = solve(sc, "local_nash")
    assert max(g["trace_rel"] for g in nash_gaps(sc, st)) < max(g["trace_rel"] for g in nash_gaps(sc, loc))


def test_run_refuses_it_with_the_reason(capsys):
    rc = main(["run", LF, "--set", "game.solver=neighbour_nash", "--out", "/nonexistent/never"])
    err = capsys.readouterr().err
    assert rc == 2 and "neighbour_nash" in err and "do not carry" in err and "--agents-per-process 4" in err
