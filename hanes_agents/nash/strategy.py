"""The strategy profile every solver returns and the simulator / agents consume."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Strategy:
    """A linear strategy profile with its value matrices and diagnostics.

    ``local = True``  (graphical game, solvers decoupled / coupled / fixed):
        u_i = -K[i] @ e_i,  K: (N, m, n);  V_i(e_i) = e_i^T P[i] e_i,  P: (N, n, n).
    ``local = False`` (solvers exact / saddle):
        u_i = -K[i] @ z with z the stacked vector of all agents' errors (graphical) or
        states (zero-sum),  K: (N, m, N n);  V_i(z) = z^T P[i] z,  P: (N, N n, N n).
        For the zero-sum game all P[i] are the one shared saddle-point value.
    """

    solver: str
    local: bool
    K: np.ndarray
    P: np.ndarray
    residual: float  # worst relative residual of the equations solved
    iterations: int
    eigenvalues: np.ndarray  # closed-loop eigenvalues of the global error system, when computed (else empty)
    wall_s: float
    info: dict[str, Any] = field(default_factory=dict)  # solver-specific: contraction factor, history, ...
