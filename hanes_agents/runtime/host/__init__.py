"""An agent process (``hanes host``): its parts, each owning its state (see :mod:`.process`)."""

from typing import TYPE_CHECKING, Any

from hanes_agents.runtime import lazy_export

if TYPE_CHECKING:
    from hanes_agents.runtime.host.errors import Halted, NonFinite, PeerLost, RouterUnreachable
    from hanes_agents.runtime.host.options import LEAD_WINDOW, Options
    from hanes_agents.runtime.host.process import Host

# Imported when first asked for: the command line's defaults (options) must not pull in the
# host's whole stack (numpy, scipy, the agent, Zenoh: over half a second) for `hanes --help`,
# nor for the launcher, which starts its helpers only once its command line is read.
_WHERE = {
    "Halted": "errors",
    "NonFinite": "errors",
    "PeerLost": "errors",
    "RouterUnreachable": "errors",
    "LEAD_WINDOW": "options",
    "Options": "options",
    "Host": "process",
}


def __getattr__(name: str) -> Any:
    return lazy_export(__name__, _WHERE, name)


__all__ = ["LEAD_WINDOW", "Halted", "Host", "NonFinite", "Options", "PeerLost", "RouterUnreachable"]
