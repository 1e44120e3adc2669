"""Spool files laid into the launcher's rows: what the bus did not deliver, the spools have."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.runtime.spool.file import SUFFIX, SpoolError, SpoolRows, read_spool
from hanes_agents.scenario import Scenario


def spool_files(paths: Iterable[Path]) -> list[Path]:
    """Every spool file among ``paths``: a file itself, a directory's ``*.spool`` files."""
    out: list[Path] = []
    for p in paths:
        out += sorted(p.glob(f"*{SUFFIX}")) if p.is_dir() else [p]
    return out


def read_spools(paths: Iterable[Path], sc: Scenario, run_id: str) -> tuple[list[SpoolRows], list[str]]:
    """The spools of run ``run_id`` among ``paths`` (files or directories), and why each other one
    was left out (unreadable, another run's)."""
    spools, refused = [], []
    for p in spool_files(paths):
        try:
            s = read_spool(p, sc)
        except SpoolError as exc:
            refused.append(str(exc))
            continue
        if s.run_id != run_id:
            refused.append(f"{p}: a spool of run {s.run_id!r}, not of {run_id!r}")
            continue
        spools.append(s)
    return spools, refused


def merge(rows: Checkpoints, spools: list[SpoolRows]) -> list[dict[str, Any]]:
    """File every spool's rows into ``rows``; what each one added.

    The launcher's own file first (``upto`` per agent), then each process's by its life, so a
    restarted process's rows replace its earlier life's from the step it rejoined on.
    """
    merged = []
    for s in sorted(spools, key=lambda s: (s.upto is None, s.host, s.life)):
        before = {a: rows.upto.get(a, -1) for a in s.ids}
        for q, a in enumerate(s.ids):
            last = s.last_of(a)
            if last < s.first:
                continue
            n = last - s.first + 1
            rows.file(
                {"ids": [a], "first": s.first, "final": False, **{k: v[:n, q : q + 1] for k, v in s.rows.items()}}
            )
        merged.append(
            {
                "file": str(s.path),
                "host": s.host,
                "life": s.life,
                "first": s.first,
                "done_to": s.done_to,
                "added": {a: rows.upto.get(a, -1) - before[a] for a in s.ids if rows.upto.get(a, -1) > before[a]},
            }
        )
    return merged
