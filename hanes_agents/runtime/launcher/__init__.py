"""``hanes run``'s launcher: its parts, each owning its state (see :mod:`.run`)."""

from hanes_agents.runtime.launcher.options import EXIT_RUN_FAILED, RunFailed, RunOptions
from hanes_agents.runtime.launcher.run import Launcher

__all__ = ["EXIT_RUN_FAILED", "Launcher", "RunFailed", "RunOptions"]
