"""Agents as processes on Zenoh: an agent process (``host/``, one module per part), the
launcher of ``hanes run`` (``launcher/``, likewise), an agent's result and the run's metrics,
the message schema and the binary step message, telemetry records, the spools that keep
rows beyond the bus (``spool/``), the router, process groups, the processes started ahead
(a fork server and a warm recorder).

May import: everything up to :mod:`hanes_agents.results`, and :mod:`hanes_bus`.
"""

from collections.abc import Mapping
from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hanes_agents.runtime.host import LEAD_WINDOW, Host, Options, PeerLost, RouterUnreachable
    from hanes_agents.runtime.launcher import EXIT_RUN_FAILED, Launcher, RunFailed, RunOptions
    from hanes_agents.runtime.messages import RunSchema
    from hanes_agents.runtime.prestart import Prestarted
    from hanes_agents.runtime.procgroup import child_env, kill_group, signal_group, tie_to_parent
    from hanes_agents.runtime.router import run_router
    from hanes_agents.runtime.spool.collect import CollectError, collect
    from hanes_agents.runtime.telemetry import RecordLayout

# Imported when first asked for: an agent process needs the host, not the launcher, and
# `hanes --help` needs neither (each costs a good part of a second to import).
_WHERE = {
    "RunFailed": "launcher",
    "Host": "host",
    "Options": "host.options",
    "LEAD_WINDOW": "host.options",
    "EXIT_RUN_FAILED": "launcher",
    "Launcher": "launcher",
    "RunOptions": "launcher",
    "RunSchema": "messages",
    "PeerLost": "host.errors",
    "RouterUnreachable": "host.errors",
    "Prestarted": "prestart",
    "child_env": "procgroup",
    "kill_group": "procgroup",
    "signal_group": "procgroup",
    "tie_to_parent": "procgroup",
    "run_router": "router",
    "RecordLayout": "telemetry",
    "collect": "spool.collect",
    "CollectError": "spool.collect",
}


def lazy_export(package: str, where: Mapping[str, str], name: str) -> Any:
    """``package``'s ``name``, imported from its module ``where[name]`` when first asked for (a
    package's ``__getattr__``, PEP 562: this one's and the host's)."""
    if name not in where:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    return getattr(import_module(f"{package}.{where[name]}"), name)


def __getattr__(name: str) -> Any:
    return lazy_export(__name__, _WHERE, name)


__all__ = [
    "EXIT_RUN_FAILED",
    "LEAD_WINDOW",
    "CollectError",
    "Host",
    "Launcher",
    "Options",
    "PeerLost",
    "Prestarted",
    "RecordLayout",
    "RouterUnreachable",
    "RunFailed",
    "RunOptions",
    "RunSchema",
    "child_env",
    "collect",
    "kill_group",
    "run_router",
    "signal_group",
    "tie_to_parent",
]
