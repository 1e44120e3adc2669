"""Verified continuous-time Riccati and Lyapunov solvers (pure numpy/scipy, no bus).

Everything here solves one of

    CARE:  A^T P + P A + Q - P B R^{-1} B^T P = 0,   K = R^{-1} B^T P,  A - B K Hurwitz
    Lyap:  A^T X + X A + Q = 0

and *checks* the answer before returning it, because ``scipy.linalg.solve_continuous_are``
can return a finite but wrong or non-stabilising matrix on hard problems.  A solution is
accepted when

* the relative residual ``||res||_F / max(1, ||Q||_F) <= tol``  (default 1e-9),
* it is symmetric (then exactly symmetrised),
* it is positive semidefinite, when ``require_psd`` (the LQR case; game Riccati
  equations with an indefinite R need not have a PSD solution),
* the closed loop ``A - B K`` is Hurwitz (the *stabilising* solution),

and otherwise :class:`NoStabilisingSolution` is raised with a message naming the
equation (``label``) and the reason.

``R`` may be indefinite (any symmetric nonsingular matrix): then the CARE is the game
Riccati equation of a zero-sum LQ game and every method here still computes its
stabilising solution (the stable invariant subspace of the Hamiltonian), if it exists.

Methods
-------
:func:`care`             scipy's generalised-Schur solver, Newton-refined if needed.
:func:`care_hamiltonian` ordered real Schur form of the Hamiltonian (independent check).
:func:`care_newton`      Newton-Kleinman iteration from a stabilising gain (independent check).
:func:`care_batch`       many small CAREs at once (leading axis), vectorised in numpy.
:func:`lyap`, :func:`lyap_batch`  the Lyapunov equation, single and batched.

Files: ``checks`` (tolerances, errors, input and Hurwitz tests), ``care`` (one CARE),
``batch`` (many small CAREs), ``lyapunov``.  May import: :mod:`hanes_agents.linear`.
"""

from hanes_agents.nash.riccati.batch import RiccatiBatch, care_batch
from hanes_agents.nash.riccati.care import (
    care,
    care_hamiltonian,
    care_newton,
    care_residual,
    stabilising_gain,
)
from hanes_agents.nash.riccati.checks import (
    BATCH_MAX_N,
    DEFAULT_TOL,
    HURWITZ_MARGIN,
    NoStabilisingSolution,
    RiccatiSolution,
    SolverError,
)
from hanes_agents.nash.riccati.lyapunov import lyap, lyap_batch

__all__ = [
    "BATCH_MAX_N",
    "DEFAULT_TOL",
    "HURWITZ_MARGIN",
    "NoStabilisingSolution",
    "RiccatiBatch",
    "RiccatiSolution",
    "SolverError",
    "care",
    "care_batch",
    "care_hamiltonian",
    "care_newton",
    "care_residual",
    "lyap",
    "lyap_batch",
    "stabilising_gain",
]
