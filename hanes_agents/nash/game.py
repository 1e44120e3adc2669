"""The two linear-quadratic games HANES solves, built from a :class:`Scenario`.

Graphical game (cooperative, on local errors; Vamvoudakis, Lewis & Hudas 2012)
--------------------------------------------------------------------------------
N agents ``x_i' = A x_i + B_i u_i`` with a common drift A (n x n) and their own input
matrices B_i (n x m) on a graph with local error matrix ``M = L~ + G``
(:func:`hanes_agents.linear.local_error_matrix`): ``s_i = M[i, i] = d_i + g_i``,
``w_ij = -M[i, j]`` (j != i).  Agent i's local error
``e_i = sum_j a_ij (x_i - x_j) + g_i (x_i - x_0)`` obeys (the reference obeys x_0' = A x_0)

    e_i' = A e_i + s_i B_i u_i - sum_{j != i} w_ij B_j u_j,

stacked ``e' = (I_N kron A) e + sum_j Bb_j u_j`` with ``Bb_j = M[:, j] kron B_j`` (N n x m),
i.e. ``e' = (I_N kron A) e + (M kron I_n) blkdiag(B_j) u``.
Agent i minimises

    J_i = int_0^inf  e_i^T Q_i e_i + u_i^T R_i u_i + sum_{j != i} u_j^T R_ij u_j  dt.

Zero-sum team game (pursuit-evasion)
------------------------------------
Global state z (the agents' states stacked; heterogeneous A_i allowed),
``z' = Ab z + sum_i Bb_i u_i`` with ``Ab = blkdiag(A_i)``, ``Bb_i = E_i B_i``, and one shared
cost ``J = int z^T Q z + sum_i u_i^T R_i u_i dt``; minimisers (pursuers, R_i > 0) minimise
J, maximisers (evaders, R_i < 0) maximise it.  Agent i's own objective is ``sign_i * J``
with sign = +1 / -1, which every agent minimises.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from hanes_agents.linear import local_error_matrix, zoh
from hanes_agents.scenario import Scenario

__all__ = [
    "EIGENVALUE_MAX_DIM",
    "GraphicalGame",
    "TeamGame",
    "closed_loop",
    "closed_loop_eigenvalues",
    "game_of",
    "graphical_game",
    "initial_error",
    "lift",
    "team_game",
]

# Strategy.eigenvalues are computed only up to this global dimension (dense O(d^3) eig).
EIGENVALUE_MAX_DIM = 512


@dataclass(frozen=True, eq=False)
class GraphicalGame:
    """Graphical LQ game on local errors (see module docstring).

    ``R_cross[i, j] = R_ij`` is agent i's weight on agent j's control (j != i); the
    diagonal ``R_cross[i, i]`` is unused (agent i's own weight is ``R[i]``).
    ``leaders[i]`` marks leaders (their rows of M carry only the pinning gain).
    """

    A: np.ndarray  # (n, n)
    B: np.ndarray  # (N, n, m): B[i] = B_i (an (n, m) array is every agent's)
    M: np.ndarray  # (N, N)
    Q: np.ndarray  # (N, n, n)
    R: np.ndarray  # (N, m, m)
    R_cross: np.ndarray  # (N, N, m, m)
    leaders: np.ndarray  # (N,) bool

    def __post_init__(self) -> None:
        B = np.asarray(self.B, dtype=float)
        if B.ndim == 2:  # one B for all agents
            B = np.broadcast_to(B, (self.M.shape[0], *B.shape)).copy()
        object.__setattr__(self, "B", B)
        N, n, m = self.N, self.n, self.m
        if (
            B.shape != (N, n, m)
            or self.A.shape != (n, n)
            or self.M.shape != (N, N)
            or self.Q.shape != (N, n, n)
            or self.R.shape != (N, m, m)
        ):
            raise ValueError(
                f"GraphicalGame: inconsistent shapes A {self.A.shape}, B {self.B.shape}, M {self.M.shape}, "
                f"Q {self.Q.shape}, R {self.R.shape}"
            )
        if self.R_cross.shape != (N, N, m, m):
            raise ValueError(f"GraphicalGame: R_cross must have shape {(N, N, m, m)}, got {self.R_cross.shape}")
        s = self.s
        if np.any(s <= 0):
            i = int(np.flatnonzero(s <= 0)[0])
            raise ValueError(
                f"GraphicalGame: agent {i} has s_i = d_i + g_i = {s[i]:g}: it hears nobody and is not pinned, "
                "so its control does not act on its local error"
            )
        for i in range(N):
            if np.any(np.linalg.eigvalsh(0.5 * (self.R[i] + self.R[i].T)) <= 0):
                raise ValueError(f"GraphicalGame: agent {i}: R_i must be positive definite")

    @classmethod
    def uniform(
        cls,
        A: np.ndarray,
        B: np.ndarray,
        adjacency: np.ndarray,
        Q: np.ndarray | None = None,
        R: np.ndarray | None = None,
    ) -> GraphicalGame:
        """N identical agents ``(A, B, Q, R)`` (defaults ``Q = I``, ``R = I``, no cross weights)
        on ``adjacency``, agent 0 the leader pinned with weight 1: the game of a generated
        graph, as the benches and tests build it."""
        A, B = np.atleast_2d(np.asarray(A, dtype=float)), np.atleast_2d(np.asarray(B, dtype=float))
        N, (n, m) = adjacency.shape[0], B.shape
        Q = np.eye(n) if Q is None else np.atleast_2d(np.asarray(Q, dtype=float))
        R = np.eye(m) if R is None else np.atleast_2d(np.asarray(R, dtype=float))
        leaders = np.eye(N, dtype=bool)[0]
        return cls(
            A=A,
            B=B,
            M=local_error_matrix(adjacency, leaders.astype(float), leaders),
            Q=np.tile(Q, (N, 1, 1)),
            R=np.tile(R, (N, 1, 1)),
            R_cross=np.zeros((N, N, m, m)),
            leaders=leaders,
        )

    @property
    def N(self) -> int:
        return self.M.shape[0]

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[2]

    @property
    def homogeneous(self) -> bool:
        """Whether every agent has the same B_i."""
        return bool(np.all(np.equal(self.B, self.B[0])))

    @property
    def s(self) -> np.ndarray:
        """``s_i = M[i, i] = d_i + g_i``: the factor with which u_i enters e_i."""
        return np.diag(self.M).copy()

    @property
    def W(self) -> np.ndarray:
        """``W[i, j] = w_ij = -M[i, j]`` for j != i, zero diagonal."""
        W = -np.array(self.M, dtype=float)
        np.fill_diagonal(W, 0.0)
        return W

    def edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """In-edges of the error graph as index arrays ``(i, j, w_ij)``: agent i uses agent j."""
        i, j = np.nonzero(self.M)
        off = i != j
        i, j = i[off], j[off]
        return i, j, -self.M[i, j]

    def in_neighbours(self, i: int) -> list[int]:
        """Agents whose controls enter e_i (``M[i, j] != 0``, j != i); empty for leaders."""
        return [int(j) for j in np.flatnonzero(self.M[i]) if j != i]

    def global_system(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Ab, Bb)``: ``Ab = I_N kron A`` (N n x N n) and ``Bb[j] = M[:, j] kron B_j`` (N, N n, m)."""
        Ab = np.kron(np.eye(self.N), self.A)
        Bb = np.stack([np.kron(self.M[:, [j]], self.B[j]) for j in range(self.N)])
        return Ab, Bb

    def zoh(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The error dynamics sampled with a zero-order hold: ``(Phi, Gam)`` with ``Phi = e^{A dt}``
        (n, n) and every agent's ``Gam_i = int_0^dt e^{A t} dt B_i`` (N, n, m), like ``B``."""
        Phi, Psi = zoh(self.A, np.eye(self.n), dt)
        return Phi, Psi[None] @ self.B

    def selector(self, i: int) -> np.ndarray:
        """``E_i`` (n x N n) with ``e_i = E_i e``."""
        E = np.zeros((self.n, self.N * self.n))
        E[:, i * self.n : (i + 1) * self.n] = np.eye(self.n)
        return E

    def cost_weights(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Agent i's cost on the stacked game: ``(Qbar_i, Rw)`` with ``Qbar_i = E_i^T Q_i E_i``
        (N n x N n) and ``Rw[j] = R_ij`` (j != i), ``Rw[i] = R_i`` (N, m, m), so that
        ``J_i = int e^T Qbar_i e + sum_j u_j^T Rw[j] u_j dt``."""
        E = self.selector(i)
        Rw = np.array(self.R_cross[i], dtype=float, copy=True)
        Rw[i] = self.R[i]
        return E.T @ self.Q[i] @ E, Rw


@dataclass(frozen=True, eq=False)
class TeamGame:
    """Zero-sum LQ team game ``z' = A z + sum_i B[i] u_i``, ``J = int z^T Q z + sum_i u_i^T R_i u_i``.

    ``sign[i] = +1`` for minimisers (R_i > 0), ``-1`` for maximisers (R_i < 0).  A (d x d) is
    the global drift (blkdiag of the agents' A_i when built from a scenario), B (N, d, m).
    """

    A: np.ndarray  # (d, d)
    B: np.ndarray  # (N, d, m)
    Q: np.ndarray  # (d, d)
    R: np.ndarray  # (N, m, m)
    sign: np.ndarray  # (N,) in {+1, -1}

    def __post_init__(self) -> None:
        N, d, m = self.B.shape
        if self.A.shape != (d, d) or self.Q.shape != (d, d) or self.R.shape != (N, m, m) or self.sign.shape != (N,):
            raise ValueError(
                f"TeamGame: inconsistent shapes A {self.A.shape}, B {self.B.shape}, Q {self.Q.shape}, "
                f"R {self.R.shape}, sign {self.sign.shape}"
            )
        for i in range(N):
            lam = np.linalg.eigvalsh(0.5 * (self.R[i] + self.R[i].T))
            if self.sign[i] > 0 and not np.all(lam > 0):
                raise ValueError(f"TeamGame: agent {i} minimises, so R_i must be positive definite (eigenvalues {lam})")
            if self.sign[i] < 0 and not np.all(lam < 0):
                raise ValueError(f"TeamGame: agent {i} maximises, so R_i must be negative definite (eigenvalues {lam})")

    @property
    def N(self) -> int:
        return self.B.shape[0]

    @property
    def d(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[2]

    def zoh(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The team state sampled with a zero-order hold: ``(Phi, Gam)`` with ``Phi = e^{A dt}``
        (d, d) and ``Gam[i]`` agent i's input over the step (N, d, m), like ``B``."""
        Phi, G = zoh(self.A, self.stacked()[0], dt)
        return Phi, G.reshape(self.d, self.N, self.m).transpose(1, 0, 2)

    def stacked(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Bb, Rb)``: ``Bb = [B_1 ... B_N]`` (d x N m) and ``Rb = blkdiag(R_i)`` (indefinite)."""
        return np.concatenate(list(self.B), axis=1), sla.block_diag(*self.R)


def _agent_arrays(scenario: Scenario):
    A = np.array([a.A for a in scenario.agents], dtype=float)
    B = np.array([a.B for a in scenario.agents], dtype=float)
    Q = np.array([a.Q for a in scenario.agents], dtype=float)
    R = np.array([a.R for a in scenario.agents], dtype=float)
    return A, B, Q, R


def graphical_game(scenario: Scenario) -> GraphicalGame:
    """The graphical game of a ``game.type = "graphical"`` scenario.

    Requires one drift A (the local errors of agents with different A_i do not close on
    themselves); B_i may differ.  ``M`` from the adjacency, pinning and leader mask;
    ``R_cross[i, j]`` from ``Agent.R_others[j]``.
    """
    A, B, Q, R = _agent_arrays(scenario)
    for i in range(1, scenario.N):
        if not np.array_equal(A[i], A[0]):
            raise ValueError(
                f"graphical game needs one drift A: agent {i} ({scenario.agents[i].id}) has a different A "
                f"than agent 0 ({scenario.agents[0].id})"
            )
    N, m = scenario.N, scenario.m
    leaders = scenario.leaders
    M = local_error_matrix(scenario.graph.adjacency, scenario.graph.pinning, leaders)
    R_cross = np.zeros((N, N, m, m))
    for i, agent in enumerate(scenario.agents):
        for j, Rij in agent.R_others.items():
            if int(j) != i:
                R_cross[i, int(j)] = np.asarray(Rij, dtype=float).reshape(m, m)
    return GraphicalGame(A=A[0], B=B, M=M, Q=Q, R=R, R_cross=R_cross, leaders=np.asarray(leaders, dtype=bool))


def team_game(scenario: Scenario) -> TeamGame:
    """The zero-sum team game of a ``game.type = "zero_sum"`` scenario.

    ``A = blkdiag(A_i)``, ``B[i] = E_i B_i``; the shared state cost is ``game.Q_team``
    (N n x N n) or, when absent, ``blkdiag(Q_i)``.  Evaders maximise (sign -1).
    """
    A, B, Q, R = _agent_arrays(scenario)
    N, n, m = scenario.N, scenario.n, scenario.m
    Ab = sla.block_diag(*A)
    Bb = np.zeros((N, N * n, m))
    for i in range(N):
        Bb[i, i * n : (i + 1) * n] = B[i]
    Qt = scenario.game.Q_team
    Qb = sla.block_diag(*Q) if Qt is None else np.asarray(Qt, dtype=float)
    if Qb.shape != (N * n, N * n):
        raise ValueError(f"zero-sum game: Q_team must be {N * n} x {N * n}, got {Qb.shape}")
    sign = np.array([a.sign for a in scenario.agents], dtype=float)
    return TeamGame(A=Ab, B=Bb, Q=Qb, R=R, sign=sign)


def game_of(scenario: Scenario) -> GraphicalGame | TeamGame:
    """:func:`graphical_game` or :func:`team_game` according to ``scenario.game.type``."""
    if scenario.game.type == "graphical":
        return graphical_game(scenario)
    if scenario.game.type == "zero_sum":
        return team_game(scenario)
    raise ValueError(f"unknown game type {scenario.game.type!r}")


def lift(game: GraphicalGame, K_local: np.ndarray) -> np.ndarray:
    """Local gains (N, m, n), ``u_i = -K_i e_i``, as global gains (N, m, N n), ``u_i = -K_i E_i e``."""
    N, n, m = game.N, game.n, game.m
    K_local = np.asarray(K_local, dtype=float).reshape(N, m, n)
    K = np.zeros((N, m, N * n))
    for i in range(N):
        K[i, :, i * n : (i + 1) * n] = K_local[i]
    return K


def initial_error(scenario: Scenario) -> np.ndarray:
    """The initial vector the games start from.

    graphical: ``e0 = (M kron I_n)(x0 - 1 kron x_ref(0))``, x_ref(0) = reference at t = 0;
    zero-sum:  ``z0 = x0`` stacked.
    """
    x0 = np.concatenate([np.asarray(a.x0, dtype=float).ravel() for a in scenario.agents])
    if scenario.game.type == "zero_sum":
        return x0
    M = local_error_matrix(scenario.graph.adjacency, scenario.graph.pinning, scenario.leaders)
    xr = np.asarray(scenario.reference.value_at(0.0)[0], dtype=float).ravel()
    return np.kron(M, np.eye(scenario.n)) @ (x0 - np.tile(xr, scenario.N))


def closed_loop(game: GraphicalGame | TeamGame, K: np.ndarray, local: bool, dt: float | None = None) -> np.ndarray:
    """Global closed-loop matrix (dense), continuous, or with ``dt`` sampled by a zero-order
    hold (``A, B_i`` replaced by ``game.zoh(dt)``'s ``Phi, Gam_i``).

    graphical, local K (N, m, n):  ``I kron A - (M kron I_n) blkdiag(B_i K_i)``;
    graphical, global K (N, m, N n): ``I kron A - sum_j Bb_j K_j``;
    team game, K (N, m, d): ``A - sum_i B_i K_i``.
    """
    drift, inputs = (game.A, game.B) if dt is None else game.zoh(dt)
    if isinstance(game, TeamGame):
        return drift - np.einsum("idm,imk->dk", inputs, np.asarray(K, dtype=float))
    K = lift(game, K) if local else np.asarray(K, dtype=float)
    N, n = game.N, game.n
    BK = np.einsum("inm,imk->ink", inputs, K).reshape(N * n, N * n)  # rows of blkdiag(B_i) K
    return np.kron(np.eye(N), drift) - np.kron(game.M, np.eye(n)) @ BK


def closed_loop_eigenvalues(
    game: GraphicalGame | TeamGame, K: np.ndarray, local: bool, compute: bool | None = None
) -> np.ndarray:
    """Eigenvalues of :func:`closed_loop` (sorted by real part, descending), or an empty
    array when ``compute`` is False or, with ``compute=None``, the dimension exceeds
    :data:`EIGENVALUE_MAX_DIM`."""
    d = game.d if isinstance(game, TeamGame) else game.N * game.n
    if compute is False or (compute is None and d > EIGENVALUE_MAX_DIM):
        return np.array([], dtype=complex)
    ev = np.linalg.eigvals(closed_loop(game, K, local)).astype(complex)
    return ev[np.argsort(-ev.real, kind="stable")]
