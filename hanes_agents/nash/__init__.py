"""Nash strategies of the HANES games.

Graphical game (local errors, :class:`GraphicalGame`):
    ``decoupled``  each agent's local CARE, neighbours ignored (Xi_i = 0)
    ``coupled``    the distributed coupled fixed point (closure e_j ~ e_i), Jacobi iteration
    ``exact``      full-information feedback Nash equilibrium of the stacked game (reference)
    ``fixed``      the paper's hand-set gains and their values
    ``cooperative`` the LQR gain with a coupling gain c (Zhang, Lewis & Das 2011): network-stable
    ``local_nash`` the Nash equilibrium among local-error strategies (best-response sweeps)
    ``neighbour_nash`` ... among strategies on own and in-neighbours' errors (a reference)
Zero-sum team game (:class:`TeamGame`):
    ``saddle``     the game Riccati equation with indefinite R

Every solver returns a :class:`Strategy`; :func:`nash_gaps` / :func:`side_gaps` measure how
far a profile is from a Nash equilibrium / saddle point, :mod:`.report` compares solvers.

Pure maths, no bus.  May import: :mod:`hanes_agents.linear`, :mod:`hanes_agents.scenario`.
"""

from hanes_agents.nash.cooperative import coupling_gain_bound, solve_cooperative
from hanes_agents.nash.coupled import (
    Coupling,
    NotConverged,
    coupled_residuals,
    coupled_sweep,
    coupled_update,
    solve_coupled,
)
from hanes_agents.nash.decoupled import decoupled_riccati, local_gains, solve_decoupled
from hanes_agents.nash.exact import nash_residuals, solve_exact
from hanes_agents.nash.fixed import solve_fixed
from hanes_agents.nash.game import (
    GraphicalGame,
    TeamGame,
    closed_loop,
    game_of,
    graphical_game,
    initial_error,
    lift,
    team_game,
)
from hanes_agents.nash.gap import nash_gaps, profile_costs, side_gaps
from hanes_agents.nash.held_loop import held_loop_matrix, held_loop_radius, longest_stable_period
from hanes_agents.nash.iteration import Monitor
from hanes_agents.nash.local_nash import local_costs, local_gaps, pattern_gaps, solve_local_nash
from hanes_agents.nash.neighbour_nash import neighbour_blocks, solve_neighbour_nash
from hanes_agents.nash.report import GAP_MAX_DIM, compare, format_table
from hanes_agents.nash.riccati import (
    DEFAULT_TOL,
    NoStabilisingSolution,
    SolverError,
    care,
    care_batch,
    lyap,
    lyap_batch,
)
from hanes_agents.nash.saddle import solve_saddle
from hanes_agents.nash.solvers import SOLVERS_BY_GAME, solve
from hanes_agents.nash.stability import (
    STABILITY_TOL,
    NetworkStability,
    network_problem,
    network_stability,
    scenario_network,
)
from hanes_agents.nash.strategy import Strategy
from hanes_agents.nash.triggered_loop import StaticCertificate, TriggeredLoop, scenario_certificate, static_certificate
from hanes_agents.nash.verdict import VERDICTS, Verdict, critic_verdict, network_verdict, scenario_verdict

__all__ = [
    "DEFAULT_TOL",
    "GAP_MAX_DIM",
    "SOLVERS_BY_GAME",
    "STABILITY_TOL",
    "VERDICTS",
    "Coupling",
    "GraphicalGame",
    "Monitor",
    "NetworkStability",
    "NoStabilisingSolution",
    "NotConverged",
    "SolverError",
    "StaticCertificate",
    "Strategy",
    "TeamGame",
    "TriggeredLoop",
    "Verdict",
    "care",
    "care_batch",
    "closed_loop",
    "compare",
    "coupled_residuals",
    "coupled_sweep",
    "coupled_update",
    "coupling_gain_bound",
    "critic_verdict",
    "decoupled_riccati",
    "format_table",
    "game_of",
    "graphical_game",
    "held_loop_matrix",
    "held_loop_radius",
    "initial_error",
    "lift",
    "local_costs",
    "local_gains",
    "local_gaps",
    "longest_stable_period",
    "lyap",
    "lyap_batch",
    "nash_gaps",
    "nash_residuals",
    "neighbour_blocks",
    "network_problem",
    "network_stability",
    "network_verdict",
    "pattern_gaps",
    "profile_costs",
    "scenario_certificate",
    "scenario_network",
    "scenario_verdict",
    "side_gaps",
    "solve",
    "solve_cooperative",
    "solve_coupled",
    "solve_decoupled",
    "solve_exact",
    "solve_fixed",
    "solve_local_nash",
    "solve_neighbour_nash",
    "solve_saddle",
    "static_certificate",
    "team_game",
]
