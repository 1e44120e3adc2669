"""Phase 1 of a step: the jumps of a group's hosted agents (docs/formulation.md, section 4).

A :class:`JumpPhase` holds what the jumps of some agents need over a run -- their dwell
timers, jump counts, the jumps and declined decisions so far, the jumps found inside the
last flow -- and carries them out at each sample (:meth:`JumpPhase.at_sample`), on a
coasted step (:meth:`JumpPhase.coast`) and inside the flow (:meth:`JumpPhase.cross`).  It
owns no state of the plant or the network: each call is handed the group's current state
``x`` (written in place where an agent jumps), the held neighbour values, the in-degree
``s`` in force (emergency mode changes it), and two functions of the group's strategy:

* ``errors(x, x_ref)``: the local errors e of states ``x`` against the reference ``x_ref``;
* ``terms(x, e)``: ``(V, vPv, vPe)`` of every hosted agent at those states and errors (the
  value and the two terms by which a jump of x_i[c] moves it, for eq. 17).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hanes_agents.agent.plant import reference
from hanes_agents.hybrid import crossing_time, flow_and_jump_sets, flow_for
from hanes_agents.hybrid import jump as jump_mod
from hanes_agents.scenario import Scenario

Errors = Callable[[np.ndarray, np.ndarray], np.ndarray]
Terms = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class JumpPhase:
    """The jumps of the hosted agents ``idx`` (global indices, ascending) whose links in use
    are ``uses`` (G, N)."""

    def __init__(self, sc: Scenario, idx: np.ndarray, uses: np.ndarray):
        self.sc, self.idx, self.uses = sc, idx, uses
        G = len(idx)
        agents = [sc.agents[i] for i in idx]
        self.roles = [a.role for a in agents]
        self.sign = np.array([a.sign for a in agents])
        self.w_jump = np.array([a.jump_weight for a in agents])
        self.last_jump = np.full(G, -np.inf)  # the time of each hosted agent's last jump (its dwell timer)
        self.jump_count = np.zeros(G, dtype=np.int64)  # its messages carry it
        self.declined = np.zeros(G, dtype=np.int64)
        self.declines: list[dict[str, Any]] = []  # each declined decision, for the recording (taken by the host)
        self.jumps: list[dict[str, Any]] = []
        self.no_jumps = np.zeros(G, dtype=bool)  # never written: who jumped, on most steps
        where = {int(i): r for r, i in enumerate(idx)}
        self._scheduled: dict[int, list[int]] = {}  # step: the hosted rows with a scheduled jump
        for ev in sc.events:
            if ev.kind != "disturbance" and ev.agent in where:
                self._scheduled.setdefault(round(ev.t / sc.dt), []).append(where[ev.agent])
        self._sets_need_values = any(c.kind == "value_budget" for c in sc.hybrid.constraints)
        self._no_values = np.zeros(G)
        # timing "crossing": the threshold jump sets act inside the flow (cross), the rest per sample
        crossing = sc.hybrid.timing == "crossing"
        cross = [c for c in sc.hybrid.constraints if crossing and c.kind == "threshold" and c.set == "jump"]
        self._cross_sets = [(c, np.array([r in c.roles for r in self.roles])) for c in cross]
        self._sampled_sets = tuple(c for c in sc.hybrid.constraints if all(c is not x for x in cross))
        # with no set checked at samples, only a scheduled jump or one found inside the last flow
        # happens at a sample
        self._sampled = sc.hybrid.enabled and bool(self._sampled_sets)
        self.crosses = bool(self._cross_sets) and sc.hybrid.enabled  # cross() has work to do
        self._mus = [float(c.params["mu"]) for c, _ in self._cross_sets]
        self._flow_jumps: list[dict[str, Any]] = []  # jumped inside the last flow: reported at the next step
        self._flow_jumped = np.zeros(G, dtype=bool)

    def quiet(self, k: int) -> bool:
        """Nothing can jump at sample k (then :meth:`at_sample` returns ([], no_jumps, None))."""
        return not (self._sampled or self._flow_jumps or k in self._scheduled)

    def at_sample(
        self, k: int, x: np.ndarray, x_ref: np.ndarray, held: np.ndarray, s: np.ndarray, errors: Errors, terms: Terms
    ) -> tuple[list[dict[str, Any]], np.ndarray, np.ndarray | None]:
        """The jumps at sample k (after its disturbances): scheduled ones, then, with the own
        state ``x`` and the ``held`` values, the flow and jump sets and the decision.  Returns
        (this step's jump records, those inside the last flow first; who jumped, ``no_jumps``
        if nobody; the error e_hat the sets were checked at, before the jumps, None without
        hybrid logic)."""
        hy = self.sc.hybrid
        if self.quiet(k):
            return [], self.no_jumps, None  # nothing can jump at this sample (docs/formulation.md, "Quiet steps")
        G = len(self.idx)
        forced = wants = must = None  # (G,) booleans, built only when they can be true
        landing = None  # decision "choose": the chosen post-jump values
        for r in self._scheduled.get(k, ()):
            forced = np.zeros(G, dtype=bool) if forced is None else forced
            forced[r] = True
        not_forced = True if forced is None else ~forced
        e_hat = None
        if hy.enabled:
            comp = hy.component
            e_hat = errors(x, x_ref)
            values = None
            if self._sets_need_values:
                values = terms(x, e_hat)
            in_C, in_D = flow_and_jump_sets(
                self._sampled_sets,
                self.roles,
                x,
                held,
                self.uses,
                values[0] if values else self._no_values,
                comp,
            )
            optional = in_C & in_D & (hy.priority == "jump") & not_forced
            if optional.any():  # the decision costs more than the sets; most steps need none
                V_now, vPv, vPe = values or terms(x, e_hat)
                pays, land = self._decision(slice(None), s, e_hat, V_now, vPv, vPe, x[:, comp])
                wants = optional & pays
                landing = np.where(wants, land, np.nan)
                self.declined += optional & ~wants
                for r in map(int, np.flatnonzero(optional & ~wants)):
                    self._declines(r, k * self.sc.dt, k, "in the jump set")
            if not in_C.all():
                must = ~in_C & not_forced
        parts = [
            (m, why)
            for m, why in ((forced, "scheduled"), (wants, "jump set"), (must, "left flow set"))
            if m is not None
        ]
        if any(m.any() for m, _ in parts):  # disjoint: forced rows are neither optional nor must
            jumping = np.logical_or.reduce([m for m, _ in parts])
            reason = np.full(G, "", dtype=object)
            for m, why in parts:
                reason[m] = why
            if landing is None:
                landing = np.full(G, np.nan)
            out, jumping = self._land(k, x, jumping, reason, landing)
        else:
            out, jumping = [], self.no_jumps
        if self._flow_jumps:  # the jumps inside the flow into this step: broadcast and reported now
            out = self._flow_jumps + out
            jumping = jumping | self._flow_jumped
            self._flow_jumps, self._flow_jumped = [], np.zeros(G, dtype=bool)
        return out, jumping, e_hat

    def coast(self, k: int, x: np.ndarray) -> None:
        """A step the controller missed: the scheduled jumps still happen (they are the
        scenario's); the decisions of the jump set are the controller's: none."""
        G = len(self.idx)
        forced = np.zeros(G, dtype=bool)
        forced[self._scheduled.get(k, [])] = True
        if forced.any():
            self._land(k, x, forced, np.where(forced, "scheduled", ""), np.full(G, np.nan))

    def _decision(
        self,
        rows: slice,
        s: np.ndarray,
        e: np.ndarray,
        V: np.ndarray,
        vPv: np.ndarray,
        vPe: np.ndarray,
        xc: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (17) for the hosted ``rows`` (``e``, the value terms and ``xc`` = x[c] already taken
        at those rows; ``s`` of every row): (whether jumping pays, the chosen landing point with
        ``decision = "choose"``, else NaN: a seeded draw).  The sampled jump set and the
        crossing both use it."""
        hy = self.sc.hybrid
        c = hy.component
        alpha, beta, gamma = jump_mod.jump_quadratic(
            s[rows], self.w_jump[rows], e[:, c], np.sum(e**2, axis=1), vPv, vPe, V
        )
        J = jump_mod.jump_value(alpha, beta, gamma, xc, *hy.post_jump, self.sign[rows], hy.decision)
        pays = jump_mod.decide(J, V, self.sign[rows], hy.decision)
        if hy.decision == "choose":
            return pays, jump_mod.choose_landing(alpha, beta, gamma, xc, *hy.post_jump, self.sign[rows])
        return pays, np.full(np.shape(xc), np.nan)

    def take_declines(self) -> list[dict[str, Any]]:
        """The declined decisions since the last call (and forget them)."""
        out, self.declines = self.declines, []
        return out

    def _declines(self, r: int, t: float, step: int, where: str) -> None:
        """Hosted row r decided not to jump (eq. 17: flowing on costs no more)."""
        self.declines.append({"agent": self.sc.agents[self.idx[r]].id, "t": t, "step": step, "reason": where})

    def _jumped(
        self, r: int, t: float, step: int, before: np.ndarray, after: np.ndarray, reason: str
    ) -> dict[str, Any]:
        """Book hosted row r's jump at time t, from ``before`` to ``after``: the dwell timer, the
        jump count its messages carry, and the record, which is returned."""
        self.last_jump[r] = t
        self.jump_count[r] += 1
        rec = {
            "agent": self.sc.agents[self.idx[r]].id,
            "t": t,
            "step": step,
            "x_before": before.tolist(),
            "x_after": after.tolist(),
            "reason": reason,
        }
        self.jumps.append(rec)
        return rec

    def _land(
        self, k: int, x: np.ndarray, jumping: np.ndarray, reason: np.ndarray, landing: np.ndarray
    ) -> tuple[list[dict[str, Any]], np.ndarray]:
        """Carry out the jumps of step k on ``x`` (those past their dwell): the landing point
        (chosen, else a seeded draw), the record; returns (the records, who jumped)."""
        sc, hy = self.sc, self.sc.hybrid
        t = k * sc.dt
        jumping = jumping & ((t - self.last_jump) >= hy.dwell - 1e-12)
        out = []
        for r in map(int, np.flatnonzero(jumping)):
            before = x[r].copy()
            chosen = landing[r]
            drawn = jump_mod.draw(sc.seed, int(self.idx[r]), k, *hy.post_jump) if np.isnan(chosen) else chosen
            x[r, hy.component] = drawn
            out.append(self._jumped(r, t, k, before, x[r], str(reason[r])))
        return out, jumping

    def may_cross(self, before: float, after: float) -> bool:
        """One scalar agent's step from ``before`` to ``after`` (component c) may reach a
        threshold: :meth:`cross`'s own first test, in floats (the same arithmetic)."""
        return any((before - mu) * (after - mu) <= 0.0 for mu in self._mus)

    def cross(
        self,
        k: int,
        x_now: np.ndarray,
        u: np.ndarray,
        x: np.ndarray,
        held: np.ndarray,
        s: np.ndarray,
        errors: Errors,
        terms: Terms,
    ) -> None:
        """Threshold jumps at the instant the flow of step k from ``x_now`` under ``u`` reaches
        mu (``hybrid.timing = "crossing"``; ``x`` the state the flow reached, written in place):
        locate it on the exact flow, decide there with the error at that instant (own state
        then, ``held`` neighbour values, the reference then), land, and flow the rest of the
        step from the landing point with the same control.  Records carry the exact time, the
        pre-jump point x(t, j) and the post-jump point x(t, j + 1); they are reported at step
        k + 1 (:meth:`at_sample`)."""
        sc, hy = self.sc, self.sc.hybrid
        c, dt = hy.component, sc.dt
        for (_, applies), mu in zip(self._cross_sets, self._mus, strict=True):
            # the rows whose step may reach mu, for every row at once: the ends on both sides of it or
            # on it (crossing_time decides; a non-finite end, which it turns down, is left out here)
            may = (x_now[:, c] - mu) * (x[:, c] - mu) <= 0.0
            if not may.any():
                continue
            for r in map(int, np.flatnonzero(may & applies & ~self._flow_jumped)):
                agent = sc.agents[self.idx[r]]
                tau = crossing_time(agent.A, agent.B, x_now[r], u[r], c, mu, dt, x[r])
                if tau is None:
                    continue
                t = k * dt + tau
                if t - self.last_jump[r] < hy.dwell - 1e-12:
                    continue
                X = x_now.copy()
                X[r] = flow_for(agent.A, agent.B, x_now[r], u[r], tau)
                X[r, c] = mu  # on the set by definition (the root's rounding removed)
                e = errors(X, reference(sc, t, sc.n)[0])
                V, vPv, vPe = terms(X, e)
                in_C, _ = flow_and_jump_sets(self._sampled_sets, self.roles, X, held, self.uses, V, c)
                if not in_C[r] or hy.priority != "jump":
                    continue  # outside C a jump is forced at the next sample; "flow" keeps flowing
                q = slice(r, r + 1)
                pays, land = self._decision(q, s, e[q], V[q], vPv[q], vPe[q], X[q, c])
                if not pays[0]:
                    self.declined[r] += 1
                    self._declines(r, t, k + 1, "at the threshold crossing")
                    continue
                g = (
                    float(jump_mod.draw(sc.seed, int(self.idx[r]), k + 1, *hy.post_jump))
                    if np.isnan(land[0])
                    else land[0]
                )
                after = X[r].copy()
                after[c] = g
                x[r] = flow_for(agent.A, agent.B, after, u[r], dt - tau)
                self._flow_jumped[r] = True
                self._flow_jumps.append(self._jumped(r, t, k + 1, X[r], after, "crossing"))
