"""The ``[game]``, ``[cost]`` and ``[reference]`` sections: the game, its solver and what it tracks."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hanes_agents.scenario.model import (
    GAIN_SOURCES,
    REFERENCE_KINDS,
    SOLVERS,
    Agent,
    CooperativeSolver,
    CoupledSolver,
    Critic,
    FixedGains,
    Game,
    Reference,
)
from hanes_agents.scenario.table import REQUIRED, Table, kind_params, psd

REF_PARAMS = {
    "constant": ("value",),
    "sinusoid": ("amplitude", "omega", "phase", "offset"),
    "damped_cosine": ("amplitude", "decay", "omega", "phase", "offset"),
    "generator": (),  # x0, a vector (n)
}


def game_section(t: Table, cost: Table, agents: tuple[Agent, ...], gtype: str) -> Game:
    """``[game]`` (the solver and its options, the critic) and ``[cost]``."""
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
    covariance = t.get_str("covariance", "error", ("error", "state"))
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
        Q_team = psd(cost, "team_Q", cost.matrix("team_Q", REQUIRED, N * n, N * n, " (N n x N n)"), "team_Q")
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
        covariance=covariance,
        Q_team=Q_team,
        coupled=coupled,
        fixed=fixed,
        cooperative=cooperative,
        critic=critic,
    )


def reference_section(top: Table, agents: Sequence[Agent], gtype: str) -> Reference:
    """``[reference]``: the signal the leaders track (none in the zero_sum game)."""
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
    kind_params(t, kind, REF_PARAMS)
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
