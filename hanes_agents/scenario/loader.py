"""Scenario loader: TOML file -> validated :class:`~hanes_agents.scenario.model.Scenario`.

All checking happens here, once, so downstream code can trust the model objects.  Every
failure is a :class:`ScenarioError` naming the file, the field (in the file's own names)
and the reason.  See ``docs/scenario-format.md`` for the format.
"""

from __future__ import annotations

import stat
import tomllib
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from hanes_agents.linear import (
    uncontrollable_unstable_modes,
    unreachable_from_reference,
)
from hanes_agents.scenario.errors import ScenarioError, agent_path
from hanes_agents.scenario.faults_section import emergency_section, faults_section
from hanes_agents.scenario.model import (
    CONSTRAINT_KINDS,
    CONSTRAINT_LEVELS,
    CONSTRAINT_SETS,
    DECISIONS,
    EVENT_KINDS,
    GAIN_SOURCES,
    GAME_TYPES,
    PREDICTIONS,
    PRIORITIES,
    REFERENCE_KINDS,
    ROLES,
    SOLVERS,
    TIMINGS,
    TRIGGER_RULES,
    Agent,
    Constraint,
    CooperativeSolver,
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
from hanes_agents.scenario.overrides import apply_overrides, blame
from hanes_agents.scenario.table import (
    REQUIRED,
    Table,
    _agent_ref,
    _choice,
    _describe,
    _number,
    _unknown_id,
)
from hanes_bus.keys import LAUNCHER_ID, RECORDER_ID, id_problem

TOP_KEYS = (
    "name",
    "description",
    "dt",
    "t_final",
    "seed",
    "game",
    "defaults",
    "agents",
    "graph",
    "cost",
    "reference",
    "hybrid",
    "trigger",
    "events",
    "metrics",
    "faults",
    "emergency",
)
DEFAULT_KEYS = ("A", "B", "Q", "R", "jump_weight", "role", "x0")
AGENT_KEYS = ("id", "role", "A", "B", "x0", "Q", "R", "R_others", "jump_weight")
GAME_ROLES = {"graphical": ("leader", "follower"), "zero_sum": ("pursuer", "evader")}
REF_PARAMS = {
    "constant": ("value",),
    "sinusoid": ("amplitude", "omega", "phase", "offset"),
    "damped_cosine": ("amplitude", "decay", "omega", "phase", "offset"),
    "generator": (),  # x0, a vector (n)
}
KIND_LEVEL = {"threshold": "agent", "max_gap": "pair", "value_budget": "global"}
KIND_PARAMS = {"threshold": ("mu", "band"), "max_gap": ("bound",), "value_budget": ("budget", "share")}
SYM_TOL = 1e-12  # relative asymmetry / negative-eigenvalue tolerance
COND_MAX = 1e12  # R beyond this condition number is treated as singular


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


def _kind_params(t: Table, kind: str, params: dict[str, tuple[str, ...]]) -> None:
    """Reject parameters that belong to a different ``kind``."""
    for key in t.data:
        if any(key in p for p in params.values()) and key not in params[kind]:
            raise t.error(key, f"not a parameter of kind '{kind}' (allowed: {', '.join(params[kind]) or 'none'})")


# -- agents ---------------------------------------------------------------------------
def _agent_ids(entries: list[Table]) -> list[str]:
    ids: list[str] = []
    for e in entries:
        v = e.raw("id", REQUIRED)
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            raise e.error("id", f"expected a string (or integer), got {_describe(v)}")
        s = str(v)
        why = id_problem(s)
        if why is not None:
            raise e.error("id", f"{s!r} {why}")
        if s in (LAUNCHER_ID, RECORDER_ID):
            raise e.error("id", f"'{s}' is reserved for the {s}'s own liveliness token")
        if s in ids:
            raise e.error("id", f"duplicate id '{s}' (also agents[{ids.index(s)}])")
        ids.append(s)
    return ids


def _agent(t: Table, aid: str, first: Agent | None, gtype: str) -> Agent:
    """One agent with its own m_i inputs, checked against the first agent (shared n; one
    drift A if graphical; one m in the zero-sum game).  ``R_others`` is read by
    :func:`_pad_inputs`, once every agent's m_j is known."""
    role = t.get_str("role", "follower", ROLES)
    if role not in GAME_ROLES[gtype]:
        dflt = " (the default)" if "role" not in t else ""
        raise t.error(
            "role", f"role '{role}'{dflt} is not allowed in a {gtype} game; allowed: {', '.join(GAME_ROLES[gtype])}"
        )
    A = t.matrix("A", REQUIRED, what=" (n x n)")
    n = A.shape[0]
    if A.shape[1] != n:
        raise t.error("A", f"A must be square (n x n), got {A.shape[0]} x {A.shape[1]}")
    if first is not None and n != first.n:
        raise t.error(
            "A", f"has n = {n} states but {agent_path(0, first.id)} has n = {first.n}: all agents must share n"
        )
    B = t.matrix("B", REQUIRED, rows=n, what=f" (n x m with n = {n} from A)")
    m = B.shape[1]
    if gtype == "zero_sum" and first is not None and m != first.m:
        raise t.error(
            "B",
            f"has m = {m} inputs but {agent_path(0, first.id)} has m = {first.m}: the agents of a zero-sum game "
            "share m (give an agent fewer inputs with zero columns of B)",
        )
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
    jump_weight = t.get_float("jump_weight", 0.0, ge=0)
    modes = uncontrollable_unstable_modes(A, B)
    if modes:
        raise t.error(
            "B",
            f"(A, B) is not stabilisable: mode lambda = {_fmt_mode(modes[0])} is unstable (Re >= 0) and uncontrollable",
        )
    if gtype == "graphical" and first is not None and not np.array_equal(A, first.A):
        raise t.error(
            "A",
            f"A differs from {agent_path(0, first.id)}: the graphical game needs one drift A for all agents "
            "(local errors of agents with different A do not obey one error equation; B may differ; "
            'use game.type = "zero_sum" for agents with different A)',
        )
    return Agent(id=aid, role=role, A=A, B=B, x0=x0, Q=Q, R=R, jump_weight=jump_weight, inputs=m)


def _pad_inputs(agent: Agent, t: Table, ids: list[str], widths: list[int], m: int) -> Agent:
    """Read agent i's ``R_others`` (``R_ij`` is m_j x m_j) and pad it to the scenario's m inputs.

    An agent with m_i < m gets zero columns of B_i and an identity block of R_i (minus the
    identity for an evader), so its extra inputs cost something and move nothing: every
    solver gives them a zero gain row, and the agent's inputs beyond m_i stay exactly 0.
    ``R_ij`` is padded with zeros.  ``Agent.inputs`` keeps m_i for the recorder and reports.
    """
    ro = t.table("R_others")
    R_others: dict[int, np.ndarray] = {}
    for j_id in ro.data:
        if j_id not in ids:
            raise ro.error(j_id, _unknown_id(j_id, ids))
        if j_id == agent.id:
            raise ro.error(j_id, "an agent's own input weight is R, not R_others")
        j = ids.index(j_id)
        mj = widths[j]
        Rij = _psd(
            ro, j_id, ro.matrix(j_id, REQUIRED, mj, mj, f" (m_j x m_j with m_j = {mj}, agent {j_id}'s inputs)"), "R_ij"
        )
        R_others[j] = np.pad(Rij, ((0, m - mj), (0, m - mj)))
    mi, pad = agent.m, m - agent.m
    B = np.pad(agent.B, ((0, 0), (0, pad)))
    R = np.zeros((m, m))
    R[:mi, :mi] = agent.R
    R[mi:, mi:] = agent.sign * np.eye(pad)
    return replace(agent, B=B, R=R, R_others=R_others, inputs=mi)


def _agents(top: Table, gtype: str) -> tuple[Agent, ...]:
    defaults = top.table("defaults")
    defaults.check_keys(DEFAULT_KEYS)
    entries = top.tables("agents")
    if not entries:
        raise top.error("agents", "required: at least one [[agents]] table")
    ids = _agent_ids(entries)
    agents: list[Agent] = []
    tables: list[Table] = []
    for i, (e, aid) in enumerate(zip(entries, ids, strict=True)):
        t = Table(e.data, agent_path(i, aid), top.file)
        t.check_keys(AGENT_KEYS)
        # Merge [defaults] under the agent; inherited keys keep their defaults.KEY path.
        inherited = {k: defaults.field(k) for k in defaults.data if k not in e.data}
        merged = Table({**defaults.data, **e.data}, t.path, top.file, inherited)
        agents.append(_agent(merged, aid, agents[0] if agents else None, gtype))
        tables.append(merged)
    widths = [a.m for a in agents]
    m = max(widths)
    return tuple(_pad_inputs(a, t, ids, widths, m) for a, t in zip(agents, tables, strict=True))


# -- graph, game, reference -------------------------------------------------------------
def _edges(t: Table, ids: Sequence[str]) -> np.ndarray:
    """The adjacency matrix from ``edges = [[LISTENER, SPEAKER, WEIGHT], ...]`` (weight 1 if
    left out): the sparse form, for graphs whose N x N matrix would not fit a scenario file."""
    v = t.raw("edges", REQUIRED)
    if not isinstance(v, list) or not v:
        raise t.error("edges", f"expected a nonempty array of [listener, speaker, weight], got {_describe(v)}")
    adj = np.zeros((len(ids), len(ids)))
    first: dict[tuple[int, int], int] = {}
    for k, e in enumerate(v):
        if not isinstance(e, list) or len(e) not in (2, 3):
            raise t.error(
                "edges",
                f'edges[{k}]: expected [listener, speaker] or [listener, speaker, weight], e.g. ["a2", "a0", 0.5]; got {_describe(e)}',
            )
        ij = []
        for x in e[:2]:
            if isinstance(x, bool) or not isinstance(x, (str, int)):
                raise t.error("edges", f"edges[{k}]: expected agent ids, got {_describe(x)}")
            if str(x) not in ids:
                raise t.error("edges", f"edges[{k}]: {_unknown_id(str(x), ids)}")
            ij.append(ids.index(str(x)))
        i, j = ij
        w = _number(e[2], t.file, f"{t.field('edges')}[{k}][2]") if len(e) == 3 else 1.0
        if w <= 0:
            raise t.error("edges", f"edges[{k}]: the weight must be > 0 (leave the edge out for none), got {w:g}")
        if i == j:
            raise t.error("edges", f"edges[{k}]: agent '{ids[i]}' hears itself (no self-loops)")
        if (i, j) in first:
            raise t.error("edges", f"edges[{k}]: agent '{ids[i]}' hears '{ids[j]}' twice (also edges[{first[i, j]}])")
        first[i, j] = k
        adj[i, j] = w
    return adj


def _graph(t: Table, agents: tuple[Agent, ...], gtype: str) -> Graph:
    t.check_keys(("adjacency", "edges", "pinning"))
    N, ids = len(agents), [a.id for a in agents]
    complete = np.ones((N, N)) - np.eye(N)
    if "edges" in t and "adjacency" in t:
        raise t.error("edges", "give the graph as adjacency or as edges, not both")
    if "edges" in t:
        adj = _edges(t, ids)
    else:
        adj = t.matrix("adjacency", REQUIRED if gtype == "graphical" else complete, N, N, " (N x N)")
    if (adj < 0).any():
        i, j = np.argwhere(adj < 0)[0]
        raise t.error("adjacency", f"entries must be >= 0, got adjacency[{i}][{j}] = {adj[i, j]:g}")
    if np.diag(adj).any():
        i = int(np.flatnonzero(np.diag(adj))[0])
        raise t.error(
            "adjacency", f"the diagonal must be zero (no self-loops), got adjacency[{i}][{i}] = {adj[i, i]:g}"
        )
    if gtype == "zero_sum":
        if "pinning" in t:
            raise t.error("pinning", "only for the graphical game (the zero_sum game has no reference)")
        missing = np.argwhere((adj <= 0) & (complete > 0))
        if len(missing):
            i, j = missing[0]
            raise t.error(
                "adjacency",
                f"agent '{ids[i]}' does not hear agent '{ids[j]}' (adjacency[{i}][{j}] = 0): "
                "the zero-sum game is played on the team state z: the saddle-point law u_i = -K_i z and the "
                "shared value V = z^T P z (the jump decisions) need every agent's state, and the game Riccati "
                "solution P couples them all (a team that splits into independent games is several scenarios)",
            )
        return Graph(adjacency=adj, pinning=np.zeros(N))
    leaders = np.array([a.role == "leader" for a in agents])
    pin = t.vector("pinning", leaders.astype(float), N, " (N)")
    if (pin < 0).any():
        i = int(np.flatnonzero(pin < 0)[0])
        raise t.error("pinning", f"entries must be >= 0, got pinning[{i}] = {pin[i]:g}")
    if not leaders.any() and not (pin > 0).any():
        raise t.error("pinning", 'nobody sees the reference: give an agent role = "leader" or a positive pinning')
    lost = unreachable_from_reference(adj, pin, leaders)
    if lost:
        names = ", ".join(f"'{ids[i]}'" for i in lost)
        verb = "agent {} is" if len(lost) == 1 else "agents {} are"
        raise t.error(None, f"no spanning tree rooted at the leader/reference: {verb.format(names)} unreachable")
    return Graph(adjacency=adj, pinning=pin)


def _game(t: Table, cost: Table, agents: tuple[Agent, ...], gtype: str) -> Game:
    N, n = len(agents), agents[0].n
    # graphical default: decoupled, O(N) and within a few % of a Nash equilibrium on the shipped
    # graphs; the shipped scenarios name local_nash, which is O((N n)^3) per step
    solver = t.get_str("solver", "decoupled" if gtype == "graphical" else "saddle", SOLVERS)
    if gtype == "zero_sum" and solver != "saddle":
        raise t.error("solver", f"the zero_sum game is solved by 'saddle' only, got '{solver}'")
    if gtype == "graphical" and solver == "saddle":
        raise t.error(
            "solver",
            "'saddle' solves the zero_sum game only; the graphical game takes "
            "'decoupled', 'coupled', 'exact', 'fixed', 'cooperative', 'local_nash' or 'neighbour_nash'",
        )
    gain_source = t.get_str("gain_source", "solver", GAIN_SOURCES)
    if gain_source == "critic" and gtype != "graphical":
        raise t.error("gain_source", "'critic' is only available for the graphical game")
    c = t.table("coupled")
    c.check_keys(("relaxation", "tol", "max_iter"))
    coupled = CoupledSolver(
        relaxation=c.get_float("relaxation", 0.5, gt=0, le=1),
        tol=c.get_float("tol", CoupledSolver.tol, gt=0),
        max_iter=c.get_int("max_iter", 500, ge=1),
    )
    f = t.table("fixed")
    f.check_keys(("consensus_gain", "tracking_gain"))
    fixed = FixedGains(
        consensus_gain=f.get_float("consensus_gain", 0.8, ge=0), tracking_gain=f.get_float("tracking_gain", 1.2, ge=0)
    )
    co = t.table("cooperative")
    co.check_keys(("c",))
    cooperative = CooperativeSolver(c=co.get_float("c", None, gt=0) if "c" in co else None)
    critic = None
    if gain_source == "critic" or "critic" in t:
        k = t.table("critic")
        k.check_keys(("rates", "discount", "initial", "epsilon"))
        if isinstance(k.raw("rates", None), list):
            rates = k.vector("rates", REQUIRED, N, " (N)")
            if (rates <= 0).any():
                i = int(np.flatnonzero(rates <= 0)[0])
                raise k.error("rates", f"learning rates must be > 0, got rates[{i}] = {rates[i]:g}")
        else:
            rates = np.full(N, k.get_float("rates", 0.5, gt=0))
        critic = Critic(
            rates=rates,
            discount=k.get_float("discount", 1.0, gt=0, le=1),
            initial=k.get_float("initial", 0.5, ge=0),
            epsilon=k.get_float("epsilon", Critic.epsilon, gt=0),
        )
    cost.check_keys(("team_Q",))
    if "team_Q" in cost:
        Q_team = _psd(cost, "team_Q", cost.matrix("team_Q", REQUIRED, N * n, N * n, " (N n x N n)"), "team_Q")
    elif gtype == "zero_sum":
        raise cost.error("team_Q", "required for the zero_sum game (the team's shared state cost)")
    else:
        Q_team = np.zeros((N * n, N * n))
        for i, a in enumerate(agents):
            Q_team[i * n : (i + 1) * n, i * n : (i + 1) * n] = a.Q
    return Game(
        type=gtype,
        solver=solver,
        gain_source=gain_source,
        Q_team=Q_team,
        coupled=coupled,
        fixed=fixed,
        cooperative=cooperative,
        critic=critic,
    )


def _reference(top: Table, agents: Sequence[Agent], gtype: str) -> Reference:
    n = agents[0].n
    if gtype == "zero_sum":
        if "reference" in top:
            raise top.error(
                "reference",
                "the zero_sum game has no reference (agents regulate to the origin); remove the [reference] table",
            )
        return Reference(vector=np.zeros(n), feedforward=False)
    t = top.table("reference")
    every = sorted({p for ps in REF_PARAMS.values() for p in ps})
    t.check_keys(("kind", "vector", "feedforward", "x0", *every))
    kind = t.get_str("kind", "constant", REFERENCE_KINDS)
    _kind_params(t, kind, REF_PARAMS)
    params = {p: t.get_float(p, 0.0) for p in REF_PARAMS[kind]}
    if kind == "generator":
        if "vector" in t:
            raise t.error("vector", "a generator reference is x_0' = A x_0 from x0; it has no vector")
        if any(not np.array_equal(a.A, agents[0].A) for a in agents):
            raise t.error("kind", "a generator reference needs one A for every agent (x_0' = A x_0)")
        return Reference(
            kind=kind,
            vector=np.ones(n),
            feedforward=t.get_bool("feedforward", True),
            A=np.array(agents[0].A, dtype=float),
            x0=t.vector("x0", REQUIRED, n, " (n)"),
        )
    if "x0" in t:
        raise t.error("x0", f"only a generator reference starts from x0; kind '{kind}' has its own parameters")
    return Reference(
        kind=kind,
        vector=t.vector("vector", np.ones(n), n, " (n)"),
        feedforward=t.get_bool("feedforward", True),
        value=params.get("value", 0.0),
        amplitude=params.get("amplitude", 0.0),
        omega=params.get("omega", 0.0),
        phase=params.get("phase", 0.0),
        decay=params.get("decay", 0.0),
        offset=params.get("offset", 0.0),
    )


# -- hybrid, trigger, events (faults: faults_section.py) -----------------------------------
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
    return Constraint(
        level=level, kind=kind, set=t.get_str("set", REQUIRED, CONSTRAINT_SETS), params=params, roles=_roles(t, "roles")
    )


def _hybrid(t: Table, n: int, N: int) -> Hybrid:
    t.check_keys(
        (
            "enabled",
            "roles",
            "component",
            "threshold",
            "band",
            "post_jump",
            "dwell",
            "priority",
            "decision",
            "constraints",
            "timing",
        )
    )
    component = t.get_int("component", 0, ge=0)
    if component >= n:
        raise t.error("component", f"must lie in [0, n) = [0, {n}), got {component}")
    threshold = t.get_float("threshold", 1.0)
    band = t.get_float("band", 0.05, gt=0)
    lo, hi = (float(x) for x in t.vector("post_jump", [0.3, 0.5], 2, " ([lo, hi])"))
    if not lo < hi:
        raise t.error("post_jump", f"needs lo < hi, got [{lo:g}, {hi:g}]")
    first = Constraint(
        level="agent", kind="threshold", set="jump", params={"mu": threshold, "band": band}, roles=_roles(t, "roles")
    )
    constraints = (first, *(_constraint(c, N) for c in t.tables("constraints")))
    for c in constraints:
        mu, b = c.params.get("mu", 0.0), c.params.get("band", 0.0)
        if c.kind == "threshold" and c.set == "jump" and lo <= mu + b and hi >= mu - b:
            raise t.error(
                "post_jump",
                f"[{lo:g}, {hi:g}] overlaps the jump set |x - mu| <= band "
                f"(mu = {mu:g}, band = {b:g}): an agent could jump again at once (Zeno)",
            )
        if c.kind == "threshold" and c.set == "flow" and not (mu - b <= lo and hi <= mu + b):
            # landing outside C: once the dwell timer runs out the agent must jump again
            raise t.error(
                "post_jump",
                f"[{lo:g}, {hi:g}] leaves the flow set |x - mu| <= band (mu = {mu:g}, band = {b:g}): "
                "every landing point must lie in C",
            )
    return Hybrid(
        enabled=t.get_bool("enabled", True),
        component=component,
        post_jump=(lo, hi),
        dwell=t.get_float("dwell", 0.1, ge=0),
        priority=t.get_str("priority", "jump", PRIORITIES),
        decision=t.get_str("decision", "worst", DECISIONS),
        constraints=constraints,
        timing=t.get_str("timing", "crossing", TIMINGS),
    )


def _trigger(t: Table) -> Trigger:
    t.check_keys(("rule", "period", "sigma", "floor", "lam", "theta", "eta0", "miet", "predict"))
    rule = t.get_str("rule", "periodic", TRIGGER_RULES)
    miet = t.get_float("miet", 0.0, ge=0)
    if rule == "periodic" and miet > 0:
        raise t.error("miet", "is for the static and dynamic rules; the periodic rule broadcasts every `period` steps")
    floor = t.get_float("floor", 1e-3, ge=0)
    if rule == "static" and floor == 0:
        # sigma |e_i| -> 0 as the agent converges: without a floor it broadcasts at every step (Zeno-like)
        raise t.error("floor", "must be > 0 with the static rule (its threshold sigma |e_i| vanishes at consensus)")
    return Trigger(
        rule=rule,
        period=t.get_int("period", 1, ge=1),
        sigma=t.get_float("sigma", 0.05, ge=0),
        floor=floor,
        lam=t.get_float("lam", 1.0, gt=0),
        theta=t.get_float("theta", 1.0, gt=0),
        eta0=t.get_float("eta0", 0.01, ge=0),
        miet=miet,
        predict=t.get_str("predict", "hold", PREDICTIONS),
    )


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


# -- size -----------------------------------------------------------------------------------
SEED_MAX = 2**63 - 1  # seeds are mixed as 64-bit integers (hanes_bus.seeded)
MAX_RECORD_BYTES = 2 << 30  # what a run may hold in per-step records, in one process


def record_bytes(steps: int, agents: Sequence[Agent], critic: bool) -> int:
    """Bytes of the per-step records of a run (x, e, e_true, ref, u, V, flags; P_hat with the critic)."""
    per_step = sum(4 * a.n + a.m + 4 + (a.n * a.n if critic else 0) for a in agents)
    return 8 * steps * per_step


def _check_size(top: Table, dt: float, t_final: float, agents: Sequence[Agent], game_t: Table) -> None:
    """Refuse up front what would exhaust the memory later (10^9 steps, dt = 1e-300 ...)."""
    steps = t_final / dt + 1
    critic = game_t.raw("gain_source", "solver") == "critic"
    need = record_bytes(int(min(steps, 1e18)), agents, critic)
    if need > MAX_RECORD_BYTES:
        raise top.error(
            "t_final",
            f"t_final / dt = {steps:.3g} steps x {len(agents)} agents needs ~{need / 2**30:.3g} GiB of per-step "
            f"records (at most {MAX_RECORD_BYTES / 2**30:g} GiB): raise dt or shorten t_final",
        )


# -- entry points ---------------------------------------------------------------------------
def _build(raw: dict, file: str) -> Scenario:
    top = Table(raw, "", file)
    top.check_keys(TOP_KEYS)
    dt = top.get_float("dt", 0.01, gt=0)
    t_final = top.get_float("t_final", 10.0, gt=0)
    if t_final < dt:
        raise top.error("t_final", f"must be >= dt = {dt:g}, got {t_final:g}")
    game_t = top.table("game")
    game_t.check_keys(("type", "solver", "gain_source", "coupled", "fixed", "cooperative", "critic"))
    gtype = game_t.get_str("type", "graphical", GAME_TYPES)
    agents = _agents(top, gtype)
    _check_size(top, dt, t_final, agents, game_t)
    ids = [a.id for a in agents]
    graph = _graph(top.table("graph"), agents, gtype)
    metrics = top.table("metrics")
    metrics.check_keys(("tolerance",))
    faults = faults_section(top.table("faults"), ids, graph.adjacency, dt, t_final)
    return Scenario(
        name=top.get_str("name", Path(file).stem),
        path=file,
        dt=dt,
        t_final=t_final,
        seed=top.get_int("seed", 0, ge=0, le=SEED_MAX),
        agents=agents,
        graph=graph,
        reference=_reference(top, agents, gtype),
        game=_game(game_t, top.table("cost"), agents, gtype),
        hybrid=_hybrid(top.table("hybrid"), agents[0].n, len(agents)),
        trigger=_trigger(top.table("trigger")),
        events=_events(top, ids, agents[0].n, t_final),
        faults=faults,
        emergency=emergency_section(top.table("emergency"), dt, faults),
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


MAX_FILE_BYTES = 1 << 20


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, parse and validate the scenario file at ``path``, after applying ``--set`` overrides."""
    file = str(path)
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):  # a FIFO would block for ever, /dev/zero fill the memory
            raise ScenarioError(file, "", "not a regular file (a scenario is a TOML file)")
        if st.st_size > MAX_FILE_BYTES:
            raise ScenarioError(
                file, "", f"{st.st_size} bytes: larger than a scenario can be ({MAX_FILE_BYTES} at most)"
            )
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(file, "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(file, "", f"cannot read: {exc}") from None
    return load_scenario_text(text, file, overrides)
