"""``hanes sweep``: state on disk — the manifest (``DIR/sweep.json``) and which runs are done.

Resume works per run: a run is done when its ``run.json`` carries the same fingerprint
(scenario contents, overrides, engine) and status ok, and its ``metrics.json`` is
complete.  The manifest only guards against mixing two different sweeps in one DIR.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hanes_agents.sweep.grid import Param, Task

MANIFEST = "sweep.json"
RUN_INFO = "run.json"  # per run: parameters, fingerprint, status (written by the sweep)
_COMPARED = ("scenario_sha256", "overrides", "grid", "seeds", "engine")  # what makes two sweeps the same


def run_fingerprint(scenario_sha: str, overrides: Sequence[str], engine: str) -> str:
    data = json.dumps({"scenario_sha256": scenario_sha, "overrides": list(overrides), "engine": engine}, sort_keys=True)
    return hashlib.sha256(data.encode()).hexdigest()[:16]


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def metrics_complete(m: Any) -> bool:
    """A finished run's metrics: both engines mark a run that ended early ``"complete": false``."""
    return (
        isinstance(m, dict)
        and m.get("complete", True) is True
        and all(k in m for k in ("t_conv", "e_final", "messages"))
    )


def is_done(task: Task) -> bool:
    info = read_json(task.dir / RUN_INFO)
    if not isinstance(info, dict) or info.get("fingerprint") != task.fingerprint or info.get("status") != "ok":
        return False
    return metrics_complete(read_json(task.dir / "metrics.json"))


def write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def make_manifest(args: argparse.Namespace, sha: str, params: Sequence[Param], seeds: Sequence[int]) -> dict[str, Any]:
    return {
        "format": 1,
        "scenario": str(args.scenario),
        "scenario_sha256": sha,
        "overrides": list(args.overrides),
        "grid": [{"name": p.name, "key": p.key, "values": list(p.values)} for p in params],
        "seeds": list(seeds),
        "engine": args.engine,
    }


def check_manifest(path: Path, new: dict[str, Any], force: bool) -> str | None:
    """None if ``path`` is absent or describes the same sweep (or ``force``), else why not."""
    old = read_json(path)
    if old is None or force:
        return None
    if not isinstance(old, dict):
        return "is not a sweep manifest"
    diff = [k for k in _COMPARED if old.get(k) != new.get(k)]
    if not diff:
        return None
    what = {
        "scenario_sha256": "the scenario file's contents",
        "overrides": "the --set items",
        "grid": "the grid",
        "seeds": "the seeds",
        "engine": "the engine",
    }
    return (
        f"holds a different sweep (changed: {', '.join(what[k] for k in diff)}); "
        "re-run with --force to replace it (runs whose own parameters are unchanged are kept), or use another --out"
    )
