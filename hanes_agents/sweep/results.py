"""``hanes sweep``: the results — ``results.csv`` rows, the printed summary table and ``summary.png``.

Only ok runs contribute numbers; failed and incomplete runs are rows with their status
and empty metrics.  scipy and matplotlib are imported when needed, not at module level.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hanes_agents.sweep.grid import COLUMNS, Param, Task
from hanes_agents.sweep.resume import read_json


def result_row(params: Sequence[Param], task: Task) -> dict[str, Any]:
    row: dict[str, Any] = {p.name: v for p, v in zip(params, task.point, strict=True)}
    row.update(seed=task.seed, status=task.status, run=task.name)
    m = read_json(task.dir / "metrics.json") if task.status == "ok" else None
    if isinstance(m, dict):
        msgs = m.get("messages") or {}
        bc = msgs.get("broadcasts")
        row.update(
            t_conv=m.get("t_conv"),
            e_final=m.get("e_final"),
            jumps=m.get("jump_count", len(m.get("jumps") or [])),
            sent=msgs.get("sent"),
            dropped=msgs.get("dropped"),
            delivered=msgs.get("delivered"),
            broadcasts=sum(bc.values()) if isinstance(bc, dict) else bc,
            wall_s=m.get("wall_s"),
            # what the network check proves for this run's loop (proven, necessary only, ...)
            stability=((m.get("nash") or {}).get("stability") or {}).get("verdict"),
        )
    return row


def write_csv(path: Path, params: Sequence[Param], rows: Sequence[dict[str, Any]]) -> None:
    cols = [p.name for p in params] + list(COLUMNS)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: "" if r.get(c) is None else r[c] for c in cols})
    tmp.replace(path)


def _mean(xs: Sequence[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "-" if x is None else format(x, spec)


def summary_table(params: Sequence[Param], rows: Sequence[dict[str, Any]]) -> str:
    """Per grid point: runs ok of all, converged, mean t_conv (of the converged), e_final, sent,
    dropped, and the stability verdicts of its runs."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[p.name] for p in params), []).append(r)
    head = [p.name for p in params] + ["n", "failed", "conv", "t_conv", "e_final", "sent", "dropped", "stability"]
    lines = [head]
    for point, rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        conv = [r["t_conv"] for r in ok if r.get("t_conv") is not None]
        lines.append(
            list(point)
            + [
                f"{len(ok)}/{len(rs)}",
                str(sum(r["status"] == "failed" for r in rs)),
                f"{len(conv)}/{len(ok)}",
                _fmt(_mean(conv), ".3f"),
            ]
            + [
                _fmt(_mean([r[k] for r in ok if r.get(k) is not None]), spec)
                for k, spec in (("e_final", ".3g"), ("sent", ".6g"), ("dropped", ".6g"))
            ]
            + ["/".join(sorted({r["stability"] for r in ok if r.get("stability")})) or "-"]
        )
    widths = [max(len(str(line[i])) for line in lines) for i in range(len(head))]
    return "\n".join("  ".join(str(c).rjust(w) for c, w in zip(line, widths, strict=True)) for line in lines)


# -- the summary plot -------------------------------------------------------------------------


def _ci(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % t-interval (0 for a single value)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    from scipy import stats

    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)


def _numeric(texts: Sequence[str]) -> list[float] | None:
    from hanes_agents.scenario import parse_value

    vals = [parse_value(t) for t in texts]
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return [float(v) for v in vals]
    return None


def _band(ax, rows, xp, xs_text, xpos, gp, g, key, colour, style, label) -> bool:
    """Mean of ``key`` over the ok runs at each x (and group value ``g``), with its 95 % interval."""
    mx, lo, hi, mean = [], [], [], []
    for x, xt in zip(xpos, xs_text, strict=True):
        vals = [
            float(r[key])
            for r in rows
            if r["status"] == "ok"
            and r.get(key) is not None
            and (xp is None or r[xp.name] == xt)
            and (gp is None or r[gp.name] == g)
        ]
        if vals:
            m, h = _ci(vals)
            mx.append(x)
            mean.append(m)
            lo.append(m - h)
            hi.append(m + h)
    if mx:
        ax.plot(mx, mean, marker="o", linestyle=style, color=colour, label=label)
        ax.fill_between(mx, lo, hi, color=colour, alpha=0.2, linewidth=0)
    return bool(mx)


def summary_plot(path: Path, params: Sequence[Param], rows: Sequence[dict[str, Any]], title: str) -> None:
    """t_conv and messages sent against the first grid parameter, one line per value of the second."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if params:
        xp = params[0]
        xs_text = list(xp.values)
        xlabel = xp.name if xp.name == xp.key else f"{xp.name} ({xp.key})"
    else:
        xp, xs_text, xlabel = None, ["all"], "(no grid)"
    num = _numeric(xs_text)
    xpos = num if num is not None else list(range(len(xs_text)))
    gp = params[1] if len(params) > 1 else None
    pooled = [p.name for p in params[2:]]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    panels = (
        (axes[0], "t_conv", "t_conv [s] (converged runs)"),
        (axes[1], "sent", "messages sent (solid), delivered (dashed)"),
    )
    for ax, key, ylabel in panels:
        drawn = False
        for i, g in enumerate(gp.values if gp else [None]):
            colour = f"C{i % 10}"
            if key == "sent":
                _band(ax, rows, xp, xs_text, xpos, gp, g, "delivered", colour, "--", None)
            drawn |= _band(ax, rows, xp, xs_text, xpos, gp, g, key, colour, "-", f"{gp.name}={g}" if gp else "mean")
        if not drawn:
            ax.text(
                0.5,
                0.5,
                "no run converged" if key == "t_conv" else "no successful run",
                transform=ax.transAxes,
                ha="center",
                color="0.4",
            )
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        if num is None:
            ax.set_xticks(xpos, xs_text)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", title="mean, 95 % CI")
    sub = f"; pooled over {', '.join(pooled)}" if pooled else ""
    fig.suptitle(f"{title}{sub}", fontsize="medium")
    fig.savefig(path, dpi=110)
    plt.close(fig)
