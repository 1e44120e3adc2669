"""What a run produced: metrics, ``metrics.json`` and ``trajectory.npz``, and figures.

``plots`` (matplotlib) is imported on demand: ``from hanes_agents.results import plots``.
May import: everything up to :mod:`hanes_agents.simulate`.
"""

from hanes_agents.results import metrics
from hanes_agents.results.experiment import (
    build_metrics,
    clear_outputs,
    critic_network_value,
    critic_reference,
    jsonable,
    nash_summary,
    partial_metrics,
    run_reference,
    solve_timed,
    stability_summary,
    write_json,
    write_trajectory_npz,
)
from hanes_agents.results.style import GUIDE, REFERENCE, agent_colour, agent_colours, agent_label, mpl_colour

__all__ = [
    "GUIDE",
    "REFERENCE",
    "agent_colour",
    "agent_colours",
    "agent_label",
    "build_metrics",
    "clear_outputs",
    "critic_network_value",
    "critic_reference",
    "jsonable",
    "metrics",
    "mpl_colour",
    "nash_summary",
    "partial_metrics",
    "run_reference",
    "solve_timed",
    "stability_summary",
    "write_json",
    "write_trajectory_npz",
]
