"""Emergency mode: the local gain for a shrunken neighbourhood and the lost leader's estimate.

Pure functions; :class:`hanes_agents.agent.Group` decides when an agent switches mode
(the network layer of triggering, docs/formulation.md §7) and applies these.

When agent i loses followers among its in-neighbours it drops them: its local error
becomes ``e_i = s_i' x_i - sum_{j kept} a_ij x_j - g_i x_0`` with ``s_i' = sum_{j kept}
a_ij + g_i``, and its gain is the decoupled local Nash gain for ``s_i'`` (the coupled
correction needs the lost neighbours' value matrices, so it is not recomputed):

    A^T P + P A + Q_i - s_i'^2 P B R_i^{-1} B^T P = 0,   K_i' = s_i' R_i^{-1} B^T P.

A lost *leader* is not dropped (it carries the reference): its last value is held or
extrapolated linearly from its last two messages.  An agent that would be left with
nothing (``s_i' = 0``) holds every lost neighbour's last value instead.
"""

from __future__ import annotations

import numpy as np

from hanes_agents.nash import care_batch

MODE_NORMAL = 0
MODE_EMERGENCY = 1
MODE_NAMES = ("normal", "emergency")


def emergency_gain(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, s: float
) -> tuple[np.ndarray, np.ndarray]:
    """(K, P) of the decoupled local Nash strategy with ``s_i' = s`` (> 0); P verified by care_batch."""
    if s <= 0:
        raise ValueError(f"s must be > 0, got {s!r}")
    sol = care_batch(A[None], B, Q[None], (R / s**2)[None], labels=["emergency"])
    P = sol.P[0]
    return s * np.linalg.solve(R, B.T @ P), P


def extrapolate(k: int, last_step: int, last: np.ndarray, prev_step: int, prev: np.ndarray, policy: str) -> np.ndarray:
    """The lost leader's value at step k: ``hold`` = last, ``extrapolate`` = the line through
    the last two messages (hold when there is only one)."""
    if policy == "hold" or prev_step < 0 or last_step <= prev_step:
        return last.copy()
    return last + (last - prev) * ((k - last_step) / (last_step - prev_step))


def reconfigured(
    base_w: np.ndarray, base_s: float, g: float, lost: np.ndarray, leader: np.ndarray, leader_policy: str
) -> tuple[np.ndarray, float, str]:
    """Agent i's in-neighbour weights and s_i' when the slots ``lost`` are lost (``leader``: the
    slots that hold a leader; ``base_w``, ``base_s``, ``g``: its weights, s_i and pinning with
    nobody lost), and the policy's name: lost followers dropped, a lost leader held or
    extrapolated (``leader_policy``), every lost neighbour held when nothing would be left."""
    follower = lost & ~leader
    w = np.where(follower, 0.0, base_w)
    s_new = float(w.sum() + g)
    parts = []
    if follower.any():
        parts.append("drop")
    if s_new <= 1e-12:  # nothing would be left: hold every lost neighbour instead
        w, s_new, parts = base_w.copy(), float(base_s), ["hold"]
    if (lost & leader).any():
        parts.append(f"{leader_policy} leader")
    return w, s_new, "+".join(parts) or "normal"
