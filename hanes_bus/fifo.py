"""Subscriptions read by the consumer's own loop: samples wait in Zenoh FIFO channels.

A Python callback on Zenoh's receiving thread (:class:`hanes_bus.bridge.AsyncInbox`) needs
the GIL for every sample, so a busy consumer is interrupted once per sample (measured in
``bench/zenoh_put.py``).  Here a sample waits in a Zenoh FIFO channel, with no Python
involved, until the consumer takes it: :meth:`FifoInbox.take` empties every channel
without blocking, :meth:`FifoInbox.block` waits on one channel with the GIL released.

zenoh-python 1.10's ``recv()`` has no timeout, so a blocked consumer is woken by a sample
that only this session sees (a put with ``Locality.SESSION_LOCAL`` on the channel's key,
carrying a random token): by :meth:`FifoInbox.wake` (e.g. from a liveliness callback), or
by a watchdog thread at the block's deadline or when ``poke()`` says something else needs
the consumer (e.g. a control message in another inbox).

::

    inbox = FifoInbox(session, accept=codec.plausible)
    inbox.subscribe("4", "hanes/R/host/4/step")
    inbox.take(consume)                   # consume(name, key, payload) for every waiting sample
    inbox.block("4", timeout=0.5, consume=consume)
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable

import zenoh

Consume = Callable[[str, str, bytes], None]  # (channel name, key expression, payload)
WATCH_PERIOD_S = 0.02  # how often the watchdog looks at a blocked consumer


class FifoInbox:
    """Named FIFO-channel subscriptions of one session, taken by one consumer thread."""

    def __init__(
        self,
        session: zenoh.Session,
        capacity: int = 1_000_000,
        accept: Callable[[bytes], bool] | None = None,
        poke: Callable[[], bool] | None = None,
    ) -> None:
        self._session = session
        self._capacity = capacity  # a bound, not an allocation; a full channel holds Zenoh's thread back
        self._accept = accept  # a cheap test of each payload (e.g. codec.plausible)
        self._poke = poke  # polled by the watchdog while the consumer is blocked: True wakes it
        self._subs: dict[str, zenoh.Subscriber] = {}
        self._keys: dict[str, str] = {}
        self._wake_keys: dict[str, str] = {}
        self._stale: list[tuple[str, zenoh.Subscriber]] = []  # replaced by resubscribe, not yet emptied
        self._token = os.urandom(16)  # what a wake-up carries: nobody else can send it
        self._blocked: str | None = None  # the key the consumer is blocked on
        self._deadline = 0.0
        self._watchdog: threading.Thread | None = None
        self._closed = threading.Event()
        self.received = 0
        self.refused = 0  # payloads ``accept`` refused
        self.handler_errors = 0  # samples whose ``consume`` raised
        self.wakes = 0

    def subscribe(self, name: str, key: str, wake_key: str | None = None) -> None:
        """Subscribe ``key`` into its own channel, named ``name``.  A key expression with
        wildcards needs ``wake_key``: a plain key it matches, for the wake-ups."""
        if wake_key is None and "*" in key:
            raise ValueError(f"{key}: a wildcard subscription needs a wake_key that it matches")
        self._keys[name] = key
        self._wake_keys[name] = wake_key or key
        self._subs[name] = self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(self._capacity))

    def resubscribe(self) -> None:
        """Declare every subscription again (after a session lost its router for long); what
        waits in the old channels is taken first by the next :meth:`take`."""
        old = list(self._subs.items())
        for name, _ in old:
            self._subs[name] = self._session.declare_subscriber(
                self._keys[name], zenoh.handlers.FifoChannel(self._capacity)
            )
        self._stale += old

    def __contains__(self, name: str) -> bool:
        return name in self._subs

    def _one(self, name: str, sample: zenoh.Sample, consume: Consume) -> bool:
        """Hand one sample over; False if it was a wake-up."""
        payload = sample.payload.to_bytes()
        if payload == self._token:
            self.wakes += 1
            return False
        self.received += 1
        if self._accept is not None and not self._accept(payload):
            self.refused += 1
            return True
        try:
            consume(name, str(sample.key_expr), payload)
        except Exception:  # one message cannot end the loop that reads them
            self.handler_errors += 1
            if self.handler_errors <= 3:
                traceback.print_exc(file=sys.stderr)
        return True

    def take(self, consume: Consume) -> int:
        """Hand every waiting sample to ``consume``, channel by channel, in each channel's
        order; returns how many (wake-ups not counted).  Never blocks."""
        n = 0
        for name, sub in self._stale:  # after resubscribe: the old channels' backlog
            while (s := sub.try_recv()) is not None:
                n += self._one(name, s, consume)
            sub.undeclare()
        self._stale = []
        for name, sub in self._subs.items():
            while (s := sub.try_recv()) is not None:
                n += self._one(name, s, consume)
        return n

    def block(self, name: str, timeout: float, consume: Consume) -> bool:
        """Wait for channel ``name``'s next sample, with the GIL released, and hand it over;
        False if woken (:meth:`wake`, ``poke``, or ``timeout`` s passed) without one."""
        sub = self._subs[name]
        s = sub.try_recv()
        if s is None:
            self._ensure_watchdog()
            self._deadline = time.monotonic() + timeout
            self._blocked = self._wake_keys[name]
            try:
                s = sub.recv()
            finally:
                self._blocked = None
        return s is not None and self._one(name, s, consume)

    def wake(self) -> None:
        """Wake the consumer if it is blocked (any thread)."""
        key = self._blocked
        if key is not None:
            with contextlib.suppress(Exception):  # the session is closing: nobody is blocked for long
                self._session.put(key, self._token, allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def _ensure_watchdog(self) -> None:
        if self._watchdog is None:
            self._watchdog = threading.Thread(target=self._watch, name="fifo-inbox-watchdog", daemon=True)
            self._watchdog.start()

    def _watch(self) -> None:
        while not self._closed.wait(WATCH_PERIOD_S):
            if self._blocked is not None and (
                time.monotonic() >= self._deadline or (self._poke is not None and self._poke())
            ):
                self.wake()

    def close(self) -> None:
        """Stop the watchdog and undeclare every subscription."""
        self._closed.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=1.0)
        for sub in [*self._subs.values(), *(old for _, old in self._stale)]:
            sub.undeclare()
        self._subs.clear()
        self._stale = []
