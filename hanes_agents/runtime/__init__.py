"""Agents as processes on Zenoh: the launcher (``hanes run``), the agent host and its loops,
message fates and lost neighbours, rejoin after a restart, the router, process groups.

May import: everything up to :mod:`hanes_agents.results`, and :mod:`hanes_bus`.
"""

from hanes_agents.runtime.children import RunFailed
from hanes_agents.runtime.host import Host, Options
from hanes_agents.runtime.launcher import EXIT_RUN_FAILED, Launcher, RunOptions
from hanes_agents.runtime.messages import RunSchema
from hanes_agents.runtime.network import PeerLost
from hanes_agents.runtime.procgroup import child_env, kill_group, signal_group, tie_to_parent
from hanes_agents.runtime.router import run_router
from hanes_agents.runtime.telemetry import RecordLayout

__all__ = [
    "EXIT_RUN_FAILED",
    "Host",
    "Launcher",
    "Options",
    "PeerLost",
    "RecordLayout",
    "RunFailed",
    "RunOptions",
    "RunSchema",
    "child_env",
    "kill_group",
    "run_router",
    "signal_group",
    "tie_to_parent",
]
