"""``hanes report A.rrd B.rrd``: runs side by side, from their recordings alone."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hanes_agents.recording.reader import read_rrd
from hanes_agents.recording.report import rebuild, report

# (label, how to read it off a report); the rows of the side-by-side table
ROWS: tuple[tuple[str, Any], ...] = (
    ("scenario", lambda r: r["scenario"]),
    ("seed", lambda r: r["seed"]),
    ("solver", lambda r: r["nash"].get("solver")),
    ("mode", lambda r: r["mode"]),
    ("complete", lambda r: r["complete"]),
    ("t_conv [s]", lambda r: r.get("t_conv")),
    ("|e_final|", lambda r: r.get("e_final")),
    ("jumps", lambda r: len(r["jumps"])),
    ("mode switches", lambda r: len(r["mode_switches"])),
    ("declined jumps", lambda r: sum((r.get("declined_jumps") or {}).values())),
    ("messages sent", lambda r: r["messages"]["sent"]),
    ("delivered", lambda r: r["messages"]["delivered"]),
    ("dropped", lambda r: r["messages"]["dropped"]),
    ("team cost", lambda r: r.get("team_cost")),
    ("recorder missing", lambda r: (r["recorder"] or {}).get("missing")),
)


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def compare(paths: list[Path], plot: Path | None = None) -> dict[str, Any]:
    """Each recording's report, and with ``plot`` an overlay figure of their states and errors."""
    reports = [report(p) for p in paths]
    out: dict[str, Any] = {"runs": [str(p) for p in paths], "reports": reports}
    if plot is not None:
        from hanes_agents.results import plots

        runs = []
        for p in paths:
            sc, res, _ = rebuild(read_rrd(p, repair=True))
            runs.append((p.parent.name or p.stem, sc, res))
        plots.overlay(runs, plot)
        out["plot"] = str(plot)
    return out


def format_comparison(c: dict[str, Any]) -> str:
    """The table: one row per metric, one column per run (named by its directory)."""
    names = [Path(p).parent.name or Path(p).name for p in c["runs"]]
    cells = [[label] + [_cell(get(r)) for r in c["reports"]] for label, get in ROWS]
    head = ["", *names]
    widths = [max(len(row[q]) for row in [head, *cells]) for q in range(len(head))]
    lines = ["  ".join(h.ljust(w) if q == 0 else h.rjust(w) for q, (h, w) in enumerate(zip(head, widths, strict=True)))]
    for row in cells:
        lines.append(
            "  ".join(v.ljust(w) if q == 0 else v.rjust(w) for q, (v, w) in enumerate(zip(row, widths, strict=True)))
        )
    if "plot" in c:
        lines.append(f"wrote {c['plot']}")
    return "\n".join(lines)
