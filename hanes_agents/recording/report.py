"""``hanes report``: the run's metrics recomputed from its Rerun recording alone.

The recording holds the scenario as run (``/run/scenario``), every agent's x, u, e, V
per step, its events (``/agents/<id>/events``: jumps, mode switches), the faults
(``/faults``), the agents' message counters (``/run/messages``) and the recorder's
ledger (``/run/recorder``), each document's data beside it as a component.  From those the report rebuilds the same figures as
``metrics.json``: t_conv and e_final from the true local errors, jumps, messages.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hanes_agents.agent import build_plant, reference, true_errors
from hanes_agents.recording.reader import read_rrd
from hanes_agents.results import metrics as metrics_mod
from hanes_agents.scenario import load_scenario_text
from hanes_agents.simulate import number_jumps


def _data(rec, entity: str) -> Any:
    """The JSON data beside a document; None when the recorder died before writing it."""
    try:
        return json.loads(str(rec.static(entity, "data")))
    except KeyError:
        return None


def report(path: Path, plot: Path | None = None) -> dict[str, Any]:
    """Metrics from the recording at ``path``; with ``plot``, also the overview figure."""
    rec = read_rrd(path, repair=True)
    run = {k: rec.static("/run/scenario", k) for k in ("text", "file", "overrides", "run_id")}
    sc = load_scenario_text(str(run["text"]), str(run["file"]), json.loads(str(run["overrides"])))
    K, N, n = sc.steps, sc.N, sc.n
    x = np.full((K, N, n), np.nan)
    samples = {}
    for i, a in enumerate(sc.agents):
        try:
            steps, values = rec.scalars(f"/agents/{a.id}/x")
        except KeyError:  # nothing of this agent reached the file (a recorder killed early)
            steps, values = np.zeros(0, dtype=np.int64), np.zeros((0, n))
        x[steps, i] = values
        samples[a.id] = len(steps)
    t = np.arange(K) * sc.dt
    ref = np.array([reference(sc, tk, n)[0] for tk in t])
    e_true = true_errors(sc, build_plant(sc), x, ref)
    out: dict[str, Any] = {"scenario": sc.name, "seed": sc.seed, "run_id": run.get("run_id"), "recording": str(path)}
    complete = all(s == K for s in samples.values())
    out.update(metrics_mod.summarise(t, e_true, sc.tolerance) if complete else {"t_conv": None, "e_final": None})
    events = sorted(
        (e for entity in rec.event_entities() for e in rec.events(entity)), key=lambda e: (e["step"], e["kind"])
    )
    # hybrid time j as the run numbered it (state jumps only; mode switches carry the j in force)
    jumps, switches = number_jumps(
        [e["data"] for e in events if e["kind"] == "jump"],
        [e["data"] for e in events if e["kind"] == "mode"],
        {a.id: i for i, a in enumerate(sc.agents)},
    )
    out["jumps"] = jumps
    out["jump_count"] = len(jumps)
    out["mode_switches"] = switches
    out["mode_switch_count"] = len(out["mode_switches"])
    out["faults"] = [e["data"] for e in events if e["kind"] in ("fault", "outage")]
    per_agent = _data(rec, "/run/messages") or {}
    sent = sum(v["links_sent"] for v in per_agent.values())
    delivered = sum(v["delivered"] for v in per_agent.values())
    dropped = sum(v["dropped"] for v in per_agent.values())
    out["messages"] = {
        "sent": sent,
        "delivered": delivered,
        "dropped": dropped,
        "in_flight": sent - delivered - dropped,
        "broadcasts": {a: v["broadcasts"] for a, v in sorted(per_agent.items())},
    }
    ledger = _data(rec, "/run/recorder")
    out["recorder"] = {k: ledger[k] for k in ("received", "missing", "recovered")} if ledger else None
    out["samples"] = samples
    out["complete"] = complete
    out["repaired"] = rec.repaired
    if plot is not None:
        _plot(rec, sc, t, x, e_true, ref, jumps, plot)
        out["plot"] = str(plot)
    return out


def _plot(rec, sc, t, x, e_true, ref, jumps, path: Path) -> None:
    """The same figure as ``hanes simulate --plot``, drawn from the recording."""
    from hanes_agents.results import plots
    from hanes_agents.simulate import SimResult

    K, N = len(t), sc.N
    u = np.full((K, N, sc.m), np.nan)
    V = np.full((K, N), np.nan)
    for i, a in enumerate(sc.agents):
        for name, arr in (("u", u), ("V", V)):
            try:
                steps, values = rec.scalars(f"/agents/{a.id}/{name}")
            except KeyError:
                continue
            if name == "u":
                arr[steps, i, : values.shape[1]] = values  # an agent's own m_i inputs; the padded ones are zero
            else:
                arr[steps, i] = values[:, 0]
    res = SimResult(
        t, x, u, e_true, e_true, np.zeros(K, dtype=np.int64), V, ref, np.zeros((K, N), dtype=bool), None, jumps
    )
    plots.overview(sc, res, path)


def format_report(r: dict[str, Any]) -> str:
    t_conv = "never" if r["t_conv"] is None else f"{r['t_conv']:.2f} s"
    e_final = "n/a" if r["e_final"] is None else f"{r['e_final']:.3g}"
    m = r["messages"]
    lines = [
        f"{r['recording']}: {r['scenario']} (seed {r['seed']}, run {r['run_id']}){'' if r['complete'] else ' — INCOMPLETE'}",
        f"  t_conv {t_conv}, |e_final| {e_final}, {r['jump_count']} jumps, {r['mode_switch_count']} mode switches",
        f"  messages sent {m['sent']} delivered {m['delivered']} dropped {m['dropped']}",
        f"  samples per agent: {', '.join(f'{a}={s}' for a, s in r['samples'].items())}",
    ]
    if r["recorder"]:
        lines.append(
            f"  recorder: received {r['recorder']['received']}, missing {r['recorder']['missing']}, recovered {r['recorder']['recovered']}"
        )
    return "\n".join(lines)
