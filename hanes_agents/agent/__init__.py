"""One step of a group of agents: the contract the simulator and the agent processes share.

``plant`` (dynamics and graph, constant for a run), ``group`` (the phases of a step; phase 0
in ``network_phase``, phase 1 in ``jump_phase``), ``record`` (the per-step record, declared
once), ``critic`` (online value estimate), ``emergency`` (gains and estimates after a loss),
``fault_schedule`` (the faults as planned).  No I/O.  May import: ``linear``, ``scenario``,
``nash``, ``hybrid`` and :mod:`hanes_bus.faults`.
"""

from hanes_agents.agent import critic, emergency, fault_schedule
from hanes_agents.agent.emergency_loop import failing, reconfigured_loops
from hanes_agents.agent.group import Group, nonfinite_reason
from hanes_agents.agent.plant import Plant, build_plant, reference, true_errors
from hanes_agents.agent.record import FIELDS, Field, StepRecord, fields_of

__all__ = [
    "FIELDS",
    "Field",
    "Group",
    "Plant",
    "StepRecord",
    "build_plant",
    "critic",
    "emergency",
    "failing",
    "fault_schedule",
    "fields_of",
    "nonfinite_reason",
    "reconfigured_loops",
    "reference",
    "true_errors",
]
