"""Solver ``local_nash``: the Nash equilibrium among local-error strategies ``u_i = -K_i e_i``.

Agent i's true cost of a profile K, in expectation over ``e(0) ~ N(0, X0)`` (so that the
equilibrium belongs to the game, not to one initial error; ``game.covariance``: ``X0 = I`` in
error coordinates, the default, or ``"state"``, what ``x0 - 1 x_ref ~ N(0, I)`` induces,
``X0 = (M kron I)(M kron I)'``)::

    J_i(K) = tr(P_i X0),   Acl^T P_i + P_i Acl + Qbar_i + sum_j (K_j E_j)^T R_ij (K_j E_j) = 0,
    Acl = I_N kron A - sum_j Bb_j K_j E_j,    R_ii = R_i,  Bb_j = M[:, j] kron B.

With the others' gains fixed this is a static output-feedback LQR of ``y_i = e_i = E_i e``
(Levine & Athans, IEEE TAC 15(1), 1970), whose gradient is

    dJ_i/dK_i = 2 (R_i K_i E_i - Bb_i^T P_i) L E_i^T,   Acl L + L Acl^T + X0 = 0,

zero where ``K_i = R_i^{-1} Bb_i^T P_i L E_i^T (E_i L E_i^T)^{-1}``.  A best response iterates
that update as a search direction (it is a descent direction: the gradient is
``-2 R_i dK (E_i L E_i^T)``) with a backtracking step that keeps Acl Hurwitz and lowers J_i.
The profile is found by Gauss-Seidel best-response sweeps from the decoupled gains until no
agent's best response gains more than ``tol`` (relative) in a sweep.  At the solution every agent's *local gap*
(what it gains by changing its own K_i only, :func:`local_gaps`) is 0; its full-information
gap (:func:`~hanes_agents.nash.gap.nash_gaps`, deviations over all of e) need not be.
Cost: two Lyapunov solves of size N n per step, so this is for N n up to a few hundred.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.linalg as sla

from hanes_agents.nash.decoupled import solve_decoupled
from hanes_agents.nash.game import GraphicalGame, closed_loop_eigenvalues
from hanes_agents.nash.iteration import Monitor, NotConverged
from hanes_agents.nash.riccati import NoStabilisingSolution, SolverError
from hanes_agents.nash.strategy import Strategy

__all__ = [
    "CRITERIA",
    "best_response_sweeps",
    "initial_covariance",
    "local_costs",
    "local_gaps",
    "pattern_gaps",
    "solve_local_nash",
]

_INNER_MAX = 500  # best-response steps per agent and sweep
_ARMIJO = 1e-4
MAX_COST_BYTES = 2 * 2**30  # the stacked cost matrices local / neighbour Nash may hold (at N = 1024, n = 2: 32 GiB)
_FLAT = 1e-14  # a best response stops when its next step would gain less than this (relative to J_i)


class _Costs:
    """The stacked game's matrices, and agent i's cost and best-response step for gains on an
    information pattern: agent i reads the errors of the agents in ``blocks[i]`` (itself
    first), ``u_i = -F_i C_i e`` with ``C_i`` their selector; ``F`` is a list of (m, |blocks_i| n)."""

    def __init__(self, game: GraphicalGame, blocks: list[list[int]] | None = None, X0: np.ndarray | None = None):
        self.g = game
        # the covariance of e(0) the expected costs are over: J_i = tr(P_i X0)
        self.X0 = np.eye(game.N * game.n) if X0 is None else np.asarray(X0, dtype=float)
        self.N, self.n, self.m = game.N, game.n, game.m
        need = self.N * (self.N * self.n) ** 2 * 8  # Qbar: an (N n) x (N n) cost matrix per agent
        if need > MAX_COST_BYTES:
            raise SolverError(
                f"the best responses of the local and neighbour Nash solvers work on the whole stacked system: "
                f"N = {self.N} cost matrices of size N n = {self.N * self.n} ({need / 2**30:.0f} GiB) and a Lyapunov "
                f"equation of that size per cost; that is beyond {MAX_COST_BYTES / 2**30:.0f} GiB: use game.solver = "
                "'coupled' or 'decoupled' for a game this large"
            )
        self.Ab, self.Bb = game.global_system()
        self.Qbar = np.stack([game.cost_weights(i)[0] for i in range(game.N)])
        self.Ro = np.array(game.R_cross, dtype=float, copy=True)
        self.Ro[np.arange(game.N), np.arange(game.N)] = game.R
        self.blocks = [[i] for i in range(game.N)] if blocks is None else blocks
        n = self.n
        self.cols = [np.concatenate([np.arange(j * n, (j + 1) * n) for j in b]) for b in self.blocks]

    def acl(self, F: list[np.ndarray]) -> np.ndarray:
        A = self.Ab.copy()
        for j in range(self.N):
            A[:, self.cols[j]] -= self.Bb[j] @ F[j]
        return A

    def value(self, i: int, F: list[np.ndarray], Acl: np.ndarray) -> np.ndarray | None:
        """P_i of the profile (None when Acl is not Hurwitz: the cost is infinite)."""
        if np.linalg.eigvals(Acl).real.max() >= 0:
            return None
        C = self.Qbar[i].copy()
        for j in range(self.N):
            c = self.cols[j]
            C[np.ix_(c, c)] += F[j].T @ self.Ro[i, j] @ F[j]
        P = sla.solve_continuous_lyapunov(Acl.T, -C)
        return 0.5 * (P + P.T)

    def cost(self, i: int, F: list[np.ndarray]) -> float:
        P = self.value(i, F, self.acl(F))
        return float("inf") if P is None else float(np.sum(P * self.X0))

    def gradient(self, i: int, F: list[np.ndarray]) -> tuple[float, np.ndarray, np.ndarray] | None:
        """(J_i, dJ_i/dF_i, the Anderson-Moore step) at F, or None when F is not stabilising."""
        c = self.cols[i]
        Acl = self.acl(F)
        P = self.value(i, F, Acl)
        if P is None:
            return None
        L = sla.solve_continuous_lyapunov(Acl, -self.X0)
        Lcc = L[np.ix_(c, c)]
        Lcc = 0.5 * (Lcc + Lcc.T)
        BPL = self.Bb[i].T @ P @ L[:, c]
        G = 2.0 * (self.Ro[i, i] @ F[i] @ Lcc - BPL)
        # Lcc is singular where agent i's error stays 0 in some direction (one initial error,
        # X0 = e0 e0', that starts with e_i = 0): its cost does not depend on those columns
        Linv = np.linalg.inv(Lcc) if np.linalg.cond(Lcc) < 1e12 else np.linalg.pinv(Lcc, rcond=1e-12)
        am = np.linalg.solve(self.Ro[i, i], BPL) @ Linv - F[i]
        return float(np.sum(P * self.X0)), G, am

    def best_response(self, i: int, K: list[np.ndarray], tol: float) -> tuple[np.ndarray, float, int]:
        """Agent i's best gain on its pattern against the others in K: (K_i, its cost, steps).

        Newton steps on dJ_i/dK_i = 0 (Hessian by central differences of the analytic
        gradient), the Anderson-Moore step where Newton's is no descent direction, and a
        backtracking (Armijo) line search that keeps the loop Hurwitz."""
        K = list(K)
        got = self.gradient(i, K)
        if got is None:
            raise NoStabilisingSolution(f"best response: the profile is not stabilising at agent {i}'s best response")
        J, G, am = got
        shape = K[i].shape
        for step in range(1, _INNER_MAX + 1):
            h = 1e-6 * (1.0 + float(np.linalg.norm(K[i])))
            H: np.ndarray | None = np.empty((G.size, G.size))
            for q in range(G.size):
                E = np.zeros(G.size)
                E[q] = h
                Kp, Km = list(K), list(K)
                Kp[i] = K[i] + E.reshape(shape)
                Km[i] = K[i] - E.reshape(shape)
                gp, gm = self.gradient(i, Kp), self.gradient(i, Km)
                if gp is None or gm is None:
                    H = None
                    break
                assert H is not None
                H[:, q] = (gp[1] - gm[1]).ravel() / (2 * h)
            dK = am
            if H is not None:
                with np.errstate(all="ignore"):
                    newton = np.linalg.lstsq(0.5 * (H + H.T), -G.ravel(), rcond=None)[0].reshape(shape)
                if np.all(np.isfinite(newton)) and float(np.sum(G * newton)) < 0:
                    dK = newton
            slope = float(np.sum(G * dK))  # the first-order gain of the step (< 0)
            # converged: the step is below tol, or what it could still gain is at rounding level
            if np.linalg.norm(dK) <= tol * (1.0 + np.linalg.norm(K[i])) or -slope <= _FLAT * (1.0 + abs(J)):
                return K[i], J, step
            alpha = 1.0
            while True:
                Kt = list(K)
                Kt[i] = K[i] + alpha * dK
                nxt = self.gradient(i, Kt)
                if nxt is not None and nxt[0] <= J + _ARMIJO * alpha * slope:
                    break
                alpha *= 0.5
                if alpha < 1e-12:  # no descent left at this precision: a stationary point
                    return K[i], J, step
            K = Kt
            J, G, am = nxt
        raise NotConverged(
            f"agent {i}'s best response did not converge in {_INNER_MAX} Newton steps",
            iterations=_INNER_MAX,
            last_update=float(np.linalg.norm(dK)),
        )


def best_response_sweeps(
    game: GraphicalGame,
    blocks: list[list[int]] | None,
    F: list[np.ndarray],
    name: str,
    *,
    tol: float = 1e-12,
    max_iter: int = 200,
    X0: np.ndarray | None = None,
) -> tuple[list[np.ndarray], _Costs, int, int, Monitor]:
    """Gauss-Seidel best-response sweeps on the information pattern ``blocks`` (None: every
    agent its own error) from the gains ``F``, until no agent's best response gains more than
    ``tol`` (relative to its cost) in a sweep: ``(F, costs, sweeps, best-response steps, monitor)``."""
    c = _Costs(game, blocks, X0)
    F = [np.array(f, dtype=float) for f in F]
    monitor = Monitor(f"{name} best-response sweeps", tol, hint="the best-response dynamics may cycle here")
    steps = 0
    for sweep in range(1, max_iter + 1):
        delta = 0.0
        for i in range(game.N):
            J0 = c.cost(i, F)
            Fi, J, k = c.best_response(i, F, 1e-9)
            steps += k
            delta = max(delta, (J0 - J) / abs(J0) if J0 else 0.0)
            F[i] = Fi
        if monitor.record(sweep, delta):
            return F, c, sweep, steps, monitor
    raise monitor.not_converged(max_iter)


def solve_local_nash(
    game: GraphicalGame,
    *,
    tol: float = 1e-12,
    max_iter: int = 200,
    eigenvalues: bool | None = None,
    covariance: str = "error",
) -> Strategy:
    """The local-error Nash equilibrium by best-response sweeps (local gains), until no agent's
    best response gains more than ``tol`` (relative to its cost) in a sweep.  (Its cost can
    be flat in some directions of its gain: the gains are then determined less precisely
    than the costs, which is why the test is on what the agents gain.)"""
    t0 = time.perf_counter()
    start = solve_decoupled(game, eigenvalues=False)
    X0 = initial_covariance(game, covariance)
    F, c, sweeps, steps, monitor = best_response_sweeps(
        game, None, list(start.K), "local_nash", tol=tol, max_iter=max_iter, X0=X0
    )
    K = np.stack(F)
    Acl = c.acl(F)
    P_full = [c.value(i, F, Acl) for i in range(game.N)]
    P = np.stack([Pf[c.cols[i]][:, c.cols[i]] for i, Pf in enumerate(P_full) if Pf is not None])
    ev = closed_loop_eigenvalues(game, K, local=True, compute=eigenvalues)
    # the residual of a best-response equilibrium: what the agents could still gain (local gaps);
    # the gradient is no measure where an agent's cost is flat in a direction of its gain
    gaps = pattern_gaps(game, None, F, X0)
    residual = max(g["rel"] for g in gaps if g["rel"] is not None)
    return Strategy(
        solver="local_nash",
        local=True,
        K=K,
        P=P,
        residual=residual,
        iterations=sweeps,
        eigenvalues=ev,
        wall_s=time.perf_counter() - t0,
        info={
            "best_response_steps": steps,
            "contraction": monitor.contraction,
            "criterion": CRITERIA[covariance],
            "local_gaps": gaps,  # the residual's own figures: hanes nash shows them without a second solve
        },
    )


def local_costs(game: GraphicalGame, K: np.ndarray, X0: np.ndarray | None = None) -> np.ndarray:
    """Every agent's cost ``J_i = tr(P_i X0)`` (X0: e0's covariance, default I) under local gains
    K (inf if unstable)."""
    c = _Costs(game, None, X0)
    F = list(np.asarray(K, dtype=float))
    return np.array([c.cost(i, F) for i in range(game.N)])


def pattern_gaps(
    game: GraphicalGame, blocks: list[list[int]] | None, F: list[np.ndarray], X0: np.ndarray | None = None
) -> list[dict[str, Any]]:
    """Per agent: what it gains by changing its own gain on the pattern ``blocks`` only
    (others fixed), in ``J_i = tr(P_i X0)`` units (X0 default I; ``e0 e0'`` for one initial
    error): ``abs = J_i(F) - J_i(best response)``, ``rel = abs / J_i(F)``."""
    c = _Costs(game, blocks, X0)
    F = [np.asarray(f, dtype=float) for f in F]
    out: list[dict[str, Any]] = []
    for i in range(game.N):
        J = c.cost(i, F)
        if not np.isfinite(J):
            out.append({"agent": i, "cost": None, "best_response_cost": None, "abs": None, "rel": None})
            continue
        _, J_br, _ = c.best_response(i, F, 1e-9)
        gap = J - J_br
        out.append({"agent": i, "cost": J, "best_response_cost": J_br, "abs": gap, "rel": gap / abs(J) if J else 0.0})
    return out


def local_gaps(game: GraphicalGame, K: np.ndarray, X0: np.ndarray | None = None) -> list[dict[str, Any]]:
    """Per agent: what it gains by changing its own local gain K_i only (others fixed)."""
    return pattern_gaps(game, None, list(np.asarray(K, dtype=float)), X0)


CRITERIA = {
    "error": "E[J_i], e0 ~ N(0, I)",
    "state": "E[J_i], x0 - 1 x_ref ~ N(0, I): e0 ~ N(0, (M kron I)(M kron I)')",
}


def initial_covariance(game: GraphicalGame, covariance: str) -> np.ndarray:
    """The covariance of e(0) the expected costs are over (``game.covariance``): ``"error"``, the
    identity in error coordinates; ``"state"``, what independent unit initial states induce,
    ``e0 = (M kron I) xi0`` with ``xi0 ~ N(0, I)``."""
    if covariance == "error":
        return np.eye(game.N * game.n)
    if covariance == "state":
        Mn = np.kron(game.M, np.eye(game.n))
        return Mn @ Mn.T
    raise ValueError(f"covariance {covariance!r}: 'error' or 'state'")
