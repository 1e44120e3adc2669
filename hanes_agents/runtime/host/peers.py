"""What an agent process knows of every other agent: heard, down, gone, since when.

The words for a missing agent (docs/runtime.md, "Absence"): an agent is **down** while its
liveliness token is gone (a fact of the bus; it may come back), and **gone** once this
process no longer waits for it (down, or the barrier stalled on it).  A gone agent is
**back** when a message of it arrives that is current again.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hanes_agents.runtime import step_message
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.messages import RunSchema
from hanes_agents.scenario import Scenario
from hanes_bus.link import LinkLayer

REJOIN_SLACK = 50  # steps: a gone sender this close behind is waited for again

# What a step message carries for one broadcasting agent: its state, and its jump count then
# (so that a receiver can tell a value from after a jump); None for a heartbeat.
StateCopy = tuple[np.ndarray, int] | None


@dataclass
class Peer:
    """What this process knows about one other agent."""

    buffer: list[tuple[int, StateCopy]] = field(default_factory=list)  # (send step, state), not yet filed
    walls: list[float] = field(default_factory=list)  # real time: wall time each buffered message was sent
    max_step: int = -1  # newest send step received (a publisher's messages arrive in order)
    heard: set[str] = field(default_factory=set)  # the agents its process hears (its process's first agent)
    hello: bool = False
    ready: bool = False  # its handshake is done
    host: str | None = None  # host id of the process that publishes its steps
    nash: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)  # round -> (P, delta)


class Peers:
    """Every agent not hosted here, and the barrier's view of them."""

    def __init__(self, sc: Scenario, topo: Topology, link: LinkLayer, realtime: bool):
        self.topo, self.link, self.realtime = topo, link, realtime
        self.of = {sc.agents[j].id: Peer() for j in range(sc.N) if j not in topo.hosted}
        self.owner_of: dict[str, str] = dict.fromkeys(topo.ids, topo.host_id)  # agent -> its process (host id)
        self.claims: dict[str, tuple[int, ...]] = {}  # process -> the agents of its step messages last found its own
        self.since: dict[str, int | None] = dict.fromkeys(topo.remote_links, 0)  # first send step waited for
        self.dmin: dict[str, int] = {}
        self._needs: list[tuple[str, int, Peer]] = []  # (sender, its dmin, its peer), from fix_delays
        self._covers: list[tuple[set[str], Callable[[], int]]] = []  # the fast lanes' senders (cover)
        self._groups: list[tuple[Callable[[], int], int, list[tuple[str, int, Peer]]]] = []
        self.down: set[str] = set()  # remote agents whose liveliness token is gone
        self.gone: set[str] = set()  # remote agents not waited for (down, or the barrier stalled on them)
        self.gone_log: list[dict[str, Any]] = []  # gone and back, as this process saw them
        self.listeners = sorted(topo.remote_out)  # remote agents that listen to ours
        self.host_step: dict[str, int] = {}  # process -> newest step read from a process we only pace on
        self.max_ahead = 0  # the most steps a step message was ahead of this process when it arrived
        self.buffered = False  # a buffer may hold a message (False: every buffer is empty)

    def dmin_of(self, a: str) -> int:
        """The fewest whole steps any copy takes on remote sender a's links to our agents."""
        return min(self.link.min_delay(j, i) for j, i in self.topo.remote_links[a])

    def fix_delays(self) -> None:
        self.dmin = {a: self.dmin_of(a) for a in self.topo.remote_links}
        self._group()

    def _group(self) -> None:
        """waiting(k)'s lists: the senders a fast lane keeps current, by lane, and the others."""
        needs = [(a, d, self.of[a]) for a, d in self.dmin.items()]
        self._groups = []
        for names, newest in self._covers:
            group = [n for n in needs if n[0] in names]
            if group:
                needs = [n for n in needs if n[0] not in names]
                self._groups.append((newest, min(d for _, d, _ in group), group))
        self._needs = needs

    def cover(self, names: Collection[str], newest: Callable[[], int]) -> None:
        """Remote senders whose newest step a fast lane keeps (``newest()``, never above any of
        their ``max_step``): :meth:`waiting` looks at them one by one only when it is behind."""
        self._covers.append((set(names), newest))
        self._group()

    # -- what arrives ----------------------------------------------------------------------

    def absorb_hello(self, agent_id: str, body: dict[str, Any]) -> str | None:
        """An agent's hello: which process speaks for it, what it hears, whether it is ready.
        The owner is fixed by the first hello that names one (a restarted life has the same
        host id), and what the process hears once it said it is ready: a later hello that
        changes either is refused (why: not None) and changes nothing."""
        peer = self.of[agent_id]
        host = body.get("host")
        owner = self.owner_of.get(agent_id)
        if host is not None and owner is not None and owner != host:
            return f"identity: a hello moves agent {agent_id} from process {owner} to {host}"
        if peer.ready and "heard" in body and set(body["heard"]) != peer.heard:
            return f"identity: a hello changes what agent {agent_id}'s process hears after its handshake"
        peer.hello = True
        if host is not None and owner is None:
            self.owner_of[agent_id] = host  # the process that speaks for this agent from now on
            self.claims.clear()
        peer.host = host
        if "heard" in body:  # its process's first agent: for the whole process
            peer.heard = set(body["heard"])
        peer.ready = peer.ready or bool(body.get("ready", False))
        return None

    def absorb_nash(self, host: str, body: dict[str, Any]) -> str | None:
        """A process's round of the distributed coupled iteration, for each of its agents: it
        may speak for the agents its hellos named (``owner_of``), and no others (else: why not)."""
        ids = list(body["ids"])
        if (why := RunSchema.owns(ids, host, self.owner_of)) is not None:
            return why
        r, delta = int(body["round"]), float(body["delta"])
        for q, a in enumerate(ids):
            if a in self.of:
                self.of[a].nash[r] = (body["P"][q], delta)
        return None

    def claim(self, host: str, agents: tuple[int, ...], names: Sequence[str], first_claim: bool) -> str | None:
        """Why process ``host`` may not speak for its step message's ``agents`` (indices into
        ``names``); None if it may, and they are its claim from then on (``claims``: the
        receiver asks only when a message names other agents than the last claim)."""
        # a restarted process missed the hellos: a process then owns the agents it speaks for first
        why = RunSchema.owns([names[j] for j in agents], host, self.owner_of, first_claim=first_claim)
        if why is None:
            self.claims[host] = agents
        return why

    def absorb_step(self, msg: step_message.StepMessage, agents: Sequence[str], k_now: int) -> None:
        """One process's step message: every hosted agent's state, or a tick where it did not broadcast."""
        bc, jc = msg.bc, msg.jc
        remote = self.topo.remote_links
        if msg.step - k_now > self.max_ahead:
            self.max_ahead = msg.step - k_now
        row = -1  # where agent q's state is in msg.x (the broadcast ones only)
        for q, j in enumerate(msg.agents):
            sent = bc[q]
            row += sent
            a = agents[j]
            peer = self.of.get(a)
            if peer is None:
                continue
            if a not in remote:  # a listener's step, for the lead window
                peer.max_step = max(peer.max_step, msg.step)
                continue
            if msg.step <= peer.max_step and a not in self.gone:
                continue  # an old copy (e.g. a restarted sender's first messages overlap)
            since = self.since.get(a)
            if since is not None and msg.step < since:
                continue  # from before we (re)joined
            peer.max_step = max(peer.max_step, msg.step)
            peer.buffer.append((msg.step, (msg.x[row], jc[q]) if sent else None))
            self.buffered = True
            if self.realtime:
                peer.walls.append(msg.wall)
            if a in self.gone and a not in self.down and msg.step >= k_now - self.dmin.get(a, 0) - REJOIN_SLACK:
                # back (resumed, restarted, reconnected): wait for it from our next step on;
                # it is at most REJOIN_SLACK steps behind and needs nothing we have not sent
                self.gone.discard(a)
                self.since[a] = max(msg.step, k_now + 1 - self.dmin.get(a, 0))
                self.gone_log.append({"agent": a, "step": k_now, "why": "back"})

    # -- absence -------------------------------------------------------------------------

    def set_down(self, agent_id: str, down: bool, k: int) -> None:
        if not down:
            self.down.discard(agent_id)
            return
        self.down.add(agent_id)
        self.mark_gone([agent_id], "liveliness", k)

    def mark_gone(self, agents: Sequence[str], why: str, k: int) -> None:
        for a in agents:
            if a not in self.gone:
                self.gone.add(a)
                self.since[a] = None
                self.gone_log.append({"agent": a, "step": k, "why": why, "wall": time.time()})

    def note(self, entry: dict[str, Any]) -> None:
        """An entry of the log that is not about one peer (this process resumed, rejoined)."""
        self.gone_log.append(entry)

    def refresh_down(self, alive: Collection[str]) -> None:
        """After our own lease ran out (we were stopped): the remote agents down now."""
        self.down = {a for a in self.topo.remote_ids if a not in alive}

    def resume_at(self, target: int) -> None:
        """We were stopped and coasted up to step ``target``: drop the buffered messages it no
        longer needs, and wait again for every remote in-neighbour that is not down."""
        for a, peer in self.of.items():
            if a in self.topo.remote_links:
                d = self.dmin.get(a, 0)
                peer.buffer = [(s_, x) for s_, x in peer.buffer if s_ >= target - d]
                if a not in self.down:
                    self.gone.discard(a)
                    self.since[a] = target - d

    def rejoin_at(self, k0: int) -> None:
        """A restarted process starts at step ``k0``: each sender's messages from then on count."""
        for a in self.since:
            self.since[a] = k0 - self.dmin_of(a)

    # -- the barrier's view --------------------------------------------------------------

    def take(self, a: str) -> list[tuple[int, StateCopy]]:
        """Sender ``a``'s messages received and not yet filed (and forget them)."""
        peer = self.of[a]
        out = peer.buffer
        if out:
            peer.buffer = []
        return out

    def take_timed(self, a: str) -> list[tuple[tuple[int, StateCopy], float]]:
        """Real time: the same, each with the wall time it was sent."""
        peer = self.of[a]
        if not peer.buffer:
            return []
        out = list(zip(peer.buffer, peer.walls, strict=True))  # appended and cleared together
        peer.buffer, peer.walls = [], []
        return out

    def waiting(self, k: int) -> list[str]:
        """The remote senders whose message step k needs and has not arrived (not the gone ones)."""
        return list(self._waiting(k))

    def first_waiting(self, k: int) -> str | None:
        """The first of :meth:`waiting`, or None: what the barrier asks at every look (a lane
        that is behind has a few hundred senders at N = 1024, all behind together)."""
        return next(self._waiting(k), None)

    def _waiting(self, k: int) -> Iterator[str]:
        gone, since = self.gone, self.since
        # a lane's senders are all here once its newest step is: looked at one by one only if not
        behind = (group for newest, dmin, group in self._groups if newest() < k - dmin)
        # the message being here is the common answer: asked first
        return (
            a
            for a, d, peer in itertools.chain(self._needs, *behind)
            if peer.max_step < k - d and a not in gone and (first := since[a]) is not None and k - d >= first
        )

    def paced(self, host: str, step: int) -> None:
        """Process ``host``, which we only pace on, has published ``step``."""
        if step > self.host_step.get(host, -1):
            self.host_step[host] = step

    def progress_of(self, a: str) -> int:
        """The newest step we know remote agent ``a`` has published."""
        p = self.of[a]
        return max(p.max_step, self.host_step.get(p.host, -1)) if p.host is not None else p.max_step

    def _live_listeners(self) -> list[str]:
        """The remote listeners a lead window waits for: neither down nor gone."""
        return [a for a in self.listeners if a not in self.gone and a not in self.down]

    def behind(self, step: int) -> list[str]:
        """The live remote listeners that have not yet published ``step``."""
        return [a for a in self._live_listeners() if self.progress_of(a) < step]

    def window_to(self, window: int) -> int:
        """The last step this process may publish now: ``window`` past its slowest live listener."""
        steps = [self.progress_of(a) for a in self._live_listeners()]
        return min(steps) + window if steps else 1 << 62

    def host_of(self, a: str) -> str | None:
        return self.of[a].host

    def live_max_steps(self) -> list[int]:
        """The newest send step of every remote in-neighbour that is not down."""
        return [p.max_step for a, p in self.of.items() if a in self.topo.remote_links and a not in self.down]
