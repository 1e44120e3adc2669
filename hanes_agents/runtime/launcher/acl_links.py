"""Which processes hear which: what the router's access control lets each receive (least privilege).

For each process (by its key: its first agent's id), the processes whose step messages it
reads (those hosting its agents' in-neighbours) and those that read its own (they pace it):
:func:`hanes_bus.acl.access_control` grants an agent process the data of exactly these.
"""

from __future__ import annotations

import numpy as np

from hanes_agents.agent import build_plant
from hanes_agents.scenario import Scenario


def process_links(sc: Scenario, groups: list[list[str]]) -> dict[str, dict[str, list[str]]]:
    """``{process: {"in": processes it hears, "out": processes that hear it}}`` (both sorted)."""
    uses = build_plant(sc).uses  # (N, N): agent i uses agent j's messages
    owner = {sc.index(a): g[0] for g in groups for a in g}
    heard: dict[str, set[str]] = {g[0]: set() for g in groups}
    hearing: dict[str, set[str]] = {g[0]: set() for g in groups}
    for i, j in zip(*np.nonzero(uses), strict=True):
        p, q = owner[int(i)], owner[int(j)]
        if p != q:
            heard[p].add(q)
            hearing[q].add(p)
    return {p: {"in": sorted(heard[p]), "out": sorted(hearing[p])} for p in heard}
