"""A run directory's ``spool/``: the agent processes' spools, what the run was, and, after a
run that did not complete, the launcher's own view of it (for ``hanes collect``).

* ``run.json``: the run id and the scenario (its file, the overrides, the file's SHA-256),
  written before any process starts, so even a killed launcher's run can be collected;
* ``<host>.spool``: each agent process's rows (:mod:`.file`), those the launcher started;
* ``launcher.spool`` and ``launcher.msgpack``: after an incomplete run, every row the
  launcher had (bus and spools merged), and the results, why the run ended, who was gone.

A complete run needs none of it: the launcher removes the directory once ``trajectory.npz``
holds every result.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.runtime.spool.file import write_spool

RUN_FILE = "run.json"
VIEW_ROWS = "launcher.spool"
VIEW_FILE = "launcher.msgpack"


def spool_dir(out_dir: Path) -> Path:
    return out_dir / "spool"


def file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_run_record(d: Path, run_id: str, scenario: Path, overrides: list[str]) -> None:
    d.mkdir(parents=True, exist_ok=True)
    rec = {"run": run_id, "scenario": str(scenario.resolve()), "overrides": overrides, "sha256": file_digest(scenario)}
    (d / RUN_FILE).write_text(json.dumps(rec, indent=1) + "\n")


def read_run_record(d: Path) -> dict[str, Any]:
    """The run's record; ``ValueError`` with the file and the reason when it cannot be read."""
    path = d / RUN_FILE
    try:
        rec = json.loads(path.read_text())
        if not isinstance(rec, dict):
            raise ValueError("not a JSON object")
        return {
            "run": str(rec["run"]),
            "scenario": Path(rec["scenario"]),
            "overrides": [str(o) for o in rec["overrides"]],
            "sha256": str(rec["sha256"]),
        }
    except FileNotFoundError:
        raise ValueError(f"{path}: missing (not a hanes run directory with spooled rows)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: cannot be read ({exc})") from None


@dataclass
class LauncherView:
    """What the launcher knew when it wrote an incomplete run."""

    results: dict[str, bytes]  # agent -> its result message, as received
    reason: str | None
    gone: set[str]
    planned_down: set[str]


def save_view(d: Path, run_id: str, rows: Checkpoints, view: LauncherView) -> None:
    ids = [a.id for a in rows.sc.agents]
    write_spool(d / VIEW_ROWS, rows.sc, run_id, "launcher", rows.rec, ids, {a: rows.upto.get(a, -1) for a in ids})
    body = {
        "run": run_id,
        "results": view.results,
        "reason": view.reason,
        "gone": sorted(view.gone),
        "planned_down": sorted(view.planned_down),
    }
    tmp = d / (VIEW_FILE + ".partial")
    tmp.write_bytes(msgpack.packb(body))
    tmp.replace(d / VIEW_FILE)


def load_view(d: Path) -> LauncherView | None:
    """The launcher's view (None: it wrote none, e.g. it was killed)."""
    path = d / VIEW_FILE
    if not path.exists():
        return None
    try:
        body = msgpack.unpackb(path.read_bytes())
        return LauncherView(
            results={str(a): bytes(b) for a, b in body["results"].items()},
            reason=body["reason"],
            gone={str(a) for a in body["gone"]},
            planned_down={str(a) for a in body["planned_down"]},
        )
    except (OSError, ValueError, KeyError, TypeError, msgpack.UnpackException) as exc:
        raise ValueError(f"{path}: cannot be read ({exc})") from None
