"""Small checks for message bodies: what a field must be, said as a reason when it is not.

The runtime describes each kind of message with these (``hanes_agents.runtime.messages``);
:class:`hanes_bus.codec.Decoder` runs the description on every message that decoded, so a
handler only ever sees bodies of the right types, shapes and ranges.  Each check returns
``None`` when the value is fine and a short reason otherwise; none of them raises.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Container, Mapping
from typing import Any

import numpy as np

Check = Callable[[Any], str | None]


def integer(lo: int | None = None, hi: int | None = None) -> Check:
    def check(v: Any) -> str | None:
        if type(v) is not int:
            return "not an integer"
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            return f"{v} outside [{lo}, {hi}]"
        return None

    return check


def number(lo: float | None = None) -> Check:
    """A finite float (an int is fine too)."""

    def check(v: Any) -> str | None:
        if type(v) not in (float, int) or not math.isfinite(v):
            return "not a finite number"
        if lo is not None and v < lo:
            return f"{v} below {lo}"
        return None

    return check


def text(max_len: int) -> Check:
    def check(v: Any) -> str | None:
        if type(v) is not str:
            return "not a string"
        return f"{len(v)} characters (at most {max_len})" if len(v) > max_len else None

    return check


def boolean(v: Any) -> str | None:
    return None if type(v) is bool else "not a boolean"


def one_of(allowed: Container[Any], what: str = "value") -> Check:
    def check(v: Any) -> str | None:
        try:
            ok = v in allowed
        except TypeError:  # an unhashable value against a set
            ok = False
        return None if ok else f"unknown {what} {v!r}"[:120]

    return check


def list_of(item: Check, max_len: int, exact: int | None = None) -> Check:
    def check(v: Any) -> str | None:
        if type(v) is not list:
            return "not a list"
        if len(v) > max_len or (exact is not None and len(v) != exact):
            return f"{len(v)} items"
        for x in v:
            if (why := item(x)) is not None:
                return why
        return None

    return check


def ids_of(allowed: set[str], max_len: int) -> Check:
    """A list of at most ``max_len`` strings, each in ``allowed`` (a message names its agents
    this way: checked with one set operation, not a call per id)."""

    def check(v: Any) -> str | None:
        if type(v) is not list:
            return "not a list"
        if len(v) > max_len:
            return f"{len(v)} items"
        try:
            ok = allowed.issuperset(v)
        except TypeError:  # an unhashable item
            ok = False
        if ok and all(type(x) is str for x in v):  # not a str subclass equal to an id
            return None
        bad = next(x for x in v if type(x) is not str or x not in allowed)
        return "not a string" if type(bad) is not str else f"unknown agent id {bad!r}"[:120]

    return check


def array(shape: tuple[int | None, ...], kinds: str = "f", finite: bool = True) -> Check:
    """A numpy array of dtype kind in ``kinds`` and this shape (``None``: any length on that axis)."""

    def check(v: Any) -> str | None:
        if type(v) is not np.ndarray or v.dtype.kind not in kinds:
            return "not a numeric array"
        if v.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, v.shape, strict=True)):
            return f"shape {v.shape}, expected {tuple('*' if s is None else s for s in shape)}"
        if finite and v.dtype.kind in "fc" and not np.isfinite(v).all():
            return "non-finite values"
        return None

    return check


def fields(spec: Mapping[str, Check], optional: Mapping[str, Check] | None = None) -> Check:
    """A dict with every key of ``spec`` (and maybe those of ``optional``), each passing its check."""

    def check(body: Any) -> str | None:
        if type(body) is not dict:
            return "body is not a map"
        for key, c in spec.items():
            if key not in body:
                return f"no field {key!r}"
            if (why := c(body[key])) is not None:
                return f"{key}: {why}"
        for key, c in (optional or {}).items():
            if key in body and (why := c(body[key])) is not None:
                return f"{key}: {why}"
        return None

    return check
