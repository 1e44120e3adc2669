"""The run's integrity, from what every process saw of its senders and what the launcher saw.

Each agent process reports, in its first agent's result, the step messages it dropped as
conflicts (a second, different message of one process for one step), as too far ahead, or
as duplicates (:mod:`hanes_agents.runtime.host.integrity`), and what it took of each sender
per block of steps, which is held against what that sender says it sent
(:mod:`hanes_agents.runtime.stream_digest`: a forged step message that won the race at a
receiver that never saw the real one).  The launcher adds the results that came twice,
different, or that its rows contradict (:class:`~.collector.Collector`), and the recorder's
ledger the telemetry records and events that differed from the ones it filed.  Any conflict,
and any message further ahead than its sender can be, means a second sender with a
process's credentials: the run is not complete, and its reason says so.
"""

from __future__ import annotations

from typing import Any

from hanes_agents.runtime.agent_result import AgentResult
from hanes_agents.runtime.stream_digest import mismatches


def integrity_summary(
    results: dict[str, AgentResult],
    launcher_conflicts: list[dict[str, str]],
    recorder: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``metrics.json`` → ``integrity``: the counts over every process, and each conflict and
    message refused as too far ahead (``seen_by``: the agent whose process saw it,
    ``launcher``, or ``recorder``: its ledger's ``integrity``, records that differed from the
    one filed for their step)."""
    counts = {"conflicts": 0, "ahead": 0, "duplicates": 0}
    entries: list[dict[str, Any]] = []
    aheads: list[dict[str, Any]] = []
    for a, r in sorted(results.items()):
        for key in counts:
            counts[key] += int(r.integrity.get(key, 0))
        entries += [{"kind": "step", **c, "seen_by": a} for c in r.integrity.get("conflict_list", [])]
        aheads += [{"kind": "ahead", **c, "seen_by": a} for c in r.integrity.get("ahead_list", [])]
    streams = _taken_not_sent(results)
    counts["conflicts"] += len(streams) + len(launcher_conflicts)
    entries += aheads + streams + [{**c, "seen_by": "launcher"} for c in launcher_conflicts]
    if recorder:
        counts["conflicts"] += int(recorder.get("conflicts", 0))
        entries += [
            {"kind": "event" if "event" in c else "record", **c, "seen_by": "recorder"}
            for c in recorder.get("entries", [])
        ]
    return {**counts, "entries": entries}


def _taken_not_sent(results: dict[str, AgentResult]) -> list[dict[str, Any]]:
    """Each block of steps in which a process took step messages of a sender that the sender
    did not send.  A sender is held to what it says only if its result is of its first life
    (a restarted life sends again steps the first one had sent, and reports only its own)."""
    out: list[dict[str, Any]] = []
    for receiver, r in sorted(results.items()):
        for sender, taken in sorted(r.integrity.get("received", {}).items()):
            s = results.get(sender)
            if s is None or s.first_step != 0 or "sent" not in s.integrity:
                continue
            for first, last in mismatches(s.integrity["sent"], taken):
                out.append({"kind": "stream", "process": sender, "steps": [first, last], "seen_by": receiver})
    return out


def integrity_reason(summary: dict[str, Any]) -> str | None:
    """The run's reason when a conflict, or a message further ahead than its sender can be,
    was seen (None: neither was)."""
    if summary["conflicts"] == 0 and summary["ahead"] == 0:
        return None
    first = summary["entries"][0] if summary["entries"] else None
    if first is None:
        what = "conflicting messages"
    elif first["kind"] == "step" and "after_step" in first:
        a, b = first["step"], first.get("through", first["step"])
        steps = f"steps {a}..{b}" if b != a else f"step {a}"
        what = f"step messages of process {first['process']} for {steps} after one for step {first['after_step']}"
    elif first["kind"] == "step":
        what = f"two different step messages of process {first['process']} for step {first['step']}"
    elif first["kind"] == "ahead":
        what = (
            f"a {first['what']} message of process {first['process']} for step {first['step']} while process "
            f"{first['seen_by']} was at step {first['at_step']}, beyond the {first['reach']} steps a sender can be ahead"
        )
    elif first["kind"] == "crashed":
        what = f"a step message of process {first['process']} for step {first['step']}, after its scheduled crash at step {first['crash']}"
    elif first["kind"] == "held":
        what = f"{first['answers']} different answers of process {first['process']} to the held-value query of process {first['seen_by']}"
    elif first["kind"] == "stream":
        a, b = first["steps"]
        what = f"process {first['seen_by']} took step messages of process {first['process']} in steps {a}..{b} that it did not send"
    elif first["kind"] == "event":
        what = f"a {first['event']} event of agent {first['process']} at step {first['step']} that its result does not have"
    elif first["kind"] == "record":
        what = f"two different telemetry records of process {first['process']} for step {first['step']}"
    elif "why" in first:
        what = f"agent {first['agent']}: {first['why']}"
    else:
        what = f"two different results for agent {first['agent']}"
    c, a = summary["conflicts"], summary["ahead"]
    tally = f"{c} conflict{'s' * (c != 1)}, {a} message{'s' * (a != 1)} too far ahead in all"
    return f"integrity: {what} (a second sender with its credentials; {tally})"
