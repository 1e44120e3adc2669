"""Run metrics computed from trajectory arrays (pure; shared by simulate, run and report)."""

from __future__ import annotations

from typing import Any

import numpy as np


def convergence_time(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """Earliest time after which every agent's error norm stays below ``tol``.

    ``err``: (K, N) error norms.  None if the last sample is not below ``tol``.
    """
    above = np.flatnonzero(np.max(err, axis=1) >= tol)
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    return None if last == len(t) - 1 else float(t[last + 1])


def team_cost(t: np.ndarray, e: np.ndarray, Q_team: np.ndarray | None) -> np.ndarray:
    """Instantaneous team cost e^T Q_team e over the stacked errors: (K,)."""
    z = e.reshape(e.shape[0], -1)
    if Q_team is None:
        return np.sum(z * z, axis=1)
    return np.einsum("ka,ab,kb->k", z, Q_team, z)


def summarise(t: np.ndarray, e_true: np.ndarray, tol: float) -> dict[str, Any]:
    """Convergence figures from the true local errors: t_conv, e_final, per-agent finals."""
    norms = np.linalg.norm(e_true, axis=2)
    return {
        "t_conv": convergence_time(t, norms, tol),
        "e_final": float(np.linalg.norm(e_true[-1])),
        "e_final_per_agent": norms[-1].tolist(),
        "e_max_final": float(norms[-1].max()),
        "tolerance": tol,
    }
