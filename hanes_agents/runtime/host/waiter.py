"""Waiting in an agent process: take messages until a condition holds, a neighbour is lost, or time is up."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterable

from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.clock import StepClock
from hanes_agents.runtime.host.errors import Halted, PeerLost
from hanes_agents.runtime.host.orders import LauncherOrders
from hanes_agents.runtime.host.peers import Peers
from hanes_agents.runtime.host.receive import Receiver

FROZEN_S = 1.5  # a gap this long between two looks at the inbox (which wakes every 0.5 s): we were stopped
YIELD_S = 0.05  # a wait that blocks on step channels gives the event loop a turn at least this often


class Waiter:
    def __init__(
        self,
        steps: int,
        realtime: bool,
        stop_on_loss: bool,
        bus: HostBus,
        receiver: Receiver,
        peers: Peers,
        orders: LauncherOrders,
        clock: StepClock,
        between: Callable[[], None] = lambda: None,
    ):
        self.steps, self.realtime, self.stop_on_loss = steps, realtime, stop_on_loss
        self.bus, self.receiver, self.peers, self.orders, self.clock = bus, receiver, peers, orders, clock
        self.between = between  # run at every look (the held-value queries)

    async def wait(
        self,
        ready: Callable[[], bool],
        what: str,
        timeout: float,
        missing: Callable[[], int] | None = None,
        blocking: Callable[[], Iterable[str]] | None = None,
        channel: Callable[[], str | None] | None = None,
    ) -> None:
        """Process messages until ``ready()`` is true; PeerLost / TimeoutError otherwise.

        ``missing()``, if given, counts the messages still needed, so the inbox wakes this
        task once they are all there instead of once per message.  ``blocking()`` names
        the down agents whose messages are still needed (default: every down agent); a
        down agent whose messages have all arrived (a leader that finished) is no failure.
        ``channel()``, if given, names the step channel (a sender process) whose message is
        awaited: the wait blocks on that channel, with the GIL released, instead of on the
        inbox (a liveliness change, a control message or 0.5 s wake it up anyway).
        """
        clock, orders = self.clock, self.orders
        deadline = time.monotonic() + timeout
        last = time.monotonic()
        looks = 0
        yielded = last
        while True:
            self.receiver.drain()
            if ready():
                return
            if looks:  # a wait that lasts: meanwhile answer what else waits (most waits need one look)
                self.between()
            looks += 1
            now = time.monotonic()
            if now - last > FROZEN_S:  # we were stopped (SIGSTOP) or starved: that time was not spent waiting
                deadline += now - last
                # Real time: the plant went on meanwhile, so catch up by coasting.  Lockstep: a
                # scheduled pause announces itself (SelfFaults); a gap alone may be a starved
                # process on a loaded machine, and coasting then would change the run.
                if self.realtime:
                    clock.frozen = True
            last = now
            if orders.halt_at is not None and clock.k > orders.halt_at and clock.done_to < self.steps - 1:
                raise Halted(f"halted by the launcher at step {clock.k} while waiting for {what}")
            stuck = sorted(blocking() if blocking else self.peers.down)
            if stuck and self.stop_on_loss:
                raise PeerLost(f"{', '.join(stuck)} disappeared while waiting for {what}")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {what} within {timeout:g} s")
            name = channel() if channel is not None else None
            fifo = self.bus.fifo
            if name is not None and name in fifo:
                if not fifo.block(name, min(left, 0.5), self.receiver.absorb_step) or now - yielded > YIELD_S:
                    # woken without a sample (a liveliness change, a control message, the deadline),
                    # or a while without: let the event loop run what the block held back (SIGTERM)
                    yielded = now
                    await asyncio.sleep(0)
            else:
                await self.bus.inbox.wait(min(left, 0.5), max(1, missing()) if missing else 1)
