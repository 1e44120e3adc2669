"""The run's trajectory, put together from what every agent process reported.

The launcher receives each process's results (states, controls, errors, values, jumps,
message counts) and, along the way, its rows in batches (the only data of a process that
did not finish); :func:`assemble` lays them into the same :class:`SimResult` that
``hanes simulate`` returns, so both are written and judged by the same code.
"""

from __future__ import annotations

import copy

import numpy as np

from hanes_agents.agent import build_plant, reference, true_errors
from hanes_agents.runtime.agent_result import AgentResult
from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.scenario import Scenario
from hanes_agents.simulate import SimResult, jump_counter, number_jumps


def assemble(sc: Scenario, results: dict[str, AgentResult], rows: Checkpoints, gone: set[str]) -> SimResult:
    """One :class:`SimResult` from the agents' ``results``, the ``rows`` they sent on the way
    (all there is of an agent without a result), and the agents ``gone`` for good (their
    errors are left out of the others')."""
    N, K, n = sc.N, sc.steps, sc.n
    plant = build_plant(sc)
    rec = copy.deepcopy(rows.rec)
    jumps, switches, events = [], [], []
    declined = np.zeros(N, dtype=np.int64)
    sent = delivered = dropped = 0
    broadcasts = {}
    for aid, r in results.items():
        i, f = r.index, r.first_step  # a restarted process reports from its first step on
        rec.put(slice(f, None), i, {name: v[f:] for name, v in r.series.items()})
        jumps += r.jumps
        switches += r.mode_switches
        events += r.events
        declined[i] = r.declined
        sent += r.links_sent
        delivered += r.delivered
        dropped += r.dropped
        broadcasts[aid] = r.broadcasts
    t = np.arange(K) * sc.dt
    ref = np.array([reference(sc, tk, n)[0] for tk in t])
    jumps, switches = number_jumps(jumps, switches, {a.id: i for i, a in enumerate(sc.agents)})
    crashed = sorted(sc.index(a) for a in gone)  # their states end at the crash: errors of the others only
    res = SimResult(
        **rec.arrays(),
        t=t,
        e_true=true_errors(sc, plant, rec.x, ref, exclude=crashed),
        j=jump_counter(jumps, K),
        ref=ref,
        jumps=jumps,
        mode_switches=switches,
        events=events,
    )
    res.messages = {
        "sent": sent,
        "delivered": delivered,
        "dropped": dropped,
        "duplicated": sum(r.duplicated for r in results.values()),
        "stale": sum(r.stale for r in results.values()),
        "in_flight": sent - delivered - dropped,
        "broadcasts": broadcasts,
    }
    res.declined = declined
    loops = [r.wall["loop_s"] for r in results.values()]
    res.loop_s = max(loops) if loops else 0.0
    if any(r.timing for r in results.values()):
        late = np.full((K, N), np.nan)
        for r in results.values():
            if r.timing:
                late[:, r.index] = r.timing["lateness"]
        res.lateness = late
    return res


def trajectory(
    sc: Scenario,
    results: dict[str, AgentResult],
    rows: Checkpoints,
    gone: set[str],
    planned_down: set[str],
    reason: str | None,
) -> tuple[SimResult, bool, dict[str, int]]:
    """The run's trajectory, whether it is complete, and the last step each agent completed.

    Complete: no ``reason`` to stop and a result from every agent not ``planned_down``
    (a planned crash).  An incomplete one keeps the steps every agent completed, as a
    simulation that stopped does.
    """
    res = assemble(sc, results, rows, gone)
    complete = reason is None and len(results) + len(planned_down - set(results)) == sc.N
    if not complete:
        res.keep_to(rows.complete_to({a.id for a in sc.agents} - planned_down, set(results)))
        res.stopped = reason
    done_to = {a.id: sc.steps - 1 if a.id in results else rows.upto.get(a.id, -1) for a in sc.agents}
    return res, complete, done_to
