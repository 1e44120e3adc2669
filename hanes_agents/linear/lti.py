"""Linear time-invariant helpers: exact zero-order-hold discretisation and stabilisability."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ``x' = A x + B u`` with u held over ``dt``.

    Returns ``(Phi, Gamma)`` with ``x[k+1] = Phi x[k] + Gamma u[k]``, from the block
    exponential ``expm([[A, B], [0, 0]] dt) = [[Phi, Gamma], [0, I]]`` (Van Loan).
    """
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = A
    blk[:n, n:] = B
    E = expm(blk * dt)
    return E[:n, :n], E[:n, n:]


def uncontrollable_unstable_modes(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues with Re >= 0 that fail the PBH rank test ``rank [A - lam I, B] = n``.

    Empty list <=> (A, B) is stabilisable.
    """
    n = A.shape[0]
    bad = []
    for lam in np.linalg.eigvals(A):
        if lam.real < -tol:
            continue
        M = np.hstack([A - lam * np.eye(n), B])
        s = np.linalg.svd(M, compute_uv=False)
        if s[-1] <= tol * max(1.0, s[0]):
            bad.append(complex(lam))
    return bad
