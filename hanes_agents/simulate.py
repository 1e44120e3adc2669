"""Reference simulator: the whole experiment in one process, vectorised over agents.

All agents form one :class:`~hanes_agents.agent.Group`; messages move through memory, with
the same seeded fault decisions (:mod:`hanes_bus.faults`) the distributed runtime applies
on the bus.  The step semantics are documented in :mod:`hanes_agents.agent.group`.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hanes_agents.agent import Group, Plant, StepRecord, build_plant, nonfinite_reason, reference, true_errors
from hanes_agents.nash import Strategy
from hanes_agents.scenario import Scenario
from hanes_bus.faults import LinkFates, lockstep_steps
from hanes_bus.link import BLOCK


@dataclass
class SimResult(StepRecord):
    """The record of every agent over K samples (:class:`~hanes_agents.agent.StepRecord`: x, u,
    e, V, mode, broadcast, P_hat, each (K, N, ...)), the signals derived from it, and the
    run's discrete records."""

    t: np.ndarray  # (K,)
    e_true: np.ndarray  # (K, N, n) local errors from the true states
    j: np.ndarray  # (K,) hybrid jump counter after step k
    ref: np.ndarray  # (K, n) reference x_0(t)
    jumps: list[dict[str, Any]] = field(default_factory=list)
    mode_switches: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    messages: dict[str, Any] = field(default_factory=dict)
    declined: np.ndarray | None = None  # (N,) jump decisions that chose to flow
    loop_s: float = 0.0
    lateness: np.ndarray | None = None  # (K, N) real-time runs: tick start - deadline, s
    stopped: str | None = None  # why the run ended before its last step (None: it did not)
    last_step: int | None = None  # the last step every agent completed (None: all of them)

    def keep_to(self, last: int) -> None:
        """Rows after ``last`` hold no data (the run ended early): each record field's fill (NaN,
        not broadcast, normal mode), and NaN in the derived ones."""
        k = last + 1
        self.blank_from(k)
        for a in (self.e_true, self.lateness):
            if a is not None:
                a[k:] = np.nan
        self.last_step = last


def links(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    """Directed links in use: (src, dst)."""
    dst, src = np.nonzero(plant.uses)
    return src, dst


class LinkBlocks:
    """Fates of all links for one block of send steps at a time, as (L, BLOCK) arrays."""

    def __init__(self, sc: Scenario, src: np.ndarray, dst: np.ndarray):
        self.links = [LinkFates(sc.seed, sc.faults, int(a), int(b)) for a, b in zip(src, dst, strict=True)]
        # the links whose fates need draws; on the others every message arrives at once (the
        # same rule as the runtime's hanes_bus.link.LinkLayer)
        self.faulty = [q for q, lf in enumerate(self.links) if not sc.faults.is_trivial(lf.src, lf.dst)]
        self.block = -1

    def at(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lost, arrival, copy arrival or -1) of the messages sent at step k on every link."""
        b, i = divmod(k, BLOCK)
        if b != self.block:
            steps = np.arange(b * BLOCK, (b + 1) * BLOCK)
            L = len(self.links)
            self.lost = np.zeros((L, BLOCK), dtype=bool)
            self.arrive = np.tile(steps, (L, 1))
            self.copy = np.full((L, BLOCK), -1, dtype=np.int64)
            if self.faulty:
                q = self.faulty
                fs = [self.links[j].fates(steps) for j in q]
                self.lost[q] = np.array([f.lost for f in fs]).reshape(len(fs), BLOCK)
                self.arrive[q] = steps[None, :] + lockstep_steps(
                    np.array([f.delay for f in fs]).reshape(len(fs), BLOCK)
                )
                cd = np.array([f.copy_delay for f in fs]).reshape(len(fs), BLOCK)
                self.copy[q] = np.where(np.isnan(cd), -1, steps[None, :] + lockstep_steps(np.nan_to_num(cd)))
            self.block = b
        return self.lost[:, i], self.arrive[:, i], self.copy[:, i]


def number_jumps(
    jumps: list[dict[str, Any]], switches: list[dict[str, Any]], order: dict[str, int]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Hybrid time j: the state jumps numbered j = 1, 2, ... (a mode switch changes the
    communication mode, not x: it is no jump, and carries the j in force when it happens).

    Order: step, then mode switches (phase 0) before state jumps (phase 1); the jumps of one
    step by their instant ``t`` (a threshold crossing inside the step comes before a jump
    scheduled at its end), then agent index.
    """
    tagged = [(jp["step"], 1, float(jp["t"]), order[jp["agent"]], n, jp) for n, jp in enumerate(jumps)]
    tagged += [(sw["step"], 0, 0.0, order[sw["agent"]], n, sw) for n, sw in enumerate(switches)]
    out_j: list[dict[str, Any]] = []
    out_s: list[dict[str, Any]] = []
    for *_, rec in sorted(tagged, key=lambda r: r[:5]):
        if rec.get("kind") == "mode":
            out_s.append({**rec, "j": len(out_j)})
        else:
            out_j.append({**rec, "j": len(out_j) + 1})
    return out_j, out_s


def jump_counter(jumps: list[dict[str, Any]], K: int) -> np.ndarray:
    """(K,) number of jumps at or before each step."""
    steps = np.sort(np.array([jp["step"] for jp in jumps], dtype=np.int64))
    return np.searchsorted(steps, np.arange(K), side="right").astype(np.int64)


def simulate(sc: Scenario, strategy: Strategy) -> SimResult:
    """Run ``sc`` with ``strategy`` and return the full trajectory and records.

    Every step each link carries a message -- the sender's state if it broadcast, a
    heartbeat otherwise -- whose fate (lost, delay, duplicate) comes from
    :class:`hanes_bus.faults.LinkFates`; copies wait in a queue until their arrival step.
    A control or state that is not finite stops the run at its step (``stopped``,
    ``last_step``), as it stops an agent process.
    """
    N, n, K = sc.N, sc.n, sc.steps
    plant = build_plant(sc)
    grp = Group(sc, strategy, range(N), plant)
    src, dst = links(plant)
    blocks = LinkBlocks(sc, src, dst)
    every = np.arange(src.size)
    queue: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = defaultdict(list)
    delivered = dropped_n = duplicated = 0

    stop_at = None
    t0 = time.perf_counter()
    # an overflow is not an error to warn about but a stop (below), the same as in an agent process
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K):
            bc = grp.quiet_phases(k)
            if bc is None:  # something discrete may happen before the send
                grp.network(k)
                grp.jump(k)
                bc = grp.broadcast(k)
            if src.size:
                state = bc[src]
                if not blocks.faulty:  # perfect links: every message arrives now, once
                    delivered += int(state.sum())
                    queue[k].append((every, np.full(src.size, k), state, grp.x[src], grp.jump_count[src]))
                else:
                    lost, arrive, copy = blocks.at(k)
                    dropped_n += int((lost & state).sum())
                    delivered += int((~lost & state & (arrive < K)).sum())
                    duplicated += int((~lost & state & (copy >= 0) & (arrive < K)).sum())
                    for when, ok in ((arrive, ~lost), (copy, ~lost & (copy >= 0))):
                        for a in np.unique(when[ok]):
                            sel = np.flatnonzero(ok & (when == a))
                            queue[int(a)].append(
                                (sel, np.full(sel.size, k), state[sel], grp.x[src[sel]], grp.jump_count[src[sel]])
                            )
            for sel, sent, is_state, vals, jc in queue.pop(k, ()):
                to, frm = (dst, src) if sel is every else (dst[sel], src[sel])
                grp.hear(to, frm, k)
                if is_state.all():
                    grp.deliver(to, frm, sent, vals, jc, k)
                elif is_state.any():
                    grp.deliver(to[is_state], frm[is_state], sent[is_state], vals[is_state], jc[is_state], k)
            grp.control(k)
            if bad := grp.nonfinite(k):
                stop_at = (k, [sc.agents[i].id for i in bad])
                break
    loop_s = time.perf_counter() - t0

    t = np.arange(K) * sc.dt
    ref = np.array([reference(sc, tk, n)[0] for tk in t])
    jumps, switches = number_jumps(grp.jumps, grp.mode_switches, {a.id: i for i, a in enumerate(sc.agents)})
    res = SimResult(
        **grp.rec.arrays(),
        t=t,
        e_true=true_errors(sc, plant, grp.rec.x, ref),
        j=jump_counter(jumps, K),
        ref=ref,
        jumps=jumps,
        mode_switches=switches,
        events=grp.events,
        messages={
            "sent": grp.links_sent,
            "delivered": delivered,
            "dropped": dropped_n,
            "duplicated": duplicated,
            "stale": grp.stale,
            "in_flight": grp.links_sent - delivered - dropped_n,
            "broadcasts": {a.id: int(grp.broadcasts[i]) for i, a in enumerate(sc.agents)},
        },
        declined=grp.declined,
        loop_s=loop_s,
    )
    if stop_at is not None:  # the rows from the stop on hold no data (infinities, and zeros never written)
        k, who = stop_at
        res.keep_to(k - 1)
        res.stopped = nonfinite_reason(who, k, sc.dt)
    return res
