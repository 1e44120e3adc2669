"""Nash strategies of the HANES games.

Graphical game (local errors, :class:`GraphicalGame`):
    ``decoupled``  each agent's local CARE, neighbours ignored (Xi_i = 0)
    ``coupled``    the distributed coupled fixed point (closure e_j ~ e_i), Jacobi iteration
    ``exact``      full-information feedback Nash equilibrium of the stacked game (reference)
    ``fixed``      the paper's hand-set gains and their values
Zero-sum team game (:class:`TeamGame`):
    ``saddle``     the game Riccati equation with indefinite R

Every solver returns a :class:`Strategy`; :func:`nash_gaps` / :func:`side_gaps` measure how
far a profile is from a Nash equilibrium / saddle point, :mod:`.report` compares solvers.
"""

from __future__ import annotations

from ..riccati import NoStabilisingSolution, SolverError
from ..scenario.model import Scenario
from .coupled import NotConverged, coupled_residuals, coupled_update, solve_coupled
from .decoupled import solve_decoupled
from .exact import nash_residuals, solve_exact
from .fixed import solve_fixed
from .game import GraphicalGame, TeamGame, closed_loop, game_of, graphical_game, initial_error, lift, team_game
from .gap import nash_gaps, profile_costs, side_gaps
from .saddle import solve_saddle
from .strategy import Strategy

__all__ = [
    "Strategy",
    "GraphicalGame",
    "TeamGame",
    "graphical_game",
    "team_game",
    "game_of",
    "lift",
    "initial_error",
    "closed_loop",
    "solve",
    "solve_decoupled",
    "solve_coupled",
    "solve_exact",
    "solve_saddle",
    "solve_fixed",
    "coupled_update",
    "coupled_residuals",
    "nash_residuals",
    "nash_gaps",
    "side_gaps",
    "profile_costs",
    "NotConverged",
    "NoStabilisingSolution",
    "SolverError",
    "SOLVERS_BY_GAME",
]

SOLVERS_BY_GAME = {"graphical": ("decoupled", "coupled", "exact", "fixed"), "zero_sum": ("saddle",)}


def solve(scenario: Scenario, solver: str | None = None, *, eigenvalues: bool | None = None) -> Strategy:
    """Solve ``scenario``'s game with ``solver`` (default ``scenario.game.solver``).

    ``coupled`` uses ``scenario.game.coupled`` (relaxation, tol, max_iter), ``fixed`` uses
    ``scenario.game.fixed``.  ``Strategy.eigenvalues`` are the global closed-loop
    eigenvalues when N n <= 512 (``eigenvalues=True/False`` forces / skips them).
    """
    g = scenario.game
    solver = g.solver if solver is None else solver
    allowed = SOLVERS_BY_GAME.get(g.type)
    if allowed is None:
        raise ValueError(f"{scenario.name}: unknown game type {g.type!r}")
    if solver not in allowed:
        raise ValueError(f"{scenario.name}: solver {solver!r} does not apply to a {g.type} game (use one of {', '.join(allowed)})")
    if solver == "saddle":
        return solve_saddle(team_game(scenario), eigenvalues=eigenvalues)
    game = graphical_game(scenario)
    if solver == "decoupled":
        return solve_decoupled(game, eigenvalues=eigenvalues)
    if solver == "coupled":
        c = g.coupled
        return solve_coupled(game, relaxation=c.relaxation, tol=c.tol, max_iter=c.max_iter, eigenvalues=eigenvalues)
    if solver == "exact":
        return solve_exact(game, eigenvalues=eigenvalues)
    return solve_fixed(game, consensus_gain=g.fixed.consensus_gain, tracking_gain=g.fixed.tracking_gain, eigenvalues=eigenvalues)
