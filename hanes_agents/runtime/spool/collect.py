"""``hanes collect``: a run that did not complete, with the spools of processes elsewhere added.

A run whose router died, or whose launcher was killed, leaves on its machine ``RUN_DIR/spool``
(:mod:`.run_dir`): what the run was, the rows and results the launcher had, and the spools of
the processes it started.  Hosts on other machines keep their own (``hanes host --spool``).
Copied here and collected, their rows complete the trajectory as far as every agent got.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hanes_agents.results import partial_metrics, write_json, write_trajectory_npz
from hanes_agents.runtime.agent_result import AgentResult
from hanes_agents.runtime.assemble import trajectory
from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.runtime.spool.merge import merge, read_spools
from hanes_agents.runtime.spool.run_dir import (
    LauncherView,
    file_digest,
    load_view,
    read_run_record,
    save_view,
    spool_dir,
)
from hanes_agents.scenario import Scenario, load_scenario
from hanes_bus import codec

NO_LAUNCHER = "the launcher ended before it wrote the run (rows collected from the spools)"


class CollectError(ValueError):
    """The run directory or a spool cannot be collected: the message names the file and why."""


@dataclass(frozen=True)
class Collected:
    before: int  # the last step every agent completed, before (-1: none; the launcher wrote nothing)
    after: int
    merged: list[dict[str, Any]]
    refused: list[str]
    metrics: dict[str, Any]


def _scenario(d: Path) -> tuple[Scenario, str]:
    try:
        rec = read_run_record(d)
    except ValueError as exc:
        raise CollectError(str(exc)) from None
    path = rec["scenario"]
    if not path.exists():
        raise CollectError(f"{d / 'run.json'}: the run's scenario {path} is gone")
    if file_digest(path) != rec["sha256"]:
        raise CollectError(f"{path}: changed since the run (its SHA-256 is not the one in {d / 'run.json'})")
    return load_scenario(path, rec["overrides"]), rec["run"]


def _results(sc: Scenario, view: LauncherView | None) -> dict[str, AgentResult]:
    out = {}
    for aid, data in (view.results if view is not None else {}).items():
        out[aid] = AgentResult.from_body(sc, codec.decode(data).body)  # checked when the launcher took it
    return out


def collect(run_dir: Path, extra: list[Path]) -> Collected:
    """Merge the spools ``extra`` (files or directories) into the incomplete run in ``run_dir``
    and write its ``trajectory.npz`` and ``metrics.json`` again."""
    d = spool_dir(run_dir)
    sc, run_id = _scenario(d)
    try:
        view = load_view(d)
    except ValueError as exc:
        raise CollectError(str(exc)) from None
    for p in extra:
        if not p.exists():
            raise CollectError(f"{p}: no such file or directory")
    given, wrong = read_spools(extra, sc, run_id)
    if wrong:  # asked for by name: nothing is written
        raise CollectError(wrong[0])
    spools, refused = read_spools([d], sc, run_id)
    spools += [s for s in given if s.path.resolve() not in {t.path.resolve() for t in spools}]
    rows = Checkpoints(sc)
    merged = merge(rows, spools)
    results = _results(sc, view)
    reason = view.reason if view is not None else NO_LAUNCHER
    gone = view.gone if view is not None else set()
    planned_down = view.planned_down if view is not None else set()
    res, _, done_to = trajectory(sc, results, rows, gone, planned_down, reason or NO_LAUNCHER)
    mpath = run_dir / "metrics.json"
    try:
        old: dict[str, Any] = json.loads(mpath.read_text()) if mpath.exists() else {}
    except (OSError, ValueError) as exc:
        raise CollectError(f"{mpath}: cannot be read ({exc})") from None
    before = int(old.get("complete_to_step", -1))
    m = {**old, **partial_metrics(sc, res, old.get("nash", {"solver": sc.game.solver}), old.get("mode", "lockstep"))}
    m["agent_steps"] = done_to
    m["run_id"] = run_id
    m["collected"] = {"complete_to_before": before, "merged": merged, "refused": refused}
    write_trajectory_npz(run_dir / "trajectory.npz", res, [a.id for a in sc.agents], sc.hybrid.dwell)
    write_json(mpath, m)
    # the directory holds every row now, for a later collect of spools that come after
    save_view(d, run_id, rows, LauncherView(view.results if view else {}, reason, gone, planned_down))
    return Collected(before, int(m["complete_to_step"]), merged, refused, m)
