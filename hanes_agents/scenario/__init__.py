"""Scenario files: TOML in, validated :class:`~.model.Scenario` out."""

from .errors import ScenarioError
from .loader import load_scenario, load_scenario_text

__all__ = ["ScenarioError", "load_scenario", "load_scenario_text"]
