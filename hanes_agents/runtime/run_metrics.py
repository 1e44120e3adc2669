"""``metrics.json`` of a ``hanes run``: a pure function of what the run came to.

The launcher gathers a :class:`RunOutcome` (the assembled trajectory, every agent's
:class:`~hanes_agents.runtime.agent_result.AgentResult`, what it saw itself) and
:func:`run_metrics` turns it into the metrics, with the same figures as ``hanes simulate``
(:func:`~hanes_agents.results.build_metrics`) and what only the runtime sees beside them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hanes_agents.agent import fault_schedule
from hanes_agents.results import build_metrics, partial_metrics
from hanes_agents.runtime.agent_result import AgentResult
from hanes_agents.scenario import Scenario
from hanes_agents.simulate import SimResult


@dataclass
class RunOutcome:
    sc: Scenario
    mode: str
    run_id: str
    res: SimResult  # assembled, and cut where the data ends when the run is incomplete
    nash: dict[str, Any]  # the game's summary (the central solve's, with the agents' figures)
    results: dict[str, AgentResult]
    complete: bool
    reason: str | None
    wall_s: float
    agent_steps: dict[str, int]  # the last step each agent completed, as far as the launcher knows
    gone: set[str]  # agents whose result was not waited for
    faulty: set[str]  # agents with a scheduled process fault
    executed: list[dict[str, Any]]  # the process faults as carried out
    processes: int
    forked: bool
    startup: dict[str, float | None]
    router: str | None
    router_outages: list[dict[str, Any]]  # the launcher's view (RouterWatch): ended, or not (returned)
    losses: list[str]  # agents lost while the others continued
    recorder_deaths: list[dict[str, Any]]
    launcher_codec: dict[str, Any]
    launcher_rejected: dict[str, Any]
    launcher_handler_errors: int
    record: str | None = None
    recorder_ledger: dict[str, Any] | None = None


def degraded(o: RunOutcome) -> list[str]:
    """Disturbances of a run that finished: the router away, agents lost, the recorder dead."""
    out = [
        f"the Zenoh router was away for {r['down_s']:.1f} s; every message meanwhile was lost"
        for r in o.router_outages
        if r["returned"]
    ]
    out += o.losses  # --on-agent-loss continue
    led = o.recorder_ledger or {}
    samples = led.get("samples")
    for d in o.recorder_deaths:
        if not d["restarted"]:
            what = "the recording ends there"
        elif d.get("previous_file_kept"):
            what = (
                f"a new one recorded {samples} of {o.sc.N * o.sc.steps} samples from the agents' caches; "
                f"the dead one's file is kept at {d['previous_file']}"
            )
        else:
            what = f"a new one recorded {samples} samples from the agents' caches (its ledger: {led.get('missing')} missing)"
        out.append(f"the recorder died (status {d['status']}) at about step {d['step']}; {what}")
    return out


def _agent(r: AgentResult) -> dict[str, Any]:
    return {
        "messages": {
            "links_sent": r.links_sent,
            "delivered": r.delivered,
            "dropped": r.dropped,
            "broadcasts": r.broadcasts,
            "states": r.states,
            "ticks": r.ticks,
        },
        "links": r.links,
        "wall": r.wall,
        "codec": r.codec,
        "timing": {k: v for k, v in r.timing.items() if k != "lateness"} if r.timing else None,
        "profile": r.profile,
        "network": r.gone_log,  # neighbours gone and back, as this process saw them
    }


def run_metrics(o: RunOutcome) -> dict[str, Any]:
    sc = o.sc
    m = build_metrics(sc, o.res, o.nash, mode=o.mode) if o.complete else partial_metrics(sc, o.res, o.nash, o.mode)
    m["faults"] = {**fault_schedule.planned(sc), "executed": o.executed}
    m["crashed_agents"] = sorted(o.gone & o.faulty)
    m["agent_steps"] = o.agent_steps
    m["complete"] = o.complete
    m["reason"] = o.reason
    m["run_id"] = o.run_id
    m["wall_s"] = o.wall_s
    m["agents"] = {a: _agent(r) for a, r in sorted(o.results.items())}
    timing = [r.timing for r in o.results.values() if r.timing]
    if timing:
        m["realtime"] = {
            "period_s": timing[0]["period_s"],
            "miss_rate": sum(t["missed"] for t in timing) / (len(timing) * sc.steps),
            "lateness_p50_s": float(np.median([t["lateness_p50_s"] for t in timing])),
            "lateness_p99_s": max(t["lateness_p99_s"] for t in timing),
            "lateness_max_s": max(t["lateness_max_s"] for t in timing),
        }
    m["missing_agents"] = sorted({a.id for a in sc.agents} - set(o.results))
    m["processes"] = o.processes
    m["forked"] = o.forked
    m["startup"] = o.startup
    m["router"] = o.router
    m["router_outages"] = [{**r, "seen_by": "launcher"} for r in o.router_outages]
    if o.complete:  # what only the runtime sees, beside what the data shows (build_metrics)
        m["degraded"] = degraded(o) + m["degraded"]
    # messages the launcher could not decode or refused (garbage: not even an envelope)
    m["launcher_codec"] = o.launcher_codec
    m["launcher_rejected"] = o.launcher_rejected
    m["launcher_handler_errors"] = o.launcher_handler_errors
    if o.record is not None:
        m["record"] = o.record
        m["recorder"] = o.recorder_ledger
        m["recorder_deaths"] = o.recorder_deaths
    return m


def startup_milestones(marks: dict[str, float], results: dict[str, AgentResult], now: float) -> dict[str, float | None]:
    """Where a run's wall time outside its step loop went, in seconds since the launcher's
    process started (``marks["start"]``: the interpreter, imports, validation, the game's solve)."""
    loops = [(r.wall["loop_start"], r.wall["loop_s"]) for r in results.values()]
    first = max((s for s, _ in loops), default=None)  # the last process to start its loop

    def since(t: float | None) -> float | None:
        return None if t is None else round(t - marks["start"], 3)

    return {
        "run_s": since(marks.get("run")),
        "spawned_s": since(marks.get("spawned")),
        "recorder_up_s": since(marks.get("recorder_up")),
        "loop_start_s": since(first),
        "loop_end_s": since(max((s + d for s, d in loops), default=None)),
        "written_s": since(now),
    }
