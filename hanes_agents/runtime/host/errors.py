"""Why an agent process stops early: a lost neighbour, the launcher's halt, a non-finite value."""

from __future__ import annotations

from hanes_agents.agent import nonfinite_reason


class PeerLost(RuntimeError):
    """A neighbour this process waits for is down (liveliness) or went silent."""


class RouterUnreachable(ConnectionError):
    """No router answers at ``--connect``: the process never joined the run."""


class Halted(RuntimeError):
    """The launcher halted the run at a step (another process stopped there); we completed it."""


class NonFinite(RuntimeError):
    """A hosted agent's control or state left the finite numbers at ``step``."""

    def __init__(self, agents: list[str], step: int, dt: float):
        super().__init__(nonfinite_reason(agents, step, dt))
        self.agents, self.step = agents, step
