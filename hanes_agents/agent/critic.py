"""Online value-function estimation: each agent learns P_hat_i of V_i(e) = e^T P_hat_i e.

This is the 'adaptive' part of HANES (Step 1, critic update).  The critic is linear in
the quadratic basis phi(e) = [w_ab e_a e_b]_{a <= b} (w_aa = 1, w_ab = 2), so that
V = theta^T phi(e) with theta = vech(P_hat).  Along the agent's own trajectory the
discounted Bellman (HJB) equation of the policy in force,

    c(t) + dV/dt - rho V = 0,    c = e^T Q e + u^T R u,    rho = -ln(beta),

is sampled once per step with a finite difference, giving the residual

    r_k = c_k + theta^T sigma_k,    sigma_k = (phi(e_{k+1}) - phi(e_k)) / dt - rho phi(e_k),

and P_hat follows normalised gradient descent on r^2 / 2 (as in online graphical-game
learning, Vamvoudakis & Lewis), taken in P's Frobenius geometry, the same in which it is
projected below: with S_k the symmetric matrix of <P, S_k>_F = theta^T sigma_k (in vech
coordinates sigma_k with its off-diagonal entries halved, D^-1 sigma_k),

    P_hat <- P_hat - Gamma_i dt S_k r_k / (1 + |S_k|_F^2)^2.

(For scalar agents this is the vech step itself.)

Used as the gain source (``game.gain_source = "critic"``), the actor is
u_i = -s_i R_i^{-1} B^T P_hat_i e_i: critic and actor improve together, a continuous
form of policy iteration whose fixed point is the discounted Riccati solution
(A - rho/2 I)^T P + P (A - rho/2 I) + Q - s^2 P B R^{-1} B^T P = 0.  Samples across a
discontinuity of the agent's error are skipped (the Bellman equation of the flow does not
hold there): its own jump or disturbance, a neighbour's jump, a neighbour's value refreshed
after a hold, its own mode switch (the caller's ``active`` mask, :meth:`~hanes_agents.agent.Group.control`).

After every step P_hat is projected onto {P : P >= epsilon I} (the nearest such matrix in
the Frobenius norm: its eigenvalues clipped at epsilon, :func:`project`).  A value function
of a positive definite cost is positive definite; without the projection a kick in the
samples (a neighbour's jump) can drive P_hat indefinite, and the actor's gain with it
(measured: P_hat_1 reached -2.05 on the leader-follower scenario at rates = 20).
"""

from __future__ import annotations

import numpy as np


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n)


def _weights(n: int) -> np.ndarray:
    """w_ab of the basis: 1 on the diagonal, 2 off it (each off-diagonal entry counts twice in e'Pe)."""
    a, b = _pairs(n)
    return np.where(a == b, 1.0, 2.0)


def basis(e: np.ndarray) -> np.ndarray:
    """phi(e) for a batch of errors e: (N, n) -> (N, n(n+1)/2)."""
    a, b = _pairs(e.shape[1])
    return _weights(e.shape[1]) * e[:, a] * e[:, b]


def theta_from_P(P: np.ndarray) -> np.ndarray:
    """(N, n, n) symmetric -> (N, n(n+1)/2)."""
    a, b = _pairs(P.shape[-1])
    return P[:, a, b].copy()


def P_from_theta(theta: np.ndarray, n: int) -> np.ndarray:
    """(N, n(n+1)/2) -> (N, n, n) symmetric."""
    a, b = _pairs(n)
    P = np.zeros((theta.shape[0], n, n))
    P[:, a, b] = theta
    P[:, b, a] = theta
    return P


def project(theta: np.ndarray, n: int, epsilon: float) -> np.ndarray:
    """theta of the nearest (Frobenius) P >= epsilon I to each agent's P(theta): eigenvalues clipped."""
    P = P_from_theta(theta, n)
    lam, V = np.linalg.eigh(P)
    if lam.min() >= epsilon:
        return theta
    clipped = np.einsum("iab,ib,icb->iac", V, np.maximum(lam, epsilon), V)
    low = lam.min(axis=1) < epsilon  # agents already inside keep their theta bit for bit
    return np.where(low[:, None], theta_from_P(0.5 * (clipped + clipped.swapaxes(1, 2))), theta)


def update(
    theta: np.ndarray,
    e_k: np.ndarray,
    e_next: np.ndarray,
    cost: np.ndarray,
    dt: float,
    rates: np.ndarray,
    rho: float,
    active: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One critic step for all agents; returns (theta_next, residual r_k).

    ``active`` (N,) bool masks agents whose sample is valid (no jump inside the step).
    """
    phi_k = basis(e_k)
    sigma = (basis(e_next) - phi_k) / dt - rho * phi_k
    r = cost + np.sum(theta * sigma, axis=1)
    # the gradient of r in P's Frobenius geometry (the projection's): vech of the symmetric
    # matrix S with <P, S>_F = theta' sigma, i.e. sigma with its off-diagonal entries halved
    grad = sigma / _weights(e_k.shape[1])
    norm = (1.0 + np.sum(sigma * grad, axis=1)) ** 2  # 1 + |S|_F^2
    step = (rates * dt * r / norm)[:, None] * grad
    return np.where(active[:, None], theta - step, theta), r
