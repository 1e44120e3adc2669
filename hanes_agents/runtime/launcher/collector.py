"""What the launcher receives: results, row batches, statuses, each checked before it is filed."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hanes_agents.runtime.agent_result import AgentResult
from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.runtime.messages import RunSchema
from hanes_agents.scenario import Scenario
from hanes_bus import codec
from hanes_bus.keys import RunKeys


class Collector:
    """Every agent's result and rows so far, the run's progress, and the processes that stopped."""

    def __init__(
        self,
        sc: Scenario,
        keys: RunKeys,
        agents_of: Callable[[str], list[str] | None],
        on_fault: Callable[[dict, int], None],
    ):
        self.sc, self.keys = sc, keys
        self.agents_of = agents_of  # the agents a process this launcher started was started with
        self.on_fault = on_fault
        self.decoder = codec.Decoder()
        self.schema = RunSchema(sc)
        self.results: dict[str, AgentResult] = {}
        self.result_data: dict[str, bytes] = {}  # each result as received (kept for `hanes collect`)
        self.rows = Checkpoints(sc)  # every agent's rows so far, for a run that ends early
        self.progress_step = -1  # the furthest step any process has reported
        self.agent_step: dict[str, int] = {}  # agent -> the last step its process reported
        self.counts: dict[str, tuple[int, int]] = {}  # per process: (sent, dropped) so far
        self.ready: set[str] = set()
        self.owner_of: dict[str, str] = {}  # agent -> the process started elsewhere that named it first
        self.stops: list[tuple[int, list[str]]] = []  # (step, agents) of processes that stopped (non-finite)
        # the scheduled process faults not yet announced: (agent, kind, t) -> how many
        self.planned: dict[tuple[str, str, float], int] = {}
        for f in sc.faults.agent_faults:
            key = (sc.agents[f.agent].id, f.kind, round(f.t, 9))
            self.planned[key] = self.planned.get(key, 0) + 1
        self.conflicts: list[dict[str, str]] = []  # a second, different result for an agent (integrity)

    def absorb(self, item: tuple[str, bytes]) -> None:
        """File one received sample (a handler error is counted by the inbox)."""
        key, data = item
        try:
            kind, agent_id, topic = self.keys.parse(key)
        except ValueError:
            return
        if agent_id is None:
            return  # a control key: none is subscribed to here
        msg = self.decoder.try_decode(data, self.schema.checker(kind, agent_id, topic))
        if msg is None:
            return
        if (why := self._speaks_for(kind, agent_id, topic, msg)) is not None:
            self.decoder.refuse(msg, why)
            return
        if topic == "result":  # on its process's key
            aid = self.sc.agents[msg.body["index"]].id
            first = self.result_data.get(aid)
            if first is not None:  # the first one stands; the same again is a copy from a cache
                if first != data:
                    self.conflicts.append({"kind": "result", "agent": aid, "process": agent_id})
                    self.decoder.refuse(msg, f"integrity: a second, different result for agent {aid}")
                return
            result = AgentResult.from_body(self.sc, msg.body)
            if (why := self._disagrees(aid, result, 0, self.rows.upto.get(aid, -1) + 1)) is not None:
                self.conflicts.append({"kind": "result", "agent": aid, "process": agent_id, "why": why})
            self.results[aid] = result
            self.result_data[aid] = data
        elif topic == "rows":
            self.rows.file(msg.body)
            self._rows_after_result(agent_id, msg.body)
        elif topic == "status":
            if msg.kind == "fault":
                if (why := self._unplanned(msg.body)) is not None:  # a process faults only on schedule
                    self.decoder.refuse(msg, why)
                    return
                self.on_fault(msg.body, msg.step)
            elif msg.kind == "ready":
                self.ready.update(msg.body["agents"])
            elif msg.kind == "stopped":
                self.stops.append((msg.step, list(msg.body["agents"])))
            else:
                self.progress_step = max(self.progress_step, msg.step)
                for a in msg.body["agents"]:
                    self.agent_step[a] = max(self.agent_step.get(a, -1), msg.step)
                self.counts[agent_id] = (int(msg.body.get("sent", 0)), int(msg.body.get("dropped", 0)))

    def _unplanned(self, body: dict) -> str | None:
        """Why a fault announcement is not one the scenario schedules (None: it is, and it
        counts): another sender's, which would have the launcher expect a process to stop or
        restart it.  A process announces its fault for all its agents; one of them has it."""
        kind, t = str(body["kind"]), round(float(body.get("t", -1.0)), 9)
        key = next(((a, kind, t) for a in map(str, body["agents"]) if self.planned.get((a, kind, t), 0) > 0), None)
        if key is None:
            return f"identity: a {kind} at t = {t:g} of agents {', '.join(map(str, body['agents']))} that the scenario does not schedule"
        self.planned[key] -= 1
        return None

    def _disagrees(self, aid: str, result: AgentResult, s0: int, s1: int) -> str | None:
        """Why agent ``aid``'s result and the rows of it that came over steps ``s0 .. s1 - 1``
        are not the same run (None: they are).  A process's rows are its result's series; a
        second sender's result cannot match rows it did not make."""
        s0 = max(s0, result.first_step)  # a restarted life reports from its first step on
        if s1 <= s0:
            return None
        q = self.sc.index(aid)
        # only the steps whose rows came: a batch lost on the bus (a router outage) left its blank fill
        came = ~np.isnan(self.rows.rec.x[s0:s1, q]).all(axis=-1)
        for name in ("x", "u"):
            mine, theirs = result.series[name][s0:s1][came], getattr(self.rows.rec, name)[s0:s1, q][came]
            if not np.array_equal(mine, theirs, equal_nan=True):
                return f"its result's {name} differs from the rows its process sent for steps {s0}..{s1 - 1}"
        return None

    def _rows_after_result(self, process: str, body: dict) -> None:
        """Rows of an agent whose result is here already: the same values, and not a process
        that stops before the end (its result would then be another sender's)."""
        s0, s1 = int(body["first"]), int(body["first"]) + int(body["x"].shape[0])
        for aid in body["ids"]:
            result = self.results.get(aid)
            if result is None:
                continue
            why = self._disagrees(aid, result, s0, s1)
            if why is None and body["final"] and s1 < self.sc.steps:
                why = f"its process stopped at step {s1 - 1}, after a result for the whole run had come"
            if why is not None:
                self.conflicts.append({"kind": "result", "agent": aid, "process": process, "why": why})

    def _speaks_for(self, kind: str, agent_id: str, topic: str | None, msg: codec.Message) -> str | None:
        """Whether the publisher of this message may speak for the agents it names.

        A process this launcher started speaks for the agents it was started with.  One
        started elsewhere speaks for the agents it named first (``RunSchema.owns``, as the
        recorder does): the launcher cannot know its agents before.
        """
        if topic not in ("result", "rows", "status"):  # the schema has them on their keys only
            return None
        named = self.schema.named(topic, msg.body)
        if topic == "result" and (why := RunSchema.foreign_entries(named[0], msg.body)) is not None:
            return why
        mine = self.agents_of(agent_id)
        if mine is None:
            return RunSchema.owns(named, agent_id, self.owner_of, first_claim=True)
        stray = [a for a in named if a not in mine]
        if stray:
            return f"identity: {kind}/{agent_id} speaks for {', '.join(stray)}, not of its process"
        return None

    def slowest(self, gone: set[str]) -> tuple[int, str | None]:
        """(step, agent) of the agent furthest behind: not finished (no result) and not gone;
        (the last step, None) when there is none."""
        behind = [
            (self.agent_step.get(a.id, -1), a.id)
            for a in self.sc.agents
            if a.id not in self.results and a.id not in gone
        ]
        return min(behind) if behind else (self.sc.steps - 1, None)

    def messages(self) -> tuple[int, int]:
        """(sent, dropped) over every process so far."""
        return sum(c[0] for c in self.counts.values()), sum(c[1] for c in self.counts.values())
