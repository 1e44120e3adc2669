"""Scenario files: TOML in, a validated :class:`Scenario` out (or one-line :class:`ScenarioError`).

May import: :mod:`hanes_agents.linear`, :mod:`hanes_bus.faults` (the fault model's types) and
:mod:`hanes_bus.keys` (what an id may be).
"""

from hanes_agents.scenario.errors import ScenarioError, listing, suggest
from hanes_agents.scenario.generate import random_graph_scenario
from hanes_agents.scenario.loader import load_scenario, load_scenario_text
from hanes_agents.scenario.model import (
    ROLES,
    Agent,
    Constraint,
    CoupledSolver,
    Emergency,
    FixedGains,
    Game,
    Graph,
    Hybrid,
    Reference,
    Scenario,
    Trigger,
)
from hanes_agents.scenario.overrides import parse_value

__all__ = [
    "ROLES",
    "Agent",
    "Constraint",
    "CoupledSolver",
    "Emergency",
    "FixedGains",
    "Game",
    "Graph",
    "Hybrid",
    "Reference",
    "Scenario",
    "ScenarioError",
    "Trigger",
    "listing",
    "load_scenario",
    "load_scenario_text",
    "parse_value",
    "random_graph_scenario",
    "suggest",
]
