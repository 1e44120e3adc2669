"""A TOML table with its field path, and the typed getters that validate as they read.

Every getter raises :class:`~hanes_agents.scenario.errors.ScenarioError` naming the file,
the field (in the file's own names) and the reason; the section parsers (the
``*_section`` modules, assembled by :mod:`~hanes_agents.scenario.loader`) are written with
them and with the checks shared between sections at the end of this module.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from hanes_agents.scenario.errors import ScenarioError, join, listing, suggest, unknown_key

REQUIRED: Any = object()  # sentinel default: the key must be present


def describe(v: Any) -> str:
    """A raw TOML value as a user would call it."""
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, str):
        return f"string '{v}'"
    if isinstance(v, int):
        return f"integer {v}"
    if isinstance(v, float):
        return f"float {v:g}"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


def _bounds(x: float, gt=None, ge=None, lt=None, le=None) -> str | None:
    """Why ``x`` violates the bounds, or None."""
    lo, lo_open = (gt, True) if gt is not None else (ge, False)
    hi, hi_open = (lt, True) if lt is not None else (le, False)
    bad = (lo is not None and (x <= lo if lo_open else x < lo)) or (hi is not None and (x >= hi if hi_open else x > hi))
    if not bad:
        return None
    if lo is not None and hi is not None:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        return f"must lie in {rng}, got {x:g}"
    if lo is not None:
        return f"must be {'>' if lo_open else '>='} {lo:g}, got {x:g}"
    return f"must be {'<' if hi_open else '<='} {hi:g}, got {x:g}"


def choice(value: str, choices: Iterable[str]) -> str:
    choices = list(choices)
    return f"must be one of {', '.join(repr(c) for c in choices)}, got '{value}'{suggest(value, choices)}"


def unknown_id(value: str, ids: Sequence[str]) -> str:
    return f"no agent with id '{value}'{suggest(value, ids)}; ids: {listing(list(ids))}"


class Table:
    """One raw TOML table plus its path, so every typed read can name the field it failed on.

    ``where`` maps keys to a different path: an agent's values inherited from
    ``[defaults]`` are reported as ``defaults.KEY``, where the user wrote them.
    """

    def __init__(self, data: dict, path: str, file: str, where: dict[str, str] | None = None) -> None:
        self.data, self.path, self.file, self.where = data, path, file, where or {}

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def field(self, key: str | None) -> str:
        if key is None:
            return self.path
        return self.where.get(key) or join(self.path, key)

    def error(self, key: str | None, reason: str) -> ScenarioError:
        return ScenarioError(self.file, self.field(key), reason)

    def check_keys(self, allowed: Iterable[str]) -> None:
        allowed = tuple(allowed)
        for key in self.data:
            if key not in allowed:
                raise self.error(key, unknown_key(key, allowed))

    def raw(self, key: str, default: Any) -> Any:
        if key in self.data:
            return self.data[key]
        if default is REQUIRED:
            raise self.error(key, "required")
        return default

    def table(self, key: str) -> Table:
        v = self.raw(key, {})
        if not isinstance(v, dict):
            raise self.error(key, f"expected a table, got {describe(v)}")
        return Table(v, self.field(key), self.file)

    def tables(self, key: str, required: bool = False) -> list[Table]:
        v = self.raw(key, REQUIRED if required else [])
        if not isinstance(v, list) or not all(isinstance(e, dict) for e in v):
            raise self.error(key, f"expected an array of tables ([[{key}]]), got {describe(v)}")
        return [Table(e, join(self.field(key), i), self.file) for i, e in enumerate(v)]

    # -- scalars ---------------------------------------------------------------------
    def get_str(self, key: str, default: Any, choices: Iterable[str] | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {describe(v)}")
        if choices is not None and v not in choices:
            raise self.error(key, choice(v, choices))
        return v

    def get_bool(self, key: str, default: Any) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected a boolean (true or false), got {describe(v)}")
        return v

    def get_int(self, key: str, default: Any, **bounds: float) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {describe(v)}")
        if (why := _bounds(v, **bounds)) is not None:
            raise self.error(key, why)
        return v

    def get_float(self, key: str, default: Any, **bounds: float) -> float:
        x = number(self.raw(key, default), self.file, self.field(key))
        if (why := _bounds(x, **bounds)) is not None:
            raise self.error(key, why)
        return x

    # -- arrays ----------------------------------------------------------------------
    def vector(self, key: str, default: Any, length: int, what: str = "") -> np.ndarray:
        """A flat list of ``length`` numbers (a bare number when ``length`` is 1)."""
        v = self.raw(key, default)
        if isinstance(v, np.ndarray):
            return v
        f = self.field(key)
        if not isinstance(v, list):
            if length == 1 and not isinstance(v, (dict, str)):
                return np.array([number(v, self.file, f)])
            raise self.error(key, f"expected an array of {length} numbers, got {describe(v)}")
        if len(v) != length:
            raise self.error(key, f"wrong length: expected {length}{what} entries, got {len(v)}")
        return np.array([number(x, self.file, join(f, i)) for i, x in enumerate(v)])

    def matrix(
        self, key: str, default: Any, rows: int | None = None, cols: int | None = None, what: str = ""
    ) -> np.ndarray:
        """A nested list (one inner list per row); a bare number is a 1 x 1 matrix."""
        v = self.raw(key, default)
        if isinstance(v, np.ndarray):
            return v
        f = self.field(key)
        if not isinstance(v, list):
            if isinstance(v, (dict, str)):
                raise self.error(key, f"expected a matrix (array of rows), got {describe(v)}")
            v = [[v]]
        if not v or not all(isinstance(r, list) for r in v):
            raise self.error(
                key,
                "expected a matrix as a nonempty array of rows, e.g. [[1.0, 0.0], [0.0, 1.0]]"
                + ("; a flat list is not a matrix (write [[a], [b]] for a column)" if v else ""),
            )
        if len({len(r) for r in v}) != 1 or not v[0]:
            raise self.error(key, f"rows must be nonempty and equally long, got lengths {[len(r) for r in v]}")
        M = np.array([[number(x, self.file, f"{f}[{i}][{j}]") for j, x in enumerate(r)] for i, r in enumerate(v)])
        if (rows is not None and M.shape[0] != rows) or (cols is not None and M.shape[1] != cols):
            want = f"{rows if rows is not None else '*'} x {cols if cols is not None else '*'}"
            raise self.error(key, f"wrong shape: expected {want}{what}, got {M.shape[0]} x {M.shape[1]}")
        return M


# The magnitudes a scenario number may have (0 aside); see number.
MIN_MAGNITUDE = 1e-30
MAX_MAGNITUDE = 1e30


def number(v: Any, file: str, field: str) -> float:
    # bool is an int subclass in Python; TOML users never mean true == 1.
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(file, field, f"expected a number, got {describe(v)}")
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float range
        raise ScenarioError(file, field, f"must be finite, got an integer of {len(str(abs(v)))} digits") from None
    if not math.isfinite(x):
        raise ScenarioError(file, field, f"must be finite, got {v}")
    if x != 0.0 and not MIN_MAGNITUDE <= abs(x) <= MAX_MAGNITUDE:
        # products of a few such numbers over- or underflow float64 in the solvers
        raise ScenarioError(
            file, field, f"{x:g} is outside [{MIN_MAGNITUDE:g}, {MAX_MAGNITUDE:g}] in magnitude: rescale the units"
        )
    return x


def agent_ref(t: Table, key: str, ids: Sequence[str]) -> int:
    """Index of the agent named by ``t[key]`` (ids may be written as integers, like in [[agents]])."""
    v = t.raw(key, REQUIRED)
    if isinstance(v, bool) or not isinstance(v, (str, int)):
        raise t.error(key, f"expected an agent id, got {describe(v)}")
    if str(v) not in ids:
        raise t.error(key, unknown_id(str(v), ids))
    return ids.index(str(v))


def id_index(t: Table, field: str, v: str, ids: Sequence[str]) -> int:
    """Index of agent id ``v`` found inside a list at ``t[field]``."""
    if v not in ids:
        raise t.error(field, unknown_id(v, ids))
    return ids.index(v)


# -- checks shared by the section parsers ---------------------------------------------------
SYM_TOL = 1e-12  # relative asymmetry / negative-eigenvalue tolerance


def symmetric(t: Table, key: str, M: np.ndarray, name: str) -> np.ndarray:
    """``M`` (read from ``t[key]``) with rounding-level asymmetry removed; an error if it is not symmetric."""
    asym = float(np.abs(M - M.T).max())
    if asym > SYM_TOL * float(np.abs(M).max()):
        raise t.error(key, f"{name} is not symmetric: max |{name} - {name}^T| = {asym:.3g}")
    return (M + M.T) / 2  # remove rounding-level asymmetry so eigvalsh is exact


def psd(t: Table, key: str, M: np.ndarray, name: str) -> np.ndarray:
    """:func:`symmetric`, and an error if ``M`` is not positive semidefinite."""
    M = symmetric(t, key, M, name)
    lam = np.linalg.eigvalsh(M)
    if lam[0] < -SYM_TOL * float(np.abs(lam).max()):
        raise t.error(key, f"{name} is not positive semidefinite: smallest eigenvalue {lam[0]:.6g}")
    return M


def kind_params(t: Table, kind: str, params: dict[str, tuple[str, ...]]) -> None:
    """Reject parameters that belong to a different ``kind``."""
    for key in t.data:
        if any(key in p for p in params.values()) and key not in params[kind]:
            raise t.error(key, f"not a parameter of kind '{kind}' (allowed: {', '.join(params[kind]) or 'none'})")
