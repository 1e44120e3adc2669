"""Phase 0 of a step: the network layer of a group's hosted agents (docs/formulation.md, section 7).

A :class:`NetworkPhase` keeps, for some agents, when each in-link was last heard (a state
or a heartbeat), which agents the runtime has written off, which in-neighbours are lost,
and each agent's mode (normal, emergency).  At each step (:meth:`NetworkPhase.step`) an
in-neighbour that is gone or silent for ``emergency.silence`` is lost; a change of an
agent's lost set is a mode switch (a jump of the hybrid automaton's mode, not of x), which
the group carries out by reconfiguring the agent's weights and gain (``reconfigure``,
:func:`hanes_agents.agent.emergency.reconfigured`).  A lost leader's value is held or
extrapolated in the group's held values from then on.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from hanes_agents.agent import emergency as em_mod
from hanes_agents.scenario import Scenario

Reconfigure = Callable[[int, np.ndarray], str]  # (hosted row, its lost set (N,)) -> the policy used


class NetworkPhase:
    """The network layer of the hosted agents ``idx`` (global indices, ascending) whose links in
    use are ``uses`` (G, N)."""

    def __init__(self, sc: Scenario, idx: np.ndarray, uses: np.ndarray):
        self.sc, self.idx, self.uses = sc, idx, uses
        G, N = len(idx), sc.N
        self.em = sc.emergency
        self.silence_steps = round(self.em.silence / sc.dt)
        self.heard_at = np.zeros((G, N), dtype=np.int64)  # step of the newest arrival from j
        self._heard_flat = self.heard_at.reshape(-1)  # a view (heard_at is only written in place)
        self.gone = np.zeros(N, dtype=bool)  # agents the runtime reports gone (set_gone)
        self._any_gone = False
        self.lost = np.zeros((G, N), dtype=bool)
        self._links = np.nonzero(uses)  # (rows, sources) of the links in use
        self._link_flat = self._links[0] * N + self._links[1]  # the same, into the flattened (G, N) tables
        self._any_lost = False
        self.mode = np.zeros(G, dtype=np.int8)
        self.mode_switches: list[dict[str, Any]] = []
        self.is_leader = np.array([a.role == "leader" for a in sc.agents])
        # (row, lost leader j): its last two values held (step, value, previous step, previous value)
        self._leader_snap: dict[tuple[int, int], tuple[int, np.ndarray, int, np.ndarray]] = {}
        self._quiet_to = -1  # up to this step no link in use can be silent too long (as last found)

    def hear(self, rows: np.ndarray, src: np.ndarray, k: int) -> None:
        """Arrivals at step k (states and heartbeats) on the in-links ``src -> rows``."""
        self.heard_at[rows, src] = k

    def hear_flat(self, flats: Sequence[int], k: int) -> None:
        """:meth:`hear` on the links ``flats`` (row * N + sender), one by one (a few links)."""
        heard = self._heard_flat
        for f in flats:
            heard[f] = k

    def set_gone(self, agents: Iterable[int]) -> None:
        """The agents (global indices) the runtime has written off; an empty set after an empty
        set costs nothing (it is told every step)."""
        gone = tuple(agents)
        if not gone and not self._any_gone:
            return
        self.gone[:] = False
        self.gone[list(gone)] = True
        self._any_gone = bool(gone)

    def _none_silent(self, k: int) -> bool:
        """No link in use is silent for longer than the silence at step k.  ``heard_at`` only
        grows, so the oldest arrival plus the silence, once found, bounds the steps to come: the
        links are looked at again only once k passes it."""
        if k <= self._quiet_to:
            return True
        oldest = int(self._heard_flat[self._link_flat].min()) if self._link_flat.size else 1 << 61
        self._quiet_to = oldest + self.silence_steps
        return k <= self._quiet_to

    def quiet(self, k: int) -> bool:
        """Step k changes nothing here: no switch, no lost leader's value to move (then
        :meth:`step` would return [] and change nothing)."""
        return not self.em.enabled or (
            not (self._any_gone or self._any_lost or self._leader_snap) and self._none_silent(k)
        )

    def mark_heard(self, k: int) -> None:
        """Every in-link counts as heard at step k."""
        self.heard_at[:] = k
        self._quiet_to = -1  # found again at the next look

    def step(
        self,
        k: int,
        x: np.ndarray,
        s: np.ndarray,
        held: np.ndarray,
        held_step: np.ndarray,
        prev_held: np.ndarray,
        prev_step: np.ndarray,
        reconfigure: Reconfigure,
    ) -> list[dict[str, Any]]:
        """Lost in-neighbours and mode switches at step k, given the group's states ``x``, its
        in-degrees ``s`` (as ``reconfigure`` leaves them), and its held values with their send
        steps, the latest and the one before (a lost leader's are extrapolated in ``held``, in
        place); returns this step's switches."""
        if not self.em.enabled:
            return []
        out: list[dict[str, Any]] = []
        # on the links in use first (only they can be lost): most steps nobody is lost or back,
        # and the (G, N) matrices below cost milliseconds at N = 1024
        on_r, on_j = self._links
        if not (self._any_gone or self._any_lost):
            # nobody gone or lost (most steps): a change needs a link silent for too long
            changes = not self._none_silent(k)
        else:
            changes = bool(
                (
                    ((k - self.heard_at[on_r, on_j] > self.silence_steps) | self.gone[on_j]) != self.lost[on_r, on_j]
                ).any()
            )
        if changes:
            lost = self.uses & ((k - self.heard_at > self.silence_steps) | self.gone[None, :])
            diff = lost != self.lost
            changed = np.flatnonzero(diff.any(axis=1))
            for r in map(int, changed):
                newly, back = lost[r] & ~self.lost[r], ~lost[r] & self.lost[r]
                for j in map(int, np.flatnonzero(newly & self.is_leader)):
                    self._leader_snap[(r, j)] = (
                        int(held_step[r, j]),
                        held[r, j].copy(),
                        int(prev_step[r, j]),
                        prev_held[r, j].copy(),
                    )
                for j in map(int, np.flatnonzero(back)):
                    self._leader_snap.pop((r, j), None)
                self.lost[r] = lost[r]
                self._any_lost = bool(self.lost.any())
                policy = reconfigure(r, self.lost[r])
                before, after = int(self.mode[r]), int(lost[r].any())
                self.mode[r] = after
                ids = [a.id for a in self.sc.agents]
                why = "gone" if (self.gone & newly).any() else "silent"
                out.append(
                    {
                        "agent": ids[self.idx[r]],
                        "t": k * self.sc.dt,
                        "step": k,
                        "kind": "mode",
                        "mode_before": em_mod.MODE_NAMES[before],
                        "mode_after": em_mod.MODE_NAMES[after],
                        "lost": [ids[j] for j in np.flatnonzero(newly)],
                        "rejoined": [ids[j] for j in np.flatnonzero(back)],
                        "neighbours_lost": [ids[j] for j in np.flatnonzero(lost[r])],
                        "s": float(s[r]),
                        "policy": policy,
                        "reason": (f"neighbour {why}" if newly.any() else "neighbour back"),
                        "x": x[r].tolist(),
                    }
                )
        for (r, j), (ls, lv, ps, pv) in self._leader_snap.items():
            held[r, j] = em_mod.extrapolate(k, ls, lv, ps, pv, self.em.leader)
        self.mode_switches.extend(out)
        return out
