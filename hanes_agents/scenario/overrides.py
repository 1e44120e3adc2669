"""``--set dotted.key=VALUE`` overrides, applied to the raw TOML dict before validation.

Applying them to the raw dict (not to the validated objects) means an override is
checked by exactly the same code as the file, so it cannot smuggle in a value the file
could not hold.  Path segments name table keys; inside the ``agents`` array a segment
is an agent id (``agents.2.x0``), inside any other array a 0-based index.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable, Sequence
from typing import Any

from hanes_agents.scenario.errors import ScenarioError, agent_path, join, listing


def parse_value(text: str) -> Any:
    """``text`` as a TOML value, or the plain string when it is not one (``exact`` -> ``"exact"``)."""
    try:
        return tomllib.loads("v = " + text)["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_override(item: str, file: str) -> tuple[list[str], Any]:
    """Split ``a.b.c=VALUE`` into its key segments and parsed value."""
    key, sep, value = item.partition("=")
    segments = [s.strip() for s in key.split(".")]
    if not sep or not key.strip() or not all(segments):
        raise ScenarioError(file, "--set", f"expected dotted.key=VALUE, got '{item}'")
    return segments, parse_value(value.strip())


def _kind(value: Any) -> str:
    return "an array" if isinstance(value, list) else f"a {type(value).__name__}"


def _failer(file: str, path: str, rest: list[str], item: str) -> Callable[[str], ScenarioError]:
    """Error factory for a segment that cannot be followed; the field is the full key."""
    field = join(path, ".".join(rest)) if path else ".".join(rest)
    return lambda reason: ScenarioError(file, field, f"{reason} (from --set {item})")


def _set_one(raw: dict, segments: list[str], value: Any, item: str, file: str) -> str:
    """Set one override in place; returns the field path the validator will use for it."""
    node: Any = raw
    path = ""
    for depth, seg in enumerate(segments):
        last = depth == len(segments) - 1
        fail = _failer(file, path, segments[depth:], item)

        if isinstance(node, dict):
            slot: Any = seg
            step = join(path, seg)
            if not last and seg not in node:
                if path == "" and seg == "agents":
                    raise fail("there are no [[agents]] to override")
                node[seg] = {}  # missing intermediate tables are created
        elif path == "agents":
            ids = [str(a["id"]) if isinstance(a, dict) and "id" in a else None for a in node]
            if seg not in ids:
                known = listing([i for i in ids if i is not None])
                raise fail(f"no agent with id '{seg}' (ids: {known})")
            slot = ids.index(seg)
            step = agent_path(slot, seg)
        else:
            if not seg.isdigit() or int(seg) >= len(node):
                raise fail(f"'{seg}' is not an index of this {len(node)}-element array (0-based)")
            slot = int(seg)
            step = join(path, slot)
        if last:
            node[slot] = value
            return step
        child = node[slot]
        if not isinstance(child, (dict, list)):
            raise fail(f"'{step}' is {_kind(child)}, not a table or array")
        node, path = child, step
    raise AssertionError("unreachable: segments is never empty")


def apply_overrides(raw: dict, overrides: Sequence[str], file: str) -> list[tuple[str, str]]:
    """Apply ``overrides`` in order (later ones win) to ``raw`` in place.

    Returns ``(field_path, item)`` pairs so a validation error on an overridden field can
    say that the value came from ``--set``.
    """
    applied = []
    for item in overrides:
        segments, value = parse_override(item, file)
        applied.append((_set_one(raw, segments, value, item, file), item))
    return applied


def _plain(field: str) -> str:
    # `agents[1] (id "f1").id` is reported without the id while it is the id that is wrong.
    return re.sub(r' \(id "[^"]*"\)', "", field)


def blame(err: ScenarioError, applied: list[tuple[str, str]]) -> ScenarioError:
    """``err`` with a ``(from --set ...)`` note when it concerns an overridden field."""
    f = _plain(err.field)
    for field, item in reversed(applied):
        path = _plain(field)
        if f == path or f.startswith((path + ".", path + "[")):
            return err.with_note(f"(from --set {item})")
    return err
