"""Event-triggered broadcasting with update-and-hold.

An agent broadcasts its state x_i only when its rule fires; neighbours hold the last
value received (x_hat_i).  The measurement error is eps_i = x_i - x_hat_i.

- periodic: every ``period`` steps;
- static:   |eps_i| > sigma |e_i| + floor                  (state-dependent threshold);
- dynamic:  fire when eta_i + theta (sigma |e_i|^2 - |eps_i|^2) < 0 and |eps_i| > floor, with the
            internal variable eta_i' = -lam eta_i + sigma |e_i|^2 - |eps_i|^2, eta_i(0) = eta0
            (Girard, IEEE TAC 2015), integrated with explicit Euler and kept >= 0.

The ``floor`` keeps inter-event times bounded away from zero near consensus.
"""

from __future__ import annotations

import numpy as np

from hanes_agents.scenario import Trigger


def fires(rule: Trigger, step: int, x: np.ndarray, x_hat: np.ndarray, e: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """(N,) booleans: which agents broadcast at ``step``."""
    N = x.shape[0]
    if rule.rule == "periodic":
        return np.full(N, step % rule.period == 0)
    eps = np.linalg.norm(x - x_hat, axis=1)
    en = np.linalg.norm(e, axis=1)
    if rule.rule == "static":
        return eps > rule.sigma * en + rule.floor
    return (eta + rule.theta * (rule.sigma * en**2 - eps**2) < 0) & (eps > rule.floor)


def advance_eta(
    rule: Trigger, eta: np.ndarray, x: np.ndarray, x_hat: np.ndarray, e: np.ndarray, dt: float
) -> np.ndarray:
    """One Euler step of the dynamic rule's internal variable (after this step's broadcasts)."""
    if rule.rule != "dynamic":
        return eta
    eps2 = np.sum((x - x_hat) ** 2, axis=1)
    en2 = np.sum(e**2, axis=1)
    return np.maximum(0.0, eta + dt * (-rule.lam * eta + rule.sigma * en2 - eps2))
