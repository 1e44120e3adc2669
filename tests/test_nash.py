"""Nash solvers: scalar closed forms, the coupled fixed point, the exact equilibrium, the
zero-sum saddle point, Nash gaps, dispatch from a scenario and the comparison report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hanes_agents.linear import local_error_matrix
from hanes_agents.nash import (
    GraphicalGame,
    NoStabilisingSolution,
    NotConverged,
    SolverError,
    TeamGame,
    closed_loop,
    compare,
    coupled_residuals,
    coupled_update,
    format_table,
    graphical_game,
    initial_error,
    lift,
    nash_gaps,
    nash_residuals,
    side_gaps,
    solve,
    solve_coupled,
    solve_decoupled,
    solve_exact,
    solve_fixed,
    solve_saddle,
    team_game,
)
from hanes_agents.nash.riccati import care, care_hamiltonian, care_newton
from hanes_agents.scenario import (
    Agent,
    CoupledSolver,
    FixedGains,
    Game,
    Graph,
    Hybrid,
    Reference,
    Scenario,
    Trigger,
)
from hanes_bus.faults import FaultModel

# --------------------------------------------------------------------------- builders


def scalar_game(W, pinning, leaders, a=-1.0, b=1.0, q=1.0, r=1.0, R_cross=None) -> GraphicalGame:
    W = np.asarray(W, dtype=float)
    N = W.shape[0]
    leaders = np.asarray(leaders, dtype=bool)
    M = local_error_matrix(W, np.asarray(pinning, dtype=float), leaders)
    q = np.broadcast_to(np.asarray(q, dtype=float), (N,))
    r = np.broadcast_to(np.asarray(r, dtype=float), (N,))
    Rc = np.zeros((N, N, 1, 1)) if R_cross is None else np.asarray(R_cross, dtype=float).reshape(N, N, 1, 1)
    return GraphicalGame(
        A=np.array([[a]]),
        B=np.array([[b]]),
        M=M,
        Q=q.reshape(N, 1, 1).copy(),
        R=r.reshape(N, 1, 1).copy(),
        R_cross=Rc,
        leaders=leaders,
    )


def five_agent_game() -> tuple[GraphicalGame, np.ndarray]:
    """5 agents, 2 states, leader 0; spanning tree 0 -> 1 -> {2, 4}, 2 -> 3, plus 0 -> 2 and the cycle 3 <-> 4."""
    W = np.zeros((5, 5))
    W[1, 0] = 1.0
    W[2, 0], W[2, 1] = 0.5, 1.0
    W[3, 2], W[3, 4] = 1.0, 0.5
    W[4, 1], W[4, 3] = 1.0, 0.5
    leaders = np.array([True, False, False, False, False])
    M = local_error_matrix(W, leaders.astype(float), leaders)
    rng = np.random.default_rng(0)
    Q = np.array([np.diag(rng.uniform(0.5, 2.0, 2)) for _ in range(5)])
    R = rng.uniform(0.5, 2.0, (5, 1, 1))
    Rc = np.zeros((5, 5, 1, 1))
    Rc[2, 1] = 0.3  # agent 2 dislikes its neighbour 1's effort
    Rc[4, 0] = 0.2  # ... and agent 4 the leader's, who is no in-neighbour of 4
    game = GraphicalGame(
        A=np.array([[0.0, 1.0], [-1.0, -0.5]]), B=np.array([[0.0], [1.0]]), M=M, Q=Q, R=R, R_cross=Rc, leaders=leaders
    )
    return game, rng.normal(size=10)


def scalar_agent(i, role, x0, a=-1.0, q=1.0, r=1.0, R_others=None) -> Agent:
    return Agent(
        id=str(i),
        role=role,
        A=np.array([[a]]),
        B=np.array([[1.0]]),
        x0=np.array([x0]),
        Q=np.array([[q]]),
        R=np.array([[r]]),
        R_others=R_others or {},
    )


def scenario(agents, adjacency, pinning, game: Game, reference: Reference | None = None) -> Scenario:
    return Scenario(
        name="test",
        path="<test>",
        dt=0.01,
        t_final=1.0,
        seed=1,
        agents=tuple(agents),
        graph=Graph(adjacency=np.asarray(adjacency, dtype=float), pinning=np.asarray(pinning, dtype=float)),
        reference=reference or Reference(kind="constant", value=0.5),
        game=game,
        hybrid=Hybrid(enabled=False),
        trigger=Trigger(),
        events=(),
        faults=FaultModel(),
    )


def lqr(a, b, q, r, s=1.0):
    """Scalar stabilising root of 2 a p + q - s^2 b^2 p^2 / r = 0."""
    return r * (a + math.sqrt(a * a + s * s * b * b * q / r)) / (s * s * b * b)


# --------------------------------------------------------------------------- decoupled / fixed


def test_decoupled_scalar_closed_form():
    # the paper's leader-follower graph: agent 1 leads; s = (1, 1, 2, 2)
    W = [[0, 1, 0, 0], [1, 0, 1, 1], [0, 1, 0, 1], [0, 1, 1, 0]]
    game = scalar_game(
        W, [0, 1, 0, 0], [False, True, False, False], a=-1.0, b=0.7, q=[1.0, 1.5, 1.0, 1.0], r=[1.0, 2.0, 0.5, 1.0]
    )
    assert game.s.tolist() == [1.0, 1.0, 2.0, 2.0]
    st = solve_decoupled(game)
    for i in range(4):
        p = lqr(-1.0, 0.7, game.Q[i, 0, 0], game.R[i, 0, 0], game.s[i])
        assert st.P[i, 0, 0] == pytest.approx(p, rel=1e-12)
        assert st.K[i, 0, 0] == pytest.approx(game.s[i] * 0.7 * p / game.R[i, 0, 0], rel=1e-12)
    assert st.local and st.K.shape == (4, 1, 1) and st.residual <= 1e-9
    assert st.eigenvalues.shape == (4,) and np.all(st.eigenvalues.real < 0)
    assert np.allclose(
        np.sort(st.eigenvalues.real), np.sort(np.linalg.eigvals(closed_loop(game, st.K, local=True)).real)
    )


def test_fixed_gains_scalar_closed_form_and_instability():
    game = scalar_game([[0, 0], [1, 0]], [1, 0], [True, False], a=-0.5, b=2.0, q=[1.0, 3.0], r=[1.0, 0.5])
    st = solve_fixed(game, consensus_gain=0.8, tracking_gain=1.2)
    for i, k in enumerate((1.2, 0.8)):
        s, q, r = game.s[i], game.Q[i, 0, 0], game.R[i, 0, 0]
        assert st.K[i, 0, 0] == pytest.approx(k * 2.0)
        assert st.P[i, 0, 0] == pytest.approx((q + k * k * 4.0 * r) / (2 * (s * k * 4.0 + 0.5)), rel=1e-12)
    unstable = scalar_game([[0, 0], [1, 0]], [1, 0], [True, False], a=1.0)
    with pytest.raises(NoStabilisingSolution, match=r"agent 0: closed loop has eigenvalue \+1"):
        solve_fixed(unstable, consensus_gain=2.0, tracking_gain=0.0)


def test_non_stabilisable_agents_raise():
    game = GraphicalGame(
        A=np.diag([1.0, -1.0]),
        B=np.array([[0.0], [1.0]]),
        M=np.array([[1.0]]),
        Q=np.eye(2)[None],
        R=np.ones((1, 1, 1)),
        R_cross=np.zeros((1, 1, 1, 1)),
        leaders=np.array([True]),
    )
    for solver in (solve_decoupled, solve_coupled, solve_exact):
        with pytest.raises(NoStabilisingSolution, match=r"agent 0.*not stabilisable"):
            solver(game)
    with pytest.raises(ValueError, match="agent 1 has s_i"):
        scalar_game([[0, 0], [0, 0]], [1, 0], [True, False])  # agent 1 hears nobody and is not pinned


# --------------------------------------------------------------------------- coupled


def test_coupled_leader_follower_chain_scalar():
    a, b = -1.0, 1.5
    q, r, w, g = [2.0, 1.0], [0.5, 2.0], 0.8, 1.3
    R_cross = np.zeros((2, 2))
    R_cross[1, 0] = 0.4
    game = scalar_game([[0, 0], [w, 0]], [g, 0], [True, False], a=a, b=b, q=q, r=r, R_cross=R_cross)
    st = solve_coupled(game, relaxation=1.0, tol=1e-14)
    p0 = lqr(a, b, q[0], r[0], s=g)  # the leader keeps its decoupled solution
    assert st.P[0, 0, 0] == pytest.approx(p0, rel=1e-12)
    s0, s1 = g, w
    a_eff = a + w * s0 * b * b * p0 / r[0]
    q_eff = q[1] + s0**2 * p0**2 * b**2 * R_cross[1, 0] / r[0] ** 2
    assert st.P[1, 0, 0] == pytest.approx(lqr(a_eff, b, q_eff, r[1], s=s1), rel=1e-12)
    assert st.residual <= 1e-9 and np.all(coupled_residuals(game, st.P) <= 1e-9)
    assert st.iterations <= 3  # exact after the leader is known
    assert st.K[1, 0, 0] == pytest.approx(s1 * b * st.P[1, 0, 0] / r[1], rel=1e-12)


def test_coupled_symmetric_pair_scalar():
    # two followers, both pinned (g = 1), hearing each other with w = 0.5: s = 1.5
    a, b, q, r, w = -1.0, 1.0, 1.0, 1.0, 0.5
    game = scalar_game([[0, w], [w, 0]], [1, 1], [False, False], a=a, b=b, q=q, r=r)
    st = solve_coupled(game, relaxation=0.7, tol=1e-14)
    p = st.P[:, 0, 0]
    assert p[0] == pytest.approx(p[1], rel=1e-12)
    s = 1.5
    # the fixed point: p = Ric(p) with a_eff = a + w s b^2 p / r
    assert p[0] == pytest.approx(lqr(a + w * s * b * b * p[1] / r, b, q, r, s=s), rel=1e-12)
    assert np.all(coupled_residuals(game, st.P) <= 1e-9)
    assert 0 < st.info["contraction"] < 1
    assert p[0] > lqr(a, b, q, r, s=s)  # neighbours' actions push against e_i: larger value than decoupled


def test_coupled_update_is_the_agent_local_step():
    game, _ = five_agent_game()
    st = solve_coupled(game, relaxation=0.5, tol=1e-13, max_iter=2000)
    assert st.residual <= 1e-9
    assert st.info["ignored_R_cross"] == [(4, 0)]
    for i in range(game.N):
        nbrs = [
            (
                -game.M[i, j],
                game.s[j],
                game.B[j],
                game.R[j],
                st.P[j],
                game.R_cross[i, j] if np.any(game.R_cross[i, j]) else None,
            )
            for j in game.in_neighbours(i)
        ]
        P_i = coupled_update(game.A, game.B[i], game.Q[i], game.R[i], game.s[i], nbrs)
        assert np.allclose(P_i, st.P[i], rtol=1e-9, atol=1e-11)
    assert game.in_neighbours(0) == []  # the leader: decoupled
    assert np.allclose(st.P[0], solve_decoupled(game).P[0], rtol=1e-12)


def test_coupled_not_converged():
    game, _ = five_agent_game()
    with pytest.raises(NotConverged, match="did not converge in 1 iterations") as info:
        solve_coupled(game, max_iter=1)
    assert info.value.iterations == 1 and info.value.last_update > 0
    assert isinstance(info.value, ValueError) and isinstance(info.value, SolverError)
    # a ring of unpinned followers with a = -1, q = 1: 2 |1/(jw + 1)| = 2 > 1, no fixed point
    N = 6
    W = np.zeros((N, N))
    for i in range(N):
        W[i, (i - 1) % N] = W[i, (i + 1) % N] = 1.0
    ring = scalar_game(W, [1] + [0] * (N - 1), [True] + [False] * (N - 1))
    with pytest.raises(NotConverged, match="diverges") as info:
        solve_coupled(ring, relaxation=0.5, max_iter=500)
    assert info.value.iterations < 50 and len(info.value.history) == info.value.iterations


def test_coupled_blow_up_is_reported_as_divergence():
    """A pinned ring of double integrators: P grows by ~1.5x per sweep while the relative update
    stays near 0.47 (a ratio just under 1).  It used to end as "NoStabilisingSolution ... Riccati
    residual exceeds tol" at sweep 18; it is a divergence, said as such, by sweep 8."""
    N = 8
    adj = np.zeros((N, N))
    for i in range(N):
        adj[i, (i - 1) % N] = adj[i, (i + 1) % N] = 1.0
    M = np.diag(adj.sum(1)) - adj
    M[0, 0] += 1.0
    game = GraphicalGame(
        A=np.array([[0.0, 1.0], [0.0, 0.0]]),
        B=np.array([[0.0], [1.0]]),
        M=M,
        Q=np.tile(np.eye(2), (N, 1, 1)),
        R=np.ones((N, 1, 1)),
        R_cross=np.zeros((N, N, 1, 1)),
        leaders=np.zeros(N, dtype=bool),
    )
    with pytest.raises(NotConverged, match=r"coupled iteration diverges: the largest \|\|P_i\|\| grew") as info:
        solve_coupled(game)
    assert info.value.iterations <= 10 and "may not exist" in str(info.value)


# --------------------------------------------------------------------------- exact


def test_exact_single_agent_is_lqr():
    a, b, q, r, g = 0.5, 2.0, 3.0, 0.7, 1.5
    game = scalar_game([[0]], [g], [True], a=a, b=b, q=q, r=r)
    st = solve_exact(game)
    p = lqr(a, b, q, r, s=g)
    assert not st.local and st.K.shape == (1, 1, 1) and st.P.shape == (1, 1, 1)
    assert st.P[0, 0, 0] == pytest.approx(p, rel=1e-11)
    assert st.K[0, 0, 0] == pytest.approx(g * b * p / r, rel=1e-11)


def test_exact_two_agent_scalar_coupled_equations():
    # follower 1 hears leader 0 and dislikes its effort
    game = scalar_game(
        [[0, 0], [0.9, 0]],
        [1.2, 0],
        [True, False],
        a=0.3,
        b=1.0,
        q=[1.0, 2.0],
        r=[1.0, 0.5],
        R_cross=[[0, 0], [0.3, 0]],
    )
    st = solve_exact(game)
    K, res = nash_residuals(game, st.P)
    assert np.all(res <= 1e-9) and np.allclose(K, st.K, rtol=1e-12)
    Ab, Bb = game.global_system()
    for i in range(2):  # each P_i is agent i's best-response Riccati solution
        j = 1 - i
        Qbar, Rw = game.cost_weights(i)
        br = care(Ab - Bb[j] @ st.K[j], Bb[i], Qbar + st.K[j].T @ Rw[j] @ st.K[j], game.R[i])
        assert np.allclose(br.P, st.P[i], rtol=1e-9, atol=1e-12)
    # the leader's error evolves alone, so its best response ignores the follower
    assert st.K[0, 0, 1] == pytest.approx(0.0, abs=1e-12)


def test_exact_nash_gap_vanishes_and_local_gaps_are_nonnegative():
    game, z0 = five_agent_game()
    ex = solve_exact(game)
    assert ex.residual <= 1e-9 and np.all(ex.eigenvalues.real < 0) and ex.eigenvalues.shape == (10,)
    for g in nash_gaps(game, ex, z0):
        assert g["reason"] is None
        assert abs(g["abs"]) <= 1e-8 and abs(g["rel"]) <= 1e-8 and abs(g["trace"]) <= 1e-8
    for st in (solve_decoupled(game), solve_coupled(game), solve_fixed(game)):
        gaps = nash_gaps(game, st, z0)
        assert [g["agent"] for g in gaps] == list(range(5))
        for g in gaps:
            assert g["reason"] is None and g["abs"] >= -1e-9 and g["trace"] >= -1e-9
            assert g["best_response_cost"] <= g["cost"] + 1e-9
        assert max(g["rel"] for g in gaps) > 1e-6  # local strategies are not a full-information equilibrium


def test_gap_of_a_best_response_substitution_is_zero():
    game, z0 = five_agent_game()
    dec = solve_decoupled(game)
    K = lift(game, dec.K)
    Ab, Bb = game.global_system()
    i = 3
    Qbar, Rw = game.cost_weights(i)
    others = [j for j in range(5) if j != i]
    Acl = Ab - sum(Bb[j] @ K[j] for j in others)
    Qd = Qbar + sum(K[j].T @ Rw[j] @ K[j] for j in others)
    K[i] = care(Acl, Bb[i], Qd, game.R[i]).K
    from hanes_agents.nash import Strategy

    prof = Strategy("custom", False, K, np.zeros((5, 10, 10)), 0.0, 0, np.array([]), 0.0)
    gaps = nash_gaps(game, prof, z0)
    assert abs(gaps[i]["abs"]) <= 1e-10
    assert gaps[i]["cost"] < nash_gaps(game, dec, z0)[i]["cost"]


# --------------------------------------------------------------------------- saddle


def test_saddle_scalar_closed_form():
    a, q = 0.4, 2.0
    b = np.array([1.0, 0.6, 0.9])
    r = np.array([1.5, 0.8, -3.0])  # two minimisers, one maximiser
    game = TeamGame(A=np.array([[a]]), B=b.reshape(3, 1, 1), Q=np.array([[q]]), R=r.reshape(3, 1, 1), sign=np.sign(r))
    S = float(np.sum(b**2 / r))
    p = (a + math.sqrt(a * a + q * S)) / S
    st = solve_saddle(game)
    assert np.allclose(st.P[:, 0, 0], p, rtol=1e-12)
    assert np.allclose(st.K[:, 0, 0], b * p / r, rtol=1e-12)
    assert st.eigenvalues[0].real == pytest.approx(-math.sqrt(a * a + q * S), rel=1e-10)
    for g in nash_gaps(game, st, np.array([1.3])) + side_gaps(game, st, np.array([1.3])):
        assert g["reason"] is None and abs(g["abs"]) <= 1e-8 and abs(g["rel"]) <= 1e-8


def test_saddle_without_stabilising_solution_raises():
    # maximiser's |R| too small: S = 1 - 4 < 0, a^2 + q S < 0
    game = TeamGame(
        A=np.array([[-1.0]]),
        B=np.ones((2, 1, 1)),
        Q=np.array([[1.0]]),
        R=np.array([[[1.0]], [[-0.25]]]),
        sign=np.array([1.0, -1.0]),
    )
    with pytest.raises(NoStabilisingSolution, match=r"zero-sum game Riccati.*S = .*-3"):
        solve_saddle(game)
    with pytest.raises(ValueError, match="maximises"):
        TeamGame(A=np.array([[-1.0]]), B=np.ones((1, 1, 1)), Q=np.eye(1), R=np.ones((1, 1, 1)), sign=np.array([-1.0]))


def random_team_game(seed=4) -> tuple[TeamGame, np.ndarray]:
    """4 agents with 2 states each (heterogeneous A_i), 2 pursuers and 2 evaders, coupled cost."""
    rng = np.random.default_rng(seed)
    N, n = 4, 2
    Ai = [rng.normal(size=(n, n)) - 2.5 * np.eye(n) for _ in range(N)]
    A = np.zeros((N * n, N * n))
    B = np.zeros((N, N * n, 1))
    for i in range(N):
        A[i * n : (i + 1) * n, i * n : (i + 1) * n] = Ai[i]
        B[i, i * n : (i + 1) * n, 0] = rng.normal(size=n)
    F = rng.normal(size=(N * n, N * n))
    Q = F @ F.T / (N * n) + np.eye(N * n)
    R = np.array([[[1.0]], [[1.5]], [[-10.0]], [[-13.0]]])  # evaders need |R| large enough for a saddle
    return TeamGame(A=A, B=B, Q=Q, R=R, sign=np.array([1.0, 1.0, -1.0, -1.0])), rng.normal(size=N * n)


def test_saddle_unilateral_and_side_deviations_gain_nothing():
    game, z0 = random_team_game()
    st = solve_saddle(game)
    assert st.residual <= 1e-9 and np.all(st.eigenvalues.real < 0)
    # independent cross-checks of the game Riccati solution
    Bb, Rb = game.stacked()
    for other in (
        care_hamiltonian(game.A, Bb, game.Q, Rb, require_psd=False),
        care_newton(game.A, Bb, game.Q, Rb, require_psd=False),
    ):
        assert np.linalg.norm(other.P - st.P[0]) <= 1e-9 * np.linalg.norm(st.P[0])
    gaps = nash_gaps(game, st, z0)
    assert [g["sign"] for g in gaps] == [1, 1, -1, -1]
    sides = side_gaps(game, st, z0)
    assert [s["side"] for s in sides] == ["pursuers", "evaders"] and sides[1]["agents"] == [2, 3]
    for g in gaps + sides:
        assert g["reason"] is None
        assert abs(g["abs"]) <= 1e-8 and abs(g["rel"]) <= 1e-8 and abs(g["trace"]) <= 1e-8
        assert g["cost"] == pytest.approx(float(z0 @ st.P[0] @ z0), rel=1e-10)


def test_saddle_gap_sign_convention_away_from_the_saddle():
    game, z0 = random_team_game()
    st = solve_saddle(game)
    from hanes_agents.nash import Strategy

    K = st.K * 0.5  # everybody plays half the saddle gain: both sides can gain
    prof = Strategy("custom", False, K, st.P, 0.0, 0, np.array([]), 0.0)
    for g in nash_gaps(game, prof, z0):
        if g["reason"] is None:
            assert g["abs"] >= -1e-9
            # a pursuer's best response lowers J, an evader's raises it
            assert g["sign"] * (g["cost"] - g["best_response_cost"]) == pytest.approx(g["abs"], rel=1e-9, abs=1e-12)


def test_pursuit_evasion_scenario():
    from hanes_agents.scenario import load_scenario

    sc = load_scenario("scenarios/pursuit_evasion.toml")
    game = team_game(sc)
    assert game.sign.tolist() == [1, 1, -1, -1] and np.allclose(game.Q, sc.game.Q_team)
    st = solve(sc)
    assert st.solver == "saddle" and st.K.shape == (4, 1, 4) and st.P.shape == (4, 4, 4)
    assert np.allclose(initial_error(sc), [2.0, 1.8, 1.5, 1.2])
    for g in nash_gaps(sc, st) + side_gaps(sc, st):
        assert abs(g["abs"]) <= 1e-8


# --------------------------------------------------------------------------- scenarios, dispatch, report


def test_solve_dispatch_from_a_hand_built_scenario():
    agents = [
        scalar_agent(0, "leader", 1.0, q=1.5),
        scalar_agent(1, "follower", 0.2, R_others={0: np.array([[0.1]])}),
        scalar_agent(2, "follower", -0.4),
    ]
    adj = [[0, 1, 0], [1, 0, 0], [0, 1, 0]]  # the leader's in-edge is dropped
    game_cfg = Game(
        type="graphical",
        solver="coupled",
        coupled=CoupledSolver(relaxation=0.9, tol=1e-12, max_iter=50),
        fixed=FixedGains(0.5, 0.7),
    )
    sc = scenario(agents, adj, [1, 0, 0], game_cfg)
    g = graphical_game(sc)
    assert g.M.tolist() == [[1, 0, 0], [-1, 1, 0], [0, -1, 1]]
    assert g.R_cross[1, 0, 0, 0] == 0.1 and g.leaders.tolist() == [True, False, False]
    e0 = initial_error(sc)
    assert np.allclose(e0, g.M @ (np.array([1.0, 0.2, -0.4]) - 0.5))
    st = solve(sc)
    assert st.solver == "coupled" and st.info["relaxation"] == 0.9 and st.residual <= 1e-9
    assert solve(sc, "fixed").K[:, 0, 0].tolist() == [0.7, 0.5, 0.5]
    for name in ("decoupled", "exact"):
        s = solve(sc, name)
        assert s.solver == name and s.eigenvalues.shape == (3,)
    assert solve(sc, "decoupled", eigenvalues=False).eigenvalues.size == 0
    with pytest.raises(ValueError, match="does not apply"):
        solve(sc, "saddle")
    gaps = nash_gaps(sc, solve(sc, "exact"))  # z0 from the scenario
    assert all(abs(x["abs"]) <= 1e-8 for x in gaps)


def test_graphical_game_with_different_drifts_is_rejected():
    agents = [scalar_agent(0, "leader", 1.0), scalar_agent(1, "follower", 0.0, a=-2.0)]
    sc = scenario(agents, [[0, 0], [1, 0]], [1, 0], Game(type="graphical", solver="decoupled"))
    with pytest.raises(ValueError, match="needs one drift A"):
        graphical_game(sc)


def test_compare_report_leader_follower():
    from hanes_agents.scenario import load_scenario

    sc = load_scenario("scenarios/leader_follower.toml")
    res = compare(sc)
    assert list(res["solvers"]) == [
        "decoupled",
        "coupled",
        "exact",
        "fixed",
        "cooperative",
        "local_nash",
        "neighbour_nash",
    ]
    for entry in res["solvers"].values():
        assert entry["ok"], entry["error"]
        assert entry["wall_s"] >= 0 and len(entry["gaps"]) == 4 and len(entry["eigenvalues"]) == 4
        assert all(g["abs"] >= -1e-9 for g in entry["gaps"])
    assert max(abs(g["abs"]) for g in res["solvers"]["exact"]["gaps"]) <= 1e-8
    json.dumps(res)  # plain data only
    table = format_table(res)
    for word in ("decoupled", "coupled", "exact", "fixed", "cooperative", "local_nash", "residual", "Nash gap"):
        assert word in table
    # every solver: the network's loop (continuous and sampled), and both gaps
    assert "network max Re" in table and "rho, dt=0.01" in table and "local (own K_i only" in table
    for entry in res["solvers"].values():
        assert entry["network"]["stable"] and entry["network"]["max_re"] < 0 and entry["network"]["rho_sampled"] < 1
        if entry["local"]:
            assert len(entry["local_gaps"]) == 4 and all(g["rel"] >= -1e-12 for g in entry["local_gaps"])
    assert max(g["rel"] for g in res["solvers"]["local_nash"]["local_gaps"]) < 1e-9
    assert max(len(line) for line in table.splitlines()) <= 122  # six solvers


def test_compare_raises_when_no_solver_succeeds():
    # an unstable evader with a tiny |R|: 2 a p + q + p^2 / |r| = 0 has no real root, no saddle
    agents = [scalar_agent("p", "pursuer", 1.0), scalar_agent("e", "evader", 1.0, a=1.0, r=-0.01)]
    sc = scenario(agents, [[0, 1], [1, 0]], [0, 0], Game(type="zero_sum", solver="saddle"))
    with pytest.raises(NoStabilisingSolution, match="zero-sum game Riccati"):
        compare(sc)
    with pytest.raises(SolverError):
        solve(sc)
