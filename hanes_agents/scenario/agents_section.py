"""The ``[defaults]``, ``[[agents]]`` and ``[graph]`` sections: the players and who hears whom."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from hanes_agents.linear import uncontrollable_unstable_modes, unreachable_from_reference, zoh
from hanes_agents.scenario.errors import agent_path, listing
from hanes_agents.scenario.model import ROLES, Agent, Graph
from hanes_agents.scenario.table import (
    REQUIRED,
    Table,
    describe,
    number,
    psd,
    symmetric,
    unknown_id,
)
from hanes_bus.keys import LAUNCHER_ID, RECORDER_ID, id_problem

DEFAULT_KEYS = ("A", "B", "Q", "R", "jump_weight", "role", "x0")
AGENT_KEYS = ("id", "role", "A", "B", "x0", "Q", "R", "R_others", "jump_weight")
GAME_ROLES = {"graphical": ("leader", "follower"), "zero_sum": ("pursuer", "evader")}
COND_MAX = 1e12  # R beyond this condition number is treated as singular


def _fmt_mode(lam: complex) -> str:
    return f"{lam.real:.6g}" if abs(lam.imag) < 1e-12 else f"{lam.real:.6g}{lam.imag:+.6g}j"


def _agent_ids(entries: list[Table]) -> list[str]:
    ids: list[str] = []
    for e in entries:
        v = e.raw("id", REQUIRED)
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            raise e.error("id", f"expected a string (or integer), got {describe(v)}")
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


def _sampled_problem(A: np.ndarray, B: np.ndarray, dt: float, seen: dict[bytes, str | None]) -> str | None:
    """Why ``x' = A x + B u`` cannot be sampled at ``dt`` (its zero-order hold overflows), or
    None; ``seen``: the answers for pairs already checked (agents share their A and B)."""
    key = A.tobytes() + b"|" + B.tobytes() + A.shape[0].to_bytes(4, "little")
    if key not in seen:
        with np.errstate(all="ignore"):
            Phi, Gam = zoh(A, B, dt)
        ok = bool(np.isfinite(Phi).all() and np.isfinite(Gam).all())
        seen[key] = (
            None
            if ok
            else (
                f"the sampled dynamics e^(A dt) at dt = {dt:g} are not finite (largest |A| dt = "
                f"{float(np.abs(A).max()) * dt:.3g}): scale A down or make dt smaller"
            )
        )
    return seen[key]


def _agent(t: Table, aid: str, first: Agent | None, gtype: str, dt: float, sampled: dict[bytes, str | None]) -> Agent:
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
    if (why := _sampled_problem(A, B, dt, sampled)) is not None:
        raise t.error("A", why)
    if gtype == "zero_sum" and first is not None and m != first.m:
        raise t.error(
            "B",
            f"has m = {m} inputs but {agent_path(0, first.id)} has m = {first.m}: the agents of a zero-sum game "
            "share m (give an agent fewer inputs with zero columns of B)",
        )
    x0 = t.vector("x0", np.zeros(n), n, " (n)")
    Q = psd(t, "Q", t.matrix("Q", np.eye(n), n, n, " (n x n)"), "Q")
    R = symmetric(t, "R", t.matrix("R", np.eye(m), m, m, " (m x m)"), "R")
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
            raise ro.error(j_id, unknown_id(j_id, ids))
        if j_id == agent.id:
            raise ro.error(j_id, "an agent's own input weight is R, not R_others")
        j = ids.index(j_id)
        mj = widths[j]
        Rij = psd(
            ro, j_id, ro.matrix(j_id, REQUIRED, mj, mj, f" (m_j x m_j with m_j = {mj}, agent {j_id}'s inputs)"), "R_ij"
        )
        R_others[j] = np.pad(Rij, ((0, m - mj), (0, m - mj)))
    mi, pad = agent.m, m - agent.m
    B = np.pad(agent.B, ((0, 0), (0, pad)))
    R = np.zeros((m, m))
    R[:mi, :mi] = agent.R
    R[mi:, mi:] = agent.sign * np.eye(pad)
    return replace(agent, B=B, R=R, R_others=R_others, inputs=mi)


def agents_section(top: Table, gtype: str, dt: float) -> tuple[Agent, ...]:
    """``[defaults]`` and ``[[agents]]``: the players, padded to one input width m (each
    agent's dynamics must be sampled at ``dt`` without overflow)."""
    sampled: dict[bytes, str | None] = {}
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
        agents.append(_agent(merged, aid, agents[0] if agents else None, gtype, dt, sampled))
        tables.append(merged)
    widths = [a.m for a in agents]
    m = max(widths)
    return tuple(_pad_inputs(a, t, ids, widths, m) for a, t in zip(agents, tables, strict=True))


def _edges(t: Table, ids: Sequence[str]) -> np.ndarray:
    """The adjacency matrix from ``edges = [[LISTENER, SPEAKER, WEIGHT], ...]`` (weight 1 if
    left out): the sparse form, for graphs whose N x N matrix would not fit a scenario file."""
    v = t.raw("edges", REQUIRED)
    if not isinstance(v, list) or not v:
        raise t.error("edges", f"expected a nonempty array of [listener, speaker, weight], got {describe(v)}")
    adj = np.zeros((len(ids), len(ids)))
    first: dict[tuple[int, int], int] = {}
    for k, e in enumerate(v):
        if not isinstance(e, list) or len(e) not in (2, 3):
            raise t.error(
                "edges",
                f'edges[{k}]: expected [listener, speaker] or [listener, speaker, weight], e.g. ["a2", "a0", 0.5]; got {describe(e)}',
            )
        ij = []
        for x in e[:2]:
            if isinstance(x, bool) or not isinstance(x, (str, int)):
                raise t.error("edges", f"edges[{k}]: expected agent ids, got {describe(x)}")
            if str(x) not in ids:
                raise t.error("edges", f"edges[{k}]: {unknown_id(str(x), ids)}")
            ij.append(ids.index(str(x)))
        i, j = ij
        w = number(e[2], t.file, f"{t.field('edges')}[{k}][2]") if len(e) == 3 else 1.0
        if w <= 0:
            raise t.error("edges", f"edges[{k}]: the weight must be > 0 (leave the edge out for none), got {w:g}")
        if i == j:
            raise t.error("edges", f"edges[{k}]: agent '{ids[i]}' hears itself (no self-loops)")
        if (i, j) in first:
            raise t.error("edges", f"edges[{k}]: agent '{ids[i]}' hears '{ids[j]}' twice (also edges[{first[i, j]}])")
        first[i, j] = k
        adj[i, j] = w
    return adj


def graph_section(t: Table, agents: tuple[Agent, ...], gtype: str) -> Graph:
    """``[graph]``: who hears whom (adjacency or edges) and who sees the reference (pinning)."""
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
        names = listing([ids[i] for i in lost])
        verb = "agent {} is" if len(lost) == 1 else "agents {} are"
        raise t.error(None, f"no spanning tree rooted at the leader/reference: {verb.format(names)} unreachable")
    return Graph(adjacency=adj, pinning=pin)
