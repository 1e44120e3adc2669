"""The network's closed loop: every agent's strategy at once, continuous and sampled.

Each figure is checked against an independent computation: a dense eigen-decomposition for
ARPACK, closed forms for triangular (tree) graphs, the ZOH of the scalar loop.
"""

from __future__ import annotations

import numpy as np
import pytest
from runtime_helpers import hanes

from hanes_agents.linear import zoh
from hanes_agents.nash import (
    GraphicalGame,
    closed_loop,
    coupling_gain_bound,
    graphical_game,
    network_stability,
    solve,
    solve_cooperative,
    solve_decoupled,
)
from hanes_agents.nash.stability import DENSE_MAX_DIM
from hanes_agents.scenario import load_scenario


def cycle_text(N: int = 16, solver: str = "decoupled") -> str:
    """A directed cycle of double integrators (i hears i - 1), agent 0 pinned to the reference."""
    adj = np.zeros((N, N), dtype=int)
    for i in range(N):
        adj[i, (i - 1) % N] = 1
    rows = ",\n  ".join("[" + ", ".join(str(v) for v in r) + "]" for r in adj)
    agents = "".join(f'[[agents]]\nid = "c{i}"\nx0 = [{0.1 * (i % 5):.1f}, 0.0]\n\n' for i in range(N))
    pin = ", ".join("1" if i == 0 else "0" for i in range(N))
    return f"""name = "cycle{N}"
dt = 0.01
t_final = 2.0

[game]
solver = "{solver}"

[defaults]
A = [[0.0, 1.0], [0.0, 0.0]]
B = [[0.0], [1.0]]

{agents}[graph]
adjacency = [
  {rows}]
pinning = [{pin}]

[reference]
kind = "constant"
value = 0.0

[hybrid]
enabled = false
"""


@pytest.fixture
def cycle(tmp_path):
    path = tmp_path / "cycle16.toml"
    path.write_text(cycle_text())
    return path


def test_decoupled_gains_on_a_pinned_cycle_are_unstable_as_a_network(cycle):
    sc = load_scenario(cycle)
    game = graphical_game(sc)
    st = solve(sc, "decoupled")
    assert all(
        np.linalg.eigvals(game.A - s * B @ K).real.max() < 0 for s, B, K in zip(game.s, game.B, st.K, strict=True)
    )
    ns = network_stability(game, st, sc.dt)
    dense = np.linalg.eigvals(closed_loop(game, st.K, local=True))
    assert ns.rightmost.real == pytest.approx(dense.real.max(), abs=1e-12) and ns.rightmost.real > 0.1
    assert not ns.stable and ns.carriers  # every agent's own loop is Hurwitz; the network's is not
    # the cooperative design on the same graph is stable, at its theorem's smallest coupling gain
    co = solve(sc, "cooperative")
    assert co.info["c"] == pytest.approx(1 / (2 * np.linalg.eigvals(game.M).real.min()))
    assert network_stability(game, co, sc.dt).stable


def test_an_unstable_network_is_an_error_unless_allowed(cycle, tmp_path):
    sim = hanes("simulate", str(cycle), "--out", str(tmp_path / "sim"))
    assert sim.returncode == 2 and sim.stderr.count("\n") == 1 and "Traceback" not in sim.stderr
    assert "network's closed loop is unstable: eigenvalue +0.18" in sim.stderr and "carried by agents c" in sim.stderr
    assert "--allow-unstable" in sim.stderr and not (tmp_path / "sim").exists()
    assert hanes("validate", str(cycle)).returncode == 2
    run = hanes("run", str(cycle), "--out", str(tmp_path / "run"), "--no-record")
    assert run.returncode == 2 and "network's closed loop is unstable" in run.stderr
    allowed = hanes("simulate", str(cycle), "--out", str(tmp_path / "sim"), "--allow-unstable")
    assert (
        allowed.returncode == 0
        and "warning: game.solver = 'decoupled': the network's closed loop is unstable" in allowed.stderr
    )
    fixed = hanes("simulate", str(cycle), "--out", str(tmp_path / "co"), "--set", "game.solver=cooperative")
    assert fixed.returncode == 0, fixed.stderr


def test_a_dt_too_coarse_for_the_gains_is_caught_before_the_run():
    """The continuous loop is stable; sampled at dt = 0.5 it is not (simulate would overflow at step 895)."""
    sc = load_scenario("scenarios/leader_follower.toml", ["dt=0.5", "t_final=600", "game.solver=coupled"])
    ns = network_stability(graphical_game(sc), solve(sc), sc.dt)
    assert ns.continuous_stable and not ns.sampled_stable and ns.rho > 2
    assert [sc.agents[i].id for i in ns.carriers] == ["4", "3"]  # the agents that overflow


def test_sampled_radius_matches_the_closed_form_on_a_chain():
    """On a chain M is triangular: the sampled loop's eigenvalues are phi - gamma s_i K_i."""
    N = 5
    M = np.eye(N) * 2 - np.eye(N, k=-1)
    M[0, 0] = 1.0
    game = GraphicalGame(
        A=np.array([[0.3]]),
        B=np.array([[1.5]]),
        M=M,
        Q=np.ones((N, 1, 1)),
        R=np.full((N, 1, 1), 0.7),
        R_cross=np.zeros((N, N, 1, 1)),
        leaders=np.eye(N, dtype=bool)[0],
    )
    st = solve_decoupled(game)
    dt = 0.2
    (phi,), (gam,) = (x.ravel() for x in zoh(game.A, game.B[0], dt))
    expected = np.abs(phi - gam * game.s * st.K.ravel()).max()
    ns = network_stability(game, st, dt)
    assert ns.rho == pytest.approx(expected, rel=1e-12)
    assert ns.rightmost.real == pytest.approx((0.3 - 1.5 * game.s * st.K.ravel()).max(), abs=1e-12)


def test_cooperative_network_eigenvalues_are_those_of_a_minus_c_lambda_bk():
    """Identical (Q, R): eig(network) = union over lambda in eig(M) of eig(A - c lambda B K)."""
    rng = np.random.default_rng(4)
    N = 6
    # weighted edges: M's eigenvalues are distinct, so both spectra are well conditioned
    adj = (rng.uniform(size=(N, N)) < 0.4) * rng.uniform(0.2, 1.0, size=(N, N))
    np.fill_diagonal(adj, 0)
    adj[np.arange(1, N), rng.integers(0, np.arange(1, N))] = rng.uniform(0.5, 1.5, N - 1)  # a tree from agent 0
    A, B = np.array([[0.0, 1.0], [-1.0, 0.2]]), np.array([[0.0], [1.0]])
    game = GraphicalGame.uniform(A, B, adj)  # agent 0 pinned, its in-edges dropped
    M = game.M
    assert M[0, 0] == 1.0 and np.all(M[0, 1:] == 0)
    st = solve_cooperative(game)
    c, K = st.info["c"], st.K[0] / st.info["c"]
    assert c == pytest.approx(coupling_gain_bound(game))
    expected = np.concatenate([np.linalg.eigvals(A - c * lam * B @ K) for lam in np.linalg.eigvals(M)])
    got = np.linalg.eigvals(closed_loop(game, st.K, local=True))
    assert len(got) == len(expected)
    assert max(np.abs(got - e).min() for e in expected) < 1e-8 and max(np.abs(expected - g).min() for g in got) < 1e-8
    assert network_stability(game, st).continuous_stable


def _agrees_with_dense(game, st, ns, dt: float, tol: float) -> None:
    """``ns`` (beyond the dense limit) against dense solves of the same stacked loops: the
    rightmost eigenvalue of the continuous one, the spectral radius of the one sampled at dt."""
    from scipy.linalg import block_diag

    dense = np.linalg.eigvals(closed_loop(game, st.K, local=True))
    assert ns.rightmost.real == pytest.approx(dense.real.max(), abs=tol)
    Phi, Gam = zoh(game.A, game.B[0], dt)
    samp = np.kron(np.eye(game.N), Phi) - np.kron(game.M, Gam) @ block_diag(*st.K)
    assert ns.rho == pytest.approx(np.abs(np.linalg.eigvals(samp)).max(), abs=tol)


def test_the_loop_beyond_the_dense_limit_agrees_with_a_dense_solve():
    N = 300  # N n = 600 > DENSE_MAX_DIM
    rng = np.random.default_rng(7)
    adj = np.zeros((N, N))
    adj[np.arange(1, N), rng.integers(0, np.arange(1, N))] = 1.0
    for _ in range(N):
        i, j = rng.integers(1, N), rng.integers(0, N)
        if i != j:
            adj[i, j] = rng.uniform(0.2, 1.0)
    game = GraphicalGame.uniform(np.array([[0.0, 1.0], [-4.0, -4.0]]), np.array([[0.0], [1.0]]), adj)
    assert game.N * game.n > DENSE_MAX_DIM
    st = solve_decoupled(game, eigenvalues=False)
    ns = network_stability(game, st, 0.01)
    assert ns.method == "components"
    _agrees_with_dense(game, st, ns, 0.01, 1e-8)


def test_a_component_beyond_the_dense_limit_goes_to_arpack_and_agrees_with_a_dense_solve():
    """A ring of 300 agents (one strongly connected component of 600 states > DENSE_MAX_DIM),
    fed by a chain of 20: the ring's block goes to ARPACK, the chain's are dense; the union
    of their spectra is the whole loop's (block triangular over the components)."""
    R, C = 300, 20
    N = R + C
    adj = np.zeros((N, N))
    adj[np.arange(1, R), np.arange(0, R - 1)] = 1.0  # the ring 0 -> 1 -> ... -> R-1 -> 1
    adj[1, R - 1] = 0.7
    adj[np.arange(R, N), np.arange(R - 1, N - 1)] = 1.0  # the chain hangs off the ring's end
    game = GraphicalGame.uniform(np.array([[0.0, 1.0], [-4.0, -4.0]]), np.array([[0.0], [1.0]]), adj)
    st = solve_decoupled(game, eigenvalues=False)
    ns = network_stability(game, st, 0.01)
    assert ns.method == "components"
    _agrees_with_dense(game, st, ns, 0.01, 1e-7)


def _ring_with_a_tail():
    R, C = 300, 20
    N = R + C
    adj = np.zeros((N, N))
    adj[np.arange(1, R), np.arange(0, R - 1)] = 1.0
    adj[1, R - 1] = 0.7
    adj[np.arange(R, N), np.arange(R - 1, N - 1)] = 1.0
    game = GraphicalGame.uniform(np.array([[0.0, 1.0], [-4.0, -4.0]]), np.array([[0.0], [1.0]]), adj)
    return game, solve_decoupled(game, eigenvalues=False)


def test_arpack_that_does_not_converge_falls_back_to_a_dense_solve_or_says_unknown(monkeypatch):
    """ARPACK stopped after one iteration on the ring's 598-state block: the eigenvalues it
    did converge on are not used (they need not include the extreme one).  The block is solved
    densely instead (the same figures as the whole loop's dense solve); above the dense
    fallback's limit the verdict is unknown, which refuses nothing and claims nothing."""
    from hanes_agents.nash import stability

    game, st = _ring_with_a_tail()
    monkeypatch.setattr(stability, "ARPACK_ITER_PER_DIM", 0)  # maxiter 1: it cannot converge
    ns = network_stability(game, st, 0.01)
    assert ns.unknown is None and ns.method == "components"
    _agrees_with_dense(game, st, ns, 0.01, 1e-9)
    monkeypatch.setattr(stability, "DENSE_FALLBACK_DIM", 100)
    ns = network_stability(game, st, 0.01)
    assert ns.unknown is not None and "ARPACK did not converge on a 598-state component" in ns.unknown
    assert not ns.stable and ns.problem(list(map(str, range(game.N)))) is None
    assert ns.as_dict()["unknown"] == ns.unknown


def test_a_chain_of_5000_agents_is_checked_without_arpack_on_its_jordan_block(tmp_path):
    """`hanes validate` on 5000 scalar agents in a chain: the loop's eigenvalue is one Jordan
    block of size 5000, on which ARPACK ran for minutes; by components it is 5000 blocks of
    one.  (The timeout is a guard against a hang, not a speed target.)"""
    import subprocess
    import sys

    N = 5000
    agents = "".join(f'[[agents]]\nid = "a{i}"\nrole = "{"leader" if i == 0 else "follower"}"\n\n' for i in range(N))
    edges = ",\n  ".join(f'["a{i}", "a{i - 1}", 1.0]' for i in range(1, N))
    path = tmp_path / "chain.toml"
    path.write_text(
        f'name = "chain"\nt_final = 1.0\n[game]\nsolver = "decoupled"\n[defaults]\nA = [[-1.0]]\nB = [[1.0]]\n\n'
        f'{agents}[graph]\nedges = [\n  {edges}]\n[reference]\nkind = "constant"\nvector = [1.0]\n[hybrid]\nenabled = false\n'
    )
    out = subprocess.run(
        [sys.executable, "-m", "hanes_agents.cli", "validate", str(path)], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert "network loop proven" in out.stdout and "(4988 more; in all 1 leader, 4999 followers)" in out.stdout
    assert len(out.stdout) < 1000  # one readable line, not 5000 agents
    # the seconds of loading and checking are said while they pass, each stage a line or two
    said = out.stderr.splitlines()
    assert said and all(ln.startswith("hanes validate: ") for ln in said), out.stderr
    assert any(ln.endswith("s so far)") for ln in said) and said[-1].split(": done in ")[-1].endswith(" s")
