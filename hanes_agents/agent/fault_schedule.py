"""The fault schedule of a run, as plain data for ``metrics.json`` and the recording.

``planned(sc)`` lists what the scenario asks for (link faults, outages, agent faults);
the launcher adds what it actually did to each agent process and when, so a run can be
explained and replayed from its own outputs.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from hanes_agents.scenario import Scenario
from hanes_bus.faults import LinkFault


def _link(lf: LinkFault) -> dict[str, Any]:
    d = asdict(lf)
    if lf.burst is None:
        d.pop("burst")
    return d


def planned(sc: Scenario) -> dict[str, Any]:
    ids = [a.id for a in sc.agents]
    f = sc.faults
    return {
        "seed": sc.seed,
        "default": _link(f.default),
        "links": {f"{ids[s]}->{ids[d]}": _link(lf) for (s, d), lf in sorted(f.overrides.items())},
        "outages": [
            {
                "name": o.name,
                "start_step": o.start,
                "end_step": o.end,
                "start": o.start * sc.dt,
                "end": o.end * sc.dt,
                "links": sorted(f"{ids[s]}->{ids[d]}" for s, d in o.links),
            }
            for o in f.outages
        ],
        "agent_faults": [
            {"agent": ids[a.agent], "kind": a.kind, "t": a.t, "duration": a.duration} for a in f.agent_faults
        ],
        "emergency": asdict(sc.emergency),
    }
