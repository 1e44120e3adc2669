"""Run metrics computed from trajectory arrays (pure; shared by simulate, run and report)."""

from __future__ import annotations

from typing import Any

import numpy as np


def convergence_time(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """Earliest time after which every agent's error norm stays below ``tol``.

    ``err``: (K, N) error norms.  None if the last sample is not below ``tol``.
    """
    # a step where some error is unknown (NaN: an agent was down) does not count as converged
    worst = (
        np.where(np.isnan(err).any(axis=1), np.inf, np.max(np.nan_to_num(err), axis=1))
        if err.size
        else np.zeros(len(t))
    )
    above = np.flatnonzero(worst >= tol)
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    return None if last == len(t) - 1 else float(t[last + 1])


def team_cost(e: np.ndarray, Q_team: np.ndarray | None) -> np.ndarray:
    """Instantaneous team cost e^T Q_team e over the stacked errors: (K,)."""
    z = e.reshape(e.shape[0], -1)
    if Q_team is None:
        return np.sum(z * z, axis=1)
    return np.einsum("ka,ab,kb->k", z, Q_team, z)


def summarise(t: np.ndarray, e_true: np.ndarray, tol: float) -> dict[str, Any]:
    """Convergence figures from the true local errors: t_conv, e_final, per-agent finals."""
    norms = np.linalg.norm(e_true, axis=2)
    alive = ~np.isnan(norms[-1])  # agents with an error at the end (not crashed)
    norms_a = norms[:, alive]
    out = {
        "t_conv": convergence_time(t, norms_a, tol),
        "e_final": float(np.linalg.norm(e_true[-1][alive])),
        "e_final_per_agent": [float(v) if a else None for v, a in zip(norms[-1], alive, strict=True)],
        "e_max_final": float(norms_a[-1].max()) if norms_a.size else 0.0,
        "tolerance": tol,
    }
    return out
