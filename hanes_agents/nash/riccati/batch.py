"""Many small CAREs at once (batch on the leading axis), vectorised in numpy, each item verified.

Used where one CARE per agent is solved every time the graph changes (decoupled gains,
emergency mode); items the vectorised path cannot verify fall back to :func:`care`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hanes_agents.nash.riccati.care import care
from hanes_agents.nash.riccati.checks import (
    BATCH_MAX_N,
    DEFAULT_TOL,
    HURWITZ_MARGIN,
    RiccatiSolution,
    _prefix,
)
from hanes_agents.nash.riccati.lyapunov import _lyap_kron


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
        return RiccatiSolution(
            self.P[i], self.K[i], float(self.residual[i]), self.eigenvalues[i], self.iterations, self.method
        )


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
    for i in bad.tolist():  # robust path, raises with the item's label when there is no solution
        s1 = care(A[i], B[i], Q[i], R[i], tol=tol, require_psd=require_psd, label=lab(i))
        P[i], K[i], res[i], eigs[i] = s1.P, s1.K, s1.residual, s1.eigenvalues
    if bad.size:
        method += "+care-fallback"
    return RiccatiBatch(
        P=P, K=K, residual=res, eigenvalues=eigs, iterations=sweeps, method=method, fallback=tuple(int(i) for i in bad)
    )
