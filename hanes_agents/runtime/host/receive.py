"""What arrives at an agent process: each sample decoded, checked and handed to its owner.

Control messages go to the launcher's orders, hellos and Nash rounds to the peers, step
messages (after the identity check of the process that sends them) to the peers' buffers.
Liveliness changes come on Zenoh's thread and are handed over to the event loop.
"""

from __future__ import annotations

import asyncio
import time

from hanes_agents.runtime import step_message
from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.clock import StepClock
from hanes_agents.runtime.host.integrity import CONFLICT, StreamIntegrity
from hanes_agents.runtime.host.lanes import Lanes
from hanes_agents.runtime.host.orders import LauncherOrders
from hanes_agents.runtime.host.peers import Peers
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.messages import RunSchema
from hanes_agents.scenario import Scenario
from hanes_bus import codec
from hanes_bus.bridge import hand_over
from hanes_bus.keys import LAUNCHER_ID, RECORDER_ID, RunKeys


class Receiver:
    """Decodes and routes every sample; counts what it refuses."""

    def __init__(
        self,
        sc: Scenario,
        topo: Topology,
        keys: RunKeys,
        bus: HostBus,
        peers: Peers,
        lanes: Lanes,
        orders: LauncherOrders,
        clock: StepClock,
        integrity: StreamIntegrity,
        first_claim: bool,
        period: float = 0.0,
    ):
        self.sc, self.topo, self.keys, self.bus = sc, topo, keys, bus
        self.peers, self.lanes, self.orders, self.clock = peers, lanes, orders, clock
        self.integrity = integrity
        self.first_claim = first_claim  # a restarted process missed the hellos (RunSchema.owns)
        self.period = period  # real time: wall seconds per step (0: lockstep)
        self.decoder = codec.Decoder()
        self.schema = RunSchema(sc)
        self.foreign = 0  # samples outside the key schema
        # the step at which each agent that crashes for good crashes: its process sends no step from then on
        self.crash_at = {f.agent: round(f.t / sc.dt) for f in sc.faults.agent_faults if f.kind == "crash"}
        self.loop: asyncio.AbstractEventLoop | None = None  # the event loop liveliness changes go to

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop

    def drain(self) -> None:
        """Everything that waits: the control plane's inbox, then the step messages' channels."""
        bus = self.bus
        bus.inbox.drain(self.absorb)
        bus.fifo.take(self.absorb_step)

    def absorb(self, item: tuple[str, bytes]) -> None:
        """File one control-plane sample (a handler error is counted by the inbox)."""
        key, data = item
        try:
            kind, agent_id, topic = self.keys.parse(key)
        except ValueError:
            self.foreign += 1
            return
        msg = self.decoder.try_decode(data, self.schema.checker(kind, agent_id, topic))
        if msg is None:
            return
        if kind == "control":
            if self.orders.absorb(topic, msg):
                self.bus.inbox.wake()  # a barrier waiting for a stopped process gives up now
            return
        if kind == "host":
            nash = topic == "nash" and agent_id is not None and agent_id != self.topo.host_id
            if nash and (why := self.peers.absorb_nash(str(agent_id), msg.body)) is not None:
                self.decoder.refuse(msg, why)
            return
        if agent_id not in self.peers.of or topic != "hello":
            return
        host = msg.body.get("host")
        peer = self.peers.of[agent_id]
        first = not peer.hello
        if (why := self.peers.absorb_hello(agent_id, msg.body)) is not None:
            self.decoder.refuse(msg, why)
            return
        fifo = self.bus.fifo
        paces = agent_id in self.topo.remote_out and not self.peers.realtime
        if first and (agent_id in self.topo.remote_in or paces) and host is not None and host not in fifo:
            # subscribe before we say we heard it (the handshake reads peer.hello after this):
            # only then may it start stepping; a process that only listens to ours: its pace
            # (the lead window), not its step messages
            if agent_id in self.topo.remote_in:
                fifo.subscribe(host, self.keys.host(host))
            elif f"{host}/pace" not in fifo:
                fifo.subscribe(f"{host}/pace", self.keys.host(host, "pace"))

    def absorb_step(self, channel: str, key: str, data: bytes) -> None:
        """One sample from a step channel (``channel``: the sender process; ``*``: any, from its key)."""
        if channel.endswith("/pace"):
            paced = channel[: -len("/pace")]
            try:
                step = step_message.pace_of(data, self.sc.steps)
            except step_message.StepError as err:
                self.decoder.refuse_from(paced, "pace", str(err), err.reason)
                return
            k = self._reach()
            if step > k + self.integrity.ahead_by:  # it hears us: it cannot be that far ahead
                self.decoder.refuse_from(paced, "pace", self.integrity.ahead(paced, "pace", step, k))
                return
            self.peers.paced(paced, step)
            return
        host: str | None = channel
        if host == "*":
            try:
                _, host, _ = self.keys.parse(key)
            except ValueError:
                host = None
        if host is None:
            self.foreign += 1
            return
        # before anything reads it: a step far ahead of ours, a copy, or a second one for a step
        why = self.integrity.check(host, data, self._reach())
        if why is not None and why != CONFLICT:
            if why != "duplicate":
                self.decoder.refuse_from(host, "step", why)
            return
        lane = None if why == CONFLICT else self.lanes.of.get(host)
        if lane is not None:
            if self.peers.claims.get(host) == lane.agents and lane.absorb(data, self.clock.k):
                self.decoder.ok += 1
                self.integrity.accepted()
                return
            lane.flush()  # the general way from here: what the lane keeps goes first
        sc = self.sc
        try:
            msg = step_message.decode(data, sc.N, sc.n, sc.steps)
        except step_message.StepError as err:
            self.decoder.refuse_from(host, "step", str(err), err.reason)
            return
        names, peers = self.topo.names, self.peers
        if peers.claims.get(host) != msg.agents:  # not the agents this process was last found to own
            refusal = peers.claim(host, msg.agents, names, self.first_claim)
            if refusal is not None:
                self.decoder.refuse_from(host, "step", refusal)
                return
        ends = [self.crash_at[int(j)] for j in msg.agents if int(j) in self.crash_at]
        if ends and host not in self.integrity.ends:  # from now on checked before anything reads it
            self.integrity.ends[host] = min(ends)
            if msg.step >= min(ends):
                self.decoder.refuse_from(host, "step", self.integrity.after_end(host, msg.step, self.clock.k))
                return
        if why == CONFLICT:  # valid, and not the message its step had: a second sender
            self.decoder.refuse_from(host, "step", self.integrity.conflict(host))
            return
        self.decoder.ok += 1
        self.integrity.accepted()
        self.peers.absorb_step(msg, names, self.clock.k)
        if lane is None:
            self.lanes.open(host, msg.agents)  # its next messages, if its links to us are perfect

    def _reach(self) -> int:
        """The step senders are measured against: ours; in real time the wall clock's when we
        lag it (a late process is behind the common clock, its senders are not)."""
        k = self.clock.k
        t0 = self.orders.start_at
        if self.period and t0 is not None:
            return max(k, int((time.time() - t0) / self.period))
        return k

    def on_alive(self, agent_id: str, alive: bool) -> None:  # Zenoh thread
        if self.loop is not None:
            hand_over(self.loop, self.alive_changed, agent_id, alive)
        self.bus.fifo.wake()  # a barrier blocked on a channel: let the loop see it now

    def alive_changed(self, agent_id: str, alive: bool) -> None:
        if agent_id in (RECORDER_ID, LAUNCHER_ID):
            self.orders.presence(agent_id, alive)
        elif agent_id in self.topo.remote_ids:
            self.peers.set_down(agent_id, not alive, self.clock.k)
            if not alive:
                host = self.peers.of[agent_id].host
                if host is not None:
                    self.integrity.forget(host)  # it died: a restarted life may send its steps again
                self.bus.inbox.wake()  # a barrier waiting for it must not sleep on until its next timeout
