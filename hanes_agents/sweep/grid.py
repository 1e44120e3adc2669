"""``hanes sweep``: the grid — ``--grid`` parsing, aliases, validation and run names.

A grid parameter is a name (an alias or a scenario override key) and its value texts;
every combination of values and every seed is one :class:`Task`.  The values are not
parsed here: :func:`validate` loads the scenario at every grid point, so a bad name or
value is the loader's usual one-line error, reworded to point at ``--grid``.
"""

from __future__ import annotations

import hashlib
import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

#: ``--grid`` short names -> scenario override keys (anything else is taken as a key itself).
ALIASES: dict[str, str] = {
    "loss": "faults.default.loss",
    "delay": "faults.default.delay",
    "jitter": "faults.default.jitter",
    "trigger": "trigger.rule",
}

#: results.csv columns after the grid parameters (so no grid parameter may take these names).
COLUMNS = (
    "seed",
    "status",
    "t_conv",
    "e_final",
    "jumps",
    "sent",
    "dropped",
    "delivered",
    "broadcasts",
    "wall_s",
    "stability",
    "run",
)
_RESERVED = set(COLUMNS)


@dataclass(frozen=True)
class Param:
    name: str  # as the user wrote it: the results.csv column
    key: str  # scenario override key
    values: tuple[str, ...]  # value texts, as written (parsed by load_scenario like --set values)


@dataclass
class Task:
    name: str
    point: tuple[str, ...]  # one value text per grid parameter
    seed: int
    overrides: list[str]  # the base --set items, then the grid's, then seed=
    dir: Path
    fingerprint: str
    status: str = "incomplete"


def split_values(text: str) -> list[str]:
    """``0,0.1,[1.0, 2.0],"a,b"`` -> the comma-separated items, commas inside [] {} or quotes kept."""
    out: list[str] = []
    cur: list[str] = []
    depth = 0
    quote: str | None = None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_grid(items: Sequence[str], file: str) -> list[Param]:
    """``--grid NAME=V1,V2,...`` items -> parameters (syntax only; values are checked by loading)."""
    from hanes_agents.scenario import ScenarioError

    params: list[Param] = []
    for item in items:
        name, sep, rest = item.partition("=")
        name = name.strip()
        if not sep or not name or not rest.strip():
            raise ScenarioError(file, "--grid", f"expected NAME=V1,V2,..., got '{item}'")
        if name in _RESERVED:
            hint = "; use --seeds K or --seed-list" if name == "seed" else ""
            raise ScenarioError(file, "--grid", f"'{name}' cannot be a grid parameter{hint} (from --grid {item})")
        if any(p.name == name for p in params):
            raise ScenarioError(file, "--grid", f"'{name}' is given twice (from --grid {item})")
        key = ALIASES.get(name, name)
        if any(p.key == key for p in params):
            raise ScenarioError(
                file, "--grid", f"'{name}' sets {key}, which another --grid already sets (from --grid {item})"
            )
        values = split_values(rest)
        if any(v == "" for v in values):
            raise ScenarioError(file, "--grid", f"empty value in '{item}'")
        dup = sorted({v for v in values if values.count(v) > 1})
        if dup:
            raise ScenarioError(file, "--grid", f"value '{dup[0]}' listed twice (from --grid {item})")
        params.append(Param(name, key, tuple(values)))
    return params


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)


def run_name(params: Sequence[Param], point: Sequence[str], seed: int) -> str:
    """``loss=0.1,delay=5,seed=3``; sanitised for file names (plus a short hash when that changed it)."""
    raw = ",".join([f"{p.name}={v}" for p, v in zip(params, point, strict=True)] + [f"seed={seed}"])
    safe = _safe(raw)
    if safe != raw or len(safe) > 150:
        safe = safe[:150] + "~" + hashlib.sha1(raw.encode()).hexdigest()[:8]
    return safe


def _grid_error(err, params: Sequence[Param], point: Sequence[str]):
    """A loader error about a grid item, reworded to point at ``--grid`` rather than ``--set``."""
    from hanes_agents.scenario import ScenarioError, suggest

    reason = err.reason
    for p, v in zip(params, point, strict=True):
        note = f"(from --set {p.key}={v})"
        if reason.endswith(note):
            reason = reason[: -len(note)] + f"(from --grid {p.name}={v})"
            if p.name == p.key and "." not in p.name and "unknown key" in reason:
                reason += f"; --grid aliases: {', '.join(sorted(ALIASES))}{suggest(p.name, ALIASES)}"
            return ScenarioError(err.file, err.field, reason)
    return err


def validate(scenario: Path, base: Sequence[str], params: Sequence[Param], seed: int | None):
    """Load the scenario at every grid point (raises the first ScenarioError); returns the base scenario."""
    from hanes_agents.scenario import ScenarioError, load_scenario

    seed_item = [] if seed is None else [f"seed={seed}"]
    sc = load_scenario(scenario, list(base) + seed_item)
    for point in itertools.product(*(p.values for p in params)):
        items = [f"{p.key}={v}" for p, v in zip(params, point, strict=True)]
        try:
            load_scenario(scenario, list(base) + items + seed_item)
        except ScenarioError as err:
            raise _grid_error(err, params, point) from None
    return sc
