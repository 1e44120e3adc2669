"""The network loop after emergency reconfigurations: is it still stable, and still tied to the reference?

Each agent checks only its own loop when it drops a lost neighbour (:mod:`.emergency`); the
loop the agents then run together can be unstable, or a group can be cut off from every
pinned agent (a zero eigenvalue: the group drifts).  From the run's mode switches (each one
carries the agent's whole lost set, ``neighbours_lost``) this replays every agent's
reconfiguration and checks the stacked continuous loop after each step that changed one:

    xi_i' = A_i xi_i - B_i K_i' (s_i' xi_i - sum_{j kept} w_ij' xi_j)

(``K_i'``, ``s_i'``, ``w_ij'``: the agent's gain and weights for its lost set; a lost
neighbour whose last value is held, or a lost leader held or extrapolated, is an input to
the loop, not a state of it).  Stable iff every eigenvalue has Re < 0.  Local gains on a
graphical game only (the global profiles and the zero-sum game hold every value, nothing is
dropped), up to :data:`MAX_DIM` states (dense eigenvalues).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hanes_agents.agent import emergency as em_mod
from hanes_agents.linear import unreachable_from_reference
from hanes_agents.nash import STABILITY_TOL, GraphicalGame, Strategy, game_of
from hanes_agents.scenario import Scenario

MAX_DIM = 512


def failing(loop: dict[str, Any]) -> bool:
    """A checked loop (an entry of :func:`reconfigured_loops`) that is unstable or cut off from the reference."""
    return not loop.get("skipped") and (not loop["stable"] or bool(loop["cut_off"]))


def reconfigured_loops(
    sc: Scenario, strategy: Callable[[], Strategy], switches: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """After each step with mode switches: the agents in emergency mode and their lost
    neighbours, the loop's rightmost eigenvalue, ``stable``, and the agents ``cut_off`` from
    every pinned agent by the dropped links.  Empty when nothing applies (no switch, global
    or zero-sum strategies); one entry with ``skipped`` beyond :data:`MAX_DIM` states.
    ``strategy`` gives the run's profile, asked for only when there is something to check."""
    if not switches or sc.game.type != "graphical":
        return []
    N, n = sc.N, sc.n
    if N * n > MAX_DIM:
        return [{"skipped": f"N n = {N * n} > {MAX_DIM}: the reconfigured loops are not checked"}]
    profile = strategy()
    if not profile.local:
        return []
    game = game_of(sc)
    assert isinstance(game, GraphicalGame)  # sc.game.type == "graphical"
    W, s = np.asarray(game.W, dtype=float), np.asarray(game.s, dtype=float)
    g = s - W.sum(axis=1)
    K = np.asarray(profile.K, dtype=float).reshape(N, -1, n)
    index = {a.id: i for i, a in enumerate(sc.agents)}
    leader = np.array([a.role == "leader" for a in sc.agents])
    lost = np.zeros((N, N), dtype=bool)
    gains: dict[tuple[int, float], np.ndarray] = {}
    out: list[dict[str, Any]] = []
    for step in sorted({int(sw["step"]) for sw in switches}):
        for sw in (sw for sw in switches if int(sw["step"]) == step):
            i = index[str(sw["agent"])]
            lost[i] = False
            lost[i, [index[str(a)] for a in sw.get("neighbours_lost", [])]] = True
        Acl = np.zeros((N * n, N * n))
        kept = np.zeros((N, N))
        for i, a in enumerate(sc.agents):
            w, s_i, _ = em_mod.reconfigured(
                W[i], float(s[i]), float(g[i]), lost[i] & (W[i] > 0), leader, sc.emergency.leader
            )
            Ki = K[i]
            if abs(s_i - s[i]) > 1e-12 * max(1.0, s[i]):
                key = (i, round(s_i, 12))
                if key not in gains:
                    gains[key] = em_mod.emergency_gain(a.A, a.B, a.Q, a.R, s_i)[0]
                Ki = gains[key]
            w = np.where(lost[i], 0.0, w)  # held or extrapolated: an input, not a state of the loop
            kept[i] = w
            BK = a.B @ Ki[: a.B.shape[1]]  # the agent's own inputs of a padded gain
            rows = slice(i * n, (i + 1) * n)
            Acl[rows, rows] += a.A - s_i * BK
            for j in np.flatnonzero(w):
                Acl[rows, j * n : (j + 1) * n] += w[j] * BK
        ev = np.linalg.eigvals(Acl)
        lam = complex(ev[int(np.argmax(ev.real))])
        cut = unreachable_from_reference(kept, g, leader) if lost.any() else []
        out.append(
            {
                "step": step,
                "t": round(step * sc.dt, 12),
                "lost": {
                    sc.agents[i].id: [sc.agents[j].id for j in np.flatnonzero(lost[i])]
                    for i in np.flatnonzero(lost.any(axis=1))
                },
                "max_re": lam.real,
                "stable": bool(lam.real < -STABILITY_TOL),
                "cut_off": [sc.agents[i].id for i in cut],
                # those that follow a lost leader's held (or extrapolated) value instead
                "holding_leader": [
                    sc.agents[i].id for i in np.flatnonzero((lost & leader[None, :] & (W > 0)).any(axis=1))
                ],
            }
        )
    return out
