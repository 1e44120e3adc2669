"""The ``[faults]`` and ``[emergency]`` sections of a scenario: link faults, outages,
process faults and the network layer's timeouts (docs/scenario-format.md)."""

from __future__ import annotations

import numpy as np

from hanes_agents.scenario.model import LEADER_POLICIES, Emergency
from hanes_agents.scenario.table import (
    REQUIRED,
    Table,
    agent_ref,
    describe,
    id_index,
)
from hanes_bus.faults import (
    AGENT_FAULT_KINDS,
    JITTER_KINDS,
    AgentFault,
    FaultModel,
    GilbertElliott,
    LinkFault,
    Outage,
)

LINK_KEYS = (
    "delay",
    "jitter",
    "delay_s",
    "jitter_s",
    "jitter_dist",
    "loss",
    "burst",
    "duplicate",
    "reorder",
    "reorder_gap",
)


def _burst(t: Table, default: GilbertElliott | None) -> GilbertElliott | None:
    if "burst" not in t:
        return default
    b = t.table("burst")
    b.check_keys(("p", "r", "loss_bad", "loss_good"))
    base = default or GilbertElliott(0.0, 1.0)
    p = b.get_float("p", REQUIRED if default is None else base.p, ge=0, le=1)
    r = b.get_float("r", REQUIRED if default is None else base.r, gt=0, le=1)
    return GilbertElliott(
        p=p,
        r=r,
        loss_bad=b.get_float("loss_bad", base.loss_bad, ge=0, le=1),
        loss_good=b.get_float("loss_good", base.loss_good, ge=0, le=1),
    )


def _steps_or_seconds(t: Table, key: str, default: float, dt: float) -> float:
    """``key`` in steps, or ``key_s`` in seconds (converted with dt); not both."""
    if key in t and f"{key}_s" in t:
        raise t.error(f"{key}_s", f"give {key} (steps) or {key}_s (seconds), not both")
    if f"{key}_s" in t:
        return t.get_float(f"{key}_s", None, ge=0) / dt
    return t.get_float(key, default, ge=0)


def _link_fault(t: Table, default: LinkFault, dt: float) -> LinkFault:
    loss = t.get_float("loss", default.loss, ge=0, le=1)
    burst = _burst(t, default.burst)
    if "loss" in t and "burst" in t and loss > 0:
        raise t.error("burst", "set either loss (Bernoulli) or burst (Gilbert-Elliott), not both")
    if "loss" in t and "burst" not in t:
        burst = None  # a link's own Bernoulli loss replaces an inherited burst model
    elif "burst" in t and "loss" not in t:
        loss = 0.0
    return LinkFault(
        delay=_steps_or_seconds(t, "delay", default.delay, dt),
        jitter=_steps_or_seconds(t, "jitter", default.jitter, dt),
        jitter_dist=t.get_str("jitter_dist", default.jitter_dist, JITTER_KINDS),
        loss=loss,
        burst=burst,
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
    return round(start / dt), round(end / dt)


def _outage(t: Table, ids: list[str], adjacency: np.ndarray, dt: float, t_final: float) -> Outage:
    t.check_keys(("name", "start", "end", "links", "bidirectional", "groups"))
    start, end = _window(t, dt, t_final)
    graph_links = {(int(j), int(i)) for i, j in zip(*np.nonzero(adjacency > 0), strict=True) if i != j}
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
                raise t.error(f"links[{q}]", f"must be a [from, to] pair of agent ids, got {describe(pair)}")
            a, b = (id_index(t, f"links[{q}]", str(v), ids) for v in pair)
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
            raise t.error("groups", 'must list at least two non-empty groups of agent ids, e.g. [["a", "b"], ["c"]]')
        side: dict[int, int] = {}
        for gq, group in enumerate(groups):
            for q, v in enumerate(group):
                i = id_index(t, f"groups[{gq}][{q}]", str(v), ids)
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
            raise t.error("duration", 'not for a crash (a crashed agent stays down; use kind = "restart")')
        duration = 0.0
    else:
        duration = t.get_float("duration", REQUIRED, gt=0)
    return AgentFault(agent=agent_ref(t, "agent", ids), kind=kind, t=at, duration=duration)


def faults_section(t: Table, ids: list[str], adjacency: np.ndarray, dt: float, t_final: float) -> FaultModel:
    """``[faults]``: per-link faults (default and overrides), outages, process faults."""
    t.check_keys(("default", "links", "outages", "agents"))
    d = t.table("default")
    d.check_keys(LINK_KEYS)
    default = _link_fault(d, LinkFault(), dt)
    overrides: dict[tuple[int, int], LinkFault] = {}
    seen: dict[tuple[int, int], str] = {}
    for link in t.tables("links"):
        link.check_keys(("from", "to", *LINK_KEYS))
        src, dst = agent_ref(link, "from", ids), agent_ref(link, "to", ids)
        if adjacency[dst, src] <= 0:
            raise link.error(
                None,
                f"no link '{ids[src]}' -> '{ids[dst]}' in the graph: agent '{ids[dst]}' does not "
                f"hear agent '{ids[src]}' (graph.adjacency[{dst}][{src}] = 0)",
            )
        if (src, dst) in seen:
            raise link.error(None, f"duplicate link '{ids[src]}' -> '{ids[dst]}' (also {seen[src, dst]})")
        seen[src, dst] = link.path
        overrides[src, dst] = _link_fault(link, default, dt)
    outages = tuple(_outage(o, ids, adjacency, dt, t_final) for o in t.tables("outages"))
    agent_faults = tuple(sorted((_agent_fault(a, ids, t_final) for a in t.tables("agents")), key=lambda f: f.t))
    return FaultModel(default=default, overrides=overrides, outages=outages, agent_faults=agent_faults)


def emergency_section(t: Table, dt: float, faults: FaultModel) -> Emergency:
    """``[emergency]``: when a neighbour counts as lost."""
    t.check_keys(("enabled", "silence", "stall", "leader"))
    em = Emergency(
        enabled=t.get_bool("enabled", True),
        silence=t.get_float("silence", 0.5, gt=0),
        stall=t.get_float("stall", Emergency.stall, gt=0),
        leader=t.get_str("leader", "hold", LEADER_POLICIES),
    )
    links = [faults.default, *faults.overrides.values()]
    slowest = max(
        lf.delay + (3 * lf.jitter if lf.jitter_dist == "normal" else lf.jitter) + (lf.reorder_gap if lf.reorder else 0)
        for lf in links
    )
    if em.enabled and em.silence / dt <= slowest:
        raise t.error(
            "silence",
            f"must exceed the slowest link delay ({slowest:g} steps = {slowest * dt:g} s), "
            f"or every delayed link would count as silent; got {em.silence:g} s",
        )
    return em
