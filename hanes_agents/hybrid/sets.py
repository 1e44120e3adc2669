"""Hierarchical flow set C and jump set D, evaluated per agent with local information only.

Each :class:`~hanes_agents.scenario.model.Constraint` is a condition at one level:

- ``agent``  (``threshold``):    |x_i[c] - mu| <= band            (own state)
- ``pair``   (``max_gap``):      |x_i[c] - x_hat_j[c]| <= bound   for every neighbour j (held values)
- ``global`` (``value_budget``): V_i(e_i) <= share * budget        (the agent's share of sum_i V_i <= budget)

A global objective is made locally checkable by splitting its budget: if every agent
keeps its share, the sum holds.  Composition:

    D_i = union of the regions of the ``set = "jump"`` constraints        (empty if none)
    C_i = intersection of the regions of the ``set = "flow"`` constraints (everything if none)

A constraint whose ``roles`` exclude agent i does not restrict it (contributes nothing
to D_i and everything to C_i).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hanes_agents.scenario import Constraint


def constraint_holds(
    con: Constraint,
    x: np.ndarray,
    held: np.ndarray,
    neighbours: np.ndarray,
    values: np.ndarray,
    component: int,
) -> np.ndarray:
    """Where ``con`` holds, per agent.

    x: (N, n) own states; held: (N, N, n) held neighbour states (``held[i, j]`` is what
    agent i last received from j); neighbours: (N, N) bool; values: (N,) V_i(e_i).
    """
    c = component
    p = con.params
    if con.kind == "threshold":
        return np.abs(x[:, c] - p["mu"]) <= p["band"]
    if con.kind == "max_gap":
        gap = np.abs(x[:, None, c] - held[:, :, c])
        return np.all(np.where(neighbours, gap <= p["bound"], True), axis=1)
    if con.kind == "value_budget":
        return values <= p["share"] * p["budget"]
    raise ValueError(f"unknown constraint kind {con.kind!r}")


def flow_and_jump_sets(
    constraints: Sequence[Constraint],
    roles: Sequence[str],
    x: np.ndarray,
    held: np.ndarray,
    neighbours: np.ndarray,
    values: np.ndarray,
    component: int,
) -> tuple[np.ndarray, np.ndarray]:
    """``(in_C, in_D)``: (N,) booleans, membership of each agent's flow and jump set."""
    N = x.shape[0]
    in_C = np.ones(N, dtype=bool)
    in_D = np.zeros(N, dtype=bool)
    for con in constraints:
        applies = np.array([r in con.roles for r in roles])
        holds = constraint_holds(con, x, held, neighbours, values, component)
        if con.set == "jump":
            in_D |= applies & holds
        else:
            in_C &= ~applies | holds
    return in_C, in_D
