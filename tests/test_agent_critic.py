"""Adaptive critic: online value estimation converges to the (discounted) Riccati solution."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sl

from hanes_agents.agent import critic
from hanes_agents.nash import solve
from hanes_agents.scenario import load_scenario, load_scenario_text
from hanes_agents.simulate import simulate


def test_basis_and_parameter_maps_are_consistent():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(3, 3, 3))
    P = P + P.transpose(0, 2, 1)
    e = rng.normal(size=(3, 3))
    theta = critic.theta_from_P(P)
    assert np.allclose(critic.P_from_theta(theta, 3), P)
    assert np.allclose(np.sum(theta * critic.basis(e), axis=1), np.einsum("ia,iab,ib->i", e, P, e))


def _kicked_agent(A, B, Q, R, x0, rate, discount, t_final, kick, seed=0):
    """One leader regulating to 0, excited by seeded random kicks every second."""
    rng = np.random.default_rng(seed)
    n = len(x0)
    fmt = lambda M: "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in M) + "]"  # noqa: E731
    events = "".join(
        f'[[events]]\nt = {t:.2f}\nkind = "disturbance"\nagent = "1"\ndx = [{", ".join(f"{v:.5f}" for v in kick * rng.normal(size=n))}]\n'
        for t in np.arange(0.5, t_final - 0.1, 1.0)
    )
    text = f"""
dt = 0.01
t_final = {t_final}
[game]
solver = "decoupled"
gain_source = "critic"
[game.critic]
rates = [{rate}]
discount = {discount}
initial = 0.5
[[agents]]
id = "1"
role = "leader"
A = {fmt(A)}
B = {fmt(B)}
Q = {fmt(Q)}
R = {fmt(R)}
x0 = [{", ".join(map(str, x0))}]
[graph]
adjacency = [[0]]
[hybrid]
enabled = false
{events}"""
    sc = load_scenario_text(text, "critic.toml")
    return simulate(sc, solve(sc))


def test_scalar_critic_converges_to_discounted_riccati_closed_form():
    a, b, q, r, beta = -1.0, 1.0, 1.0, 1.0, 0.95
    rho = -math.log(beta)
    a_rho = a - rho / 2
    p_star = r * (a_rho + math.sqrt(a_rho**2 + b * b * q / r)) / (b * b)
    res = _kicked_agent([[a]], [[b]], [[q]], [[r]], [1.0], rate=20.0, discount=beta, t_final=40.0, kick=1.0)
    assert res.P_hat[0, 0, 0, 0] == 0.5
    assert res.P_hat[-1, 0, 0, 0] == pytest.approx(p_star, rel=0.02)


def test_two_state_critic_converges_to_riccati_solution():
    A = np.array([[0.0, 1.0], [-1.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    Q, R = np.eye(2), np.eye(1)
    P_star = sl.solve_continuous_are(A, B, Q, R)
    res = _kicked_agent(A, B, Q, R, [1.0, 0.0], rate=50.0, discount=1.0, t_final=60.0, kick=1.5)
    err = lambda k: np.linalg.norm(res.P_hat[k, 0] - P_star) / np.linalg.norm(P_star)  # noqa: E731
    assert err(0) > 0.5
    assert err(-1) < 0.02
    assert err(-1) < err(len(res.t) // 4)  # it improves over the run


def test_the_critic_stays_positive_definite_under_kicks():
    """At rate 20 the leader's jump kicks the followers' samples; unprojected, P_hat_1 reached -2.05."""
    sc = load_scenario(
        "scenarios/leader_follower.toml",
        ["game.gain_source=critic", "game.critic.rates=20", "game.critic.epsilon=0.01", "t_final=10"],
    )
    res = simulate(sc, solve(sc))
    assert res.stopped is None
    lam = np.linalg.eigvalsh(res.P_hat)  # (K, N, n)
    assert lam.min() >= 0.01 - 1e-15  # every step, every agent
    assert np.isclose(lam.min(), 0.01)  # and the floor was needed: the projection acted
    P = np.array([[[2.0, 0.0], [0.0, -1.0]]])
    out = critic.P_from_theta(critic.project(critic.theta_from_P(P), 2, 0.5), 2)
    assert np.allclose(out, [[[2.0, 0.0], [0.0, 0.5]]])  # the nearest P >= 0.5 I (Frobenius)


def test_the_critic_is_compared_with_the_networks_value_of_its_policy():
    """``critic_network_value`` against the discounted cost integrated along the stacked loop:
    the critic's own cost, e_i'Q_i e_i + u_i'R_i u_i, even where the agent weighs a neighbour's
    control (R_ij): the critic samples no neighbour's control, so neither side may count it."""
    from hanes_agents.nash import graphical_game
    from hanes_agents.results import critic_network_value, critic_reference

    weighs = ["agents.1.R_others.2=[[3.0]]", "agents.3.R_others.4=[[2.0]]"]
    sc = load_scenario("scenarios/leader_follower.toml", ["game.gain_source=critic", *weighs])
    assert sc.agents[0].R_others and sc.agents[2].R_others
    game = graphical_game(sc)
    P_hat = critic_reference(sc) * np.array([1.0, 1.3, 0.8, 1.1])[:, None, None]  # some policy
    P_net = critic_network_value(sc, P_hat)
    assert P_net is not None
    rho = -np.log(sc.game.critic.discount)
    N, n = game.N, game.n
    K = game.s[:, None, None] * P_hat * game.B.swapaxes(1, 2) / game.R  # scalar agents
    Acl = np.kron(np.eye(N), game.A) - np.kron(game.M, np.eye(n)) @ sl.block_diag(*(game.B @ K))
    h, T = 1e-3, 40.0
    step = sl.expm(Acl * h)
    E = np.eye(N * n)  # column i: the stacked error from e0 = unit error of agent i (n = 1)
    cost = np.zeros((int(T / h) + 1, N))
    for k in range(len(cost)):
        U = -np.einsum("imn,inc->imc", K, E.reshape(N, n, N * n))  # u_j of every column
        own = np.array([E[i, i] ** 2 * game.Q[i, 0, 0] + U[i, 0, i] ** 2 * game.R[i, 0, 0] for i in range(N)])
        cost[k] = np.exp(-rho * k * h) * own
        E = step @ E
    assert np.trapezoid(cost, dx=h, axis=0) == pytest.approx(P_net[:, 0, 0], rel=1e-5)
    lead = int(np.flatnonzero(game.leaders)[0])  # hears nobody: its network value is its own loop's
    k_l = float(K[lead, 0, 0])
    a, b, q, r, s = (
        float(v) for v in (game.A[0, 0], game.B[lead, 0, 0], game.Q[lead, 0, 0], game.R[lead, 0, 0], game.s[lead])
    )
    assert P_net[lead, 0, 0] == pytest.approx((q + r * k_l**2) / (2 * (s * b * k_l - a) + rho), rel=1e-12)


def test_a_neighbours_jump_is_no_bellman_sample(monkeypatch):
    """The leader's scheduled jump at 2.5 s reaches every follower with the value it broadcasts
    (its jump count rides along); their critic skips that step instead of taking the kick."""
    from hanes_agents.agent.group import Group

    sc = load_scenario("scenarios/leader_follower.toml", ["game.gain_source=critic", "t_final=4.0"])
    st = solve(sc)
    res = simulate(sc, st)
    (jp,) = res.jumps
    k, lead = jp["step"], 1
    dP = np.abs(np.diff(res.P_hat[:, :, 0, 0], axis=0))  # dP[k - 1] = |P_hat[k] - P_hat[k - 1]|
    followers = [i for i in range(sc.N) if i != lead]
    assert (dP[k - 1, followers] == 0.0).all()  # masked: no update across the neighbour's jump

    deliver = Group.deliver

    def unmasked(self, *args):
        deliver(self, *args)
        self._nbr_jumped[:] = False  # what the critic did before it heard of neighbours' jumps

    monkeypatch.setattr(Group, "deliver", unmasked)
    kicked = np.abs(np.diff(simulate(sc, st).P_hat[:, :, 0, 0], axis=0))
    normal = np.median(kicked[k - 50 : k - 1, followers], axis=0)
    assert (kicked[k - 1, followers] > 10 * normal).all()  # the kick the mask removes


def test_the_critic_takes_no_sample_across_a_refresh_after_a_hold_or_a_mode_switch(tmp_path):
    """Under the static rule a neighbour's value is held, then refreshed: the error jumps by
    what the hold missed, and a mode switch changes the error's weights.  Neither is the
    flow's Bellman equation, so P_hat must not move at those steps (exactly: the update is
    skipped and the projection keeps an inside theta bit for bit), and it does move at others.
    The refresh steps are read from the broadcasts (no delay: a state arrives at its send step)."""
    from hanes_agents.linear import effective_adjacency
    from hanes_agents.nash import solve
    from hanes_agents.scenario import load_scenario
    from hanes_agents.simulate import simulate

    sets = ["game.gain_source=critic", "trigger.rule=static", "trigger.sigma=0.2"]
    sc = load_scenario("scenarios/leader_follower.toml", sets)
    res = simulate(sc, solve(sc))
    P, bc = res.P_hat[:, :, 0, 0], res.broadcast
    W = effective_adjacency(sc.graph.adjacency, np.array([a.role == "leader" for a in sc.agents]))
    dP = np.abs(np.diff(P, axis=0))  # dP[k - 1]: the sample (k - 1, k)
    for i in range(sc.N):
        refresh = np.zeros(sc.steps, dtype=bool)
        for j in np.flatnonzero(W[i] > 0):
            steps = np.flatnonzero(bc[:, j])
            refresh[steps[np.diff(steps, prepend=-10) > 1]] = True
        refresh[0] = False
        if refresh.any():
            assert (dP[refresh[1:], i] == 0).all(), i
            assert dP[~refresh[1:], i].max() > 1e-6, i  # it learns between them
    part = load_scenario("scenarios/leader_follower_partition.toml", ["game.gain_source=critic"])
    pres = simulate(part, solve(part))
    ids = [a.id for a in part.agents]
    assert pres.mode_switches
    for sw in pres.mode_switches:
        i, k = ids.index(sw["agent"]), sw["step"]
        assert pres.P_hat[k, i, 0, 0] == pres.P_hat[k - 1, i, 0, 0], sw


def test_the_critic_steps_in_the_projections_geometry():
    """For n = 2 the step is -Gamma dt r S / (1 + |S|_F^2)^2 on P itself, S the symmetric matrix
    with <P, S>_F = r - c: the Frobenius gradient, the geometry the eigenvalue clipping projects in
    (a vech-coordinate step would move P's off-diagonal entry twice as fast)."""
    rng = np.random.default_rng(3)
    e_k, e_next = rng.normal(size=(1, 2)), rng.normal(size=(1, 2))
    P = np.array([[[1.0, 0.3], [0.3, 2.0]]])
    theta = critic.theta_from_P(P)
    dt, rate, rho, cost = 0.01, np.array([0.7]), 0.05, np.array([1.3])
    out, r = critic.update(theta, e_k, e_next, cost, dt, rate, rho, np.array([True]))
    S = (np.outer(e_next[0], e_next[0]) - np.outer(e_k[0], e_k[0])) / dt - rho * np.outer(e_k[0], e_k[0])
    assert r[0] == pytest.approx(cost[0] + np.sum(P[0] * S))  # theta' sigma is <P, S>_F
    want = P[0] - rate[0] * dt * r[0] * S / (1 + np.sum(S * S)) ** 2
    assert critic.P_from_theta(out, 2)[0] == pytest.approx(want, rel=1e-12)
