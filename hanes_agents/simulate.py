"""Reference simulator: the whole experiment in one process, vectorised over agents.

The step semantics here are the contract the distributed agents reproduce.  Step k
(t_k = k dt), for every agent i:

1. events    scheduled disturbances are added to x_i; scheduled jumps are queued;
2. jump      with its own x_i and the neighbour values held at the end of step k-1, the
             agent checks C_i / D_i and the jump decision (or a scheduled jump); a jump
             resets x_i[c] to a seeded draw in [sigma, sigma_bar] and forces a broadcast;
3. broadcast the trigger rule decides whether x_i is published (key: sender, step k);
4. receive   on each in-link j -> i with delay d, the message sent at step k - d arrives
             unless the shared fault model drops it; the receiver holds the newest value;
5. control   e_i from x_i and the held values, u_i = -K_i e_i (+ leader feed-forward);
6. record    t, x (post-jump), u, e, V, j;
7. flow      x_i <- Phi_i x_i + Gamma_i u_i (exact zero-order hold);
8. critic    (gain_source = critic) the value estimate learns from the step k-1 -> k.

Before step 0 every agent holds its neighbours' initial states (announced at start-up).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hanes_bus.faults import delay_steps, dropped

from . import critic as critic_mod
from .graph import effective_adjacency, local_error_matrix
from .hybrid import jump as jump_mod
from .hybrid.sets import flow_and_jump_sets
from .lti import zoh
from .nash.strategy import Strategy
from .scenario.model import Scenario
from .trigger import advance_eta, fires


@dataclass
class SimResult:
    """Arrays over K samples plus the run's discrete records."""

    t: np.ndarray  # (K,)
    x: np.ndarray  # (K, N, n)
    u: np.ndarray  # (K, N, m)
    e: np.ndarray  # (K, N, n) local errors as each agent computed them (held neighbour values)
    e_true: np.ndarray  # (K, N, n) local errors from the true states
    j: np.ndarray  # (K,) hybrid jump counter after step k
    V: np.ndarray  # (K, N) each agent's value V_i at its error
    ref: np.ndarray  # (K, n) reference x_0(t)
    broadcast: np.ndarray  # (K, N) bool
    P_hat: np.ndarray | None  # (K, N, n, n) critic estimate, when the critic runs
    jumps: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    messages: dict[str, Any] = field(default_factory=dict)
    declined: np.ndarray | None = None  # (N,) jump decisions that chose to flow
    loop_s: float = 0.0


@dataclass(frozen=True)
class Plant:
    """Everything constant during a run, derived once from the scenario and the strategy."""

    Phi: np.ndarray  # (N, n, n)
    Gam: np.ndarray  # (N, n, m)
    s: np.ndarray  # (N,) d_i + g_i (graphical) or 1
    g: np.ndarray  # (N,) pinning
    nbr: np.ndarray  # (N, D) neighbour index per slot (self where padded)
    nbr_w: np.ndarray  # (N, D) weight per slot (0 where padded)
    uses: np.ndarray  # (N, N) bool: agent i uses agent j's messages
    links: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # src, dst, delay, loss
    Bpinv: np.ndarray  # (N, m, n)
    M: np.ndarray | None  # (N, N) local error matrix (graphical)


def build_plant(sc: Scenario) -> Plant:
    N = sc.N
    Phi, Gam, Bpinv = [], [], []
    for a in sc.agents:
        F, G = zoh(a.A, a.B, sc.dt)
        Phi.append(F)
        Gam.append(G)
        Bpinv.append(np.linalg.pinv(a.B))
    if sc.game.type == "graphical":
        M = local_error_matrix(sc.graph.adjacency, sc.graph.pinning, sc.leaders)
        W = effective_adjacency(sc.graph.adjacency, sc.leaders)
        s, g = np.diag(M).copy(), np.asarray(sc.graph.pinning, dtype=float)
    else:
        M, W = None, np.asarray(sc.graph.adjacency, dtype=float)
        s, g = np.ones(N), np.zeros(N)
    uses = W > 0
    deg = max(1, int(uses.sum(axis=1).max()))
    nbr = np.tile(np.arange(N)[:, None], (1, deg))
    nbr_w = np.zeros((N, deg))
    for i in range(N):
        js = np.flatnonzero(uses[i])
        nbr[i, : len(js)] = js
        nbr_w[i, : len(js)] = W[i, js]
    dst, src = np.nonzero(uses)
    delay = np.array([sc.faults.link(int(a), int(b)).delay for a, b in zip(src, dst)], dtype=np.int64)
    loss = np.array([sc.faults.link(int(a), int(b)).loss for a, b in zip(src, dst)], dtype=float)
    return Plant(np.array(Phi), np.array(Gam), s, g, nbr, nbr_w, uses, (src, dst, delay, loss), np.array(Bpinv), M)


def local_errors(plant: Plant, x: np.ndarray, held: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """e_i = s_i x_i - sum_j a_ij x_hat_ij - g_i x_0, neighbours summed slot by slot.

    The fixed slot order makes the per-agent computation in an agent process give the
    same floating-point result as this vectorised one.
    """
    N = x.shape[0]
    e = plant.s[:, None] * x
    rows = np.arange(N)
    for r in range(plant.nbr.shape[1]):
        e = e - plant.nbr_w[:, r, None] * held[rows, plant.nbr[:, r]]
    return e - plant.g[:, None] * x_ref[None, :]


def _quad(P: np.ndarray, z: np.ndarray) -> np.ndarray:
    """z_i^T P_i z_i for batches (N, d, d), (N, d)."""
    return np.einsum("ia,iab,ib->i", z, P, z)


class _Controller:
    """Maps the agents' views to controls, values and jump-value ingredients for one strategy."""

    def __init__(self, sc: Scenario, local: bool, plant: Plant):
        self.sc, self.local, self.plant = sc, local, plant
        self.zero_sum = sc.game.type == "zero_sum"
        N, n = sc.N, sc.n
        c = sc.hybrid.component
        if not local:
            # How agent i's jump of x_i[c] by delta moves the stacked vector z: z + delta v_i.
            V = np.zeros((N, N * n))
            for i in range(N):
                if self.zero_sum:
                    V[i, i * n + c] = 1.0
                else:
                    V[i, c::n] = plant.M[:, i]
            self.v = V

    def views(self, x: np.ndarray, held: np.ndarray, e: np.ndarray) -> np.ndarray | None:
        """Stacked vector each agent's global strategy acts on: (N, N n), or None for local ones."""
        if self.local:
            return None
        N = x.shape[0]
        if self.zero_sum:
            Z = held.copy()
            Z[np.arange(N), np.arange(N)] = x
            return Z.reshape(N, -1)
        return np.tile(e.reshape(1, -1), (N, 1))  # centralised reference: all true local errors

    def control(self, e: np.ndarray, z: np.ndarray | None, K: np.ndarray) -> np.ndarray:
        if z is None:
            return -np.einsum("imn,in->im", K, e)
        return -np.einsum("imk,ik->im", K, z)

    def value_terms(self, e: np.ndarray, z: np.ndarray | None, P: np.ndarray):
        """(V, vPv, vPe) for the jump decision of every agent."""
        c = self.sc.hybrid.component
        if z is None:
            Pe = np.einsum("iab,ib->ia", P, e)
            V = np.einsum("ia,ia->i", e, Pe)
            s = self.plant.s
            return V, s * s * P[:, c, c], s * Pe[:, c]
        Pz = np.einsum("iab,ib->ia", P, z)
        V = np.einsum("ia,ia->i", z, Pz)
        vP = np.einsum("ia,iab->ib", self.v, P)
        return V, np.einsum("ib,ib->i", vP, self.v), np.einsum("ib,ib->i", vP, z)


def simulate(sc: Scenario, strategy: Strategy) -> SimResult:
    """Run ``sc`` with ``strategy`` and return the full trajectory and records."""
    N, n, m, K, dt = sc.N, sc.n, sc.m, sc.steps, sc.dt
    plant = build_plant(sc)
    use_critic = sc.game.gain_source == "critic"
    ctl = _Controller(sc, strategy.local or use_critic, plant)  # the critic's gains are local
    hy, trig = sc.hybrid, sc.trigger
    comp = hy.component
    lo, hi = hy.post_jump
    roles = [a.role for a in sc.agents]
    sign = np.array([a.sign for a in sc.agents])
    w_jump = np.array([a.jump_weight for a in sc.agents])
    Q = np.array([a.Q for a in sc.agents])
    R = np.array([a.R for a in sc.agents])
    pinned = plant.g > 0
    Asys = np.array([a.A for a in sc.agents])

    if use_critic:
        cr = sc.game.critic
        theta = critic_mod.theta_from_P(np.tile(cr.initial * np.eye(n), (N, 1, 1)))
        rho = -math.log(cr.discount)
        Rinv_BT = np.array([np.linalg.solve(a.R, a.B.T) for a in sc.agents])
        P_val = critic_mod.P_from_theta(theta, n)
        K_gain = plant.s[:, None, None] * np.einsum("imn,ink->imk", Rinv_BT, P_val)
    else:
        K_gain, P_val = strategy.K, strategy.P

    src, dst, ldelay, lloss = plant.links
    maxd = int(ldelay.max()) if ldelay.size else 0
    ring = maxd + 1
    sent_val = np.zeros((ring, N, n))
    sent_flag = np.zeros((ring, N), dtype=bool)

    x = np.array([a.x0 for a in sc.agents], dtype=float)
    held = np.tile(x[None, :, :], (N, 1, 1))  # held[i, j]: what i holds of j
    held_step = np.full((N, N), -1, dtype=np.int64)
    x_hat = x.copy()
    eta = np.full(N, trig.eta0)
    last_jump = np.full(N, -np.inf)
    jcount = 0

    out = SimResult(
        t=np.arange(K) * dt,
        x=np.zeros((K, N, n)),
        u=np.zeros((K, N, m)),
        e=np.zeros((K, N, n)),
        e_true=np.zeros((K, N, n)),
        j=np.zeros(K, dtype=np.int64),
        V=np.zeros((K, N)),
        ref=np.zeros((K, n)),
        broadcast=np.zeros((K, N), dtype=bool),
        P_hat=np.zeros((K, N, n, n)) if use_critic else None,
        declined=np.zeros(N, dtype=np.int64),
    )
    sched: dict[int, list] = {}
    for ev in sc.events:
        sched.setdefault(int(round(ev.t / dt)), []).append(ev)
    counts = {"sent": 0, "delivered": 0, "dropped": 0}
    broadcasts = np.zeros(N, dtype=np.int64)
    e_prev = np.zeros((N, n))
    cost_prev = np.zeros(N)

    t0 = time.perf_counter()
    for k in range(K):
        t = k * dt
        x_ref, dx_ref = sc.reference.value_at(t) if sc.game.type == "graphical" else (np.zeros(n), np.zeros(n))

        # 1. scheduled events
        forced = np.zeros(N, dtype=bool)
        disturbed = np.zeros(N, dtype=bool)
        for ev in sched.get(k, ()):
            if ev.kind == "disturbance":
                x[ev.agent] = x[ev.agent] + ev.dx
                disturbed[ev.agent] = True
                out.events.append({"t": t, "step": k, "kind": "disturbance", "agent": sc.agents[ev.agent].id, "dx": ev.dx.tolist()})
            else:
                forced[ev.agent] = True

        # 2. jumps, decided on the information held at the end of step k-1
        jumping = forced.copy()
        reason = np.where(forced, "scheduled", "")
        if hy.enabled:
            e_hat = local_errors(plant, x, held, x_ref) if sc.game.type == "graphical" else x.copy()
            z_hat = ctl.views(x, held, e_hat)
            V_now, vPv, vPe = ctl.value_terms(e_hat, z_hat, P_val)
            in_C, in_D = flow_and_jump_sets(hy.constraints, roles, x, held, plant.uses, V_now, comp)
            alpha, beta, gamma = jump_mod.jump_quadratic(plant.s, w_jump, e_hat[:, comp], np.sum(e_hat**2, axis=1), vPv, vPe, V_now)
            J = jump_mod.jump_value(alpha, beta, gamma, x[:, comp], lo, hi, sign, hy.decision)
            wants = jump_mod.decide(J, V_now, sign, hy.decision)
            optional = in_C & in_D & (hy.priority == "jump") & ~forced
            must = ~in_C & ~forced
            out.declined += optional & ~wants
            jumping |= (optional & wants) | must
            reason = np.where(optional & wants, "jump set", np.where(must, "left flow set", reason))
        jumping &= (t - last_jump) >= hy.dwell - 1e-12
        for i in np.flatnonzero(jumping):
            before = x[i].copy()
            x[i, comp] = jump_mod.draw(sc.seed, i, k, lo, hi)
            last_jump[i] = t
            jcount += 1
            out.jumps.append({"agent": sc.agents[i].id, "t": t, "step": k, "j": jcount, "x_before": before.tolist(), "x_after": x[i].tolist(), "reason": str(reason[i])})

        # 3. broadcast (event-triggered, a jump always broadcasts)
        e_trig = local_errors(plant, x, held, x_ref) if sc.game.type == "graphical" else x
        bc = fires(trig, k, x, x_hat, e_trig, eta) | jumping
        x_hat[bc] = x[bc]
        slot = k % ring
        sent_flag[slot] = bc
        sent_val[slot] = x
        broadcasts += bc
        out.broadcast[k] = bc
        counts["sent"] += int(plant.uses[:, bc].sum())

        # 4. receive: the message sent at step k - d on each link, unless dropped
        if src.size:
            s_step = k - delay_steps(src, dst, k, ldelay)
            ok = s_step >= 0
            arrived = ok & sent_flag[s_step % ring, src]
            lost = arrived & dropped(sc.seed, src, dst, s_step, lloss)
            deliver = arrived & ~lost
            counts["dropped"] += int(lost.sum())
            counts["delivered"] += int(deliver.sum())
            di, si, ss = dst[deliver], src[deliver], s_step[deliver]
            newer = ss > held_step[di, si]
            held[di[newer], si[newer]] = sent_val[ss[newer] % ring, si[newer]]
            held_step[di[newer], si[newer]] = ss[newer]

        # 5. control (the critic first learns from step k-1 -> k, skipping its own jumps)
        if sc.game.type == "graphical":
            e = local_errors(plant, x, held, x_ref)
            out.e_true[k] = _true_errors(plant, x, x_ref)
        else:
            e = x.copy()
            out.e_true[k] = x
        if use_critic:
            if k > 0:
                theta, _ = critic_mod.update(theta, e_prev, e, cost_prev, dt, cr.rates, rho, ~(jumping | disturbed))
            P_val = critic_mod.P_from_theta(theta, n)
            K_gain = plant.s[:, None, None] * np.einsum("imn,ink->imk", Rinv_BT, P_val)
        z = ctl.views(x, held, e)
        u_fb = ctl.control(e, z, K_gain)
        u = u_fb
        if sc.reference.feedforward and sc.game.type == "graphical" and pinned.any():
            u_ff = np.einsum("imn,in->im", plant.Bpinv, dx_ref[None, :] - np.einsum("inm,m->in", Asys, x_ref))
            u = u_fb + np.where(pinned[:, None], u_ff, 0.0)
        if use_critic:
            out.P_hat[k] = P_val
            e_prev = e
            cost_prev = np.einsum("ia,iab,ib->i", e, Q, e) + np.einsum("ia,iab,ib->i", u_fb, R, u_fb)

        # 6. record
        out.x[k], out.u[k], out.e[k], out.j[k], out.ref[k] = x, u, e, jcount, x_ref
        out.V[k] = ctl.value_terms(e, z, P_val)[0]

        # 7. flow
        x = np.einsum("inm,im->in", plant.Phi, x) + np.einsum("inm,im->in", plant.Gam, u)
        eta = advance_eta(trig, eta, out.x[k], x_hat, e_trig, dt)
    out.loop_s = time.perf_counter() - t0

    in_flight = 0
    if src.size:
        in_flight = int(sum(out.broadcast[max(0, K - int(d)) :, s_].sum() for s_, d in zip(src, ldelay)))
    out.messages = {
        "sent": counts["sent"],
        "delivered": counts["delivered"],
        "dropped": counts["dropped"],
        "in_flight": in_flight,
        "broadcasts": {sc.agents[i].id: int(broadcasts[i]) for i in range(N)},
    }
    return out


def _true_errors(plant: Plant, x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """(M kron I)(x - 1 kron x_0): the local errors an agent would see with fresh neighbour states."""
    return plant.M @ (x - x_ref[None, :])
