"""Verified Riccati / Lyapunov solvers: closed forms, cross-checks between methods, failures."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

from hanes_agents.nash.riccati import (
    NoStabilisingSolution,
    SolverError,
    care,
    care_batch,
    care_hamiltonian,
    care_newton,
    care_residual,
    lyap,
    lyap_batch,
    stabilising_gain,
)

TOL = 1e-9


def scalar_lqr(a, b, q, r):
    """Stabilising root of 2 a p + q - p^2 b^2 / r = 0."""
    return r * (a + math.sqrt(a * a + b * b * q / r)) / (b * b)


def random_system(rng, n, m):
    """A random stabilisable (generically controllable) system with Q > 0, R > 0, well scaled."""
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    F = rng.normal(size=(n, n))
    G = rng.normal(size=(m, m))
    return A, B, F @ F.T / n + 0.5 * np.eye(n), G @ G.T / m + 0.5 * np.eye(m)


def rel(X, Y):
    return np.linalg.norm(X - Y) / max(1.0, np.linalg.norm(Y))


@pytest.mark.parametrize(
    "a,b,q,r", [(-1.0, 1.0, 1.0, 1.0), (2.0, 0.5, 3.0, 0.2), (0.0, 1.0, 1.0, 1.0), (-3.0, 2.0, 0.1, 5.0)]
)
def test_scalar_closed_form_every_method(a, b, q, r):
    A, B, Q, R = (np.array([[v]]) for v in (a, b, q, r))
    p = scalar_lqr(a, b, q, r)
    for sol in (care(A, B, Q, R), care_newton(A, B, Q, R), care_hamiltonian(A, B, Q, R)):
        assert sol.P[0, 0] == pytest.approx(p, rel=1e-12)
        assert sol.K[0, 0] == pytest.approx(b * p / r, rel=1e-12)
        assert sol.eigenvalues[0].real == pytest.approx(-math.sqrt(a * a + b * b * q / r), rel=1e-10)
        assert sol.residual <= TOL
    batch = care_batch(A[None], B[None], Q[None], R[None])
    assert batch.P[0, 0, 0] == pytest.approx(p, rel=1e-12)


@pytest.mark.parametrize("n,m", [(1, 1), (2, 1), (3, 2), (4, 1), (6, 3), (8, 2)])
def test_methods_agree_on_random_systems(n, m):
    rng = np.random.default_rng(100 + 10 * n + m)
    systems = [random_system(rng, n, m) for _ in range(5)]
    A, B, Q, R = (np.array(x) for x in zip(*systems, strict=True))
    batch = care_batch(A, B, Q, R)  # n = 8 exercises the loop fallback
    assert batch.P.shape == (5, n, n) and batch.K.shape == (5, m, n)
    assert np.all(batch.residual <= TOL)
    for k, (Ak, Bk, Qk, Rk) in enumerate(systems):
        s1 = care(Ak, Bk, Qk, Rk)
        s2 = care_newton(Ak, Bk, Qk, Rk)  # from Bass's stabilising gain
        s3 = care_hamiltonian(Ak, Bk, Qk, Rk)
        for s in (s1, s2, s3):
            assert s.residual <= TOL
            assert np.array_equal(s.P, s.P.T)
            assert np.all(s.eigenvalues.real < 0)
            assert np.linalg.eigvalsh(s.P)[0] >= 0
        assert rel(s2.P, s1.P) <= 1e-9
        assert rel(s3.P, s1.P) <= 1e-9
        assert rel(batch.P[k], s1.P) <= 1e-9
        assert rel(batch.K[k], s1.K) <= 1e-9
        assert care_residual(Ak, Bk, Qk, Rk, batch.P[k]) <= TOL


def test_care_batch_broadcasts_and_warm_start_agrees():
    rng = np.random.default_rng(7)
    A = np.array([[0.0, 1.0], [-1.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    Q = np.array([np.diag(rng.uniform(0.5, 2.0, 2)) for _ in range(50)])
    R = rng.uniform(0.2, 3.0, (50, 1, 1))
    cold = care_batch(A, B, Q, R)  # A, B shared
    warm = care_batch(A, B, Q, R, P0=cold.P * (1 + 0.05 * rng.normal(size=cold.P.shape)))
    assert warm.method.startswith("warm-newton")
    assert np.max(np.abs(warm.P - cold.P)) <= 1e-9
    for k in (0, 17, 49):
        assert rel(cold.P[k], care(A, B, Q[k], R[k]).P) <= 1e-10
    # a hopeless warm start (anti-stabilising) is redone from the Hamiltonian
    bad = cold.P.copy()
    bad[3] = -10 * cold.P[3]
    again = care_batch(A, B, Q, R, P0=bad)
    assert np.max(np.abs(again.P - cold.P)) <= 1e-9


def test_non_stabilisable_system_raises_with_label():
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])  # the unstable mode +1 is uncontrollable
    Q, R = np.eye(2), np.eye(1)
    with pytest.raises(NoStabilisingSolution, match=r"agent 3.*not stabilisable.*\+1"):
        care(A, B, Q, R, label="agent 3")
    with pytest.raises(NoStabilisingSolution, match="agent 7"):
        care_batch(np.stack([-np.eye(2), A]), B, np.stack([Q, Q]), R, labels=["agent 6", "agent 7"])
    with pytest.raises(NoStabilisingSolution):
        care_hamiltonian(A, B, Q, R)
    with pytest.raises(NoStabilisingSolution, match="stabilising K0"):
        care_newton(A, B, Q, R, K0=np.zeros((1, 2)))
    assert issubclass(NoStabilisingSolution, SolverError) and issubclass(NoStabilisingSolution, ValueError)


def test_verification_rejects_a_non_stabilising_answer(monkeypatch):
    # scipy may silently return a wrong branch: simulate it with the anti-stabilising root.
    a, b, q, r = 1.0, 1.0, 1.0, 1.0
    p_anti = r * (a - math.sqrt(a * a + b * b * q / r)) / (b * b)
    monkeypatch.setattr(sla, "solve_continuous_are", lambda *_args, **_kw: np.array([[p_anti]]))
    with pytest.raises(NoStabilisingSolution, match=r"agent 0: closed loop has eigenvalue \+1\.41421"):
        care([[a]], [[b]], [[q]], [[r]], label="agent 0", require_psd=False)


def test_psd_required_only_when_asked():
    # indefinite state cost: the stabilising solution p = -1 + sqrt(1/2) < 0
    A, B, Q, R = np.array([[-1.0]]), np.array([[1.0]]), np.array([[-0.5]]), np.array([[1.0]])
    with pytest.raises(NoStabilisingSolution, match="positive semidefinite"):
        care(A, B, Q, R)
    sol = care(A, B, Q, R, require_psd=False)
    assert sol.P[0, 0] == pytest.approx(-1 + math.sqrt(0.5), rel=1e-12)
    assert sol.eigenvalues[0].real < 0


def test_game_riccati_with_indefinite_R_closed_form_and_cross_check():
    # one state, a minimiser (r1 > 0) and a maximiser (r2 < 0): S = b1^2/r1 + b2^2/r2
    a, q, b1, b2, r1, r2 = -1.0, 2.0, 1.0, 0.8, 1.0, -4.0
    S = b1**2 / r1 + b2**2 / r2
    p = (a + math.sqrt(a * a + q * S)) / S
    A, B, Q, R = np.array([[a]]), np.array([[b1, b2]]), np.array([[q]]), np.diag([r1, r2])
    s1 = care(A, B, Q, R, require_psd=False)
    s2 = care_hamiltonian(A, B, Q, R, require_psd=False)
    s3 = care_newton(A, B, Q, R, K0=np.zeros((2, 1)), require_psd=False)
    for s in (s1, s2, s3):
        assert s.P[0, 0] == pytest.approx(p, rel=1e-12)
        assert s.residual <= TOL
    assert s1.K[:, 0] == pytest.approx([b1 * p / r1, b2 * p / r2], rel=1e-12)
    # a 3-state game with random data: scipy, Hamiltonian-Schur and Newton agree
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3)) - 3 * np.eye(3)
    B = rng.normal(size=(3, 2))
    R = np.diag([1.0, -6.0])
    s1 = care(A, B, np.eye(3), R, require_psd=False)
    s2 = care_hamiltonian(A, B, np.eye(3), R, require_psd=False)
    s3 = care_newton(A, B, np.eye(3), R, require_psd=False)  # K0: 0 if A is Hurwitz, else Bass
    assert rel(s2.P, s1.P) <= 1e-9 and rel(s3.P, s1.P) <= 1e-9


def test_game_riccati_without_stabilising_solution_raises():
    # maximiser's |R| too small: S = 1 - 4 < 0 and a^2 + q S < 0 -> imaginary Hamiltonian eigenvalues
    A, B, Q, R = np.array([[-1.0]]), np.array([[1.0, 1.0]]), np.array([[1.0]]), np.diag([1.0, -0.25])
    for solver in (care, care_hamiltonian):
        with pytest.raises(NoStabilisingSolution, match="imaginary axis"):
            solver(A, B, Q, R, require_psd=False, label="game")


def test_stabilising_gain_bass():
    rng = np.random.default_rng(11)
    for _ in range(5):
        A, B, _, _ = random_system(rng, 4, 2)
        A = A + 3 * np.eye(4)  # make it unstable
        K = stabilising_gain(A, B)
        assert np.all(np.linalg.eigvals(A - B @ K).real < 0)
    assert np.all(stabilising_gain(-np.eye(2), np.ones((2, 1))) == 0)


def test_lyap_closed_form_checks_and_batch():
    # scalar: 2 a x + q = 0
    assert lyap([[-2.0]], [[3.0]])[0, 0] == pytest.approx(0.75, rel=1e-14)
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 4, 4)) - 3 * np.eye(4)
    F = rng.normal(size=(6, 4, 4))
    Q = F @ F.swapaxes(1, 2)
    Xb = lyap_batch(A, Q)
    for k in range(6):
        X = lyap(A[k], Q[k], require_stable=True)
        assert np.linalg.norm(A[k].T @ X + X @ A[k] + Q[k]) <= 1e-12 * np.linalg.norm(Q[k])
        assert rel(Xb[k], X) <= 1e-12
    with pytest.raises(NoStabilisingSolution, match=r"agent 2: closed loop has eigenvalue \+0\.2"):
        lyap([[0.2]], [[1.0]], require_stable=True, label="agent 2")
    with pytest.raises(NoStabilisingSolution, match="item 1"):
        lyap_batch(np.array([[[-1.0]], [[0.5]]]), np.ones((2, 1, 1)), require_stable=True)


def test_asymmetric_weights_are_rejected():
    with pytest.raises(ValueError, match="Q is not symmetric"):
        care(-np.eye(2), np.eye(2), [[1.0, 0.5], [0.0, 1.0]], np.eye(2))
