"""Hand Zenoh samples to an asyncio loop.

zenoh-python 1.10 has no asyncio API: subscriber callbacks run on Zenoh's own threads.
The callback copies the sample out and appends it to a deque (appends are atomic under
the GIL, and one subscription's samples keep Zenoh's order).  The loop is woken with
``loop.call_soon_threadsafe`` only when its task is actually waiting: a wake-up costs a
write to the loop's self-pipe and a trip through ``select``, which at thousands of
messages per second would be most of the work while the task is busy anyway.
"""

from __future__ import annotations

import asyncio
import collections
import sys
import time
import traceback
from collections.abc import Callable
from typing import Any

import zenoh

Item = tuple[str, bytes]  # (key expression, payload)


def hand_over(loop: asyncio.AbstractEventLoop, fn: Callable[..., Any], *args: Any) -> bool:
    """Run ``fn(*args)`` on ``loop`` from a Zenoh thread; False once the loop is closed.

    Zenoh may still deliver (a token vanishing as the sessions close) after ``asyncio.run``
    closed the loop: that late callback has nobody to tell, and is not an error.
    """
    try:
        loop.call_soon_threadsafe(fn, *args)
        return True
    except RuntimeError:  # "Event loop is closed"
        return False


def _release(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


class AsyncInbox:
    """A subscriber callback feeding an asyncio consumer with ``(key, payload)``.

    ::

        inbox = AsyncInbox(asyncio.get_running_loop())
        sub = session.declare_subscriber(keys.agents("step"), inbox.callback)
        key, payload = await inbox.get()

    With ``maxsize > 0`` a full inbox drops its *oldest* item (newest wins, as at a
    control receiver) and counts it in ``overflow``.  With ``accept``, a sample it refuses
    is counted in ``refused`` and never queued.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop | None = None,
        maxsize: int = 0,
        accept: Callable[[bytes], bool] | None = None,
    ) -> None:
        self._loop = loop if loop is not None else asyncio.get_running_loop()
        self._accept = accept  # a cheap test run in the callback (e.g. codec.plausible)
        self._items: collections.deque[Item] = collections.deque()
        self._maxsize = maxsize
        self._waiter: asyncio.Future | None = None
        self._want = 1  # items the waiting task needs before a wake-up is worth it
        self.received = 0  # samples seen by the callback
        self.errors = 0  # samples lost in the callback (e.g. loop closed)
        self.overflow = 0  # oldest items dropped because the inbox was full
        self.refused = 0  # samples ``accept`` refused (never queued)
        self.handler_errors = 0  # items whose handler raised (counted by drain)

    @property
    def handler(self) -> zenoh.handlers.Callback:
        """The callback as a Zenoh handler that runs on Zenoh's receiving thread.

        A plain Python callback gets a Python thread of its own per subscriber (zenoh's
        ``indirect`` mode); with dozens of subscribers per process those threads fight for
        the GIL on every message.  ``callback`` never blocks, so running it directly on
        Zenoh's thread is safe (``indirect=False``, marked unstable in zenoh 1.10).
        """
        return zenoh.handlers.Callback(self.callback, indirect=False)

    def callback(self, sample: Any) -> None:
        """Zenoh subscriber callback: never blocks, never raises into Zenoh."""
        try:
            if self._loop.is_closed():
                self.errors += 1
                return
            # Copy now: the sample belongs to Zenoh and must not outlive the callback.
            payload = sample.payload.to_bytes()
            self.received += 1
            if self._accept is not None and not self._accept(payload):
                self.refused += 1
                return
            self._items.append((str(sample.key_expr), payload))
            if self._maxsize and len(self._items) > self._maxsize:
                self._items.popleft()
                self.overflow += 1
            if self._waiter is not None and len(self._items) >= self._want:
                waiter, self._waiter = self._waiter, None
                if waiter is not None:
                    self._loop.call_soon_threadsafe(_release, waiter)
        except Exception:  # e.g. RuntimeError: Event loop is closed
            self.errors += 1

    def wake(self) -> None:
        """Wake a waiting consumer now, with or without items (call from the loop's thread),
        e.g. when something other than a message changed what it waits for."""
        waiter, self._waiter = self._waiter, None
        if waiter is not None:
            _release(waiter)

    async def wait(self, timeout: float | None = None, min_items: int = 1) -> bool:
        """Until at least ``min_items`` items are waiting (True), or ``timeout`` passes or
        :meth:`wake` is called (True if enough items are waiting then).

        A consumer that knows it needs, say, five more messages asks for five and is
        woken once instead of five times.
        """
        if len(self._items) >= min_items:
            return True
        fut = self._loop.create_future()
        self._want = min_items
        self._waiter = fut
        if len(self._items) >= min_items:  # arrived between the check and publishing the waiter
            self._waiter = None
            return True
        # a timer on the future, not asyncio.wait_for: on Python 3.11 wait_for drops a
        # cancellation (SIGTERM -> task.cancel) that comes while the future completes
        timer = None if timeout is None else self._loop.call_later(timeout, _release, fut)
        try:
            await fut  # released by the items, by wake() or by the timer
        finally:
            if timer is not None:
                timer.cancel()
            if self._waiter is fut:
                self._waiter = None
        return len(self._items) >= min_items

    async def get(self) -> Item:
        while not self._items:
            await self.wait()
        return self._items.popleft()

    def get_nowait(self) -> Item:
        """Raises ``asyncio.QueueEmpty`` when nothing is waiting."""
        try:
            return self._items.popleft()
        except IndexError:
            raise asyncio.QueueEmpty from None

    def drain(self, consume: Callable[[Item], None], budget_s: float | None = None) -> int:
        """Hand every waiting item to ``consume``, in order (with ``budget_s``: until that much
        time has gone, so that a backlog does not starve the caller's other work); returns how many.

        An exception from ``consume`` is counted in ``handler_errors`` (the first few
        tracebacks go to stderr) and the next item follows: whatever arrives on the bus,
        one message cannot end the loop that reads them.
        """
        n = 0
        until = None if budget_s is None else time.monotonic() + budget_s
        while self._items and (until is None or n % 64 or time.monotonic() < until):
            item = self._items.popleft()
            try:
                consume(item)
            except Exception:
                self.handler_errors += 1
                if self.handler_errors <= 3:
                    traceback.print_exc(file=sys.stderr)
            n += 1
        return n

    def qsize(self) -> int:
        return len(self._items)
