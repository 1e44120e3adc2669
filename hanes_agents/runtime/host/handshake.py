"""The hello phase: announce this process's agents until every neighbour hears all of them.

A process's first agent's hello lists the agents the process has heard; its other agents'
hellos name only their process, and go out every ``HELLO_FULL_EVERY``-th round while a
process that hears the first lacks them (at 256 agents a process, every agent's hello
every round swamped the processes).  An agent starts once every other agent has said it
hears it, so nobody publishes before its listeners are subscribed.
"""

from __future__ import annotations

import asyncio
import itertools

from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.peers import Peer, Peers
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.host.waiter import Waiter

HELLO_PERIOD_S = 0.05
HELLO_FULL_EVERY = 4  # rounds: a process's other agents' hellos go out every 4th round only


class Handshake:
    def __init__(self, topo: Topology, bus: HostBus, peers: Peers, waiter: Waiter):
        self.topo, self.bus, self.peers, self.waiter = topo, bus, peers, waiter
        self.announcer: asyncio.Future | None = None

    def close(self) -> None:
        if self.announcer is not None:
            self.announcer.cancel()

    async def run(self, timeout: float) -> None:
        topo, of = self.topo, self.peers.of
        mine, first = set(topo.ids), topo.ids[0]

        def lead(p: Peer) -> Peer:  # the agent that speaks for p's process: its first
            return of.get(p.host, p) if p.host is not None else p

        def leads() -> list[Peer]:  # one per process heard from (and the agents not heard yet)
            return list({id(q): q for q in map(lead, of.values())}.values())

        def ready() -> bool:  # every other agent hears all of ours (so it has subscribed)
            # checked after every hello that arrives: one subset test per process, not per
            # agent (at 4 x 256 agents, per agent was seconds a round)
            return all(p.hello for p in of.values()) and all(mine <= q.heard for q in leads())

        async def announce() -> None:
            # Until every agent, us included, has finished its handshake: then nobody
            # needs our hellos any more, and they would only wake every process.
            for rounds in itertools.count():
                heard = [a for a, p in of.items() if p.hello]
                me_ready = ready()
                self.bus.send(first, "hello", "hello", 0, {"heard": heard, "ready": me_ready, "host": topo.host_id})
                if rounds % HELLO_FULL_EVERY == 0:
                    # Our other agents' hellos, on demand: while a process that hears our
                    # first agent (so it is subscribed) lacks some of them, as its first
                    # agent's hello says.  Sent every round to everyone, they cost every
                    # process a decode each, 3 x 256 every 50 ms at 4 x 256 agents, and a
                    # process fell so far behind that its session was dropped (its agents "disappeared").
                    hearing = [q for q in leads() if first in q.heard]
                    for a in topo.ids[1:]:
                        if any(a not in q.heard for q in hearing):
                            self.bus.send(a, "hello", "hello", 0, {"ready": me_ready, "host": topo.host_id})
                if me_ready and all(lead(p).ready for p in of.values()):
                    return
                await asyncio.sleep(HELLO_PERIOD_S)

        self.announcer = asyncio.ensure_future(announce())
        try:
            await self.waiter.wait(ready, "hello from every agent", timeout)
        except TimeoutError as exc:  # say who is missing: a process that never came, or one slow to hear us
            silent = sorted(a for a, p in of.items() if not p.hello)
            deaf = sorted({str(p.host) for p in of.values() if p.hello and not mine <= lead(p).heard})
            why = (
                f"; no hello from {len(silent)} agents ({', '.join(silent[:8])}{', ...' if len(silent) > 8 else ''})"
                if silent
                else ""
            )
            why += f"; processes that have not heard all of ours: {', '.join(deaf)}" if deaf else ""
            raise TimeoutError(f"{exc}{why}") from None
