"""One CARE ``A^T P + P A + Q - P B R^{-1} B^T P = 0``, solved three independent ways and verified.

:func:`care` (scipy, Newton-refined), :func:`care_hamiltonian` (ordered Schur form of the
Hamiltonian) and :func:`care_newton` (Newton-Kleinman) cross-check each other in the tests.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from hanes_agents.linear import uncontrollable_unstable_modes
from hanes_agents.nash.riccati.checks import (
    DEFAULT_TOL,
    NoStabilisingSolution,
    RiccatiSolution,
    _as2d,
    _check_shapes,
    _fmt_eig,
    _hurwitz_violation,
    _prefix,
)


def care_residual(A, B, Q, R, P) -> float:
    """Relative residual ``||A^T P + P A + Q - P B R^{-1} B^T P||_F / max(1, ||Q||_F)``."""
    K = np.linalg.solve(R, B.T @ P)
    res = A.T @ P + P @ A + Q - P @ B @ K
    return float(np.linalg.norm(res) / max(1.0, float(np.linalg.norm(Q))))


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
            raise NoStabilisingSolution(
                f"{pre}Riccati solution is not positive semidefinite (min eigenvalue {lam_min:.3g})"
            )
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
    if np.all(np.isfinite(P)) and not care_residual(A, B, Q, R, 0.5 * (P + P.T)) <= tol * 1e-2:
        P, iterations = _newton_refine(A, B, Q, R, 0.5 * (P + P.T), steps=8)
        method = "scipy+newton"
    try:
        return _verify(
            A, B, Q, R, P, tol=tol, require_psd=require_psd, label=label, method=method, iterations=iterations
        )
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
            out.append(
                "Hamiltonian has eigenvalue(s) on the imaginary axis: " + ", ".join(_fmt_eig(l) for l in on_axis[:4])
            )
    except np.linalg.LinAlgError:
        out.append("R is singular")
    return out


def _hamiltonian(A, B, Q, R) -> np.ndarray:
    """``H = [[A, -B R^{-1} B^T], [-Q, -A^T]]``; its stable invariant subspace is ``span [I; P]``."""
    G = B @ np.linalg.solve(R, B.T)
    return np.block([[A, -G], [-Q, -A.T]])


def care_hamiltonian(
    A, B, Q, R, *, tol: float = DEFAULT_TOL, require_psd: bool = True, label: str = ""
) -> RiccatiSolution:
    """Stabilising CARE solution from the ordered real Schur form of the Hamiltonian.

    ``H = Z T Z^T`` with the n stable eigenvalues ordered first; then ``P = Z21 Z11^{-1}``.
    Independent of scipy's CARE solver (used to cross-check it, in particular for
    indefinite R).
    """
    A, B, Q, R = _check_shapes(A, B, Q, R, label)
    n = A.shape[0]
    H = _hamiltonian(A, B, Q, R)
    _T, Z, sdim = sla.schur(H, output="real", sort="lhp")
    if sdim != n:
        raise NoStabilisingSolution(
            f"{_prefix(label)}Hamiltonian has {sdim} stable eigenvalues, need {n} (eigenvalues on the imaginary axis)"
        )
    Z11, Z21 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(Z11) > 1e12:
        raise NoStabilisingSolution(f"{_prefix(label)}stable subspace of the Hamiltonian is not a graph (Z11 singular)")
    P = np.linalg.solve(Z11.T, Z21.T).T
    P, it = _newton_refine(A, B, Q, R, 0.5 * (P + P.T), steps=0 if care_residual(A, B, Q, R, P) <= tol * 1e-2 else 4)
    return _verify(
        A, B, Q, R, P, tol=tol, require_psd=require_psd, label=label, method="hamiltonian-schur", iterations=it
    )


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
        raise NoStabilisingSolution(
            f"{_prefix(label)}(A, B) is not controllable: no stabilising K0 by Bass's method"
        ) from exc
    bad = _hurwitz_violation(np.linalg.eigvals(A - B @ K))
    if bad is not None:
        raise NoStabilisingSolution(
            f"{_prefix(label)}Bass's gain leaves eigenvalue {_fmt_eig(bad)}: (A, B) not controllable?"
        )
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
    K = (
        stabilising_gain(A, B, label=label)
        if K0 is None
        else np.asarray(K0, dtype=float).reshape(B.shape[1], A.shape[0])
    )
    bad = _hurwitz_violation(np.linalg.eigvals(A - B @ K))
    if bad is not None:
        raise NoStabilisingSolution(
            f"{pre}Newton-Kleinman needs a stabilising K0; A - B K0 has eigenvalue {_fmt_eig(bad)}"
        )
    P_old = None
    for k in range(1, max_iter + 1):
        P = sla.solve_continuous_lyapunov((A - B @ K).T, -(Q + K.T @ R @ K))
        P = 0.5 * (P + P.T)
        if not np.all(np.isfinite(P)):
            raise NoStabilisingSolution(f"{pre}Newton-Kleinman iterate {k} is not finite")
        K = np.linalg.solve(R, B.T @ P)
        if P_old is not None and np.linalg.norm(P - P_old) <= 1e-3 * tol * max(1.0, float(np.linalg.norm(P))):
            break
        P_old = P
    else:
        raise NoStabilisingSolution(f"{pre}Newton-Kleinman did not converge in {max_iter} iterations")
    return _verify(A, B, Q, R, P, tol=tol, require_psd=require_psd, label=label, method="newton-kleinman", iterations=k)
