"""Which solvers apply to which game, and :func:`solve`, the one entry point that picks one."""

from __future__ import annotations

from hanes_agents.nash.cooperative import solve_cooperative
from hanes_agents.nash.coupled import solve_coupled
from hanes_agents.nash.decoupled import solve_decoupled
from hanes_agents.nash.exact import solve_exact
from hanes_agents.nash.fixed import solve_fixed
from hanes_agents.nash.game import graphical_game, team_game
from hanes_agents.nash.local_nash import solve_local_nash
from hanes_agents.nash.neighbour_nash import solve_neighbour_nash
from hanes_agents.nash.saddle import solve_saddle
from hanes_agents.nash.strategy import Strategy
from hanes_agents.scenario import Scenario

SOLVERS_BY_GAME = {
    "graphical": ("decoupled", "coupled", "exact", "fixed", "cooperative", "local_nash", "neighbour_nash"),
    "zero_sum": ("saddle",),
}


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
        raise ValueError(
            f"{scenario.name}: solver {solver!r} does not apply to a {g.type} game (use one of {', '.join(allowed)})"
        )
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
    if solver == "local_nash":
        return solve_local_nash(game, eigenvalues=eigenvalues, covariance=g.covariance)
    if solver == "neighbour_nash":
        return solve_neighbour_nash(game, eigenvalues=eigenvalues, covariance=g.covariance)
    if solver == "cooperative":
        return solve_cooperative(game, c=g.cooperative.c, eigenvalues=eigenvalues)
    return solve_fixed(
        game, consensus_gain=g.fixed.consensus_gain, tracking_gain=g.fixed.tracking_gain, eigenvalues=eigenvalues
    )
