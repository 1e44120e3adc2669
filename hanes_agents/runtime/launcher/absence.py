"""The launcher's view of missing agents, in the runtime's words (docs/runtime.md, "Absence").

An agent is **down** while its liveliness token is gone (it may come back: a pause, a
restart, the router away), and **gone** once the run no longer waits for its result (a
planned crash, or lost with ``--on-agent-loss continue``).  A fault under way is
**expected**: its agent's loss is planned, not a failure.
"""

from __future__ import annotations

from collections.abc import Container
from dataclasses import dataclass, field


@dataclass
class Absence:
    down: list[str] = field(default_factory=list)  # tokens gone, in the order seen (not yet settled)
    gone: set[str] = field(default_factory=set)  # no result is waited for
    expected: dict[str, str] = field(default_factory=dict)  # agent -> kind of a fault under way
    losses: list[str] = field(default_factory=list)  # why agents were lost and the run continued

    def settle(self, agents: list[str]) -> None:
        """A paused or restarted process is back: a later loss is a failure again."""
        for a in agents:
            self.expected.pop(a, None)
        self.down = [a for a in self.down if a not in agents]

    def unexplained(self, results: Container[str]) -> list[str]:
        """Down agents without a result that are neither gone nor expected to be away."""
        return [a for a in self.down if a not in results and a not in self.gone and a not in self.expected]
