"""``hanes sweep``: campaigns of runs over a grid of overrides and seeds, resumable.

``command`` (the CLI), ``grid`` (parameters, run names, validation), ``runs`` (engines and
progress), ``resume`` (manifest, what is done), ``results`` (CSV, table, plot).
May import: everything below it (``scenario``, ``runtime``'s process groups).
"""

from hanes_agents.sweep.command import add_parser, cmd_sweep

__all__ = ["add_parser", "cmd_sweep"]
