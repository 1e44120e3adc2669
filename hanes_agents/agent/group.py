"""The per-step logic of a group of agents: the contract shared by simulator and agent processes.

A :class:`Group` holds the state of some agents (all of them in the reference simulator,
one or a few in an agent process) and advances them through the phases of a step.  The
only thing it does not do is move messages: the caller delivers them, from memory in the
simulator or from Zenoh in the runtime, using the shared fault decisions.  Because both
run exactly this code on the same inputs, they produce the same trajectory.

Step k (t_k = k dt), for every agent i of the group:

0. ``network(k)``    the network layer: in-neighbours that are gone (told by the caller:
                     liveliness, a stalled barrier) or silent (nothing, state or heartbeat,
                     arrived for ``emergency.silence``) are lost; a change is a mode
                     switch (normal <-> emergency, a jump of the hybrid automaton) that
                     drops lost followers and recomputes the local gain
                     (:mod:`.network_phase`, :mod:`.emergency`);
1. ``jump(k)``       scheduled disturbances are added to x_i; then, with its own x_i and
                     the neighbour values held at the end of step k-1, the agent checks
                     C_i / D_i and the jump decision (or a scheduled jump); a jump resets
                     x_i[c] to a seeded draw in [sigma, sigma_bar] (:mod:`.jump_phase`);
2. ``broadcast(k)``  the trigger rule (or a jump) decides whether x_i is published;
3. ``deliver(...)``  the caller hands over the states that arrive at step k (each
                     message's fate from :mod:`hanes_bus.faults`); newest by send step
                     wins; ``hear(...)`` notes every arrival, heartbeats included;
4. ``control(k)``    e_i from x_i and the held values, u_i = -K_i e_i (+ leader
                     feed-forward), the critic's update, the record (``rec``, a
                     :class:`~hanes_agents.agent.record.StepRecord`), and the flow
                     x_i <- Phi_i x_i + Gamma_i u_i (exact zero-order hold).

Before step 0 every agent holds its neighbours' initial states (read from the scenario,
which every agent process has).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hanes_agents.agent import critic as critic_mod
from hanes_agents.agent import emergency as em_mod
from hanes_agents.agent import floats
from hanes_agents.agent.einsum import einsum
from hanes_agents.agent.jump_phase import JumpPhase
from hanes_agents.agent.network_phase import NetworkPhase
from hanes_agents.agent.plant import Plant, build_plant, reference
from hanes_agents.agent.record import StepRecord
from hanes_agents.hybrid import advance_eta, fires
from hanes_agents.nash import Strategy
from hanes_agents.scenario import Scenario


class Group:
    """State and step phases of the agents ``idx`` (global indices, ascending)."""

    def __init__(
        self,
        sc: Scenario,
        strategy: Strategy,
        idx: Sequence[int],
        plant: Plant | None = None,
        rec: StepRecord | None = None,
    ):
        self.sc, self.strategy = sc, strategy
        self.plant = plant = build_plant(sc) if plant is None else plant
        self.idx = hosted = np.asarray(sorted(idx), dtype=np.int64)
        N, n, K = sc.N, sc.n, sc.steps
        G = len(hosted)
        self.G, self.N, self.n = G, N, n
        self.rows = np.arange(G)
        self.use_critic = sc.game.gain_source == "critic"
        self.local = strategy.local or self.use_critic
        if not self.local and sc.game.type == "graphical" and G != N:
            raise ValueError(
                f"game.solver = {strategy.solver!r} is a reference on other agents' current errors, which the "
                "step messages do not carry (use hanes simulate)"
            )
        self.zero_sum = sc.game.type == "zero_sum"
        agents = [sc.agents[i] for i in hosted]
        self.Q = np.array([a.Q for a in agents])
        self.R = np.array([a.R for a in agents])
        self.A = np.array([a.A for a in agents])
        self.Phi, self.Gam, self.Bpinv = plant.Phi[hosted], plant.Gam[hosted], plant.Bpinv[hosted]
        self.s, self.g = plant.s[hosted].copy(), plant.g[hosted].copy()
        self.nbr, self.nbr_w, self.uses = plant.nbr[hosted], plant.nbr_w[hosted].copy(), plant.uses[hosted]
        self.pinned = self.g > 0
        self._feedforward = sc.reference.feedforward and not self.zero_sum and bool(self.pinned.any())
        self._all_pinned = bool(self.pinned.all())
        self.out_degree = plant.out_degree()[hosted]
        self._out_total = int(self.out_degree.sum())
        self.K, self.P = strategy.K[hosted].copy(), strategy.P[hosted].copy()
        c = sc.hybrid.component
        if not self.local:
            # How agent i's jump of x_i[c] by delta moves the stacked vector z: z + delta v_i.
            self.v = np.zeros((G, N * n))
            M = plant.M
            for r, i in enumerate(hosted):
                if self.zero_sum:
                    self.v[r, i * n + c] = 1.0
                else:
                    assert M is not None  # built for every graphical game
                    self.v[r, c::n] = M[:, i]
        if self.use_critic:
            cr = sc.game.critic
            assert cr is not None  # the loader builds it for gain_source = "critic"
            self.theta = critic_mod.theta_from_P(np.tile(max(cr.initial, cr.epsilon) * np.eye(n), (G, 1, 1)))
            self.rho = -math.log(cr.discount)
            self.critic_epsilon = cr.epsilon
            self.rates = np.asarray(cr.rates, dtype=float)[hosted]
            self.Rinv_BT = np.array([np.linalg.solve(a.R, a.B.T) for a in agents])
            self._critic_gains()

        x0_all = np.array([a.x0 for a in sc.agents], dtype=float)
        self.x = x0_all[hosted].copy()
        self.held = np.tile(x0_all[None], (G, 1, 1))  # held[r, j]: what hosted agent r holds of agent j
        self.held_step = np.full((G, N), -1, dtype=np.int64)
        self.held_jc = np.zeros((G, N), dtype=np.int64)  # the sender's jump count with each value held
        self._nbr_jumped = np.zeros(G, dtype=bool)  # a value delivered this step is from after a jump
        self.x_hat = self.x.copy()
        self.last_bc = np.full(G, np.iinfo(np.int64).min // 2, dtype=np.int64)  # step of the last broadcast
        self.miet_steps = sc.trigger.miet_steps(sc.dt)
        # a periodic trigger that no minimum inter-event time thins: who broadcasts follows from k
        self._periodic_plain = sc.trigger.rule == "periodic" and self.miet_steps <= 1
        self.predict = sc.trigger.predict == "model"
        # phases 0-2 may be skipped on a quiet step (quiet_phases): who broadcasts follows from k
        self._quiet_kind = self._periodic_plain and not self.predict
        self._everybody, self._nobody = np.ones(G, dtype=bool), np.zeros(G, dtype=bool)  # never written
        self._Phi_all = plant.Phi  # (N, n, n): every agent's one-step drift, for the model prediction
        self.eta = np.full(G, sc.trigger.eta0)
        self.broadcasts = np.zeros(G, dtype=np.int64)
        self.links_sent = 0
        self.stale = 0  # states that arrived older than the value held (late copies, duplicates)
        self.events: list[dict[str, Any]] = []
        self._disturbances: dict[int, list] = {}  # step: (hosted row, event) of its scheduled disturbances
        where = {int(i): r for r, i in enumerate(hosted)}
        for ev in sc.events:
            if ev.agent in where and ev.kind == "disturbance":
                self._disturbances.setdefault(round(ev.t / sc.dt), []).append((where[ev.agent], ev))
        # every step it computes is written; an agent process's lives in its spool file (runtime.spool)
        self.rec = StepRecord.allocate(sc, K, G, blank=False) if rec is None else rec
        self.jumper = JumpPhase(sc, hosted, self.uses)

        self._nbr_flat = self.rows[:, None] * N + self.nbr  # held.reshape(-1, n)[...]: each row's neighbour slots
        # the network layer (emergency mode), and what a mode switch returns to
        self.net = NetworkPhase(sc, hosted, self.uses)
        self._base = (self.nbr_w.copy(), self.s.copy(), self.K.copy(), self.P.copy())
        self._gain_cache: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}
        self.prev_held = self.held.copy()  # the held values before the latest (a lost leader's line)
        self.prev_step = np.full((G, N), -1, dtype=np.int64)
        # Flat views of the (G, N) tables and column views of the per-agent numbers, made once:
        # every one of these arrays is only ever written in place, so a view stays current.
        self._held_rows, self._prev_rows = self.held.reshape(-1, n), self.prev_held.reshape(-1, n)
        self._held_step_flat, self._prev_step_flat = self.held_step.reshape(-1), self.prev_step.reshape(-1)
        self._held_jc_flat = self.held_jc.reshape(-1)
        self._s_col, self._g_col = self.s[:, None], self.g[:, None]
        self._w_slots = [self.nbr_w[:, r, None] for r in range(self.nbr.shape[1])]
        self._any_nbr_jumped = False
        # one small agent (n, m <= 2) with a local gain: control() in plain floats (agent/floats.py)
        self._floats = (
            G == 1
            and self.local
            and not self.zero_sum
            and not self.use_critic
            and sc.trigger.rule != "dynamic"
            and floats.einsum_is_dot(n, sc.m)
        )
        if self._floats:
            self._slots = [int(f) for f in self._nbr_flat[0]]  # each neighbour slot's row of _held_rows
            self._Phi1, self._Gam1 = self.Phi[0].tolist(), self.Gam[0].tolist()
            self._A1, self._Bpinv1 = self.A[0].tolist(), self.Bpinv[0].tolist()
        self._finite_at = -1  # the last step whose control and state the float path found finite

        self._no_jumps = self.jumper.no_jumps  # who jumped, on most steps (never written)
        self._jumping = self._no_jumps
        self._e_hat: np.ndarray | None = None
        self._ref_k = -1
        self._ref: tuple[np.ndarray, np.ndarray] = (np.zeros(n), np.zeros(n))
        self._e_now = False  # _e_trig is the error of the current x and held values (nothing moved since)
        self._disturbed = np.zeros(G, dtype=bool)
        self._any_disturbed = False
        self._e_trig = np.zeros((G, n))
        self._e_prev = np.zeros((G, n))
        self._cost_prev = np.zeros(G)
        # The phases' own arrays and methods, read and called by the simulator and the runtime
        # (aliases, not wrappers: a step calls them for every agent group, and the arrays are
        # only ever updated in place by their phase).
        self.jump_count = self.jumper.jump_count  # (G,) each hosted agent's jumps so far
        self.mode = self.net.mode  # (G,) 0 normal, 1 emergency
        self.hear = self.net.hear  # arrivals at a step: (rows, senders, k)
        self.hear_flat = self.net.hear_flat  # the same on a few flat links (row * N + sender)
        self.set_gone = self.net.set_gone  # the agents (global indices) the runtime has written off
        self.take_declines = self.jumper.take_declines  # the declined decisions since the last call
        self.mark_heard = self.net.mark_heard  # every in-link counts as heard at a step
        self.jumps = self.jumper.jumps  # every jump so far (records)
        self.declined = self.jumper.declined  # (G,) jump decisions that chose to flow
        self.mode_switches = self.net.mode_switches  # every mode switch so far (records)

    # -- helpers -----------------------------------------------------------------------

    def _reference(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(x_0, x_0') at step k, computed once per step (three phases ask for it)."""
        if self._ref_k != k:
            self._ref_k = k
            self._ref = reference(self.sc, k * self.sc.dt, self.n)
        return self._ref

    def _critic_gains(self) -> None:
        self.P = critic_mod.P_from_theta(self.theta, self.n)
        self.K = self.s[:, None, None] * einsum("imn,ink->imk", self.Rinv_BT, self.P)

    def local_errors(self, x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
        """e_i = s_i x_i - sum_j a_ij x_hat_ij - g_i x_0 (graphical) or x_i (zero-sum).

        Neighbours are summed slot by slot in a fixed order, so a group of one agent
        computes bit for bit what the whole-network group computes for that agent.
        """
        if self.zero_sum:
            return x.copy()
        e = self._s_col * x
        H = self._held_rows[self._nbr_flat]  # (G, slots, n): one gather, then views
        for r, w in enumerate(self._w_slots):
            e = e - w * H[:, r]
        return e - self._g_col * x_ref

    def _views(self, x: np.ndarray, e: np.ndarray) -> np.ndarray | None:
        """Stacked vector a global strategy acts on, (G, N n); None for local strategies."""
        if self.local:
            return None
        if self.zero_sum:
            Z = self.held.copy()
            Z[self.rows, self.idx] = x
            return Z.reshape(self.G, -1)
        return np.tile(e.reshape(1, -1), (self.G, 1))  # exact: the centralised reference (G == N)

    def _feedback(self, e: np.ndarray, z: np.ndarray | None) -> np.ndarray:
        if z is None:
            return -einsum("imn,in->im", self.K, e)
        return -einsum("imk,ik->im", self.K, z)

    def _value(self, e: np.ndarray, z: np.ndarray | None) -> np.ndarray:
        """V of every hosted agent (the first of :meth:`_value_terms`, by the same operations)."""
        if z is None:
            return einsum("ia,ia->i", e, einsum("iab,ib->ia", self.P, e))
        return einsum("ia,ia->i", z, einsum("iab,ib->ia", self.P, z))

    def _value_terms(self, e: np.ndarray, z: np.ndarray | None):
        """(V, vPv, vPe) of every hosted agent, for the jump decision and the record."""
        c = self.sc.hybrid.component
        if z is None:
            Pe = einsum("iab,ib->ia", self.P, e)
            return einsum("ia,ia->i", e, Pe), self.s * self.s * self.P[:, c, c], self.s * Pe[:, c]
        Pz = einsum("iab,ib->ia", self.P, z)
        vP = einsum("ia,iab->ib", self.v, self.P)
        return einsum("ia,ia->i", z, Pz), einsum("ib,ib->i", vP, self.v), einsum("ib,ib->i", vP, z)

    # -- phases --------------------------------------------------------------------------

    def quiet_phases(self, k: int) -> np.ndarray | None:
        """Phases 0-2 of step k when nothing discrete can happen in them: no network change,
        no jump, no disturbance, a periodic trigger without
        miet or prediction (docs/formulation.md, "Quiet steps").  Returns who broadcasts, as
        :meth:`broadcast` would after :meth:`network` and :meth:`jump` (each of which would
        return [] and change nothing else); None, having done nothing, on any other step."""
        if not (self._quiet_kind and k not in self._disturbances and self.net.quiet(k) and self.jumper.quiet(k)):
            return None
        self._clear_disturbed()
        self._jumping, self._e_hat = self._no_jumps, None
        if k % self.sc.trigger.period:
            self.rec.broadcast[k] = False
            return self._nobody
        return self._all_broadcast(k)

    def network(self, k: int) -> list[dict[str, Any]]:
        """Phase 0: lost in-neighbours and mode switches
        (:class:`~hanes_agents.agent.network_phase.NetworkPhase`); returns this step's switches."""
        held = (self.held, self.held_step, self.prev_held, self.prev_step)
        switches = self.net.step(k, self.x, self.s, *held, self._reconfigure)
        if switches and self.use_critic:  # new weights, a new error: no Bellman sample across the switch
            where = {str(self.sc.agents[i].id): r for r, i in enumerate(self.idx)}
            for sw in switches:
                self._nbr_jumped[where[str(sw["agent"])]] = True
            self._any_nbr_jumped = True
        return switches

    def _reconfigure(self, r: int, lost: np.ndarray) -> str:
        """Weights and gain of hosted row r for its lost set ``lost`` (N,); returns the policy used."""
        base_w, base_s, base_K, base_P = self._base
        if self.zero_sum or not self.local:
            return "hold"  # global strategies act on held values; nothing to drop
        lost_slot = lost[self.nbr[r]] & (base_w[r] > 0)
        leader_slot = self.net.is_leader[self.nbr[r]]
        w, s_new, policy = em_mod.reconfigured(
            base_w[r], base_s[r], self.g[r], lost_slot, leader_slot, self.sc.emergency.leader
        )
        self.nbr_w[r] = w
        if abs(s_new - base_s[r]) <= 1e-12 * max(1.0, base_s[r]):
            self.s[r], self.K[r], self.P[r] = base_s[r], base_K[r], base_P[r]
        else:
            self.s[r] = s_new
            if not self.use_critic:
                key = (int(self.idx[r]), round(s_new, 12))
                if key not in self._gain_cache:
                    self._gain_cache[key] = em_mod.emergency_gain(
                        self.A[r], self.sc.agents[self.idx[r]].B, self.Q[r], self.R[r], s_new
                    )
                self.K[r], self.P[r] = self._gain_cache[key]
        if self.use_critic:
            self._critic_gains()
        return policy

    def _predict(self, k: int) -> None:
        """``trigger.predict = "model"``: what every agent holds of a neighbour, and its own copy of
        what the others hold of it, moves one step along that agent's drift (x_hat' = A_j x_hat,
        exact over dt).  A neighbour handled by emergency mode (lost) keeps its own extrapolation."""
        if not self.predict or k == 0:
            return
        live = self.uses & ~self.net.lost
        r, j = np.nonzero(live)
        self.held[r, j] = einsum("qab,qb->qa", self._Phi_all[j], self.held[r, j])
        self.x_hat = einsum("iab,ib->ia", self.Phi, self.x_hat)

    def jump(self, k: int) -> list[dict[str, Any]]:
        """Phase 1: scheduled events and jumps (:class:`~hanes_agents.agent.jump_phase.JumpPhase`);
        returns this step's jump records."""
        self._predict(k)
        x_ref, _ = self._reference(k)
        self._disturb(k)
        out, self._jumping, self._e_hat = self.jumper.at_sample(
            k, self.x, x_ref, self.held, self.s, self.local_errors, self._terms
        )
        return out

    def _terms(self, x: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(V, vPv, vPe) at states ``x`` and their errors ``e``: what the jump decision needs."""
        return self._value_terms(e, self._views(x, e))

    def broadcast(self, k: int) -> np.ndarray:
        """Phase 2: (G,) which hosted agents publish x_i at step k (a jump always does)."""
        if self._periodic_plain and self._jumping is self._no_jumps:
            # a periodic trigger without a jump: everybody or nobody, by the step alone
            if k % self.sc.trigger.period:
                self.rec.broadcast[k] = False
                return self._nobody
            return self._all_broadcast(k)
        if self._e_hat is not None and not self._jumping.any():
            self._e_trig = self._e_hat  # same states, same held values
            self._e_now = True
        elif self.sc.trigger.rule != "periodic":  # a periodic trigger needs no error
            self._e_trig = self.local_errors(self.x, self._reference(k)[0])
            self._e_now = True
        bc = fires(self.sc.trigger, k, self.x, self.x_hat, self._e_trig, self.eta)
        if self._jumping is not self._no_jumps:
            bc = bc | self._jumping
        # time regularisation: no broadcast, a jump's included, sooner than miet after the last
        if self.miet_steps > 1:  # at 1 step it holds by construction (one broadcast per step)
            bc &= k - self.last_bc >= self.miet_steps
        if bc.all():  # a periodic trigger's step: everybody (no masks to apply)
            return self._all_broadcast(k)
        else:
            self.last_bc[bc] = k
            self.x_hat[bc] = self.x[bc]
            self.links_sent += int(self.out_degree[bc].sum())
        self.broadcasts += bc
        self.rec.broadcast[k] = bc
        return bc

    def _all_broadcast(self, k: int) -> np.ndarray:
        """Every hosted agent broadcasts at step k."""
        self.last_bc[:] = k
        self.x_hat[:] = self.x
        self.links_sent += self._out_total
        self.broadcasts += 1
        self.rec.broadcast[k] = True
        return self._everybody

    def deliver(
        self,
        rows: np.ndarray,
        src: np.ndarray,
        send_step: np.ndarray,
        values: np.ndarray,
        counts: np.ndarray,
        k: int,
        flat: np.ndarray | None = None,
    ) -> None:
        """Phase 3: messages arriving at step k; hosted row ``rows[q]`` gets ``values[q]`` from
        ``src[q]``, sent when the sender had jumped ``counts[q]`` times.  ``flat``, if given, is
        ``rows * N + src`` and says the copies are of one send step, one per link (nothing to
        order)."""
        if flat is None and len(send_step) > 1 and (send_step[1:] < send_step[:-1]).any():
            # several copies from one sender at once: the newest must land last
            o = np.argsort(send_step, kind="stable")
            rows, src, send_step, values, counts = rows[o], src[o], send_step[o], values[o], counts[o]
        # flat (row, sender) indices into the (G, N) tables: cheaper than a pair of index arrays
        # at thousands of links (the tables' flat views are made once in __init__)
        if flat is None:
            flat = rows * self.N + src
        held_step = self._held_step_flat
        before = held_step[flat]
        newer = send_step > before
        if not newer.all():  # older than what is held (late copies, duplicates): not used
            self.stale += int((~newer).sum())
            if not newer.any():
                return
            flat, rows, src, before = flat[newer], rows[newer], src[newer], before[newer]
            send_step, values, counts = send_step[newer], values[newer], counts[newer]
        self._e_now = False  # a held value moves: the error is computed again
        if self.predict:  # a delayed value, moved on to now along its sender's drift
            values = values.copy()
            for q in np.flatnonzero(send_step < k):
                values[q] = np.linalg.matrix_power(self._Phi_all[src[q]], int(k - send_step[q])) @ values[q]
        # the sender jumped since the value we held: this step's error moves by its jump (critic mask)
        held_jc = self._held_jc_flat
        jumped = counts != held_jc[flat]
        if self.use_critic:
            # a value held over a step and refreshed now moves the error by what the hold missed:
            # no Bellman sample across that either (a value of the next step is the error's own motion)
            jumped = jumped | (send_step > before + 1)
        if jumped.any():
            self._nbr_jumped[rows[jumped]] = True
            self._any_nbr_jumped = True
            held_jc[flat] = counts
        held = self._held_rows
        self._prev_rows[flat] = held[flat]
        self._prev_step_flat[flat] = before
        held[flat] = values
        held_step[flat] = send_step

    @property
    def in_floats(self) -> bool:
        """One small agent with a local gain and no model prediction: its control runs in floats,
        and :meth:`deliver_fresh` may land its copies."""
        return self._floats and not self.predict

    def deliver_fresh(
        self, flats: Sequence[int], steps: Sequence[int], values: Sequence[Sequence[float]], counts: Sequence[int]
    ) -> None:
        """:meth:`deliver` of states one per link (``flats``: row * N + sender; ``steps``: each
        one's send step; ``values``: each a state, n floats), for an :attr:`in_floats` group, in
        plain Python: the same held values and send steps, the same previous ones, jump counts,
        stale count and error flag."""
        held, held_step, held_jc = self._held_rows, self._held_step_flat, self._held_jc_flat
        prev, prev_step = self._prev_rows, self._prev_step_flat
        moved = False
        for f, step, v, c in zip(flats, steps, values, counts, strict=True):
            before = int(held_step[f])
            if step <= before:  # older than what is held: not used
                self.stale += 1
                continue
            moved = True
            if c != held_jc[f]:  # the sender jumped since the value held (critic mask)
                self._nbr_jumped[0] = True
                self._any_nbr_jumped = True
                held_jc[f] = c
            prev[f] = held[f]
            prev_step[f] = before
            held[f] = v
            held_step[f] = step
        if moved:
            self._e_now = False  # a held value moved: the error is computed again

    def _clear_disturbed(self) -> None:
        """No row disturbed at this step yet (the flag saves the write on most steps)."""
        if self._any_disturbed:
            self._disturbed[:] = False
            self._any_disturbed = False

    def _clear_nbr_jumped(self) -> None:
        """No delivered value from after a neighbour's jump yet (reset once control has used it)."""
        if self._any_nbr_jumped:
            self._nbr_jumped[:] = False
            self._any_nbr_jumped = False

    def _disturb(self, k: int) -> None:
        """The scheduled disturbances of step k: they act on the plant, controller or not."""
        self._clear_disturbed()
        for r, ev in self._disturbances.get(k, ()):
            self.x[r] = self.x[r] + ev.dx
            self._disturbed[r] = True
            self._any_disturbed = True
            self.events.append(
                {
                    "t": k * self.sc.dt,
                    "step": k,
                    "kind": "disturbance",
                    "agent": self.sc.agents[self.idx[r]].id,
                    "dx": ev.dx.tolist(),
                }
            )

    def coast(self, k: int) -> None:
        """A step the controller missed (its process was paused): the plant flows with the
        last control, nothing is sent, and the record shows it.  A scheduled disturbance
        still hits the plant, and a scheduled jump still happens (both are the scenario's, not
        the controller's); the jump decisions of the jump set are the controller's: none."""
        self._predict(k)
        self._disturb(k)
        self.jumper.coast(k, self.x)
        x_ref, _ = self._reference(k)
        e = self.local_errors(self.x, x_ref)
        rec = self.rec
        u = rec.u[k - 1] if k > 0 else np.zeros_like(rec.u[0])
        rec.x[k], rec.u[k], rec.e[k] = self.x, u, e
        rec.V[k] = self._value(e, self._views(self.x, e))
        rec.mode[k] = self.mode
        self.x = einsum("inm,im->in", self.Phi, self.x) + einsum("inm,im->in", self.Gam, u)

    def nonfinite(self, k: int) -> list[int]:
        """Rows (of this group) whose control at step k, or state after it, is not finite.

        A diverging loop or an overflow ends there: both engines stop the run at step k and
        keep steps 0 .. k-1 (:func:`nonfinite_reason`); a NaN would otherwise spread to the
        neighbours and make every later figure meaningless.
        """
        if self._finite_at == k:  # the float path found them finite
            return []
        u = self.rec.u[k]
        if math.isfinite(u.sum() + self.x.sum()):  # NaN and inf reach the sums (an overflowing sum: look closer)
            return []
        ok = np.isfinite(u).all(axis=1) & np.isfinite(self.x).all(axis=1)
        return np.flatnonzero(~ok).tolist()

    def control(self, k: int) -> None:
        """Phase 4: errors, critic, control, record, flow."""
        if self._floats:
            return self._control_floats(k)
        sc = self.sc
        x_ref, dx_ref = self._reference(k)
        # the trigger's error, unless a delivery moved a held value since
        e = self._e_trig if self._e_now else self.local_errors(self.x, x_ref)
        self._e_now = False
        if self.use_critic:
            if k > 0:
                # no Bellman sample across a discontinuity: the agent's own jump or disturbance, or a
                # neighbour's jump that a value delivered this step carries
                active = ~(self._jumping | self._disturbed | self._nbr_jumped)
                self.theta, _ = critic_mod.update(
                    self.theta, self._e_prev, e, self._cost_prev, sc.dt, self.rates, self.rho, active
                )
                self.theta = critic_mod.project(self.theta, self.n, self.critic_epsilon)
            self._critic_gains()
        self._clear_nbr_jumped()
        z = self._views(self.x, e)
        u_fb = self._feedback(e, z)
        u = u_fb
        if self._feedforward:
            u_ff = einsum("imn,in->im", self.Bpinv, dx_ref[None, :] - einsum("inm,m->in", self.A, x_ref))
            u = u_fb + (u_ff if self._all_pinned else np.where(self.pinned[:, None], u_ff, 0.0))
        rec = self.rec
        if self.use_critic:
            assert rec.P_hat is not None  # allocated with the critic
            rec.P_hat[k] = self.P
            self._e_prev = e
            self._cost_prev = einsum("ia,iab,ib->i", e, self.Q, e) + einsum("ia,iab,ib->i", u_fb, self.R, u_fb)
        rec.x[k], rec.u[k], rec.e[k] = self.x, u, e
        rec.mode[k] = self.mode
        rec.V[k] = self._value(e, z)
        x_now = self.x
        self.x = einsum("inm,im->in", self.Phi, x_now) + einsum("inm,im->in", self.Gam, u)
        if self.jumper.crosses:
            self.jumper.cross(k, x_now, u, self.x, self.held, self.s, self.local_errors, self._terms)
        self.eta = advance_eta(sc.trigger, self.eta, x_now, self.x_hat, self._e_trig, sc.dt)

    def _control_floats(self, k: int) -> None:
        """:meth:`control` of one small agent with a local gain, in Python floats: the same
        operations in the same order, so the same bits (:mod:`hanes_agents.agent.floats`)."""
        dot, matvec = floats.dot, floats.matvec
        x_ref, dx_ref = self._reference(k)
        xr = x_ref.tolist()
        x = self.x[0].tolist()
        if self._e_now:
            e = self._e_trig[0].tolist()
        else:
            s = self.s.item()
            e = [s * v for v in x]
            held, w = self._held_rows, self.nbr_w
            for r, f in enumerate(self._slots):
                wr = w.item(r)
                e = [a - wr * b for a, b in zip(e, held[f].tolist(), strict=True)]
            g = self.g.item()
            e = [a - g * b for a, b in zip(e, xr, strict=True)]
        self._e_now = False
        self._clear_nbr_jumped()
        u = [-v for v in matvec(self.K[0].tolist(), e)]
        if self._feedforward:
            drift = [a - b for a, b in zip(dx_ref.tolist(), matvec(self._A1, xr), strict=True)]
            u = [a + b for a, b in zip(u, matvec(self._Bpinv1, drift), strict=True)]
        rec = self.rec
        rec.x[k, 0], rec.u[k, 0], rec.e[k, 0] = x, u, e
        rec.mode[k] = self.mode
        rec.V[k, 0] = dot(e, matvec(self.P[0].tolist(), e))
        x_next = [a + b for a, b in zip(matvec(self._Phi1, x), matvec(self._Gam1, u), strict=True)]
        if math.isfinite(sum(u) + sum(x_next)):
            self._finite_at = k
        x_now = self.x
        self.x = np.array((x_next,))
        c = self.sc.hybrid.component
        if self.jumper.crosses and self.jumper.may_cross(x[c], x_next[c]):
            self.jumper.cross(k, x_now, np.array((u,)), self.x, self.held, self.s, self.local_errors, self._terms)

    # -- what the agent process tells the group, and asks of it ---------------------------

    def resume_from(self, own: Mapping[int, np.ndarray], held: Mapping[int, tuple[int, np.ndarray]], k0: int) -> None:
        """A restarted process joins at step ``k0``: hosted row q restarts from state ``own[q]``
        (and has published it), every hosted agent holds ``held[j] = (send step, value)`` of agent
        j, and every in-link counts as heard at ``k0``."""
        for q, x in own.items():
            self.x[q] = x
            self.x_hat[q] = x
        for j, (step, x) in held.items():
            self.held[:, j] = x
            self.held_step[:, j] = step
        self.mark_heard(k0)

    def held_snapshot(self) -> dict[int, tuple[int, np.ndarray]]:
        """For every agent j, the freshest value any hosted agent holds of it: (send step, value)."""
        out = {}
        for j in range(self.N):
            q = int(np.argmax(self.held_step[:, j])) if self.G else 0
            out[j] = (int(self.held_step[q, j]), self.held[q, j].copy())
        return out

    def held_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """What step k's errors were made of: each hosted agent's held value and its send step
        per in-neighbour slot (``Plant.nbr``), (G, D, n) and (G, D)."""
        sel = (self.rows[:, None], self.nbr)
        return self.held[sel], self.held_step[sel]


def nonfinite_reason(agents: Sequence[str], k: int, dt: float) -> str:
    """The one-line reason a run stops on a non-finite value (the same in both engines)."""
    who = ("agents " if len(agents) > 1 else "agent ") + ", ".join(agents)
    return (
        f"{who}: control or state not finite at step {k} (t = {k * dt:g} s), a diverging loop or an "
        f"overflow; stopped there, steps 0..{k - 1} are kept"
    )
