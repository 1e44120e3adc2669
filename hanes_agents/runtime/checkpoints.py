"""The launcher's copy of every agent's rows so far, so a run that ends early keeps its data.

Each agent process sends the rows it has completed since its last batch about once a second
(``host/<id>/rows``), before a scheduled fault stops it, on a non-finite value, and when it
is told to stop (SIGTERM).  A result replaces them at the end; a run that fails before the
end is written from them, up to ``complete_to``: the last step every agent completed.
"""

from __future__ import annotations

from typing import Any

from hanes_agents.agent import StepRecord
from hanes_agents.scenario import Scenario


class Checkpoints:
    """Every record field over (K, N), each field's fill where nothing arrived."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.rec = StepRecord.allocate(sc, sc.steps, sc.N, blank=True)
        self.upto: dict[str, int] = {}  # agent -> the last step it sent (-1: none)
        self.final: set[str] = set()  # agents whose process sent its last batch (it is stopping)

    def file(self, body: dict[str, Any]) -> None:
        """One batch: ``first`` and rows ``first ..`` of every agent in ``ids`` (checked by the schema)."""
        s0 = int(body["first"])
        r = body["x"].shape[0]
        sl = slice(s0, s0 + r)
        for q, a in enumerate(body["ids"]):
            self.rec.put(sl, self.sc.index(a), body, q)
            self.upto[a] = max(self.upto.get(a, -1), s0 + r - 1)
            if body["final"]:
                self.final.add(a)

    def complete_to(self, agents: set[str], finished: set[str]) -> int:
        """The last step every agent in ``agents`` completed (those in ``finished`` did all)."""
        last = self.sc.steps - 1
        return min((last if a in finished else self.upto.get(a, -1) for a in agents), default=last)
