"""``hanes report``: the run's metrics recomputed from its Rerun recording alone.

The recording holds the scenario as run (``/run/scenario``), every agent's x, u, e, V
per step, its events (``/agents/<id>/events``: jumps, mode switches), the faults
(``/faults``), the agents' message counters (``/run/messages``) and the recorder's
ledger (``/run/recorder``), each document's data beside it as a component.  From those the report rebuilds the same figures as
``metrics.json``: t_conv and e_final from the true local errors, jumps, messages.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hanes_agents.agent import StepRecord, build_plant, fault_schedule, fields_of, reference, true_errors
from hanes_agents.nash import solve
from hanes_agents.recording import layout as L
from hanes_agents.recording.reader import NotARecording, read_rrd
from hanes_agents.results import build_metrics, nash_summary, partial_metrics
from hanes_agents.scenario import load_scenario_text
from hanes_agents.simulate import SimResult, jump_counter, number_jumps


def _data(rec, entity: str) -> Any:
    """The JSON data beside a document; None when the recorder died before writing it."""
    try:
        return json.loads(str(rec.static(entity, "data")))
    except KeyError:
        return None


# metrics.json keys that describe the launcher or the machine, not the run's data: the file cannot say them
NOT_IN_RECORDING = (
    "wall_s",
    "loop_s",
    "steps_per_s",
    "agents",
    "router",
    "degraded",
    "recorder_deaths",
    "launcher_codec",
    "launcher_rejected",
    "launcher_handler_errors",
    "realtime",
    "reason",
    "missing_agents",
    "forked",  # how the launcher started its processes, and when its start-up milestones came
    "startup",
    "spools",  # the agent processes' own files of their rows, merged by the launcher
    "integrity",  # conflicts the processes saw of their senders and the launcher of the results
)


def _series(rec, path: str, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of a scalar entity; none when it did not reach the file."""
    try:
        return rec.scalars(path)
    except KeyError:
        return np.zeros(0, dtype=np.int64), np.zeros((0, *shape))


def rebuild(rec) -> tuple[Any, SimResult, dict[str, Any]]:
    """The scenario, the run (as :func:`hanes_agents.simulate.simulate` returns it) and the
    facts beside it (samples per agent, agents' Nash results, the recorder's ledger), from
    the recording alone."""
    try:
        run = {k: rec.static("/run/scenario", k) for k in ("text", "file", "overrides", "run_id")}
    except KeyError:
        raise NotARecording(
            f"{rec.path}: no /run/scenario document with the scenario as run, so the run cannot be rebuilt: "
            "a recording HANES did not write, or one from an older HANES; record the run again"
        ) from None
    sc = load_scenario_text(str(run["text"]), str(run["file"]), json.loads(str(run["overrides"])))
    K, N, n = sc.steps, sc.N, sc.n
    run_rec = StepRecord.allocate(sc, K, N, blank=True)  # what is not in the file holds no data
    samples = {}
    for i, a in enumerate(sc.agents):
        for f in fields_of(sc):  # each record field from its entity (recording/layout.py)
            arr, path = getattr(run_rec, f.name), L.field_path(a.id, f)
            if L.is_marks(f):  # a mark at each step where it is true
                steps, _ = _series(rec, path, (1,))
                arr[steps, i] = True
                continue
            own = f.own_dims(a)
            steps, values = _series(rec, path, (math.prod(own),))
            if own != f.dims(sc):
                arr[steps, i] = 0  # an agent's padded inputs are zero; its own m_i are recorded
            arr[(steps, i, *(slice(0, d) for d in own))] = values.reshape(-1, *own)
            if f.name == "x":
                samples[a.id] = len(steps)  # the steps recorded of the agent: its states'
    events = sorted(
        (ev for entity in rec.event_entities() for ev in rec.events(entity)), key=lambda ev: (ev["step"], ev["kind"])
    )
    # hybrid time j as the run numbered it (state jumps only; mode switches carry the j in force)
    jumps, switches = number_jumps(
        [ev["data"] for ev in events if ev["kind"] == "jump"],
        [ev["data"] for ev in events if ev["kind"] == "mode"],
        {a.id: i for i, a in enumerate(sc.agents)},
    )
    executed = [ev["data"] for ev in events if ev["kind"] == "fault"]
    crashed = sorted({a for f in executed if f["what"] == "crash" for a in f["agents"]})
    t = np.arange(K) * sc.dt
    ref = np.array([reference(sc, tk, n)[0] for tk in t])
    e_true = true_errors(sc, build_plant(sc), run_rec.x, ref, exclude=[sc.index(a) for a in crashed])
    res = SimResult(
        **run_rec.arrays(),
        t=t,
        e_true=e_true,
        j=jump_counter(jumps, K),
        ref=ref,
        jumps=jumps,
        mode_switches=switches,
        events=[ev["data"] for ev in events if ev["kind"] == "scheduled"],
    )
    res.declined = np.array(
        [sum(ev["kind"] == "declined" and ev["data"]["agent"] == a.id for ev in events) for a in sc.agents]
    )
    per_agent = _data(rec, "/run/messages") or {}
    sent = sum(v["links_sent"] for v in per_agent.values())
    delivered = sum(v["delivered"] for v in per_agent.values())
    dropped = sum(v["dropped"] for v in per_agent.values())
    res.messages = {
        "sent": sent,
        "delivered": delivered,
        "dropped": dropped,
        "duplicated": sum(v.get("duplicated", 0) for v in per_agent.values()),
        "stale": sum(v.get("stale", 0) for v in per_agent.values()),
        "in_flight": sent - delivered - dropped,
        "broadcasts": {a: v["broadcasts"] for a, v in sorted(per_agent.items())},
    }
    facts = {
        "run_id": run["run_id"],
        "samples": samples,
        "crashed": crashed,
        "executed": executed,
        # the launcher's view of each outage that ended, the recorder's of one that did not
        "router_outages": [
            {k: v for k, v in ev["data"].items() if k != "what"} for ev in events if ev["kind"] == "router"
        ],
        "nash": _data(rec, "/run/nash") or {},
        "ledger": _data(rec, "/run/recorder"),
        "mode": rec.properties().get("mode", "unknown"),
    }
    return sc, res, facts


def report(path: Path, plot: Path | None = None) -> dict[str, Any]:
    """Metrics from the recording at ``path`` -- every key of ``metrics.json`` that the file's
    data determine, by the same code (:func:`~hanes_agents.results.build_metrics`); with
    ``plot``, also the overview figure."""
    rec = read_rrd(path, repair=True)
    sc, res, facts = rebuild(rec)
    K = sc.steps
    samples = facts["samples"]
    expected = [a.id for a in sc.agents if a.id not in facts["crashed"]]
    complete = all(samples[a] == K for a in expected)
    agents_nash = facts["nash"]
    nash: dict[str, Any] = {"solver": sc.game.solver}
    if complete:  # the strategy is the scenario's: solved again, its gaps are the run's
        nash = nash_summary(sc, solve(sc, eigenvalues=False), 0.0)
        del nash["solve_s"]  # a wall time, not in the file
    if agents_nash:
        nash["residual"] = max(v["residual"] for v in agents_nash.values())
        nash["iterations"] = max(v["iterations"] for v in agents_nash.values())
        nash["distributed"] = all(v["distributed"] for v in agents_nash.values())
    if complete:
        out = build_metrics(sc, res, nash, mode=facts["mode"])
    else:
        have = np.array([np.isfinite(res.x[:, sc.index(a)]).all(axis=1) for a in expected]).all(axis=0)
        res.keep_to(int(np.argmin(have)) - 1 if not have.all() else K - 1)
        res.stopped = "the recording ends before the run's last step"
        out = partial_metrics(sc, res, nash, facts["mode"])
        out["t_conv"] = out["e_final"] = None
    out["faults"] = {**fault_schedule.planned(sc), "executed": facts["executed"]}
    out["router_outages"] = facts["router_outages"]
    out["crashed_agents"] = facts["crashed"]
    out["agent_steps"] = {a: n - 1 for a, n in samples.items()}  # the last step each agent recorded
    out["complete_to_step"] = K - 1 if complete else out["complete_to_step"]
    out["run_id"] = facts["run_id"]
    out["processes"] = sum(
        p.startswith("host/") and p.endswith("/record") for p in (facts["ledger"] or {}).get("publishers", {})
    )
    ledger = facts["ledger"]
    out["recorder"] = ledger  # the recorder's ledger, as metrics.json has it
    out["record"] = str(path)
    out["recording"] = str(path)
    out["samples"] = samples
    out["complete"] = complete
    out["repaired"] = rec.repaired
    if plot is not None:
        from hanes_agents.results import plots

        plots.overview(sc, res, plot)
        out["plot"] = str(plot)
    return out


def format_report(r: dict[str, Any]) -> str:
    t_conv = "never" if r["t_conv"] is None else f"{r['t_conv']:.2f} s"
    e_final = "n/a" if r["e_final"] is None else f"{r['e_final']:.3g}"
    m = r["messages"]
    lines = [
        f"{r['recording']}: {r['scenario']} (seed {r['seed']}, run {r['run_id']}){'' if r['complete'] else ' — INCOMPLETE'}",
        f"  t_conv {t_conv}, |e_final| {e_final}, {len(r['jumps'])} jumps, {len(r['mode_switches'])} mode switches",
        f"  messages sent {m['sent']} delivered {m['delivered']} dropped {m['dropped']}",
        f"  samples per agent: {', '.join(f'{a}={s}' for a, s in r['samples'].items())}",
    ]
    for o in r.get("router_outages", []):
        to = (
            f"back after {o['down_s']:.1f} s at step {o['to_step']}"
            if o["returned"]
            else "not back; the recording ends"
        )
        lines.append(f"  router lost at step {o['step']} (the {o['seen_by']}'s view): {to}")
    if r["recorder"]:
        lines.append(
            f"  recorder: received {r['recorder']['received']}, missing {r['recorder']['missing']}, recovered {r['recorder']['recovered']}"
        )
    return "\n".join(lines)
