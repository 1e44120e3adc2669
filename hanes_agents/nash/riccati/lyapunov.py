"""The Lyapunov equation ``A^T X + X A + Q = 0``, single and batched, verified by its residual."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg as sla

from hanes_agents.nash.riccati.checks import (
    BATCH_MAX_N,
    DEFAULT_TOL,
    NoStabilisingSolution,
    _as2d,
    _fmt_eig,
    _hurwitz_violation,
    _prefix,
    _symmetric,
)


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
    res = float(np.linalg.norm(A.T @ X + X @ A + Q) / max(1.0, float(np.linalg.norm(Q))))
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


def lyap_batch(
    A, Q, *, tol: float = DEFAULT_TOL, require_stable: bool = False, labels: Sequence[str] | None = None
) -> np.ndarray:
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
        return np.array(
            [lyap(A[i], Q[i], tol=tol, require_stable=require_stable, label=lab(i)) for i in range(k)]
        ).reshape(k, n, n)
    Q = 0.5 * (Q + Q.swapaxes(1, 2))
    if require_stable:
        eigs = np.linalg.eigvals(A)
        for i in range(k):
            bad = _hurwitz_violation(eigs[i])
            if bad is not None:
                raise NoStabilisingSolution(
                    f"{_prefix(lab(i))}closed loop has eigenvalue {_fmt_eig(bad)}: the cost is infinite"
                )
    try:
        X = _lyap_kron(A, Q)
    except np.linalg.LinAlgError:
        return np.array([lyap(A[i], Q[i], tol=tol, require_stable=require_stable, label=lab(i)) for i in range(k)])
    res = np.linalg.norm(A.swapaxes(1, 2) @ X + X @ A + Q, axis=(1, 2)) / np.maximum(
        1.0, np.linalg.norm(Q, axis=(1, 2))
    )
    for i in np.flatnonzero(
        ~(res <= tol)
    ).tolist():  # non-finite or inaccurate items: redo one by one (raises if hopeless)
        X[i] = lyap(A[i], Q[i], tol=tol, require_stable=require_stable, label=lab(i))
    return X
