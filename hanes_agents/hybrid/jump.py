"""Set-valued jump map and the game-theoretic jump decision (paper eq. 17).

Jump map: G_i(x_i) = { x_i with component c replaced by g : g in [sigma, sigma_bar] }.
The realised g is a seeded draw, uniform on the interval, keyed by (seed, agent, step),
so the simulator and the agent processes draw the same value.

Decision.  Let delta = g - x_i[c].  The agent's error after the jump is
e^+ = e + s delta u_c (s = d_i + g_i in the graphical game, 1 in the zero-sum game,
u_c the unit vector of the jumped coordinate), so the jump cost plus the post-jump value

    J(g) = w |e^+|^2 + V(e^+) = alpha delta^2 + beta delta + gamma

is a quadratic in g (see :func:`jump_quadratic` for how each solver's value enters).  It is compared with the value of flowing on, V(e):

- a minimiser jumps when J <= V(e), a maximiser (evader) when J >= V(e): the jump set is
  closed, so at a tie (jumping neither gains nor loses) the agent jumps;
- ``worst``: J is the worst case over G (max for a minimiser, min for a maximiser);
- ``mean``:  J is the mean over the uniform draw;
- ``always``: jump whenever the state is in the jump set;
- ``choose``: eq. (17) as written — jump whenever in the jump set, and land not at a draw but
  at ``g* = arg inf_g J(g)`` over the interval (a maximiser: arg sup), :func:`choose_landing`.
"""

from __future__ import annotations

import numpy as np

from hanes_bus.seeded import uniform

STREAM_JUMP = 3


def draw(seed: int, agent: np.ndarray | int, step: int, lo: float, hi: float) -> np.ndarray | float:
    """Post-jump value of the jumped coordinate, uniform on [lo, hi]."""
    return lo + (hi - lo) * uniform(seed, STREAM_JUMP, agent, step)


def jump_quadratic(s, w, e_c, e_sq, vPv, vPe, V):
    """Coefficients (alpha, beta, gamma) of J(delta) = alpha delta^2 + beta delta + gamma.

    The jump cost is w |e_i + s delta u_c|^2 (e_c = e_i[c], e_sq = |e_i|^2).  The value is
    V(z + delta v) for the agent's value V(z) = z^T P z, where v is how the jump moves z:
    v = s u_c for a local value on e_i, the agent's column of M kron u_c for the exact
    solver's stacked errors, u_(i,c) for the zero-sum state.  vPv = v^T P v, vPe = v^T P z,
    V = z^T P z.  All arguments (N,).
    """
    alpha = w * s * s + vPv
    beta = 2.0 * (w * s * e_c + vPe)
    gamma = w * e_sq + V
    return alpha, beta, gamma


def jump_value(alpha, beta, gamma, v, lo, hi, sign, decision: str) -> np.ndarray:
    """J over the post-jump interval: worst case (per ``sign``) or mean. ``v`` = current x[c]."""

    def q(d):
        return (alpha * d + beta) * d + gamma

    d_lo, d_hi = lo - v, hi - v
    if decision == "mean":
        mean = 0.5 * (d_lo + d_hi)
        second = mean * mean + (hi - lo) ** 2 / 12.0
        return alpha * second + beta * mean + gamma
    cands = [q(d_lo), q(d_hi)]
    with np.errstate(divide="ignore", invalid="ignore"):
        d_v = np.where(alpha != 0, -beta / (2.0 * alpha), d_lo)
    inside = (d_v > d_lo) & (d_v < d_hi)
    cands.append(np.where(inside, q(d_v), q(d_lo)))
    C = np.stack(cands)
    return np.where(np.asarray(sign) > 0, C.max(axis=0), C.min(axis=0))


def choose_landing(alpha, beta, gamma, v, lo, hi, sign) -> np.ndarray:
    """``g*`` in [lo, hi] minimising J (a minimiser, sign > 0) or maximising it (sign < 0);
    ``v`` = current x[c], J(delta) = alpha delta^2 + beta delta + gamma with delta = g - v."""

    def q(g):
        d = g - v
        return (alpha * d + beta) * d + gamma

    lo_, hi_ = np.full(np.shape(v), float(lo)), np.full(np.shape(v), float(hi))
    with np.errstate(divide="ignore", invalid="ignore"):
        g_v = np.where(alpha != 0, v - beta / (2.0 * alpha), lo_)
    cands = np.stack([lo_, hi_, np.clip(g_v, lo, hi)])  # the ends exactly, and the vertex if inside
    vals = q(cands)
    best = np.where(np.asarray(sign) > 0, np.argmin(vals, axis=0), np.argmax(vals, axis=0))
    return np.take_along_axis(cands, best[None], axis=0)[0]


def decide(J_jump: np.ndarray, V_flow: np.ndarray, sign: np.ndarray, decision: str) -> np.ndarray:
    """True where jumping beats flowing for the agent (minimiser: lower, maximiser: higher)."""
    if decision in ("always", "choose"):
        return np.ones(np.shape(V_flow), dtype=bool)
    return np.where(np.asarray(sign) > 0, J_jump <= V_flow, J_jump >= V_flow)  # closed: a tie jumps
