"""The network loop when agents hear each other only every h steps (update-and-hold).

Between broadcasts an agent uses its own true state and the values it holds for the
others.  In the coordinates ``xi = x - 1 kron x_0`` (the reference obeys ``x_0' = A x_0``)
every strategy the agents run is ``u = -L_own xi - L_held xi_hat``:

    graphical:  u = -K_g e,  e = (diag(s) kron I) xi - (W kron I) xi_hat
                (K_g: the local gains block-diagonal, or a global profile's (N m, N n):
                ``exact`` and ``neighbour_nash`` act on every agent's error, each one made
                from that agent's true state and what it holds of its neighbours)
    zero-sum:   u_i = -K_i z,  z = own block true, the others held.

With everybody broadcasting at once every h steps (``xi_hat`` = the state at the last
broadcast, or with ``trigger.predict = "model"`` that state moved on along the senders'
drift, ``Psi^l xi_hat`` l steps after it) one period is the linear map

    T_h = F^h + sum_{l < h} F^(h-1-l) G Psi^l,   F = Phi - Gam L_own,   G = -Gam L_held,

(``Phi = I kron e^{A dt}``, ``Gam = blkdiag(Gamma_i)``, ``Psi`` = the drift the prediction
uses, the identity without prediction: then ``T_h = F^h + (sum_{l < h} F^l) G``), so
periodic broadcasting every h steps is stable iff ``rho(T_h) < 1``; ``h = 1`` is the
sampled loop of :mod:`.stability`.  An event-triggered rule with a minimum inter-event time
of h steps runs exactly this loop when it fires at every chance, so ``rho(T_h) < 1`` is
necessary for the time-regularised rule to be stable whatever the triggering condition
does (not sufficient: an agent that stays silent longer holds older values).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import scipy.linalg as sla

from hanes_agents.nash.game import GraphicalGame, TeamGame, lift
from hanes_agents.nash.strategy import Strategy

__all__ = ["HELD_MAX_DIM", "held_gains", "held_loop_matrix", "held_loop_radius", "longest_stable_period"]

HELD_MAX_DIM = 64  # N n up to which the period scan is computed (one dense eig per period)


def held_gains(game: GraphicalGame | TeamGame, strategy: Strategy) -> tuple[np.ndarray, np.ndarray]:
    """``(L_own, L_held)`` (N m x N n) of the strategy in state coordinates."""
    if isinstance(game, TeamGame):
        N, d = game.N, game.d
        n = d // N
        K = np.asarray(strategy.K, dtype=float).reshape(N, game.m, d)
        own = np.zeros_like(K)
        for i in range(N):
            own[i, :, i * n : (i + 1) * n] = K[i, :, i * n : (i + 1) * n]
        return own.reshape(N * game.m, d), (K - own).reshape(N * game.m, d)
    N, n, m = game.N, game.n, game.m
    Kg = lift(game, strategy.K) if strategy.local else np.asarray(strategy.K, dtype=float).reshape(N, m, N * n)
    Kg = Kg.reshape(N * m, N * n)
    I_n = np.eye(n)
    return Kg @ np.kron(np.diag(game.s), I_n), -Kg @ np.kron(game.W, I_n)


def one_step(game: GraphicalGame | TeamGame, L_own: np.ndarray, L_held: np.ndarray, dt: float):
    """``(F, G, Psi)`` of one step: ``xi[k+1] = F xi[k] + G xi_hat``, and the drift ``Psi`` that
    a model prediction moves a held value along (each agent's own block of ``Phi``)."""
    Phi, Gam_i = game.zoh(dt)
    if isinstance(game, TeamGame):
        Gam = np.concatenate(list(Gam_i), axis=1)
        n = game.d // game.N
        Psi = sla.block_diag(*(Phi[i * n : (i + 1) * n, i * n : (i + 1) * n] for i in range(game.N)))
    else:
        Phi = np.kron(np.eye(game.N), Phi)
        Gam = sla.block_diag(*Gam_i)
        Psi = Phi
    return Phi - Gam @ L_own, -Gam @ L_held, Psi


def _periods(F: np.ndarray, G: np.ndarray, Psi: np.ndarray, predict: bool) -> Iterator[np.ndarray]:
    """``T_1, T_2, ...``: ``T_(h+1) = F T_h + G Psi^h`` from ``T_0 = I`` (``Psi^h = I`` without prediction)."""
    T, P = np.eye(F.shape[0]), np.eye(F.shape[0])
    while True:
        T = F @ T + (G @ P if predict else G)
        if predict:
            P = Psi @ P
        yield T


def held_loop_matrix(
    game: GraphicalGame | TeamGame, strategy: Strategy, dt: float, h: int, predict: bool = False
) -> np.ndarray:
    """``T_h``: one period of broadcasting every ``h`` steps, ``xi[(k+1) h] = T_h xi[k h]``;
    ``predict``: the held values move along the senders' drift between broadcasts."""
    F, G, Psi = one_step(game, *held_gains(game, strategy), dt)
    periods = _periods(F, G, Psi, predict)
    return next(itertools.islice(periods, h - 1, None))


def held_loop_radius(
    game: GraphicalGame | TeamGame, strategy: Strategy, dt: float, h: int, predict: bool = False
) -> float:
    """``rho(T_h)``: the spectral radius of one period of broadcasting every ``h`` steps."""
    return float(np.abs(np.linalg.eigvals(held_loop_matrix(game, strategy, dt, h, predict))).max())


def longest_stable_period(
    game: GraphicalGame | TeamGame, strategy: Strategy, dt: float, h_max: int, predict: bool = False
) -> tuple[int, float] | None:
    """The largest h <= ``h_max`` such that broadcasting every 1, ..., h steps is stable, and
    ``rho(T_{h+1})`` (nan when every period up to ``h_max`` is stable); None when not computed
    (more than :data:`HELD_MAX_DIM` states)."""
    L_own, L_held = held_gains(game, strategy)
    d = L_own.shape[1]
    if d > HELD_MAX_DIM:
        return None
    F, G, Psi = one_step(game, L_own, L_held, dt)
    periods = _periods(F, G, Psi, predict)
    for h, T in zip(range(1, h_max + 1), periods, strict=False):
        rho = float(np.abs(np.linalg.eigvals(T)).max())
        if not rho < 1.0:
            return h - 1, rho
    return h_max, float("nan")
