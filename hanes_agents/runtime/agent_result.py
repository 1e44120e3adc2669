"""What an agent process reports for each of its agents at the end: one record, both sides.

The host builds an :class:`AgentResult` per hosted agent and sends it as the body of a
``result`` message (checked on arrival by :class:`~hanes_agents.runtime.messages.RunSchema`);
the launcher reads it back into the same class.  The recorded series are the fields of
:class:`~hanes_agents.agent.StepRecord`, by name, each over the whole run.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hanes_agents.agent import fields_of
from hanes_agents.scenario import Scenario


@dataclass
class AgentResult:
    index: int  # the agent's index in the scenario
    first_step: int  # a restarted process reports from its first step on
    series: dict[str, np.ndarray]  # every record field over the run, (K, *shape)
    jumps: list[dict[str, Any]]
    events: list[dict[str, Any]]
    declined: int
    broadcasts: int
    links_sent: int
    delivered: int
    dropped: int
    nash: dict[str, Any]
    wall: dict[str, float]  # hello_s, nash_s, recorder_wait_s, loop_s; loop_start, hello_start (Unix s)
    mode_switches: list[dict[str, Any]] = field(default_factory=list)
    gone_log: list[dict[str, Any]] = field(default_factory=list)  # neighbours gone and back, as its process saw them
    stale: int = 0  # per process: counted on its first agent only
    late: int = 0  # per process, likewise
    integrity: dict[str, Any] = field(
        default_factory=dict
    )  # per process, likewise: its senders' streams (host/integrity.py)
    duplicated: int = 0
    links: dict[str, dict[str, int]] = field(default_factory=dict)  # "src->dst": counts, its in-links
    codec: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, Any] | None = None  # real time: lateness and misses
    profile: dict[str, float] | None = None  # lockstep: where the loop's time went
    states: int = 0
    ticks: int = 0

    def to_body(self) -> dict[str, Any]:
        """The message body: every field, with the series at the top level."""
        body = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "series"}
        body.update(self.series)
        return body

    @classmethod
    def from_body(cls, sc: Scenario, body: dict[str, Any]) -> AgentResult:
        """A result message's body (already checked by the schema)."""
        names = {f.name for f in dataclasses.fields(cls)} - {"series"}
        series = {f.name: body[f.name] for f in fields_of(sc) if f.name in body}
        return cls(series=series, **{k: v for k, v in body.items() if k in names})
