"""``hanes sweep``: campaigns of runs over a grid of overrides and seeds, resumable.

``command`` (what ``hanes sweep`` does; its options are parsed in :mod:`hanes_agents.cli`), ``grid`` (parameters, run names, validation), ``runs`` (engines and
progress), ``resume`` (manifest, what is done), ``results`` (CSV, table, plot).
May import: everything below it (``scenario``, ``runtime``'s process groups).
"""

from hanes_agents.sweep.command import DESCRIPTION, EPILOG, cmd_sweep
from hanes_agents.sweep.grid import ALIASES

__all__ = ["ALIASES", "DESCRIPTION", "EPILOG", "cmd_sweep"]
