"""An agent process (``hanes host``): its parts, each owning its state (see :mod:`.process`)."""

from hanes_agents.runtime.host.errors import Halted, NonFinite, PeerLost
from hanes_agents.runtime.host.options import Options
from hanes_agents.runtime.host.process import Host

__all__ = ["Halted", "Host", "NonFinite", "Options", "PeerLost"]
