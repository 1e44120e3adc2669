"""Scenario loader: TOML file -> validated :class:`~hanes_agents.scenario.model.Scenario`.

All checking happens here, once, so downstream code can trust the model objects.  Every
failure is a :class:`ScenarioError` naming the file, the field (in the file's own names)
and the reason.  See ``docs/scenario-format.md`` for the format.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from hanes_bus.faults import AGENT_FAULT_KINDS, JITTER_KINDS, AgentFault, FaultModel, GilbertElliott, LinkFault, Outage

from ..graph import unreachable_from_reference
from ..lti import uncontrollable_unstable_modes
from .errors import ScenarioError, agent_path, join, suggest, unknown_key
from .model import (
    LEADER_POLICIES,
    Emergency,
    CONSTRAINT_KINDS,
    CONSTRAINT_LEVELS,
    CONSTRAINT_SETS,
    DECISIONS,
    EVENT_KINDS,
    GAIN_SOURCES,
    GAME_TYPES,
    PRIORITIES,
    REFERENCE_KINDS,
    ROLES,
    SOLVERS,
    TRIGGER_RULES,
    Agent,
    Constraint,
    CoupledSolver,
    Critic,
    Event,
    FixedGains,
    Game,
    Graph,
    Hybrid,
    Reference,
    Scenario,
    Trigger,
)
from .overrides import apply_overrides, blame

REQUIRED: Any = object()  # sentinel default: the key must be present

TOP_KEYS = ("name", "description", "dt", "t_final", "seed", "game", "defaults", "agents", "graph",
            "cost", "reference", "hybrid", "trigger", "events", "metrics", "faults", "emergency")
DEFAULT_KEYS = ("A", "B", "Q", "R", "jump_weight", "role", "x0")
AGENT_KEYS = ("id", "role", "A", "B", "x0", "Q", "R", "R_others", "jump_weight")
ID_RE = re.compile(r"^[A-Za-z0-9_-]+$")
GAME_ROLES = {"graphical": ("leader", "follower"), "zero_sum": ("pursuer", "evader")}
REF_PARAMS = {
    "constant": ("value",),
    "sinusoid": ("amplitude", "omega", "phase", "offset"),
    "damped_cosine": ("amplitude", "decay", "omega", "phase", "offset"),
}
KIND_LEVEL = {"threshold": "agent", "max_gap": "pair", "value_budget": "global"}
KIND_PARAMS = {"threshold": ("mu", "band"), "max_gap": ("bound",), "value_budget": ("budget", "share")}
SYM_TOL = 1e-12  # relative asymmetry / negative-eigenvalue tolerance
COND_MAX = 1e12  # R beyond this condition number is treated as singular


def _describe(v: Any) -> str:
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


def _choice(value: str, choices: Iterable[str]) -> str:
    choices = list(choices)
    return f"must be one of {', '.join(repr(c) for c in choices)}, got '{value}'{suggest(value, choices)}"


def _unknown_id(value: str, ids: Sequence[str]) -> str:
    return f"no agent with id '{value}'{suggest(value, ids)}; ids: {', '.join(repr(i) for i in ids)}"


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
            raise self.error(key, f"expected a table, got {_describe(v)}")
        return Table(v, self.field(key), self.file)

    def tables(self, key: str, required: bool = False) -> list[Table]:
        v = self.raw(key, REQUIRED if required else [])
        if not isinstance(v, list) or not all(isinstance(e, dict) for e in v):
            raise self.error(key, f"expected an array of tables ([[{key}]]), got {_describe(v)}")
        return [Table(e, join(self.field(key), i), self.file) for i, e in enumerate(v)]

    # -- scalars ---------------------------------------------------------------------
    def get_str(self, key: str, default: Any, choices: Iterable[str] | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {_describe(v)}")
        if choices is not None and v not in choices:
            raise self.error(key, _choice(v, choices))
        return v

    def get_bool(self, key: str, default: Any) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected a boolean (true or false), got {_describe(v)}")
        return v

    def get_int(self, key: str, default: Any, **bounds: float) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {_describe(v)}")
        if (why := _bounds(v, **bounds)) is not None:
            raise self.error(key, why)
        return v

    def get_float(self, key: str, default: Any, **bounds: float) -> float:
        x = _number(self.raw(key, default), self.file, self.field(key))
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
                return np.array([_number(v, self.file, f)])
            raise self.error(key, f"expected an array of {length} numbers, got {_describe(v)}")
        if len(v) != length:
            raise self.error(key, f"wrong length: expected {length}{what} entries, got {len(v)}")
        return np.array([_number(x, self.file, join(f, i)) for i, x in enumerate(v)])

    def matrix(self, key: str, default: Any, rows: int | None = None, cols: int | None = None,
               what: str = "") -> np.ndarray:
        """A nested list (one inner list per row); a bare number is a 1 x 1 matrix."""
        v = self.raw(key, default)
        if isinstance(v, np.ndarray):
            return v
        f = self.field(key)
        if not isinstance(v, list):
            if isinstance(v, (dict, str)):
                raise self.error(key, f"expected a matrix (array of rows), got {_describe(v)}")
            v = [[v]]
        if not v or not all(isinstance(r, list) for r in v):
            raise self.error(key, "expected a matrix as a nonempty array of rows, e.g. [[1.0, 0.0], [0.0, 1.0]]"
                             + ("; a flat list is not a matrix (write [[a], [b]] for a column)" if v else ""))
        if len({len(r) for r in v}) != 1 or not v[0]:
            raise self.error(key, f"rows must be nonempty and equally long, got lengths {[len(r) for r in v]}")
        M = np.array([[_number(x, self.file, f"{f}[{i}][{j}]") for j, x in enumerate(r)] for i, r in enumerate(v)])
        if (rows is not None and M.shape[0] != rows) or (cols is not None and M.shape[1] != cols):
            want = f"{rows if rows is not None else '*'} x {cols if cols is not None else '*'}"
            raise self.error(key, f"wrong shape: expected {want}{what}, got {M.shape[0]} x {M.shape[1]}")
        return M


def _number(v: Any, file: str, field: str) -> float:
    # bool is an int subclass in Python; TOML users never mean true == 1.
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(file, field, f"expected a number, got {_describe(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise ScenarioError(file, field, f"must be finite, got {v}")
    return x


def _symmetric(t: Table, key: str, M: np.ndarray, name: str) -> np.ndarray:
    asym = float(np.abs(M - M.T).max())
    if asym > SYM_TOL * float(np.abs(M).max()):
        raise t.error(key, f"{name} is not symmetric: max |{name} - {name}^T| = {asym:.3g}")
    return (M + M.T) / 2  # remove rounding-level asymmetry so eigvalsh is exact


def _psd(t: Table, key: str, M: np.ndarray, name: str) -> np.ndarray:
    M = _symmetric(t, key, M, name)
    lam = np.linalg.eigvalsh(M)
    if lam[0] < -SYM_TOL * float(np.abs(lam).max()):
        raise t.error(key, f"{name} is not positive semidefinite: smallest eigenvalue {lam[0]:.6g}")
    return M


def _fmt_mode(lam: complex) -> str:
    return f"{lam.real:.6g}" if abs(lam.imag) < 1e-12 else f"{lam.real:.6g}{lam.imag:+.6g}j"


def _roles(t: Table, key: str) -> tuple[str, ...]:
    v = t.raw(key, list(ROLES))
    if not isinstance(v, list) or not all(isinstance(r, str) for r in v):
        raise t.error(key, f"expected an array of role names, got {_describe(v)}")
    for r in v:
        if r not in ROLES:
            raise t.error(key, _choice(r, ROLES))
    return tuple(v)


def _agent_ref(t: Table, key: str, ids: Sequence[str]) -> int:
    """Index of the agent named by ``t[key]`` (ids may be written as integers, like in [[agents]])."""
    v = t.raw(key, REQUIRED)
    if isinstance(v, bool) or not isinstance(v, (str, int)):
        raise t.error(key, f"expected an agent id, got {_describe(v)}")
    if str(v) not in ids:
        raise t.error(key, _unknown_id(str(v), ids))
    return ids.index(str(v))


def _id_index(t: Table, field: str, v: str, ids: Sequence[str]) -> int:
    """Index of agent id ``v`` found inside a list at ``t[field]``."""
    if v not in ids:
        raise t.error(field, _unknown_id(v, ids))
    return ids.index(v)


def _kind_params(t: Table, kind: str, params: dict[str, tuple[str, ...]]) -> None:
    """Reject parameters that belong to a different ``kind``."""
    for key in t.data:
        if any(key in p for p in params.values()) and key not in params[kind]:
            raise t.error(key, f"not a parameter of kind '{kind}' (allowed: {', '.join(params[kind])})")


# -- agents ---------------------------------------------------------------------------
def _agent_ids(entries: list[Table]) -> list[str]:
    ids: list[str] = []
    for e in entries:
        v = e.raw("id", REQUIRED)
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            raise e.error("id", f"expected a string (or integer), got {_describe(v)}")
        s = str(v)
        if not ID_RE.match(s):
            raise e.error("id", f"'{s}' must match {ID_RE.pattern} (letters, digits, '_' and '-')")
        if s in ids:
            raise e.error("id", f"duplicate id '{s}' (also agents[{ids.index(s)}])")
        ids.append(s)
    return ids


def _agent(t: Table, aid: str, ids: list[str], first: Agent | None, gtype: str) -> Agent:
    """One agent, checked against the first agent (shared n, m; identical dynamics if graphical)."""
    role = t.get_str("role", "follower", ROLES)
    if role not in GAME_ROLES[gtype]:
        dflt = " (the default)" if "role" not in t else ""
        raise t.error("role", f"role '{role}'{dflt} is not allowed in a {gtype} game; "
                              f"allowed: {', '.join(GAME_ROLES[gtype])}")
    A = t.matrix("A", REQUIRED, what=" (n x n)")
    n = A.shape[0]
    if A.shape[1] != n:
        raise t.error("A", f"A must be square (n x n), got {A.shape[0]} x {A.shape[1]}")
    if first is not None and n != first.n:
        raise t.error("A", f"has n = {n} states but {agent_path(0, first.id)} has n = {first.n}: "
                           "all agents must share n and m")
    B = t.matrix("B", REQUIRED, rows=n, what=f" (n x m with n = {n} from A)")
    m = B.shape[1]
    if first is not None and m != first.m:
        raise t.error("B", f"has m = {m} inputs but {agent_path(0, first.id)} has m = {first.m}: "
                           "all agents must share n and m")
    x0 = t.vector("x0", np.zeros(n), n, " (n)")
    Q = _psd(t, "Q", t.matrix("Q", np.eye(n), n, n, " (n x n)"), "Q")
    R = _symmetric(t, "R", t.matrix("R", np.eye(m), m, m, " (m x m)"), "R")
    lam = np.linalg.eigvalsh(R)
    amin, amax = float(np.abs(lam).min()), float(np.abs(lam).max())
    if amin == 0.0 or amax / amin > COND_MAX:
        cond = "inf" if amin == 0.0 else f"{amax / amin:.3g}"
        raise t.error("R", f"R is singular (condition number {cond} > 1e12): it must be invertible")
    if role == "evader" and lam[-1] >= 0:
        raise t.error("R", f"an evader maximises, so its R must be negative definite; largest eigenvalue {lam[-1]:.6g}")
    if role != "evader" and lam[0] <= 0:
        raise t.error("R", f"a minimiser ({role}) needs a positive definite R; smallest eigenvalue {lam[0]:.6g}")
    ro = t.table("R_others")
    R_others = {}
    for j_id in ro.data:
        if j_id not in ids:
            raise ro.error(j_id, _unknown_id(j_id, ids))
        if j_id == aid:
            raise ro.error(j_id, "an agent's own input weight is R, not R_others")
        R_others[ids.index(j_id)] = _psd(ro, j_id, ro.matrix(j_id, REQUIRED, m, m, " (m x m)"), "R_ij")
    jump_weight = t.get_float("jump_weight", 0.0, ge=0)
    modes = uncontrollable_unstable_modes(A, B)
    if modes:
        raise t.error("B", f"(A, B) is not stabilisable: mode lambda = {_fmt_mode(modes[0])} is unstable "
                           "(Re >= 0) and uncontrollable")
    if gtype == "graphical" and first is not None:
        for key, mine, theirs in (("A", A, first.A), ("B", B, first.B)):
            if not np.array_equal(mine, theirs):
                raise t.error(key, f"{key} differs from {agent_path(0, first.id)}: the graphical game needs "
                                   "identical dynamics for all agents (use game.type = \"zero_sum\" for "
                                   "heterogeneous agents)")
    return Agent(id=aid, role=role, A=A, B=B, x0=x0, Q=Q, R=R, R_others=R_others, jump_weight=jump_weight)


def _agents(top: Table, gtype: str) -> tuple[Agent, ...]:
    defaults = top.table("defaults")
    defaults.check_keys(DEFAULT_KEYS)
    entries = top.tables("agents")
    if not entries:
        raise top.error("agents", "required: at least one [[agents]] table")
    ids = _agent_ids(entries)
    agents: list[Agent] = []
    for i, (e, aid) in enumerate(zip(entries, ids)):
        t = Table(e.data, agent_path(i, aid), top.file)
        t.check_keys(AGENT_KEYS)
        # Merge [defaults] under the agent; inherited keys keep their defaults.KEY path.
        inherited = {k: defaults.field(k) for k in defaults.data if k not in e.data}
        merged = Table({**defaults.data, **e.data}, t.path, top.file, inherited)
        agents.append(_agent(merged, aid, ids, agents[0] if agents else None, gtype))
    return tuple(agents)


# -- graph, game, reference -------------------------------------------------------------
def _graph(t: Table, agents: tuple[Agent, ...], gtype: str) -> Graph:
    t.check_keys(("adjacency", "pinning"))
    N, ids = len(agents), [a.id for a in agents]
    complete = np.ones((N, N)) - np.eye(N)
    adj = t.matrix("adjacency", REQUIRED if gtype == "graphical" else complete, N, N, " (N x N)")
    if (adj < 0).any():
        i, j = np.argwhere(adj < 0)[0]
        raise t.error("adjacency", f"entries must be >= 0, got adjacency[{i}][{j}] = {adj[i, j]:g}")
    if np.diag(adj).any():
        i = int(np.flatnonzero(np.diag(adj))[0])
        raise t.error("adjacency", f"the diagonal must be zero (no self-loops), got adjacency[{i}][{i}] = {adj[i, i]:g}")
    if gtype == "zero_sum":
        if "pinning" in t:
            raise t.error("pinning", "only for the graphical game (the zero_sum game has no reference)")
        missing = np.argwhere((adj <= 0) & (complete > 0))
        if len(missing):
            i, j = missing[0]
            raise t.error("adjacency", f"agent '{ids[i]}' does not hear agent '{ids[j]}' (adjacency[{i}][{j}] = 0): "
                                       "the saddle-point law is full-state feedback, so every agent must hear every other")
        return Graph(adjacency=adj, pinning=np.zeros(N))
    leaders = np.array([a.role == "leader" for a in agents])
    pin = t.vector("pinning", leaders.astype(float), N, " (N)")
    if (pin < 0).any():
        i = int(np.flatnonzero(pin < 0)[0])
        raise t.error("pinning", f"entries must be >= 0, got pinning[{i}] = {pin[i]:g}")
    if not leaders.any() and not (pin > 0).any():
        raise t.error("pinning", "nobody sees the reference: give an agent role = \"leader\" or a positive pinning")
    lost = unreachable_from_reference(adj, pin, leaders)
    if lost:
        names = ", ".join(f"'{ids[i]}'" for i in lost)
        verb = "agent {} is" if len(lost) == 1 else "agents {} are"
        raise t.error(None, f"no spanning tree rooted at the leader/reference: {verb.format(names)} unreachable")
    return Graph(adjacency=adj, pinning=pin)


def _game(t: Table, cost: Table, agents: tuple[Agent, ...], gtype: str) -> Game:
    N, n = len(agents), agents[0].n
    solver = t.get_str("solver", "coupled" if gtype == "graphical" else "saddle", SOLVERS)
    if gtype == "zero_sum" and solver != "saddle":
        raise t.error("solver", f"the zero_sum game is solved by 'saddle' only, got '{solver}'")
    if gtype == "graphical" and solver == "saddle":
        raise t.error("solver", "'saddle' solves the zero_sum game only; the graphical game takes "
                                "'decoupled', 'coupled', 'exact' or 'fixed'")
    gain_source = t.get_str("gain_source", "solver", GAIN_SOURCES)
    if gain_source == "critic" and gtype != "graphical":
        raise t.error("gain_source", "'critic' is only available for the graphical game")
    c = t.table("coupled")
    c.check_keys(("relaxation", "tol", "max_iter"))
    coupled = CoupledSolver(relaxation=c.get_float("relaxation", 0.5, gt=0, le=1),
                            tol=c.get_float("tol", CoupledSolver.tol, gt=0), max_iter=c.get_int("max_iter", 500, ge=1))
    f = t.table("fixed")
    f.check_keys(("consensus_gain", "tracking_gain"))
    fixed = FixedGains(consensus_gain=f.get_float("consensus_gain", 0.8, ge=0),
                       tracking_gain=f.get_float("tracking_gain", 1.2, ge=0))
    critic = None
    if gain_source == "critic" or "critic" in t:
        k = t.table("critic")
        k.check_keys(("rates", "discount", "initial"))
        if isinstance(k.raw("rates", None), list):
            rates = k.vector("rates", REQUIRED, N, " (N)")
            if (rates <= 0).any():
                i = int(np.flatnonzero(rates <= 0)[0])
                raise k.error("rates", f"learning rates must be > 0, got rates[{i}] = {rates[i]:g}")
        else:
            rates = np.full(N, k.get_float("rates", 0.5, gt=0))
        critic = Critic(rates=rates, discount=k.get_float("discount", 1.0, gt=0, le=1),
                        initial=k.get_float("initial", 0.5, ge=0))
    cost.check_keys(("team_Q",))
    if "team_Q" in cost:
        Q_team = _psd(cost, "team_Q", cost.matrix("team_Q", REQUIRED, N * n, N * n, " (N n x N n)"), "team_Q")
    elif gtype == "zero_sum":
        raise cost.error("team_Q", "required for the zero_sum game (the team's shared state cost)")
    else:
        Q_team = np.zeros((N * n, N * n))
        for i, a in enumerate(agents):
            Q_team[i * n:(i + 1) * n, i * n:(i + 1) * n] = a.Q
    return Game(type=gtype, solver=solver, gain_source=gain_source, Q_team=Q_team,
                coupled=coupled, fixed=fixed, critic=critic)


def _reference(top: Table, n: int, gtype: str) -> Reference:
    if gtype == "zero_sum":
        if "reference" in top:
            raise top.error("reference", "the zero_sum game has no reference (agents regulate to the origin); "
                                         "remove the [reference] table")
        return Reference(vector=np.zeros(n), feedforward=False)
    t = top.table("reference")
    every = sorted({p for ps in REF_PARAMS.values() for p in ps})
    t.check_keys(("kind", "vector", "feedforward", *every))
    kind = t.get_str("kind", "constant", REFERENCE_KINDS)
    _kind_params(t, kind, REF_PARAMS)
    params = {p: t.get_float(p, 0.0) for p in REF_PARAMS[kind]}
    return Reference(kind=kind, vector=t.vector("vector", np.ones(n), n, " (n)"),
                     feedforward=t.get_bool("feedforward", True), **params)


# -- hybrid, trigger, events, faults ------------------------------------------------------
def _constraint(t: Table, N: int) -> Constraint:
    every = sorted({p for ps in KIND_PARAMS.values() for p in ps})
    t.check_keys(("level", "kind", "set", "roles", *every))
    kind = t.get_str("kind", REQUIRED, CONSTRAINT_KINDS)
    level = t.get_str("level", REQUIRED, CONSTRAINT_LEVELS)
    if level != KIND_LEVEL[kind]:
        raise t.error("level", f"kind '{kind}' is a {KIND_LEVEL[kind]}-level constraint, got level '{level}'")
    _kind_params(t, kind, KIND_PARAMS)
    if kind == "threshold":
        params = {"mu": t.get_float("mu", REQUIRED), "band": t.get_float("band", REQUIRED, gt=0)}
    elif kind == "max_gap":
        params = {"bound": t.get_float("bound", REQUIRED, gt=0)}
    else:
        params = {"budget": t.get_float("budget", REQUIRED, gt=0), "share": t.get_float("share", 1.0 / N, gt=0, le=1)}
    return Constraint(level=level, kind=kind, set=t.get_str("set", REQUIRED, CONSTRAINT_SETS),
                      params=params, roles=_roles(t, "roles"))


def _hybrid(t: Table, n: int, N: int) -> Hybrid:
    t.check_keys(("enabled", "roles", "component", "threshold", "band", "post_jump", "dwell",
                  "priority", "decision", "constraints"))
    component = t.get_int("component", 0, ge=0)
    if component >= n:
        raise t.error("component", f"must lie in [0, n) = [0, {n}), got {component}")
    threshold = t.get_float("threshold", 1.0)
    band = t.get_float("band", 0.05, gt=0)
    lo, hi = (float(x) for x in t.vector("post_jump", [0.3, 0.5], 2, " ([lo, hi])"))
    if not lo < hi:
        raise t.error("post_jump", f"needs lo < hi, got [{lo:g}, {hi:g}]")
    first = Constraint(level="agent", kind="threshold", set="jump", params={"mu": threshold, "band": band},
                       roles=_roles(t, "roles"))
    constraints = (first, *(_constraint(c, N) for c in t.tables("constraints")))
    for c in constraints:
        mu, b = c.params.get("mu", 0.0), c.params.get("band", 0.0)
        if c.kind == "threshold" and c.set == "jump" and lo <= mu + b and hi >= mu - b:
            raise t.error("post_jump", f"[{lo:g}, {hi:g}] overlaps the jump set |x - mu| <= band "
                                       f"(mu = {mu:g}, band = {b:g}): an agent could jump again at once (Zeno)")
    return Hybrid(enabled=t.get_bool("enabled", True), component=component, post_jump=(lo, hi),
                  dwell=t.get_float("dwell", 0.1, ge=0), priority=t.get_str("priority", "jump", PRIORITIES),
                  decision=t.get_str("decision", "worst", DECISIONS), constraints=constraints)


def _trigger(t: Table) -> Trigger:
    t.check_keys(("rule", "period", "sigma", "floor", "lam", "theta", "eta0"))
    return Trigger(rule=t.get_str("rule", "periodic", TRIGGER_RULES), period=t.get_int("period", 1, ge=1),
                   sigma=t.get_float("sigma", 0.05, ge=0), floor=t.get_float("floor", 1e-3, ge=0),
                   lam=t.get_float("lam", 1.0, gt=0), theta=t.get_float("theta", 1.0, gt=0),
                   eta0=t.get_float("eta0", 0.01, ge=0))


def _events(top: Table, ids: list[str], n: int, t_final: float) -> tuple[Event, ...]:
    events = []
    for e in top.tables("events"):
        e.check_keys(("t", "kind", "agent", "force", "dx"))
        t = e.get_float("t", REQUIRED, ge=0)
        if t > t_final:
            raise e.error("t", f"must be <= t_final = {t_final:g}, got {t:g}")
        kind = e.get_str("kind", REQUIRED, EVENT_KINDS)
        agent = _agent_ref(e, "agent", ids)
        if kind == "jump":
            if "dx" in e:
                raise e.error("dx", "not allowed for a jump event (the jump map sets the post-jump state)")
            events.append(Event(t=t, kind=kind, agent=agent, force=e.get_bool("force", True)))
        else:
            if "force" in e:
                raise e.error("force", "only for jump events")
            events.append(Event(t=t, kind=kind, agent=agent, dx=e.vector("dx", REQUIRED, n, " (n)")))
    return tuple(events)


LINK_KEYS = ("delay", "jitter", "jitter_dist", "loss", "burst", "duplicate", "reorder", "reorder_gap")


def _burst(t: Table, default: GilbertElliott | None) -> GilbertElliott | None:
    if "burst" not in t:
        return default
    b = t.table("burst")
    b.check_keys(("p", "r", "loss_bad", "loss_good"))
    base = default or GilbertElliott(0.0, 1.0)
    p = b.get_float("p", REQUIRED if default is None else base.p, ge=0, le=1)
    r = b.get_float("r", REQUIRED if default is None else base.r, gt=0, le=1)
    return GilbertElliott(p=p, r=r, loss_bad=b.get_float("loss_bad", base.loss_bad, ge=0, le=1),
                          loss_good=b.get_float("loss_good", base.loss_good, ge=0, le=1))


def _link_fault(t: Table, default: LinkFault) -> LinkFault:
    loss = t.get_float("loss", default.loss, ge=0, le=1)
    burst = _burst(t, default.burst)
    if "loss" in t and "burst" in t and loss > 0:
        raise t.error("burst", "set either loss (Bernoulli) or burst (Gilbert-Elliott), not both")
    if "loss" in t and "burst" not in t:
        burst = None  # a link's own Bernoulli loss replaces an inherited burst model
    elif "burst" in t and "loss" not in t:
        loss = 0.0
    return LinkFault(
        delay=t.get_float("delay", default.delay, ge=0), jitter=t.get_float("jitter", default.jitter, ge=0),
        jitter_dist=t.get_str("jitter_dist", default.jitter_dist, JITTER_KINDS), loss=loss, burst=burst,
        duplicate=t.get_float("duplicate", default.duplicate, ge=0, le=1),
        reorder=t.get_float("reorder", default.reorder, ge=0, le=1),
        reorder_gap=t.get_float("reorder_gap", default.reorder_gap, gt=0),
    )


def _window(t: Table, dt: float, t_final: float) -> tuple[int, int]:
    start = t.get_float("start", REQUIRED, ge=0)
    end = t.get_float("end", REQUIRED, gt=0)
    if end <= start:
        raise t.error("end", f"must be > start = {start:g}, got {end:g}")
    if start > t_final:
        raise t.error("start", f"must be <= t_final = {t_final:g}, got {start:g}")
    return int(round(start / dt)), int(round(end / dt))


def _outage(t: Table, ids: list[str], adjacency: np.ndarray, dt: float, t_final: float) -> Outage:
    t.check_keys(("name", "start", "end", "links", "bidirectional", "groups"))
    start, end = _window(t, dt, t_final)
    graph_links = {(int(j), int(i)) for i, j in zip(*np.nonzero(adjacency > 0)) if i != j}
    links: set[tuple[int, int]] = set()
    if ("links" in t) == ("groups" in t):
        raise t.error(None, "give exactly one of links (a list of [from, to] pairs) or groups (a partition)")
    if "links" in t:
        pairs = t.raw("links", REQUIRED)
        if not isinstance(pairs, list) or not pairs:
            raise t.error("links", "must be a non-empty list of [from, to] pairs of agent ids")
        both = t.get_bool("bidirectional", True)
        for q, pair in enumerate(pairs):
            if not (isinstance(pair, list) and len(pair) == 2):
                raise t.error(f"links[{q}]", f"must be a [from, to] pair of agent ids, got {_describe(pair)}")
            a, b = (_id_index(t, f"links[{q}]", str(v), ids) for v in pair)
            want = [(a, b), (b, a)] if both else [(a, b)]
            hit = [lk for lk in want if lk in graph_links]
            if not hit:
                raise t.error(f"links[{q}]", f"no link between '{ids[a]}' and '{ids[b]}' in the graph")
            links.update(hit)
    else:
        if "bidirectional" in t:
            raise t.error("bidirectional", "only for links (a partition cuts both directions)")
        groups = t.raw("groups", REQUIRED)
        if not isinstance(groups, list) or len(groups) < 2 or not all(isinstance(g, list) and g for g in groups):
            raise t.error("groups", "must list at least two non-empty groups of agent ids, e.g. [[\"a\", \"b\"], [\"c\"]]")
        side: dict[int, int] = {}
        for gq, group in enumerate(groups):
            for q, v in enumerate(group):
                i = _id_index(t, f"groups[{gq}][{q}]", str(v), ids)
                if i in side:
                    raise t.error(f"groups[{gq}][{q}]", f"agent '{ids[i]}' is in two groups")
                side[i] = gq
        rest = len(groups)  # agents left out form one more group
        links = {(a, b) for a, b in graph_links if side.get(a, rest) != side.get(b, rest)}
        if not links:
            raise t.error("groups", "cuts no link of the graph")
    return Outage(start=start, end=end, links=frozenset(links), name=t.get_str("name", f"outage {t.path}"))


def _agent_fault(t: Table, ids: list[str], t_final: float) -> AgentFault:
    t.check_keys(("agent", "kind", "t", "duration"))
    kind = t.get_str("kind", REQUIRED, AGENT_FAULT_KINDS)
    at = t.get_float("t", REQUIRED, ge=0)
    if at > t_final:
        raise t.error("t", f"must be <= t_final = {t_final:g}, got {at:g}")
    if kind == "crash":
        if "duration" in t:
            raise t.error("duration", "not for a crash (a crashed agent stays down; use kind = \"restart\")")
        duration = 0.0
    else:
        duration = t.get_float("duration", REQUIRED, gt=0)
    return AgentFault(agent=_agent_ref(t, "agent", ids), kind=kind, t=at, duration=duration)


def _faults(t: Table, ids: list[str], adjacency: np.ndarray, dt: float, t_final: float) -> FaultModel:
    t.check_keys(("default", "links", "outages", "agents"))
    d = t.table("default")
    d.check_keys(LINK_KEYS)
    default = _link_fault(d, LinkFault())
    overrides: dict[tuple[int, int], LinkFault] = {}
    seen: dict[tuple[int, int], str] = {}
    for link in t.tables("links"):
        link.check_keys(("from", "to") + LINK_KEYS)
        src, dst = _agent_ref(link, "from", ids), _agent_ref(link, "to", ids)
        if adjacency[dst, src] <= 0:
            raise link.error(None, f"no link '{ids[src]}' -> '{ids[dst]}' in the graph: agent '{ids[dst]}' does not "
                                   f"hear agent '{ids[src]}' (graph.adjacency[{dst}][{src}] = 0)")
        if (src, dst) in seen:
            raise link.error(None, f"duplicate link '{ids[src]}' -> '{ids[dst]}' (also {seen[src, dst]})")
        seen[src, dst] = link.path
        overrides[src, dst] = _link_fault(link, default)
    outages = tuple(_outage(o, ids, adjacency, dt, t_final) for o in t.tables("outages"))
    agent_faults = tuple(sorted((_agent_fault(a, ids, t_final) for a in t.tables("agents")), key=lambda f: f.t))
    return FaultModel(default=default, overrides=overrides, outages=outages, agent_faults=agent_faults)


def _emergency(t: Table, dt: float, faults: FaultModel) -> Emergency:
    t.check_keys(("enabled", "silence", "stall", "leader"))
    em = Emergency(enabled=t.get_bool("enabled", True), silence=t.get_float("silence", 0.5, gt=0),
                   stall=t.get_float("stall", 1.0, gt=0), leader=t.get_str("leader", "hold", LEADER_POLICIES))
    links = [faults.default, *faults.overrides.values()]
    slowest = max(lf.delay + (3 * lf.jitter if lf.jitter_dist == "normal" else lf.jitter) + (lf.reorder_gap if lf.reorder else 0) for lf in links)
    if em.enabled and em.silence / dt <= slowest:
        raise t.error("silence", f"must exceed the slowest link delay ({slowest:g} steps = {slowest * dt:g} s), "
                                 f"or every delayed link would count as silent; got {em.silence:g} s")
    return em


# -- entry points ---------------------------------------------------------------------------
def _build(raw: dict, file: str) -> Scenario:
    top = Table(raw, "", file)
    top.check_keys(TOP_KEYS)
    dt = top.get_float("dt", 0.01, gt=0)
    t_final = top.get_float("t_final", 10.0, gt=0)
    if t_final < dt:
        raise top.error("t_final", f"must be >= dt = {dt:g}, got {t_final:g}")
    game_t = top.table("game")
    game_t.check_keys(("type", "solver", "gain_source", "coupled", "fixed", "critic"))
    gtype = game_t.get_str("type", "graphical", GAME_TYPES)
    agents = _agents(top, gtype)
    ids = [a.id for a in agents]
    graph = _graph(top.table("graph"), agents, gtype)
    metrics = top.table("metrics")
    metrics.check_keys(("tolerance",))
    faults = _faults(top.table("faults"), ids, graph.adjacency, dt, t_final)
    return Scenario(
        name=top.get_str("name", Path(file).stem),
        path=file,
        dt=dt,
        t_final=t_final,
        seed=top.get_int("seed", 0, ge=0),
        agents=agents,
        graph=graph,
        reference=_reference(top, agents[0].n, gtype),
        game=_game(game_t, top.table("cost"), agents, gtype),
        hybrid=_hybrid(top.table("hybrid"), agents[0].n, len(agents)),
        trigger=_trigger(top.table("trigger")),
        events=_events(top, ids, agents[0].n, t_final),
        faults=faults,
        emergency=_emergency(top.table("emergency"), dt, faults),
        tolerance=metrics.get_float("tolerance", 0.05, gt=0),
        description=top.get_str("description", ""),
    )


def load_scenario_text(text: str, file: str = "<string>", overrides: Sequence[str] = ()) -> Scenario:
    """Parse and validate scenario TOML ``text``; ``file`` is only used in messages and ``Scenario.path``."""
    if isinstance(overrides, str):  # a lone "k=v" would otherwise be iterated character by character
        overrides = [overrides]
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(file, "", f"invalid TOML: {exc}") from None
    applied = apply_overrides(raw, overrides, file)
    try:
        return _build(raw, file)
    except ScenarioError as err:
        raise blame(err, applied) from None


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, parse and validate the scenario file at ``path``, after applying ``--set`` overrides."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(file, "", f"cannot read: {exc}") from None
    return load_scenario_text(text, file, overrides)
