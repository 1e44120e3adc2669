"""The fast lane of a receiver: the step messages of a sender process whose every link to our
agents is perfect (no loss, delay or duplicate: each copy lands at once, in lockstep at its
step, in real time at the tick it is taken).

Such a sender's messages need no fate decisions, so they need not travel as one Python tuple
per message and link through :class:`~.peers.Peers` and :class:`~.fates.MessageFates`.  A
lane reads each with :class:`~hanes_agents.runtime.step_message.KnownSender`, keeps it as
(step, bc, jc, states), and at its step hands the group arrays gathered once per lane: the
rows and senders of its links are fixed (``Arrivals``).  The same copies land at the same
steps as by the general way, in the same single delivery of the step, so the run's values
do not change (``tests/test_runtime.py`` compares lockstep with simulate).

A message that is not ordinary (an old copy, a sender gone or back, before we rejoined, not
valid) goes the general way, after the lane has handed what it keeps to the peers' buffers,
in order; so does everything before :meth:`Lanes.flush` (a catch-up, the last messages).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from hanes_agents.agent import Group
from hanes_agents.runtime.host.fates import Arrivals, MessageFates
from hanes_agents.runtime.host.peers import Peer, Peers
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.step_message import KnownSender, Read
from hanes_agents.scenario import Scenario


class StepLane:
    """One sender process's ordinary step messages, from arrival to their step."""

    def __init__(self, agents: tuple[int, ...], sc: Scenario, topo: Topology, peers: Peers, fates: MessageFates):
        self.agents = agents
        self.reader = KnownSender(agents, sc.n, sc.steps)
        self.all_sent = self.reader.all_sent
        self.peers, self.fates = peers, fates
        names = topo.names
        # each link of the sender's agents to ours: the sender's position q, our row, the sender j, our agent i
        links = [(q, topo.row_of[i], j, i) for q, j in enumerate(agents) for i in topo.listeners[j]]
        self.pairs = [(j, i) for _, _, j, i in links]
        self.cols = np.array([q for q, _, _, _ in links], dtype=np.int64)
        self.qs = self.cols.tolist()
        self.rows = np.array([r for _, r, _, _ in links], dtype=np.int64)
        self.srcs = np.array([j for _, _, j, _ in links], dtype=np.int64)
        # the peers the lane keeps current: its agents we wait for, and those that only listen to ours
        self.senders: list[tuple[int, str, Peer]] = [
            (q, names[j], peers.of[names[j]]) for q, j in enumerate(agents) if names[j] in topo.remote_links
        ]
        self.listening = [
            peers.of[names[j]] for j in agents if names[j] in peers.of and names[j] not in topo.remote_links
        ]
        self.counter = fates.link.many(self.srcs, np.array([i for _, _, _, i in links], dtype=np.int64))
        self.all_links = np.ones(len(links), dtype=bool)
        self.kept: deque[Read] = deque()
        self.newest = -1  # the last step it kept: every one of its senders' max_step is at least this
        self.taken = 0  # messages it has kept (the profile's ``lane_messages``)

    def absorb(self, data: bytes, k: int) -> bool:
        """Keep an ordinary message (True); False for anything else, for the general way."""
        got = self.reader.read(data)
        if got is None:
            return False
        step = got[0]
        peers = self.peers
        gone, since = peers.gone, peers.since
        for _, a, peer in self.senders:
            first = since[a]
            if step <= peer.max_step or a in gone or first is None or step < first:
                return False
        if step - k > peers.max_ahead:
            peers.max_ahead = step - k
        for _, _, peer in self.senders:
            peer.max_step = step
        for peer in self.listening:
            if step > peer.max_step:
                peer.max_step = step
        self.kept.append(got)
        self.newest = step
        self.taken += 1
        return True

    def flush(self) -> None:
        """Hand every kept message to the peers' buffers, as the general way files them."""
        realtime = self.peers.realtime
        for step, bc, jc, x, _, wall in self.kept:
            rows = np.cumsum(np.frombuffer(bc, np.uint8)) - 1  # where agent q's state is in x
            for q, _, peer in self.senders:
                peer.buffer.append((step, (x[rows[q]], int(jc[q])) if bc[q] else None))
                if realtime:
                    peer.walls.append(wall)
        if self.kept:
            self.peers.buffered = True
            self.kept.clear()

    def one_due(self, k: int, now: float | None) -> bool:
        """Exactly one kept message lands now, and every agent in it broadcast: lockstep
        (``now`` None), the one of step k; real time, the only one sent by ``now``."""
        kept = self.kept
        if not kept or kept[0][1] != self.all_sent:
            return False
        if now is None:
            return kept[0][0] == k
        return kept[0][5] <= now and (len(kept) == 1 or kept[1][5] > now)

    def count(self, sent: np.ndarray | None, step: int, k: int, now: float | None = None) -> None:
        """The link statistics of a message of ``step`` landing at step k (``sent``: which of its
        links carry a state, None for all; ``now``: real time, where a copy is never late by steps)."""
        fates = self.fates
        if step < k and now is None:
            fates.late += len(self.pairs)
        fates.link.count_many(self.counter, self.all_links if sent is None else sent, step)
        if fates.report:
            pairs = self.pairs if sent is None else [p for p, ok in zip(self.pairs, sent.tolist(), strict=True) if ok]
            fates.delays.extend([j, i, step, 0.0] for j, i in pairs)

    def due(self, k: int, now: float | None = None) -> Arrivals | None:
        """The copies landing at step k, counted: lockstep, every kept message of step k or
        before; real time (``now``), every one sent by then (a perfect link's copy is released
        when it was sent)."""
        kept, cols = self.kept, self.cols
        parts = []
        while kept and (kept[0][0] <= k if now is None else kept[0][5] <= now):
            step, bc, jc, x, _, _ = kept.popleft()
            if bc == self.all_sent:  # every agent broadcast: every link carries a state
                sent: slice | np.ndarray = slice(None)
                values = x[cols]
                self.count(None, step, k, now)
            else:
                flags = np.frombuffer(bc, np.uint8).astype(bool)
                sent = flags[cols]
                values = x[(np.cumsum(flags) - 1)[cols][sent]]
                self.count(sent, step, k, now)
            rows = self.rows[sent]
            counts = np.asarray(jc, dtype=np.int64)[cols][sent]
            parts.append(
                Arrivals(self.rows, self.srcs, rows, self.srcs[sent], np.full(len(rows), step), values, counts)
            )
        return Arrivals.join(parts) if parts else None


class Lanes:
    """The fast lanes of an agent process, one per sender process that qualifies."""

    def __init__(self, sc: Scenario, topo: Topology, peers: Peers, fates: MessageFates):
        self.sc, self.topo, self.peers, self.fates = sc, topo, peers, fates
        self.of: dict[str, StepLane] = {}
        self._lanes: list[StepLane] = []
        self._gather = np.zeros(0, dtype=np.int64)  # the lanes' links as rows of their states stacked
        self._hear: tuple[np.ndarray, np.ndarray] = (self._gather, self._gather)
        self._flat = self._gather
        self._flat_list: list[int] = []

    def open(self, host: str, agents: tuple[int, ...]) -> None:
        """A lane for process ``host`` (its claim: ``agents``), if every link of those agents to
        ours is perfect."""
        if host in self.of:
            return
        link, listeners = self.fates.link, self.topo.listeners
        if not all(link.is_trivial(j, i) for j in agents for i in listeners[j]):
            return
        self.of[host] = lane = StepLane(agents, self.sc, self.topo, self.peers, self.fates)
        self._lanes.append(lane)
        self.peers.cover([name for _, name, _ in lane.senders], lambda: lane.newest)
        offsets = np.cumsum([0] + [len(ln.agents) for ln in self._lanes])
        self._gather = np.concatenate([ln.cols + o for ln, o in zip(self._lanes, offsets, strict=False)])
        self._hear = (np.concatenate([ln.rows for ln in self._lanes]), np.concatenate([ln.srcs for ln in self._lanes]))
        self._flat = self._hear[0] * self.sc.N + self._hear[1]  # into the group's flat (G, N) tables
        self._flat_list = self._flat.tolist()

    @property
    def taken(self) -> int:
        """Step messages that came through a lane."""
        return sum(lane.taken for lane in self._lanes)

    def flush(self) -> None:
        for lane in self._lanes:
            lane.flush()

    def land_floats(self, grp: Group, k: int, now: float | None = None) -> bool:
        """The common step of a small group (:attr:`Group.in_floats`) with nothing else arriving:
        one message of step k (real time: sent by ``now``) from every lane, every agent in it
        broadcast.  Lands it in floats
        (``Group.hear_flat``, ``Group.deliver_fresh``: the same effect as :meth:`due` and one
        delivery) and says True; False, having done nothing, on any other step."""
        lanes = self._lanes
        if not lanes or not grp.in_floats:
            return False
        if not all(lane.one_due(k, now) and lane.kept[0][4] is not None for lane in lanes):
            return False
        n = self.sc.n
        values: list[tuple[float, ...]] = []
        counts: list[int] = []
        steps: list[int] = []  # per link: in real time the lanes' messages may be of different steps
        for lane in lanes:
            step, _, jc, _, floats, _ = lane.kept.popleft()
            assert floats is not None  # tested above
            for q in lane.qs:  # agent q's state: numbers q n .. q n + n - 1 (every agent broadcast)
                values.append(floats[q * n : q * n + n])
                counts.append(jc[q])
                steps.append(step)
            lane.count(None, step, k, now)
        grp.hear_flat(self._flat_list, k)
        grp.deliver_fresh(self._flat_list, steps, values, counts)
        return True

    def due(self, k: int, now: float | None = None) -> Arrivals | None:
        """What every lane lands at step k (real time: by ``now``)."""
        lanes = self._lanes
        if not lanes:
            return None
        # most lockstep steps: one message of step k from every lane, in which every agent broadcast
        if now is not None or not all(lane.one_due(k, None) for lane in lanes):
            parts = [a for ln in lanes if (a := ln.due(k, now)) is not None]
            return Arrivals.join(parts) if parts else None
        got = [lane.kept.popleft() for lane in lanes]
        if len(got) == 1:
            x, jc = got[0][3], np.asarray(got[0][2], dtype=np.int64)
        else:
            x = np.concatenate([m[3] for m in got])
            jc = np.concatenate([np.asarray(m[2], dtype=np.int64) for m in got])
        for lane in lanes:
            lane.count(None, k, k)
        rows, srcs = self._hear
        gather = self._gather
        counts = jc[gather]
        return Arrivals(rows, srcs, rows, srcs, np.full(len(rows), k), x[gather], counts, self._flat)
