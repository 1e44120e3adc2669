"""Progress of a fixed-point iteration: convergence, divergence and the contraction factor."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hanes_agents.nash.riccati import SolverError

# Divergence test: the median ratio of successive update norms over this many iterations is >= 1.
DIVERGENCE_WINDOW = 8
# The reported contraction factor is the median of this many most recent ratios.
CONTRACTION_WINDOW = 5


class NotConverged(SolverError):
    """An iterative solver stopped without converging (``iterations``, ``last_update``, ``history``)."""

    def __init__(self, message: str, *, iterations: int, last_update: float, history: Sequence[float] = ()):
        super().__init__(message)
        self.iterations = iterations
        self.last_update = last_update
        self.history = list(history)


class Monitor:
    """Watches the relative update norm of each iteration.

    ``record`` returns True once the update is at most ``tol`` and raises
    :class:`NotConverged` when it is not finite or keeps growing (``hint`` is appended
    to that message: what the user can try).
    """

    def __init__(self, label: str, tol: float, hint: str = ""):
        self.label, self.tol, self.hint = label, tol, hint
        self.history: list[float] = []
        self.ratios: list[float] = []

    def record(self, k: int, delta: float) -> bool:
        if self.history:
            self.ratios.append(delta / self.history[-1] if self.history[-1] > 0 else 0.0)
        self.history.append(delta)
        if not np.isfinite(delta):
            raise self._error(f"{self.label} diverged: update is not finite at iteration {k}", k)
        if delta <= self.tol:
            return True
        if len(self.ratios) >= DIVERGENCE_WINDOW:
            med = float(np.median(self.ratios[-DIVERGENCE_WINDOW:]))
            if med >= 1.0:
                raise self._error(
                    f"{self.label} diverges: update norms grow (median ratio {med:.3g} over the last "
                    f"{DIVERGENCE_WINDOW} iterations) after {k} iterations, last update {delta:.3g}; {self.hint}",
                    k,
                )
        return False

    @property
    def contraction(self) -> float:
        """Estimated contraction factor (median of the most recent update ratios)."""
        return float(np.median(self.ratios[-CONTRACTION_WINDOW:])) if self.ratios else 0.0

    def not_converged(self, max_iter: int) -> NotConverged:
        last = self.history[-1] if self.history else float("nan")
        return self._error(
            f"{self.label} did not converge in {max_iter} iterations: last update {last:.3g} > tol {self.tol:.3g} "
            f"(contraction factor ~ {self.contraction:.3g})",
            max_iter,
        )

    def _error(self, message: str, k: int) -> NotConverged:
        return NotConverged(message, iterations=k, last_update=self.history[-1], history=self.history)
