"""Message fates in an agent process: file each received copy for its step, land those due.

Whether a copy is lost, delayed or duplicated is the shared seeded decision of
:mod:`hanes_bus.link`, so the simulator and every process decide each message alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hanes_agents.agent import Group
from hanes_agents.runtime.host.peers import StateCopy
from hanes_agents.runtime.host.topology import Topology
from hanes_bus.link import LinkLayer


@dataclass
class Arrivals:
    """Copies landing at one step: every one is heard (``hear_rows``, ``hear_srcs``); the states
    among them (``rows``, ``srcs``, ``steps``, ``values``, ``counts``) are delivered."""

    hear_rows: np.ndarray
    hear_srcs: np.ndarray
    rows: np.ndarray
    srcs: np.ndarray
    steps: np.ndarray
    values: np.ndarray
    counts: np.ndarray
    flat: np.ndarray | None = None  # rows * N + srcs, when the copies are of one send step, one per link

    @staticmethod
    def join(parts: list[Arrivals]) -> Arrivals:
        if len(parts) == 1:
            return parts[0]
        fields = ("hear_rows", "hear_srcs", "rows", "srcs", "steps", "values", "counts")
        return Arrivals(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))


def _arrivals(items: list, n: int) -> Arrivals:
    """Filed copies, (row, sender, send step, state copy or None) each, as arrays."""
    head = np.array([it[:3] for it in items], dtype=np.int64)  # (row, sender, send step) per copy
    st = [q for q, it in enumerate(items) if it[3] is not None]
    sent = head if len(st) == len(items) else head[st]
    values = np.array([items[q][3][0] for q in st]).reshape(len(st), n)  # the state
    counts = np.array([items[q][3][1] for q in st], dtype=np.int64)  # the sender's jump count with it
    return Arrivals(head[:, 0], head[:, 1], sent[:, 0], sent[:, 1], sent[:, 2], values, counts)


class MessageFates:
    """Decides and files copies; keeps what the recording reports of them."""

    def __init__(self, topo: Topology, link: LinkLayer, period: float, report: bool):
        self.topo, self.link, self.period = topo, link, period
        self.report = report  # keep the drops and delays for telemetry (nobody reads them otherwise)
        self.drops: list[list[int]] = []  # (src, dst, send step) of the states dropped since the last record
        self.delays: list[list[float]] = []  # [src, dst, sent step, delay in steps] of the states delivered
        self.late = 0  # copies that arrived after their step (from a sender that fell behind)
        # the links between hosted agents, if every one is perfect (their copies land at once): as arrays
        links = [
            (q, topo.row_of[i], j, i) for q in topo.local_senders for j in (topo.idx[q],) for i in topo.listeners[j]
        ]
        self._local: tuple[np.ndarray, ...] | None = None
        if links and all(link.is_trivial(j, i) for _, _, j, i in links):
            q_, r_, j_, i_ = (np.array(c, dtype=np.int64) for c in zip(*links, strict=True))
            self._local = (q_, r_, j_, i_, r_ * len(topo.names) + j_)
            self._local_count = link.many(j_, i_)

    def file(
        self,
        j: int,
        s: int,
        x: StateCopy,
        arrivals: dict[int | None, list],
        k: int,
        wall: float | None = None,
    ) -> None:
        """Decide the fate of agent j's message sent at step s on each of its links to our agents
        (j remote, or hosted here: its hosted listeners get it through memory, same fates).
        Lockstep files the copies by arrival step; real time (``wall``: when it was sent) by
        release time, under ``None``."""
        link, row_of, report = self.link, self.topo.row_of, self.report
        for i in self.topo.listeners[j]:
            if wall is None and link.is_trivial(j, i):  # lockstep on a perfect link: here, at once
                if x is not None:
                    link.count_trivial(j, i, s)
                    if report:
                        self.delays.append([j, i, s, 0.0])
                if s < k:
                    self.late += 1
                arrivals[s if s > k else k].append((row_of[i], j, s, x))
                continue
            d = link.decide(j, i, s, count=x is not None)
            if d.dropped:
                if x is not None and report:
                    self.drops.append([j, i, s])  # reported with this step's telemetry, keyed by send step
                continue
            if x is not None and report:  # for the recording: how long each state took on this link
                self.delays.extend([j, i, s, float(dl)] for dl in d.delays)
            for when, delay in zip(d.arrivals, d.delays, strict=True):  # one arrival and one delay per copy
                if wall is None:  # lockstep: at a step (a copy that is already late lands now)
                    if when < k:
                        self.late += 1
                    arrivals[max(when, k)].append((row_of[i], j, s, x))
                else:  # real time: released delay * period after it was sent
                    arrivals.setdefault(None, []).append((wall + delay * self.period, row_of[i], j, s, x))

    @property
    def local_at_once(self) -> bool:
        """Every link between hosted agents is perfect: :meth:`local` files their copies."""
        return self._local is not None

    def local(self, grp: Group, bc: np.ndarray, k: int) -> Arrivals:
        """The hosted senders' copies of step k to their hosted listeners, at once (perfect
        links, :attr:`local_at_once`): the states as they are now, counted, as :meth:`file`
        would file them one by one."""
        assert self._local is not None
        q, rows, srcs, dsts, flat = self._local
        sent = bc[q]
        self.link.count_many(self._local_count, sent, k)
        if self.report:
            self.delays.extend([int(j), int(i), k, 0.0] for j, i in zip(srcs[sent], dsts[sent], strict=True))
        if sent.all():
            return Arrivals(rows, srcs, rows, srcs, np.full(len(rows), k), grp.x[q], grp.jump_count[q], flat)
        qs = q[sent]
        return Arrivals(rows, srcs, rows[sent], srcs[sent], np.full(len(qs), k), grp.x[qs], grp.jump_count[qs])

    @staticmethod
    def land(grp: Group, items: list, k: int, parts: Sequence[Arrivals | None] = ()) -> None:
        """Copies arriving at step k, filed ones (``items``) and those already gathered as arrays
        (``parts``: the hosted senders', the fast lanes'; None for none): every one is heard,
        the states are delivered, in one delivery."""
        got = [p for p in parts if p is not None]
        if items:
            got.append(_arrivals(items, grp.n))
        if not got:
            return
        a = Arrivals.join(got)
        grp.hear(a.hear_rows, a.hear_srcs, k)
        if len(a.rows):
            grp.deliver(a.rows, a.srcs, a.steps, a.values, a.counts, k, a.flat)

    def take_reports(self) -> tuple[list[list[int]], list[list[float]]]:
        """The drops and delays since the last call (for a telemetry record), then forget them."""
        out = self.drops, self.delays
        self.drops, self.delays = [], []
        return out
