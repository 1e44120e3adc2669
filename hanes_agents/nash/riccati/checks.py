"""What every solver here checks: tolerances, the failure types, and the input and Hurwitz tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
