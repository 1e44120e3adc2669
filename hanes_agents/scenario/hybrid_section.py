"""The ``[hybrid]``, ``[trigger]`` and ``[[events]]`` sections: jumps, broadcasts and scripted events."""

from __future__ import annotations

from hanes_agents.scenario.model import (
    CONSTRAINT_KINDS,
    CONSTRAINT_LEVELS,
    CONSTRAINT_SETS,
    DECISIONS,
    EVENT_KINDS,
    PREDICTIONS,
    PRIORITIES,
    ROLES,
    TIMINGS,
    TRIGGER_RULES,
    Constraint,
    Event,
    Hybrid,
    Trigger,
)
from hanes_agents.scenario.table import REQUIRED, Table, agent_ref, choice, describe, kind_params

KIND_LEVEL = {"threshold": "agent", "max_gap": "pair", "value_budget": "global"}
KIND_PARAMS = {"threshold": ("mu", "band"), "max_gap": ("bound",), "value_budget": ("budget", "share")}


def _roles(t: Table, key: str) -> tuple[str, ...]:
    v = t.raw(key, list(ROLES))
    if not isinstance(v, list) or not all(isinstance(r, str) for r in v):
        raise t.error(key, f"expected an array of role names, got {describe(v)}")
    for r in v:
        if r not in ROLES:
            raise t.error(key, choice(r, ROLES))
    return tuple(v)


def _constraint(t: Table, N: int) -> Constraint:
    every = sorted({p for ps in KIND_PARAMS.values() for p in ps})
    t.check_keys(("level", "kind", "set", "roles", *every))
    kind = t.get_str("kind", REQUIRED, CONSTRAINT_KINDS)
    level = t.get_str("level", REQUIRED, CONSTRAINT_LEVELS)
    if level != KIND_LEVEL[kind]:
        raise t.error("level", f"kind '{kind}' is a {KIND_LEVEL[kind]}-level constraint, got level '{level}'")
    kind_params(t, kind, KIND_PARAMS)
    if kind == "threshold":
        params = {"mu": t.get_float("mu", REQUIRED), "band": t.get_float("band", REQUIRED, gt=0)}
    elif kind == "max_gap":
        params = {"bound": t.get_float("bound", REQUIRED, gt=0)}
    else:
        params = {"budget": t.get_float("budget", REQUIRED, gt=0), "share": t.get_float("share", 1.0 / N, gt=0, le=1)}
    return Constraint(
        level=level, kind=kind, set=t.get_str("set", REQUIRED, CONSTRAINT_SETS), params=params, roles=_roles(t, "roles")
    )


def hybrid_section(t: Table, n: int, N: int) -> Hybrid:
    """``[hybrid]``: the jump logic and its ``[[hybrid.constraints]]``."""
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


def trigger_section(t: Table) -> Trigger:
    """``[trigger]``: when an agent broadcasts its state."""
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


def events_section(top: Table, ids: list[str], n: int, t_final: float) -> tuple[Event, ...]:
    """``[[events]]``: scripted jumps and disturbances."""
    events = []
    for e in top.tables("events"):
        e.check_keys(("t", "kind", "agent", "force", "dx"))
        t = e.get_float("t", REQUIRED, ge=0)
        if t > t_final:
            raise e.error("t", f"must be <= t_final = {t_final:g}, got {t:g}")
        kind = e.get_str("kind", REQUIRED, EVENT_KINDS)
        agent = agent_ref(e, "agent", ids)
        if kind == "jump":
            if "dx" in e:
                raise e.error("dx", "not allowed for a jump event (the jump map sets the post-jump state)")
            events.append(Event(t=t, kind=kind, agent=agent, force=e.get_bool("force", True)))
        else:
            if "force" in e:
                raise e.error("force", "only for jump events")
            events.append(Event(t=t, kind=kind, agent=agent, dx=e.vector("dx", REQUIRED, n, " (n)")))
    return tuple(events)
