"""The run's trajectory, put together from what every agent process reported.

The launcher receives each process's results (states, controls, errors, values, jumps,
message counts) and, along the way, its rows in batches (the only data of a process that
did not finish); :func:`assemble` lays them into the same :class:`SimResult` that
``hanes simulate`` returns, so both are written and judged by the same code.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hanes_agents.agent import build_plant, reference, true_errors
from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.scenario import Scenario
from hanes_agents.simulate import SimResult, jump_counter, number_jumps


def assemble(sc: Scenario, results: dict[str, dict[str, Any]], rows: Checkpoints, gone: set[str]) -> SimResult:
    """One :class:`SimResult` from the agents' ``results``, the ``rows`` they sent on the way
    (all there is of an agent without a result), and the agents ``gone`` for good (their
    errors are left out of the others')."""
    N, K = sc.N, sc.steps
    n = sc.n
    plant = build_plant(sc)
    x, u, e, V = rows.x.copy(), rows.u.copy(), rows.e.copy(), rows.V.copy()
    bc, mode = rows.bc.copy(), rows.mode.copy()
    P_hat = np.full((K, N, n, n), np.nan) if sc.game.gain_source == "critic" else None
    jumps, switches, events = [], [], []
    declined = np.zeros(N, dtype=np.int64)
    sent = delivered = dropped = 0
    broadcasts = {}
    for aid, r in results.items():
        i = int(r["index"])
        f = int(r.get("first_step", 0))  # a restarted process reports from its first step on
        x[f:, i], u[f:, i], e[f:, i], V[f:, i], bc[f:, i] = (
            r["x"][f:],
            r["u"][f:],
            r["e"][f:],
            r["V"][f:],
            r["broadcast"][f:],
        )
        if P_hat is not None and "P_hat" in r:
            P_hat[:, i] = r["P_hat"]
        jumps += r["jumps"]
        switches += r.get("mode_switches", [])
        events += r["events"]
        if "mode" in r:
            mode[f:, i] = r["mode"][f:]
        declined[i] = r["declined"]
        sent += r["links_sent"]
        delivered += r["delivered"]
        dropped += r["dropped"]
        broadcasts[aid] = r["broadcasts"]
    t = np.arange(K) * sc.dt
    ref = np.array([reference(sc, tk, n)[0] for tk in t])
    jumps, switches = number_jumps(jumps, switches, {a.id: i for i, a in enumerate(sc.agents)})
    crashed = sorted(sc.index(a) for a in gone)  # their states end at the crash: errors of the others only
    res = SimResult(
        t,
        x,
        u,
        e,
        true_errors(sc, plant, x, ref, exclude=crashed),
        jump_counter(jumps, K),
        V,
        ref,
        bc,
        P_hat,
        jumps,
        switches,
        mode,
        events,
    )
    res.messages = {
        "sent": sent,
        "delivered": delivered,
        "dropped": dropped,
        "duplicated": sum(r.get("duplicated", 0) for r in results.values()),
        "stale": sum(r.get("stale", 0) for r in results.values()),
        "in_flight": sent - delivered - dropped,
        "broadcasts": broadcasts,
    }
    res.declined = declined
    loops = [r["wall"]["loop_s"] for r in results.values()]
    res.loop_s = max(loops) if loops else 0.0
    if any(r.get("timing") for r in results.values()):
        late = np.full((K, N), np.nan)
        for r in results.values():
            late[:, int(r["index"])] = r["timing"]["lateness"]
        res.lateness = late
    return res
