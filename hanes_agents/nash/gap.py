"""Nash verification: how much each agent (or side) could gain by deviating unilaterally.

For a profile of global gains ``u_j = -K_j z`` (local gains are lifted first,
:func:`~hanes_agents.nash.game.lift`) and agent i's own objective
``J_i = int z^T Qo_i z + sum_j u_j^T Ro_ij u_j dt``:

* profile cost ``z0^T P_i^prof z0`` with
  ``Acl^T P_i^prof + P_i^prof Acl + Qo_i + sum_j K_j^T Ro_ij K_j = 0``, ``Acl = A - sum_j B_j K_j``
  (requires Acl Hurwitz, else the cost is infinite);
* best response, all others fixed: the LQR problem
  ``(A - sum_{j != i} B_j K_j, B_i)``, state cost ``Qo_i + sum_{j != i} K_j^T Ro_ij K_j``,
  control weight ``Ro_ii`` - the CARE's stabilising solution P_i^BR (the optimum over
  stabilising feedbacks; the state cost may be indefinite, so a game-capable CARE is used);
  when it has none the gap is None with the reason;
* gap: ``abs = z0^T (P_i^prof - P_i^BR) z0``, ``rel = abs / |z0^T P_i^prof z0|``,
  ``trace = tr(P_i^prof - P_i^BR)`` (the expected gain for z0 ~ N(0, I)), ``trace_rel``
  that over ``|tr P_i^prof|``.

Units and sign convention.  The gap is the *improvement available to the deviator, in its
own objective*, so it is >= 0 in exact arithmetic for every agent and both game types;
``gap ~ 0`` means the agent cannot gain (Nash / saddle), ``gap > 0`` is what it would gain,
and ``gap < -tol`` can only be a numerical failure.

* graphical game: ``Qo_i = E_i^T Q_i E_i``, ``Ro_ii = R_i``, ``Ro_ij = R_ij``; costs are J_i.
* zero-sum game: agent i's objective is ``sign_i J`` (minimisers +J, maximisers -J), i.e.
  ``Qo_i = sign_i Q``, ``Ro_ij = sign_i R_j`` (so ``Ro_ii > 0`` for everyone).  The reported
  ``cost`` / ``best_response_cost`` are in units of the shared J (a pursuer's best response
  lowers J, an evader's raises it), and ``abs = sign_i (cost - best_response_cost)``.
  :func:`side_gaps` lets a whole side (all pursuers, all evaders) deviate jointly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from hanes_agents.nash.game import GraphicalGame, TeamGame, game_of, initial_error, lift
from hanes_agents.nash.riccati import DEFAULT_TOL, NoStabilisingSolution, care, lyap
from hanes_agents.nash.strategy import Strategy
from hanes_agents.scenario import Scenario

__all__ = ["nash_gaps", "profile_costs", "side_gaps"]


@dataclass(frozen=True, eq=False)
class _LQ:
    """A general N-player LQ game in agents' own (minimised) objectives."""

    A: np.ndarray  # (d, d)
    B: np.ndarray  # (N, d, m)
    Qo: np.ndarray  # (N, d, d)
    Ro: np.ndarray  # (N, N, m, m): Ro[i, j] weight of agent i on u_j
    sign: np.ndarray  # (N,) factor from own objective to reported units


def _lq(game: GraphicalGame | TeamGame) -> _LQ:
    if isinstance(game, TeamGame):
        N = game.N
        sg = game.sign.astype(float)
        Qo = sg[:, None, None] * game.Q[None]
        Ro = sg[:, None, None, None] * np.broadcast_to(game.R[None], (N, N, game.m, game.m))
        return _LQ(game.A, game.B, Qo, Ro, sg)
    Ab, Bb = game.global_system()
    Qo = np.stack([game.cost_weights(i)[0] for i in range(game.N)])
    Ro = np.array(game.R_cross, dtype=float, copy=True)
    Ro[np.arange(game.N), np.arange(game.N)] = game.R
    return _LQ(Ab, Bb, Qo, Ro, np.ones(game.N))


def _resolve(obj: Scenario | GraphicalGame | TeamGame, strategy: Strategy, z0):
    game = game_of(obj) if isinstance(obj, Scenario) else obj
    if z0 is None:
        if not isinstance(obj, Scenario):
            raise ValueError("nash_gaps: pass z0 (the initial error / state) when giving a game instead of a scenario")
        z0 = initial_error(obj)
    if strategy.local:
        if not isinstance(game, GraphicalGame):
            raise ValueError("a local strategy needs a graphical game")
        K = lift(game, strategy.K)
    else:
        K = np.asarray(strategy.K, dtype=float)
    lq = _lq(game)
    z0 = np.asarray(z0, dtype=float).ravel()
    if z0.shape != (lq.A.shape[0],) or K.shape != (lq.B.shape[0], lq.B.shape[2], lq.A.shape[0]):
        raise ValueError(f"nash_gaps: z0 {z0.shape} / gains {K.shape} do not fit the game (dimension {lq.A.shape[0]})")
    return lq, K, z0


def _cost_matrix(lq: _LQ, K: np.ndarray, i: int, tol: float) -> np.ndarray:
    """P_i^prof (own units); raises NoStabilisingSolution if the profile is not stabilising."""
    Acl = lq.A - np.einsum("jdm,jmk->dk", lq.B, K)
    C = lq.Qo[i] + sum(K[j].T @ lq.Ro[i, j] @ K[j] for j in range(len(K)) if np.any(lq.Ro[i, j]))
    return lyap(Acl, C, tol=tol, require_stable=True, label=f"agent {i}: profile cost")


def _best_response(lq: _LQ, K: np.ndarray, members: Sequence[int], tol: float) -> np.ndarray:
    """P^BR (own units of ``members[0]``; members share one objective) of a joint deviation."""
    N = len(K)
    i0 = members[0]
    others = [j for j in range(N) if j not in members]
    A_dev = lq.A - sum((lq.B[j] @ K[j] for j in others), np.zeros_like(lq.A))
    Q_dev = lq.Qo[i0] + sum((K[j].T @ lq.Ro[i0, j] @ K[j] for j in others if np.any(lq.Ro[i0, j])), np.zeros_like(lq.A))
    B_dev = np.concatenate([lq.B[j] for j in members], axis=1)
    R_dev = sla.block_diag(*[lq.Ro[i0, j] for j in members])
    who = f"agent {i0}" if len(members) == 1 else f"agents {list(members)}"
    return care(A_dev, B_dev, Q_dev, R_dev, tol=tol, require_psd=False, label=f"{who}: best response").P


def _gap_entry(lq: _LQ, K: np.ndarray, members: Sequence[int], z0: np.ndarray, tol: float) -> dict:
    i0 = members[0]
    sg = float(lq.sign[i0])
    out: dict = {
        "sign": int(sg),
        "cost": None,
        "best_response_cost": None,
        "abs": None,
        "rel": None,
        "trace": None,
        "trace_rel": None,
        "reason": None,
    }
    try:
        Pp = _cost_matrix(lq, K, i0, tol)
    except NoStabilisingSolution as exc:
        out.update(cost=float("inf") * sg, reason=f"profile not stabilising: {exc}")
        return out
    own = float(z0 @ Pp @ z0)
    out["cost"] = sg * own
    try:
        Pb = _best_response(lq, K, members, tol)
    except NoStabilisingSolution as exc:
        out["reason"] = f"no stabilising best response: {exc}"
        return out
    own_br = float(z0 @ Pb @ z0)
    gap = own - own_br
    out.update(
        best_response_cost=sg * own_br,
        abs=gap,
        rel=gap / abs(own) if own != 0 else (0.0 if gap == 0 else float("inf")),
        trace=float(np.trace(Pp - Pb)),
        trace_rel=float(np.trace(Pp - Pb)) / abs(float(np.trace(Pp))) if np.trace(Pp) != 0 else 0.0,
    )
    return out


def nash_gaps(
    obj: Scenario | GraphicalGame | TeamGame, strategy: Strategy, z0=None, *, tol: float = DEFAULT_TOL
) -> list[dict]:
    """Per-agent unilateral-deviation gaps of ``strategy`` (see module docstring).

    ``obj`` is a scenario (then ``z0`` defaults to its initial error, see
    :func:`~hanes_agents.nash.game.initial_error`) or a game (then pass ``z0``).  Returns one
    dict per agent: ``agent, sign, cost, best_response_cost, abs, rel, trace, reason``
    (``reason`` is None unless the gap could not be computed, then abs/rel/trace are None).
    """
    lq, K, z0 = _resolve(obj, strategy, z0)
    return [{"agent": i, **_gap_entry(lq, K, [i], z0, tol)} for i in range(len(K))]


def side_gaps(obj: Scenario | TeamGame, strategy: Strategy, z0=None, *, tol: float = DEFAULT_TOL) -> list[dict]:
    """Joint-deviation gaps of each side of a zero-sum game: all minimisers ("pursuers") together,
    all maximisers ("evaders") together, the other side fixed.  Same fields as
    :func:`nash_gaps` with ``side`` and ``agents`` instead of ``agent``."""
    if not isinstance(game_of(obj) if isinstance(obj, Scenario) else obj, TeamGame):
        raise ValueError("side_gaps is defined for zero-sum team games only")
    lq, K, z0 = _resolve(obj, strategy, z0)
    out = []
    for name, sg in (("pursuers", 1.0), ("evaders", -1.0)):
        members = [int(i) for i in np.flatnonzero(lq.sign == sg)]
        if members:
            out.append({"side": name, "agents": members, **_gap_entry(lq, K, members, z0, tol)})
    return out


def profile_costs(
    obj: Scenario | GraphicalGame | TeamGame, strategy: Strategy, *, tol: float = DEFAULT_TOL
) -> np.ndarray:
    """P_i^prof for every agent (N, d, d) in reported units (J_i, or the shared J for zero-sum)."""
    game = game_of(obj) if isinstance(obj, Scenario) else obj
    if strategy.local:
        if not isinstance(game, GraphicalGame):
            raise ValueError(f"{strategy.solver}: a local strategy belongs to a graphical game")
        K = lift(game, strategy.K)
    else:
        K = np.asarray(strategy.K, dtype=float)
    lq = _lq(game)
    return np.stack([lq.sign[i] * _cost_matrix(lq, K, i, tol) for i in range(len(K))])
