"""Reference simulator: the whole experiment in one process, vectorised over agents.

All agents form one :class:`~hanes_agents.core.Group`; messages move through memory, with
the same seeded fault decisions (:mod:`hanes_bus.faults`) the distributed runtime applies
on the bus.  The step semantics are documented in :mod:`hanes_agents.core`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hanes_bus.faults import delay_steps, dropped

from .core import Group, Plant, build_plant, reference, true_errors
from .nash.strategy import Strategy
from .scenario.model import Scenario


@dataclass
class SimResult:
    """Arrays over K samples plus the run's discrete records."""

    t: np.ndarray  # (K,)
    x: np.ndarray  # (K, N, n) state after the step's jumps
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
    lateness: np.ndarray | None = None  # (K, N) real-time runs: tick start - deadline, s


def links(sc: Scenario, plant: Plant) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Directed links in use: (src, dst, delay steps, loss)."""
    dst, src = np.nonzero(plant.uses)
    delay = np.array([sc.faults.link(int(a), int(b)).delay for a, b in zip(src, dst)], dtype=np.int64)
    loss = np.array([sc.faults.link(int(a), int(b)).loss for a, b in zip(src, dst)], dtype=float)
    return src, dst, delay, loss


def number_jumps(jumps: list[dict[str, Any]], order: dict[str, int]) -> list[dict[str, Any]]:
    """Hybrid time j: jumps counted in (step, agent index) order, j = 1, 2, ..."""
    ranked = sorted(jumps, key=lambda jp: (jp["step"], order[jp["agent"]]))
    return [{**jp, "j": n + 1} for n, jp in enumerate(ranked)]


def jump_counter(jumps: list[dict[str, Any]], K: int) -> np.ndarray:
    """(K,) number of jumps at or before each step."""
    steps = np.sort(np.array([jp["step"] for jp in jumps], dtype=np.int64))
    return np.searchsorted(steps, np.arange(K), side="right").astype(np.int64)


def simulate(sc: Scenario, strategy: Strategy) -> SimResult:
    """Run ``sc`` with ``strategy`` and return the full trajectory and records."""
    N, n, K = sc.N, sc.n, sc.steps
    plant = build_plant(sc)
    grp = Group(sc, strategy, range(N), plant)
    src, dst, ldelay, lloss = links(sc, plant)
    ring = int(ldelay.max(initial=0)) + 1
    sent_val = np.zeros((ring, N, n))
    sent_flag = np.zeros((ring, N), dtype=bool)
    delivered = dropped_n = 0

    t0 = time.perf_counter()
    for k in range(K):
        grp.jump(k)
        bc = grp.broadcast(k)
        sent_flag[k % ring] = bc
        sent_val[k % ring] = grp.x
        if src.size:
            s_step = k - delay_steps(src, dst, k, ldelay)
            arrived = (s_step >= 0) & sent_flag[s_step % ring, src]
            lost = arrived & dropped(sc.seed, src, dst, s_step, lloss)
            ok = arrived & ~lost
            dropped_n += int(lost.sum())
            delivered += int(ok.sum())
            grp.deliver(dst[ok], src[ok], s_step[ok], sent_val[s_step[ok] % ring, src[ok]])
        grp.control(k)
    loop_s = time.perf_counter() - t0

    t = np.arange(K) * sc.dt
    ref = np.array([reference(sc, tk, n)[0] for tk in t])
    jumps = number_jumps(grp.jumps, {a.id: i for i, a in enumerate(sc.agents)})
    return SimResult(
        t=t,
        x=grp.rec_x,
        u=grp.rec_u,
        e=grp.rec_e,
        e_true=true_errors(sc, plant, grp.rec_x, ref),
        j=jump_counter(jumps, K),
        V=grp.rec_V,
        ref=ref,
        broadcast=grp.rec_bc,
        P_hat=grp.rec_P_hat,
        jumps=jumps,
        events=grp.events,
        messages={
            "sent": grp.links_sent,
            "delivered": delivered,
            "dropped": dropped_n,
            "in_flight": grp.links_sent - delivered - dropped_n,
            "broadcasts": {a.id: int(grp.broadcasts[i]) for i, a in enumerate(sc.agents)},
        },
        declined=grp.declined,
        loop_s=loop_s,
    )
