"""Solver ``saddle``: the saddle point of the zero-sum team game.

With ``z' = A z + sum_i B_i u_i`` and the shared cost ``J = int z^T Q z + sum_i u_i^T R_i u_i dt``
(R_i > 0 for minimisers, R_i < 0 for maximisers), the saddle-point value ``V(z) = z^T P z``
solves the game Riccati equation

    A^T P + P A + Q - P Bb Rb^{-1} Bb^T P = 0,   Bb = [B_1 ... B_N],  Rb = blkdiag(R_i) (indefinite),

and the saddle-point strategies are ``u_i = -R_i^{-1} B_i^T P z`` (the *stabilising* solution:
``A - sum_i B_i K_i`` Hurwitz).  P need not be PSD.  Scalar closed form (one state a, q,
players b_i, r_i):  ``p = (a + sqrt(a^2 + q S)) / S``, ``S = sum_i b_i^2 / r_i > 0``; when
``a^2 + q S < 0`` the Hamiltonian has imaginary eigenvalues and there is no saddle point.
"""

from __future__ import annotations

import time

import numpy as np

from hanes_agents.nash.game import EIGENVALUE_MAX_DIM, TeamGame
from hanes_agents.nash.riccati import DEFAULT_TOL, NoStabilisingSolution, care
from hanes_agents.nash.strategy import Strategy

__all__ = ["solve_saddle"]


def solve_saddle(game: TeamGame, *, tol: float = DEFAULT_TOL, eigenvalues: bool | None = None) -> Strategy:
    """Saddle-point strategies (global gains (N, m, d); ``P[i]`` is the shared value for every i)."""
    t0 = time.perf_counter()
    Bb, Rb = game.stacked()
    try:
        sol = care(game.A, Bb, game.Q, Rb, tol=tol, require_psd=False, label="zero-sum game Riccati")
    except NoStabilisingSolution as exc:
        S = ""
        if game.d == 1:  # the scalar criterion is informative enough to quote
            S = f" (scalar game: S = sum b_i^2 / r_i = {float(np.sum(game.B[:, 0, :] ** 2 / np.diagonal(game.R, axis1=1, axis2=2))):.4g})"
        raise NoStabilisingSolution(f"{exc}{S}") from None
    N, m, d = game.N, game.m, game.d
    K = sol.K.reshape(N, m, d)  # Rb^{-1} Bb^T P, block-diagonal Rb: K_i = R_i^{-1} B_i^T P
    P = np.broadcast_to(sol.P, (N, d, d)).copy()
    if eigenvalues is False or (eigenvalues is None and d > EIGENVALUE_MAX_DIM):
        ev = np.array([], dtype=complex)
    else:
        ev = sol.eigenvalues.astype(complex)[np.argsort(-sol.eigenvalues.real, kind="stable")]
    return Strategy(
        solver="saddle",
        local=False,
        K=K,
        P=P,
        residual=sol.residual,
        iterations=max(1, sol.iterations),
        eigenvalues=ev,
        wall_s=time.perf_counter() - t0,
        info={"method": sol.method, "P_min_eigenvalue": float(np.linalg.eigvalsh(sol.P)[0])},
    )
