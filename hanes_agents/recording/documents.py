"""The recording's Markdown documents: what the recorder received, the agents' message
counters and their Nash solutions, as tables a reviewer reads in the viewer."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def _table(head: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def recorder_markdown(summary: Mapping[str, Any]) -> str:
    """The recorder's ledger: every publisher's messages, and whether any is missing."""
    verdict = (
        "nothing missing"
        if summary["missing"] == 0
        else f"**{summary['missing']} messages missing** (gaps in their publishers' sequence numbers)"
    )
    conflicts = summary.get("integrity", {}).get("conflicts", 0)
    if conflicts:  # records that differ from the one filed for their step: a second sender
        verdict += f"; **{conflicts} records conflict** with the ones filed for their steps (see /faults)"
    rows = [
        [f"`{p}`", v["received"], v["missing"], v["recovered"], v["duplicates"]]
        for p, v in summary["publishers"].items()
    ]
    return (
        f"# Recorder\n\nEnded by: {summary['ended']}; {summary['samples']} samples; {verdict}; "
        f"{summary['recovered']} recovered from the publishers' caches; "
        f"{summary['results']} agents' results recorded; {summary['wall_s']:.1f} s.\n\n"
        + _table(["publisher", "received", "missing", "recovered", "duplicates"], rows)
        + "\n"
    )


def messages_markdown(messages: Mapping[str, Mapping[str, int]]) -> str:
    """Per agent: what it sent on its links, what reached it, what was lost, how often it broadcast."""
    if not messages:
        return "# Messages\n\nNo agent's final result was recorded.\n"
    rows = [[a, v["links_sent"], v["delivered"], v["dropped"], v["broadcasts"]] for a, v in sorted(messages.items())]
    total = [sum(v[k] for v in messages.values()) for k in ("links_sent", "delivered", "dropped", "broadcasts")]
    rows.append(["**all**", *total])
    return (
        "# Messages\n\n" + _table(["agent", "sent on links", "delivered to it", "dropped", "broadcasts"], rows) + "\n"
    )


def nash_markdown(nash: Mapping[str, Mapping[str, Any]], stability: Mapping[str, Any] | None = None) -> str:
    """Each agent's strategy as it computed it: solver, residual, iterations, distributed or not;
    and ``stability``, what the network-loop check proves for the loop (its verdict and condition)."""
    loop = ""
    if stability is not None:
        loop = f"Network loop: **{stability['verdict']}**: {stability['condition']}\n\n"
    if not nash:
        return "# Nash\n\n" + loop + "No agent's final result was recorded.\n"
    rows = []
    for a, v in sorted(nash.items()):
        res = v.get("residual")
        rows.append(
            [
                a,
                v.get("solver", "?"),
                "-" if res is None else f"{float(res):.2e}",
                v.get("iterations", "-"),
                "yes" if v.get("distributed") else "no",
            ]
        )
    return "# Nash\n\n" + loop + _table(["agent", "solver", "residual", "iterations", "distributed"], rows) + "\n"
