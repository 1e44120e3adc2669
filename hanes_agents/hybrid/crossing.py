"""Where inside a step the flow reaches a threshold (``hybrid.timing = "crossing"``).

Within a step the control is held, so the flow is the exact ZOH solution

    x(tau) = e^{A tau} x_k + (int_0^tau e^{A s} ds) B u_k,   0 <= tau <= dt,

and the jump of a threshold set ``x[c] = mu`` happens at the root of ``x(tau)[c] - mu``,
found by a safeguarded Newton method on that exact solution in a bracket [0, dt] where the
sign changes (a flow that touches mu without crossing it within one step is not seen).
"""

from __future__ import annotations

import math

import numpy as np

from hanes_agents.linear import zoh

__all__ = ["crossing_time", "flow_for"]

XTOL = 1e-15  # s: the crossing time to rounding at the scales of dt
MAX_ITER = 200  # bisections alone would need about 50 at dt = 1


def flow_for(A: np.ndarray, B: np.ndarray, x: np.ndarray, u: np.ndarray, tau: float) -> np.ndarray:
    """``x(tau)`` of ``x' = A x + B u`` with u held, from x."""
    Phi, Gam = zoh(A, B, tau)
    return Phi @ x + Gam @ u


def crossing_time(
    A: np.ndarray, B: np.ndarray, x: np.ndarray, u: np.ndarray, c: int, mu: float, dt: float, x_end: np.ndarray
) -> float | None:
    """The time in (0, dt] at which ``x(tau)[c]`` reaches ``mu``, or None when the step does not
    cross it (``x_end`` = x(dt), which the caller has already computed, or it is not finite).

    Newton's method on the exact flow, whose slope is known (``x' = A x + B u``), kept inside a
    shrinking bracket (a step that would leave it bisects instead): quadratic near the root,
    never lost, and with no import of scipy.optimize (0.4 s, which a real-time tick cannot spare)."""
    f0, f1 = float(x[c]) - mu, float(x_end[c]) - mu
    if not (math.isfinite(f0) and math.isfinite(f1)):
        return None  # a diverging step: the caller stops the run at it
    if f0 == 0.0 or ((f0 > 0) == (f1 > 0) and f1 != 0.0):
        return None  # starts on the threshold (it was handled there) or does not cross it
    if f1 == 0.0:
        return dt
    lo, hi, f_lo = 0.0, dt, f0
    tau = dt * f0 / (f0 - f1)  # the secant through the step's ends
    for _ in range(MAX_ITER):
        xt = flow_for(A, B, x, u, tau)
        f = float(xt[c]) - mu
        if f == 0.0:
            return tau
        if (f > 0) == (f_lo > 0):
            lo, f_lo = tau, f
        else:
            hi = tau
        slope = float((A @ xt + B @ u)[c])
        newton = tau - f / slope if slope != 0.0 else float("nan")
        nxt = newton if lo < newton < hi else 0.5 * (lo + hi)
        if abs(nxt - tau) <= XTOL or hi - lo <= XTOL:
            return nxt
        tau = nxt
    return tau
