"""One step of a group of agents: the contract the simulator and the agent processes share.

``plant`` (dynamics and graph, constant for a run), ``group`` (the phases of a step),
``critic`` (online value estimate), ``emergency`` (gains and estimates after a loss),
``fault_schedule`` (the faults as planned).  No I/O.  May import: ``linear``, ``scenario``,
``nash``, ``hybrid`` and :mod:`hanes_bus.faults`.
"""

from hanes_agents.agent import critic, emergency, fault_schedule
from hanes_agents.agent.group import Group, nonfinite_reason
from hanes_agents.agent.plant import Plant, build_plant, reference, true_errors

__all__ = [
    "Group",
    "Plant",
    "build_plant",
    "critic",
    "emergency",
    "fault_schedule",
    "nonfinite_reason",
    "reference",
    "true_errors",
]
