"""Verified continuous-time Riccati and Lyapunov solvers.

Everything here solves one of

    CARE:  A^T P + P A + Q - P B R^{-1} B^T P = 0,   K = R^{-1} B^T P,  A - B K Hurwitz
    Lyap:  A^T X + X A + Q = 0

and *checks* the answer before returning it, because ``scipy.linalg.solve_continuous_are``
can return a finite but wrong or non-stabilising matrix on hard problems.  A solution is
accepted when

* the relative residual ``||res||_F / max(1, ||Q||_F) <= tol``  (default 1e-9),
* it is symmetric (then exactly symmetrised),
* it is positive semidefinite, when ``require_psd`` (the LQR case; game Riccati
  equations with an indefinite R need not have a PSD solution),
* the closed loop ``A - B K`` is Hurwitz (the *stabilising* solution),

and otherwise :class:`NoStabilisingSolution` is raised with a message naming the
equation (``label``) and the reason.

``R`` may be indefinite (any symmetric nonsingular matrix): then the CARE is the game
Riccati equation of a zero-sum LQ game and every method here still computes its
stabilising solution (the stable invariant subspace of the Hamiltonian), if it exists.

Methods
-------
:func:`care`             scipy's generalised-Schur solver, Newton-refined if needed.
:func:`care_hamiltonian` ordered real Schur form of the Hamiltonian (independent check).
:func:`care_newton`      Newton-Kleinman iteration from a stabilising gain (independent check).
:func:`care_batch`       many small CAREs at once (leading axis), vectorised in numpy.
:func:`lyap`, :func:`lyap_batch`  the Lyapunov equation, single and batched.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.linalg as sla

from .lti import uncontrollable_unstable_modes

__all__ = [
    "SolverError",
    "NoStabilisingSolution",
    "RiccatiSolution",
    "RiccatiBatch",
    "care",
    "care_hamiltonian",
    "care_newton",
    "care_batch",
    "care_residual",
    "lyap",
    "lyap_batch",
    "stabilising_gain",
]

DEFAULT_TOL = 1e-9
# Closed-loop eigenvalues must satisfy Re(lam) < -HURWITZ_MARGIN * max(1, |lam|_max).  A tiny
# relative margin keeps eigenvalues that are "zero up to rounding" from passing as stable.
HURWITZ_MARGIN = 1e-12
# Largest state dimension for which the batched (Kronecker) paths are used.
BATCH_MAX_N = 6


class SolverError(ValueError):
    """Base of the solver failures (no stabilising solution, iteration not converged)."""


class NoStabilisingSolution(SolverError):
    """A Riccati / Lyapunov equation has no (verified) stabilising solution."""


@dataclass(frozen=True, eq=False)
class RiccatiSolution:
    """Stabilising solution of one CARE.

    ``P`` solves ``A^T P + P A + Q - P B R^{-1} B^T P = 0``, ``K = R^{-1} B^T P`` (so the
    optimal / saddle feedback is ``u = -K x``), ``eigenvalues`` are those of ``A - B K``,
    ``residual`` is the relative residual ``||res||_F / max(1, ||Q||_F)``.
    """

    P: np.ndarray
    K: np.ndarray
    residual: float
    eigenvalues: np.ndarray
    iterations: int
    method: str


@dataclass(frozen=True, eq=False)
class RiccatiBatch:
    """Stabilising solutions of a batch of CAREs (leading axis k): arrays of RiccatiSolution fields."""

    P: np.ndarray  # (k, n, n)
    K: np.ndarray  # (k, m, n)
    residual: np.ndarray  # (k,)
    eigenvalues: np.ndarray  # (k, n)
    iterations: int  # Newton refinement sweeps of the vectorised path
    method: str
    fallback: tuple[int, ...] = ()  # items solved one by one with :func:`care`

    def __len__(self) -> int:
        return self.P.shape[0]

    def item(self, i: int) -> RiccatiSolution:
        return RiccatiSolution(self.P[i], self.K[i], float(self.residual[i]), self.eigenvalues[i], self.iterations, self.method)


# --------------------------------------------------------------------------- helpers


def _prefix(label: str) -> str:
    return f"{label}: " if label else ""


def _as2d(X, name: str) -> np.ndarray:
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if X.ndim != 2:
        raise ValueError(f"{name} must be a matrix, got shape {X.shape}")
    return X


def _symmetric(X: np.ndarray, name: str, label: str) -> np.ndarray:
    """Return ``(X + X^T) / 2`` after checking that X is symmetric up to rounding."""
    asym = np.linalg.norm(X - X.swapaxes(-1, -2)) if X.size else 0.0
    if asym > 1e-10 * max(1.0, float(np.linalg.norm(X))):
        raise ValueError(f"{_prefix(label)}{name} is not symmetric (||{name} - {name}^T|| = {asym:.3g})")
    return 0.5 * (X + X.swapaxes(-1, -2))


def _check_shapes(A, B, Q, R, label: str):
    A = _as2d(A, "A")
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    Q = _as2d(Q, "Q")
    R = _as2d(R, "R")
    n, m = B.shape
    if A.shape != (n, n) or Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"{_prefix(label)}shape mismatch: A {A.shape}, B {B.shape}, Q {Q.shape}, R {R.shape}")
    R = _symmetric(R, "R", label)
    if m and np.linalg.cond(R) > 1e14:
        raise ValueError(f"{_prefix(label)}R is singular (condition number {np.linalg.cond(R):.3g})")
    return A, B, _symmetric(Q, "Q", label), R


def _hurwitz_violation(eigs: np.ndarray) -> complex | None:
    """The least stable eigenvalue if it is not safely in the open left half plane, else None."""
    if eigs.size == 0:
        return None
    worst = eigs[np.argmax(eigs.real)]
    scale = max(1.0, float(np.max(np.abs(eigs))))
    return complex(worst) if worst.real >= -HURWITZ_MARGIN * scale else None


def _fmt_eig(lam: complex) -> str:
    if abs(lam.imag) <= 1e-12 * max(1.0, abs(lam)):
        return f"{lam.real:+.6g}"
    return f"{lam.real:+.6g}{lam.imag:+.6g}j"


def care_residual(A, B, Q, R, P) -> float:
    """Relative residual ``||A^T P + P A + Q - P B R^{-1} B^T P||_F / max(1, ||Q||_F)``."""
    K = np.linalg.solve(R, B.T @ P)
    res = A.T @ P + P @ A + Q - P @ B @ K
    return float(np.linalg.norm(res) / max(1.0, np.linalg.norm(Q)))


def _verify(A, B, Q, R, P, *, tol, require_psd, label, method, iterations) -> RiccatiSolution:
    """Accept ``P`` as the stabilising CARE solution or raise :class:`NoStabilisingSolution`."""
    pre = _prefix(label)
    if not np.all(np.isfinite(P)):
        raise NoStabilisingSolution(f"{pre}Riccati solution ({method}) is not finite")
    scale = max(1.0, float(np.linalg.norm(P)))
    asym = float(np.linalg.norm(P - P.T))
    if asym > max(tol, 1e-12) * scale:
        raise NoStabilisingSolution(f"{pre}Riccati solution ({method}) is not symmetric (||P - P^T|| = {asym:.3g})")
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R, B.T @ P)
    res = care_residual(A, B, Q, R, P)
    if not res <= tol:
        raise NoStabilisingSolution(f"{pre}Riccati residual {res:.3g} exceeds tol {tol:.3g} ({method})")
    eigs = np.linalg.eigvals(A - B @ K)
    bad = _hurwitz_violation(eigs)
    if bad is not None:
        raise NoStabilisingSolution(f"{pre}closed loop has eigenvalue {_fmt_eig(bad)} ({method}): not stabilising")
    if require_psd and P.size:
        lam_min = float(np.linalg.eigvalsh(P)[0])
        if lam_min < -max(tol, 1e-12) * scale:
            raise NoStabilisingSolution(f"{pre}Riccati solution is not positive semidefinite (min eigenvalue {lam_min:.3g})")
    return RiccatiSolution(P, K, res, eigs, iterations, method)


def _newton_refine(A, B, Q, R, P, steps: int) -> tuple[np.ndarray, int]:
    """Up to ``steps`` Newton steps on the CARE from ``P`` (stopped early when the residual stops falling).

    One Newton step solves the Lyapunov equation of the current closed loop,
    ``Ac^T X + X Ac + Q + K^T R K = 0`` with ``K = R^{-1} B^T P``, ``Ac = A - B K``; it is the exact
    Newton step of the CARE for any nonsingular R, definite or not.
    """
    best, best_res, done = P, care_residual(A, B, Q, R, P), 0
    for _ in range(steps):
        K = np.linalg.solve(R, B.T @ best)
        try:
            X = sla.solve_continuous_lyapunov((A - B @ K).T, -(Q + K.T @ R @ K))
        except (np.linalg.LinAlgError, ValueError):
            break
        X = 0.5 * (X + X.T)
        res = care_residual(A, B, Q, R, X)
        done += 1
        if not res < best_res:
            break
        best, best_res = X, res
    return best, done


# --------------------------------------------------------------------------- single CARE


def care(A, B, Q, R, *, tol: float = DEFAULT_TOL, require_psd: bool = True, label: str = "") -> RiccatiSolution:
    """Stabilising solution of ``A^T P + P A + Q - P B R^{-1} B^T P = 0`` (verified).

    Uses :func:`scipy.linalg.solve_continuous_are`; if its answer misses ``tol`` a few
    Newton steps refine it.  ``R`` may be indefinite (game Riccati equation); pass
    ``require_psd=False`` then.  Raises :class:`NoStabilisingSolution` (mentioning
    ``label``) when no stabilising solution is found.
    """
    A, B, Q, R = _check_shapes(A, B, Q, R, label)
    method = "scipy"
    try:
        P = sla.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        # scipy fails when the Hamiltonian has imaginary-axis eigenvalues or the stable
        # subspace is not a graph (non-stabilisable / non-detectable problem).
        why = "; ".join(_diagnose(A, B, Q, R)) or str(exc)
        raise NoStabilisingSolution(f"{_prefix(label)}no stabilising Riccati solution: {why}") from exc
    iterations = 0
    if not (np.all(np.isfinite(P)) and care_residual(A, B, Q, R, 0.5 * (P + P.T)) <= tol * 1e-2):
        if np.all(np.isfinite(P)):
            P, iterations = _newton_refine(A, B, Q, R, 0.5 * (P + P.T), steps=8)
            method = "scipy+newton"
    try:
        return _verify(A, B, Q, R, P, tol=tol, require_psd=require_psd, label=label, method=method, iterations=iterations)
    except NoStabilisingSolution as exc:
        extra = _diagnose(A, B, Q, R)
        if extra:
            raise NoStabilisingSolution(f"{exc}; {'; '.join(extra)}") from None
        raise


def _diagnose(A, B, Q, R) -> list[str]:
    """Human-readable reasons a CARE may lack a stabilising solution."""
    out = []
    bad = uncontrollable_unstable_modes(A, B)
    if bad:
        out.append("(A, B) is not stabilisable: uncontrollable mode(s) " + ", ".join(_fmt_eig(l) for l in bad))
    try:
        H = _hamiltonian(A, B, Q, R)
        ev = np.linalg.eigvals(H)
        scale = max(1.0, float(np.max(np.abs(ev)))) if ev.size else 1.0
        on_axis = ev[np.abs(ev.real) <= 1e-9 * scale]
        if on_axis.size:
            out.append("Hamiltonian has eigenvalue(s) on the imaginary axis: " + ", ".join(_fmt_eig(l) for l in on_axis[:4]))
    except np.linalg.LinAlgError:
        out.append("R is singular")
    return out


def _hamiltonian(A, B, Q, R) -> np.ndarray:
    """``H = [[A, -B R^{-1} B^T], [-Q, -A^T]]``; its stable invariant subspace is ``span [I; P]``."""
    G = B @ np.linalg.solve(R, B.T)
    return np.block([[A, -G], [-Q, -A.T]])


def care_hamiltonian(A, B, Q, R, *, tol: float = DEFAULT_TOL, require_psd: bool = True, label: str = "") -> RiccatiSolution:
    """Stabilising CARE solution from the ordered real Schur form of the Hamiltonian.

    ``H = Z T Z^T`` with the n stable eigenvalues ordered first; then ``P = Z21 Z11^{-1}``.
    Independent of scipy's CARE solver (used to cross-check it, in particular for
    indefinite R).
    """
    A, B, Q, R = _check_shapes(A, B, Q, R, label)
    n = A.shape[0]
    H = _hamiltonian(A, B, Q, R)
    T, Z, sdim = sla.schur(H, output="real", sort="lhp")
    if sdim != n:
        raise NoStabilisingSolution(
            f"{_prefix(label)}Hamiltonian has {sdim} stable eigenvalues, need {n} (eigenvalues on the imaginary axis)"
        )
    Z11, Z21 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(Z11) > 1e12:
        raise NoStabilisingSolution(f"{_prefix(label)}stable subspace of the Hamiltonian is not a graph (Z11 singular)")
    P = np.linalg.solve(Z11.T, Z21.T).T
    P, it = _newton_refine(A, B, Q, R, 0.5 * (P + P.T), steps=0 if care_residual(A, B, Q, R, P) <= tol * 1e-2 else 4)
    return _verify(A, B, Q, R, P, tol=tol, require_psd=require_psd, label=label, method="hamiltonian-schur", iterations=it)


def stabilising_gain(A, B, *, label: str = "") -> np.ndarray:
    """A stabilising feedback K (``A - B K`` Hurwitz) by Bass's method.

    With ``beta > max(0, -min Re lam(A))`` solve ``(A + beta I) Z + Z (A + beta I)^T = 2 B B^T``;
    for controllable (A, B), Z > 0 and ``K = B^T Z^{-1}`` puts every closed-loop eigenvalue
    on ``Re = -beta``.  Returns 0 when A is already Hurwitz.
    """
    A = _as2d(A, "A")
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    eigs = np.linalg.eigvals(A)
    if _hurwitz_violation(eigs) is None:
        return np.zeros((B.shape[1], A.shape[0]))
    beta = 1.0 + float(np.max(np.abs(eigs.real)))
    Ab = A + beta * np.eye(A.shape[0])
    Z = sla.solve_continuous_lyapunov(-Ab, -2.0 * B @ B.T)  # (-Ab) Z + Z (-Ab)^T = -2 B B^T
    Z = 0.5 * (Z + Z.T)
    try:
        K = B.T @ np.linalg.inv(Z)
    except np.linalg.LinAlgError as exc:
        raise NoStabilisingSolution(f"{_prefix(label)}(A, B) is not controllable: no stabilising K0 by Bass's method") from exc
    bad = _hurwitz_violation(np.linalg.eigvals(A - B @ K))
    if bad is not None:
        raise NoStabilisingSolution(f"{_prefix(label)}Bass's gain leaves eigenvalue {_fmt_eig(bad)}: (A, B) not controllable?")
    return K


def care_newton(
    A,
    B,
    Q,
    R,
    K0=None,
    *,
    tol: float = DEFAULT_TOL,
    max_iter: int = 100,
    require_psd: bool = True,
    label: str = "",
) -> RiccatiSolution:
    """Stabilising CARE solution by the Newton-Kleinman iteration.

    From a stabilising ``K0`` (default: 0 if A is Hurwitz, else Bass's gain) repeat

        Ac = A - B K_k,   Ac^T P_k + P_k Ac + Q + K_k^T R K_k = 0,   K_{k+1} = R^{-1} B^T P_k

    until ``||P_k - P_{k-1}||_F <= 1e-3 tol max(1, ||P_k||_F)``.  For R > 0 and Q >= 0 the
    iterates decrease monotonically to the stabilising solution (Kleinman 1968); for
    indefinite R it is plain Newton, which converges from close enough starts.
    """
    A, B, Q, R = _check_shapes(A, B, Q, R, label)
    pre = _prefix(label)
    K = stabilising_gain(A, B, label=label) if K0 is None else np.asarray(K0, dtype=float).reshape(B.shape[1], A.shape[0])
    bad = _hurwitz_violation(np.linalg.eigvals(A - B @ K))
    if bad is not None:
        raise NoStabilisingSolution(f"{pre}Newton-Kleinman needs a stabilising K0; A - B K0 has eigenvalue {_fmt_eig(bad)}")
    P_old = None
    for k in range(1, max_iter + 1):
        P = sla.solve_continuous_lyapunov((A - B @ K).T, -(Q + K.T @ R @ K))
        P = 0.5 * (P + P.T)
        if not np.all(np.isfinite(P)):
            raise NoStabilisingSolution(f"{pre}Newton-Kleinman iterate {k} is not finite")
        K = np.linalg.solve(R, B.T @ P)
        if P_old is not None and np.linalg.norm(P - P_old) <= 1e-3 * tol * max(1.0, np.linalg.norm(P)):
            break
        P_old = P
    else:
        raise NoStabilisingSolution(f"{pre}Newton-Kleinman did not converge in {max_iter} iterations")
    return _verify(A, B, Q, R, P, tol=tol, require_psd=require_psd, label=label, method="newton-kleinman", iterations=k)


# --------------------------------------------------------------------------- Lyapunov


def lyap(A, Q, *, tol: float = DEFAULT_TOL, require_stable: bool = False, label: str = "") -> np.ndarray:
    """Solution X of ``A^T X + X A + Q = 0`` (verified: relative residual, symmetry).

    With ``require_stable`` A must be Hurwitz, so that ``X = int_0^inf e^{A^T t} Q e^{A t} dt``
    is the cost of the closed loop ``x' = A x`` under the weight Q.
    """
    A = _as2d(A, "A")
    Q = _symmetric(_as2d(Q, "Q"), "Q", label)
    pre = _prefix(label)
    if A.shape != Q.shape:
        raise ValueError(f"{pre}shape mismatch: A {A.shape}, Q {Q.shape}")
    if require_stable:
        bad = _hurwitz_violation(np.linalg.eigvals(A))
        if bad is not None:
            raise NoStabilisingSolution(f"{pre}closed loop has eigenvalue {_fmt_eig(bad)}: the cost is infinite")
    X = sla.solve_continuous_lyapunov(A.T, -Q)
    if not np.all(np.isfinite(X)):
        raise NoStabilisingSolution(f"{pre}Lyapunov solution is not finite (A has eigenvalues lam_i + lam_j = 0)")
    X = 0.5 * (X + X.T)
    res = float(np.linalg.norm(A.T @ X + X @ A + Q) / max(1.0, np.linalg.norm(Q)))
    if not res <= tol:
        raise NoStabilisingSolution(f"{pre}Lyapunov residual {res:.3g} exceeds tol {tol:.3g}")
    return X


def _kron_batch(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Batched Kronecker product over the leading axis: (k,a,b) x (k,c,d) -> (k, a c, b d)."""
    k, a, b = X.shape
    _, c, d = Y.shape
    return (X[:, :, None, :, None] * Y[:, None, :, None, :]).reshape(k, a * c, b * d)


def _lyap_kron(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Batched solve of ``A^T X + X A + Q = 0`` by the Kronecker form (no checks).

    Row-major vec: ``vec(L X R) = (L kron R^T) vec(X)``, hence
    ``vec(A^T X + X A) = (A^T kron I + I kron A^T) vec(X)``.
    """
    k, n, _ = A.shape
    At = A.swapaxes(1, 2)
    I = np.broadcast_to(np.eye(n), (k, n, n))
    L = _kron_batch(At, I) + _kron_batch(I, At)
    X = np.linalg.solve(L, -Q.reshape(k, n * n, 1)).reshape(k, n, n)
    return 0.5 * (X + X.swapaxes(1, 2))


def lyap_batch(A, Q, *, tol: float = DEFAULT_TOL, require_stable: bool = False, labels: Sequence[str] | None = None) -> np.ndarray:
    """Batched :func:`lyap` over a leading axis: ``A[k]^T X[k] + X[k] A[k] + Q[k] = 0``.

    Kronecker solves (vectorised) for n <= 6, a loop of :func:`lyap` above.  Every item is
    verified like :func:`lyap`; the first failing one raises with its label.
    """
    A = np.asarray(A, dtype=float)
    Q = np.asarray(Q, dtype=float)
    A, Q = np.broadcast_arrays(A, Q) if A.ndim == Q.ndim else (np.broadcast_to(A, Q.shape), Q)
    k, n, _ = Q.shape
    lab = (lambda i: labels[i]) if labels is not None else (lambda i: f"item {i}")
    if n > BATCH_MAX_N or k == 0:
        return np.array([lyap(A[i], Q[i], tol=tol, require_stable=require_stable, label=lab(i)) for i in range(k)]).reshape(k, n, n)
    Q = 0.5 * (Q + Q.swapaxes(1, 2))
    if require_stable:
        eigs = np.linalg.eigvals(A)
        for i in range(k):
            bad = _hurwitz_violation(eigs[i])
            if bad is not None:
                raise NoStabilisingSolution(f"{_prefix(lab(i))}closed loop has eigenvalue {_fmt_eig(bad)}: the cost is infinite")
    try:
        X = _lyap_kron(A, Q)
    except np.linalg.LinAlgError:
        return np.array([lyap(A[i], Q[i], tol=tol, require_stable=require_stable, label=lab(i)) for i in range(k)])
    res = np.linalg.norm(A.swapaxes(1, 2) @ X + X @ A + Q, axis=(1, 2)) / np.maximum(1.0, np.linalg.norm(Q, axis=(1, 2)))
    for i in np.flatnonzero(~(res <= tol)):  # non-finite or inaccurate items: redo one by one (raises if hopeless)
        X[i] = lyap(A[i], Q[i], tol=tol, require_stable=require_stable, label=lab(i))
    return X


# --------------------------------------------------------------------------- batched CARE


def _eigvals_batch(X: np.ndarray) -> np.ndarray:
    """Eigenvalues of a batch of small square matrices; closed form for n <= 2 (the common case)."""
    n = X.shape[-1]
    if n == 1:
        return X[:, :, 0].astype(complex)
    if n == 2:
        half_tr = 0.5 * (X[:, 0, 0] + X[:, 1, 1])
        det = X[:, 0, 0] * X[:, 1, 1] - X[:, 0, 1] * X[:, 1, 0]
        root = np.sqrt((half_tr * half_tr - det).astype(complex))
        return np.stack([half_tr + root, half_tr - root], axis=1)
    return np.linalg.eigvals(X).astype(complex)


def _hamiltonian_candidates(A, G, Q, n):
    """``P = U2 U1^{-1}`` from the stable eigenvectors of each Hamiltonian; ``ok`` marks usable items."""
    At = A.swapaxes(1, 2)
    H = np.concatenate([np.concatenate([A, -G], axis=2), np.concatenate([-Q, -At], axis=2)], axis=1)
    with np.errstate(all="ignore"):
        w, V = np.linalg.eig(H)
        order = np.argsort(w.real, axis=1)
        w = np.take_along_axis(w, order, axis=1)
        V = np.take_along_axis(V, order[:, None, :], axis=2)
        scale = np.maximum(1.0, np.abs(w).max(axis=1))
        # exactly n eigenvalues strictly left and n strictly right (none on the imaginary axis)
        ok = (w[:, n - 1].real < -1e-9 * scale) & (w[:, n].real > 1e-9 * scale)
        U1, U2 = V[:, :n, :n], V[:, n:, :n]
        cond_ok = np.linalg.cond(U1) < 1e12
        ok &= cond_ok
        U1 = np.where(cond_ok[:, None, None], U1, np.eye(n))
        P = np.linalg.solve(U1.swapaxes(1, 2), U2.swapaxes(1, 2)).swapaxes(1, 2).real
        ok &= np.all(np.isfinite(P), axis=(1, 2))
    P = np.where(ok[:, None, None], 0.5 * (P + P.swapaxes(1, 2)), 0.0)
    return P, ok


def care_batch(
    A,
    B,
    Q,
    R,
    *,
    tol: float = DEFAULT_TOL,
    require_psd: bool = True,
    labels: Sequence[str] | None = None,
    refine: int = 2,
    P0: np.ndarray | None = None,
) -> RiccatiBatch:
    """Stabilising solutions of k CAREs ``A_k^T P_k + P_k A_k + Q_k - P_k B_k R_k^{-1} B_k^T P_k = 0``.

    Arrays carry the batch on the leading axis; A, B, R may also be given once (2-D) and
    are then shared.  For n <= 6 everything is vectorised across the batch:

    1. a candidate P: with a warm start ``P0`` (e.g. the previous sweep of a fixed-point
       iteration) that guess itself, otherwise ``P = U2 U1^{-1}`` from the stable
       eigenvectors ``[U1; U2]`` of each Hamiltonian ``[[A, -G], [-Q, -A^T]]``, ``G = B R^{-1} B^T``;
    2. Newton(-Kleinman) steps ``(A - G P)^T X + X (A - G P) + Q + P G P = 0``, each a batched
       Lyapunov solve in Kronecker form: ``refine`` polishing steps after the eigenvector
       start, up to ``refine + 4`` from a warm start (quadratic convergence);
    3. every item is verified exactly like :func:`care` (residual, symmetry, PSD, Hurwitz).
       Warm-started items that fail are redone from the Hamiltonian; items that still fail
       (e.g. a defective Hamiltonian) are re-solved with :func:`care`, which raises
       :class:`NoStabilisingSolution` naming ``labels[i]``.

    For n > 6 this is a loop of :func:`care`.
    """
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 3:
        raise ValueError(f"care_batch: Q must have shape (k, n, n), got {Q.shape}")
    k, n, _ = Q.shape
    A = np.broadcast_to(np.asarray(A, dtype=float), (k, n, n))
    B = np.asarray(B, dtype=float)
    m = B.shape[-1]
    B = np.broadcast_to(B, (k, n, m))
    R = np.broadcast_to(np.asarray(R, dtype=float), (k, m, m))
    lab = (lambda i: labels[i]) if labels is not None else (lambda i: f"item {i}")

    if n > BATCH_MAX_N or k == 0:
        sols = [care(A[i], B[i], Q[i], R[i], tol=tol, require_psd=require_psd, label=lab(i)) for i in range(k)]
        return RiccatiBatch(
            P=np.array([s.P for s in sols]).reshape(k, n, n),
            K=np.array([s.K for s in sols]).reshape(k, m, n),
            residual=np.array([s.residual for s in sols]),
            eigenvalues=np.array([s.eigenvalues for s in sols]).reshape(k, n),
            iterations=max((s.iterations for s in sols), default=0),
            method="care-loop",
            fallback=tuple(range(k)),
        )

    Q = 0.5 * (Q + Q.swapaxes(1, 2))
    R = 0.5 * (R + R.swapaxes(1, 2))
    Bt = B.swapaxes(1, 2)
    At = A.swapaxes(1, 2)
    Qn = np.maximum(1.0, np.linalg.norm(Q, axis=(1, 2)))
    # (m = 1, the common case, without a batched SVD: a nonzero finite scalar is invertible)
    singular = ~np.isfinite(R[:, 0, 0]) | (R[:, 0, 0] == 0) if m == 1 else np.linalg.cond(R) > 1e14
    if singular.any():
        i = int(np.flatnonzero(singular)[0])
        raise ValueError(f"{_prefix(lab(i))}R is singular (condition number {np.linalg.cond(R[i]):.3g})")
    RiBt = np.linalg.solve(R, Bt)  # R^{-1} B^T, (k, m, n)
    G = B @ RiBt

    def subset(idx):
        """The data of the items ``idx`` (plain views for the whole batch: no copies)."""
        if idx is None:
            return A, At, G, Q, Qn, RiBt, B
        return A[idx], At[idx], G[idx], Q[idx], Qn[idx], RiBt[idx], B[idx]

    def residual(P, d):
        A_, At_, G_, Q_, Qn_, RiBt_, _ = d
        GP = G_ @ P
        res = At_ @ P + P @ A_ + Q_ - P @ GP
        return RiBt_ @ P, np.linalg.norm(res, axis=(1, 2)) / Qn_

    def newton(P, d, steps):
        """Newton steps on a subset (kept only where they lower the residual)."""
        A_, _, G_, Q_, _, _, _ = d
        K, res = residual(P, d)
        done = 0
        for _ in range(steps):
            # polish to rounding level (cheap, and a fixed-point iteration built on these
            # solutions can then converge below tol); stagnation stops it below
            todo = np.isfinite(res) & (res > min(1e-3 * tol, 1e-14))
            if not todo.any():
                break
            done += 1
            GP = G_ @ P
            with np.errstate(all="ignore"):
                try:
                    X = _lyap_kron(A_ - GP, Q_ + P @ GP)
                except np.linalg.LinAlgError:
                    break
            Kn, resn = residual(X, d)
            better = todo & np.isfinite(resn) & (resn < res)
            if better.all():
                P, K, res = X, Kn, resn
            else:
                P = np.where(better[:, None, None], X, P)
                K = np.where(better[:, None, None], Kn, K)
                res = np.where(better, resn, res)
            if not better.any():
                break
        return P, K, res, done

    def verify(P, K, res, d):
        A_, B_ = d[0], d[6]
        with np.errstate(all="ignore"):
            eigs = _eigvals_batch(A_ - B_ @ K)
            ok = np.isfinite(res) & (res <= tol)
            ok &= eigs.real.max(axis=1) < -HURWITZ_MARGIN * np.maximum(1.0, np.abs(eigs).max(axis=1))
            if require_psd:
                Pn = np.maximum(1.0, np.linalg.norm(P, axis=(1, 2)))
                ok &= np.linalg.eigvalsh(P)[:, 0] >= -max(tol, 1e-12) * Pn
        return ok, eigs

    method = "hamiltonian-eig+newton"
    if P0 is not None:
        method = "warm-newton"
        P0 = np.broadcast_to(np.asarray(P0, dtype=float), (k, n, n))
        P, K, res, sweeps = newton(0.5 * (P0 + P0.swapaxes(1, 2)), subset(None), refine + 4)
        ok, eigs = verify(P, K, res, subset(None))
        redo = np.flatnonzero(~ok)
    else:
        P, K, res = np.zeros((k, n, n)), np.zeros((k, m, n)), np.full(k, np.inf)
        eigs = np.zeros((k, n), dtype=complex)
        ok = np.zeros(k, dtype=bool)
        sweeps = 0
        redo = np.arange(k)
    if redo.size:  # Hamiltonian eigenvectors (all items, or warm starts that failed)
        if P0 is not None:
            method += "+hamiltonian-eig"
        d = subset(None if redo.size == k else redo)
        Pc, okc = _hamiltonian_candidates(d[0], d[2], d[3], n)
        Pc, Kc, resc, sw = newton(Pc, d, refine)
        sweeps = max(sweeps, sw)
        okv, eigc = verify(Pc, Kc, resc, d)
        P, K, res, eigs = np.array(P), np.array(K), np.array(res), np.array(eigs)
        P[redo], K[redo], res[redo], eigs[redo] = Pc, Kc, resc, eigc
        ok[redo] = okc & okv
    bad = np.flatnonzero(~ok)
    for i in bad:  # robust path, raises with the item's label when there is no solution
        s1 = care(A[i], B[i], Q[i], R[i], tol=tol, require_psd=require_psd, label=lab(i))
        P[i], K[i], res[i], eigs[i] = s1.P, s1.K, s1.residual, s1.eigenvalues
    if bad.size:
        method += "+care-fallback"
    return RiccatiBatch(P=P, K=K, residual=res, eigenvalues=eigs, iterations=sweeps, method=method, fallback=tuple(int(i) for i in bad))
