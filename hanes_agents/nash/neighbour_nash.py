"""Solver ``neighbour_nash``: the Nash equilibrium among strategies on an agent's own and its
in-neighbours' local errors, ``u_i = -K_ii e_i - sum_{j in N_i} K_ij e_j``.

The class sits between ``local_nash`` (own error only) and ``exact`` (every agent's error).
Agent i's cost and best response are those of :mod:`hanes_agents.nash.local_nash` with the
output ``y_i = C_i e``, ``C_i`` the selector of the blocks ``{i} u N_i`` (Levine & Athans'
static output feedback)::

    dJ_i/dF_i = 2 (R_i F_i C_i - Bb_i^T P_i) L C_i^T,   u_i = -F_i C_i e.

Best-response sweeps start from the decoupled gains (zero on the neighbours' errors).  Where
every agent's exact (full-information) equilibrium gain reads only those blocks, as on the
shipped leader-follower graph, this class contains it and the sweeps find it.

Running it needs each in-neighbour's *error*, which an agent cannot form from the states it
hears (e_j needs j's own neighbours).  The step messages carry states only, so, like
``exact``, it is a reference that ``hanes simulate`` runs on the current errors and
``hanes nash`` compares; ``hanes run`` refuses it.
"""

from __future__ import annotations

import time

import numpy as np

from hanes_agents.nash.decoupled import solve_decoupled
from hanes_agents.nash.game import GraphicalGame, closed_loop_eigenvalues
from hanes_agents.nash.local_nash import CRITERIA, best_response_sweeps, initial_covariance, pattern_gaps
from hanes_agents.nash.strategy import Strategy

__all__ = ["neighbour_blocks", "solve_neighbour_nash"]


def neighbour_blocks(game: GraphicalGame) -> list[list[int]]:
    """Per agent, whose errors it reads: itself first, then its in-neighbours (M[i, j] != 0)."""
    return [[i, *game.in_neighbours(i)] for i in range(game.N)]


def solve_neighbour_nash(
    game: GraphicalGame,
    *,
    tol: float = 1e-12,
    max_iter: int = 200,
    eigenvalues: bool | None = None,
    covariance: str = "error",
) -> Strategy:
    """The Nash equilibrium on own and in-neighbours' errors, by best-response sweeps from the
    decoupled gains.  Global gains (N, m, N n), zero outside each agent's blocks; ``P[i]`` is
    agent i's value on the stacked error."""
    t0 = time.perf_counter()
    blocks = neighbour_blocks(game)
    n, m = game.n, game.m
    start = solve_decoupled(game, eigenvalues=False).K
    F0 = [np.hstack([start[i], np.zeros((m, n * (len(b) - 1)))]) for i, b in enumerate(blocks)]
    X0 = initial_covariance(game, covariance)
    F, c, sweeps, steps, monitor = best_response_sweeps(
        game, blocks, F0, "neighbour_nash", tol=tol, max_iter=max_iter, X0=X0
    )
    K = np.zeros((game.N, m, game.N * n))
    for i in range(game.N):
        K[i][:, c.cols[i]] = F[i]
    Acl = c.acl(F)
    P_full = [c.value(i, F, Acl) for i in range(game.N)]
    if any(P is None for P in P_full):  # the sweeps only accept stabilising steps
        raise AssertionError("neighbour_nash: the final profile is not stabilising")
    P = np.stack([P for P in P_full if P is not None])
    gaps = pattern_gaps(game, blocks, F, X0)
    residual = max(g["rel"] for g in gaps if g["rel"] is not None)
    return Strategy(
        solver="neighbour_nash",
        local=False,
        K=K,
        P=P,
        residual=residual,
        iterations=sweeps,
        eigenvalues=closed_loop_eigenvalues(game, K, local=False, compute=eigenvalues),
        wall_s=time.perf_counter() - t0,
        info={
            "best_response_steps": steps,
            "contraction": monitor.contraction,
            "criterion": CRITERIA[covariance],
            "blocks": blocks,
            "class_gaps": gaps,  # what each agent gains within this class (0 at the solution)
        },
    )
