"""An agent process (``hanes host``): its parts, each owning its state (see :mod:`.process`)."""

from hanes_agents.runtime.host.errors import Halted, NonFinite, PeerLost
from hanes_agents.runtime.host.options import LEAD_WINDOW, Options
from hanes_agents.runtime.host.process import Host

__all__ = ["LEAD_WINDOW", "Halted", "Host", "NonFinite", "Options", "PeerLost"]
