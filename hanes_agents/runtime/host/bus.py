"""An agent process's side of Zenoh: its session, publishers, inbox and step channels.

Control-plane messages (hello, Nash rounds, start, stop, halt) wait in an asyncio inbox;
step messages wait in Zenoh FIFO channels until the step loop takes them, so no Python
callback per message interrupts the step's own work (docs/runtime.md, "Receiving").
Everything opened here is closed by the ``ExitStack`` that :meth:`HostBus.open` is given.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
import zenoh.ext

from hanes_agents.runtime import step_message
from hanes_agents.runtime.host.errors import RouterUnreachable
from hanes_agents.runtime.host.options import Options
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.stream_digest import SentDigests, digest
from hanes_agents.scenario import Scenario
from hanes_bus import codec
from hanes_bus.auth import load_credentials
from hanes_bus.bridge import AsyncInbox
from hanes_bus.fifo import FifoInbox
from hanes_bus.keys import RunKeys
from hanes_bus.liveliness import declare_alive, watch_alive
from hanes_bus.session import client_config, open_session

EVENT_CACHE = 10_000  # jump events kept per agent for late recorders
PROCESS_TOPICS = ("event", "result")  # sent on the process's key, for all its agents
HELD_QUERIES = 64  # held-value queries waiting for the event loop


def _cached(session: zenoh.Session, key: str, samples: int) -> zenoh.ext.AdvancedPublisher:
    return zenoh.ext.declare_advanced_publisher(
        session,
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        cache=zenoh.ext.CacheConfig(max_samples=samples),
        publisher_detection=True,
    )


class HostBus:
    """Send on this process's keys; receive into the inbox and the step channels."""

    def __init__(self, sc: Scenario, topo: Topology, keys: RunKeys, opts: Options):
        self.sc, self.topo, self.keys, self.opts = sc, topo, keys, opts
        # a restarted process's messages come from a new publisher: "<id>~r<n>" in ledgers
        self.life = f"~r{opts.rejoin}" if opts.rejoin else ""
        self.seq: dict[tuple[str, str], int] = {}
        self.step_seq = 0
        self.step_encoder = step_message.Encoder(topo.idx_arr)
        # the step messages sent, for the launcher to hold what the receivers took against
        self.sent = SentDigests.over(sc.steps)
        self.resubscribed: dict[str, zenoh.Subscriber[None]] = {}

    def open(
        self,
        stack: contextlib.ExitStack,
        loop: asyncio.AbstractEventLoop,
        on_alive: Callable[[str, bool], None],
    ) -> None:
        """Open the session and declare everything; ``stack`` closes it all, in reverse."""
        sc, k, opts = self.sc, self.keys, self.opts
        self.inbox = AsyncInbox(loop, accept=codec.plausible)  # garbage is counted, never queued
        auth = load_credentials(opts.auth_file) if opts.auth_file is not None else None
        try:
            session = open_session(
                client_config(list(opts.connect), lease_ms=opts.lease_ms, file=opts.zenoh_config, auth=auth)
            )
        except zenoh.ZError as exc:  # Zenoh's text ends with where in its sources it was raised
            why = str(exc).split("  at /", 1)[0]
            raise RouterUnreachable(f"cannot reach the router at {', '.join(opts.connect)}: {why}") from None
        stack.callback(session.close)
        self.session = session
        # A channel bounds, not allocates; a full one would hold Zenoh's receiving thread back.
        self.fifo = FifoInbox(
            session,
            capacity=4 * sc.steps + 100_000,
            poke=lambda: self.inbox.qsize() > 0,  # a control message: only the loop can take it
        )
        stack.callback(self.fifo.close)
        stack.callback(lambda: [s.undeclare() for s in self.resubscribed.values()])
        subs: list[Any] = [
            session.declare_subscriber(k.hosts("nash"), self.inbox.handler),
            session.declare_subscriber(k.agents("hello"), self.inbox.handler),
            session.declare_subscriber(k.control("stop"), self.inbox.handler),
            session.declare_subscriber(k.control("start"), self.inbox.handler),
            session.declare_subscriber(k.control("halt"), self.inbox.handler),
            watch_alive(session, k, on_alive),
        ]
        stack.callback(lambda: [s.undeclare() for s in subs])
        # Lockstep cannot lose a message (a lost tick stalls the barrier), so publishers
        # block instead of dropping when Zenoh's queue is full.  No ``express``: it
        # costs ~24 us per put here and did not shorten the round trip (measured).
        block = zenoh.CongestionControl.BLOCK
        self.pubs: dict[str, dict[str, zenoh.Publisher]] = {
            a: {
                t: session.declare_publisher(k.agent(a, t), congestion_control=block)
                for t in ("hello", "nash", "status")
            }
            for a in self.topo.ids
        }
        # What a recorder must not lose is kept in Zenoh's advanced-publisher cache, sized
        # for the whole run, so a recorder that joins late or restarts gets it all again.
        # One per process, not per agent (the body names the agent): each advanced publisher
        # declares a token and a cache queryable, and at 256 agents a process those
        # declarations made the hello 1.5-2.5 s longer (bench/scale.py, N = 1024).
        host, q = self.topo.host_id, len(self.topo.ids)
        self.host_pubs = {
            "event": _cached(session, k.host(host, "event"), EVENT_CACHE * q),
            "result": _cached(session, k.host(host, "result"), q),
        }
        self.step_pub = session.declare_publisher(k.host(host), congestion_control=block)
        self.rows_pub = session.declare_publisher(k.host(host, "rows"), congestion_control=block)
        self.pace_pub = session.declare_publisher(k.host(host, "pace"), congestion_control=block)
        self.record_pub = _cached(session, k.host(host, "record"), sc.steps) if opts.telemetry else None
        # held-value queries wait here for the event loop (Rejoin.answer): no Python on Zenoh's thread
        self.held_queries = session.declare_queryable(k.host(host, "held"), zenoh.handlers.FifoChannel(HELD_QUERIES))
        subs.append(self.held_queries)
        if opts.rejoin:
            # every process's step messages: we have missed the hellos that name them
            self.fifo.subscribe("*", f"hanes/{k.run_id}/host/*/step", wake_key=k.host("_wake"))
        tokens = [declare_alive(session, k, a) for a in self.topo.ids]
        stack.callback(lambda: [t.undeclare() for t in tokens])

    def send(self, agent: str, topic: str, kind: str, step: int, body: dict[str, Any]) -> None:
        """One message of ``agent`` on ``topic``; an event or a result goes out on the process's
        key (its body names the agent), the others on the agent's own."""
        pub: zenoh.Publisher | zenoh.ext.AdvancedPublisher
        if topic in PROCESS_TOPICS:
            sender, pub = self.topo.host_id, self.host_pubs[topic]
        else:
            sender, pub = agent, self.pubs[agent][topic]
        # one sequence per publisher (sender and topic), so a receiver sees gaps as losses
        seq = self.seq[(sender, topic)] = self.seq.get((sender, topic), 0) + 1
        pub.put(codec.encode(kind, sender + self.life, seq, step, step * self.sc.dt, body))

    def send_step(self, step: int, bc: np.ndarray, x: np.ndarray, jc: np.ndarray) -> None:
        """This process's step message: one per step for all hosted agents (``bc``: who broadcast;
        ``jc``: their jump counts, so that receivers can tell a value from after a jump)."""
        self.step_seq += 1
        # only the states that were broadcast travel; the others' entries are heartbeats
        data = self.step_encoder.encode(self.step_seq, step, time.time(), bc, jc, x)
        self.step_pub.put(data)
        self.sent.add(step, digest(data))

    def send_pace(self, step: int) -> None:
        """Tell the processes that pace on ours (a lead window) that we are at ``step``."""
        self.pace_pub.put(step_message.pace(step))

    def log(self, step: int, text: str, level: str = "INFO") -> None:
        """A line of this process's log: to its stderr (``logs/host-<id>.log``) and, as an event
        of its first agent, into the recording."""
        host = self.topo.host_id
        print(f"{time.strftime('%H:%M:%S')} host {host} step {step}: {text}", file=sys.stderr, flush=True)
        a = self.topo.ids[0]
        self.send(a, "event", "log", step, {"step": step, "agent": a, "level": level, "text": text[:1000]})

    def resubscribe(self) -> None:
        """Declare the step and stop subscriptions again after this process was stopped.

        Measured: after a SIGSTOP longer than the lease, the session reconnects and its
        publishers and tokens work again, but the subscriptions to the other processes'
        step keys received nothing more; fresh declarations do.
        """
        self.fifo.resubscribe()
        if "_stop" not in self.resubscribed:
            self.resubscribed["_stop"] = self.session.declare_subscriber(self.keys.control("stop"), self.inbox.handler)

    @property
    def garbage(self) -> int:
        return self.inbox.refused + self.fifo.refused

    @property
    def handler_errors(self) -> int:
        return self.inbox.handler_errors + self.fifo.handler_errors
