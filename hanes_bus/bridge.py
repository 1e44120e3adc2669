"""Hand Zenoh samples to an asyncio loop.

zenoh-python 1.10 has no asyncio API: subscriber callbacks run on Zenoh's own threads.
An asyncio queue is not thread-safe, so the callback copies the sample out and asks
the loop to enqueue it with ``loop.call_soon_threadsafe``, which also wakes a loop
blocked in ``select``.  Items scheduled from one thread run in order, so samples of
one subscription arrive in the order Zenoh delivered them.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

Item = tuple[str, bytes]  # (key expression, payload)


class AsyncInbox:
    """A subscriber callback feeding an asyncio queue of ``(key, payload)``.

    ::

        inbox = AsyncInbox(asyncio.get_running_loop())
        sub = session.declare_subscriber(keys.agents("step"), inbox.callback)
        key, payload = await inbox.get()

    With ``maxsize > 0`` a full queue drops its *oldest* item (newest wins, as at a
    control receiver) and counts it in ``overflow``.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None, maxsize: int = 0) -> None:
        self._loop = loop if loop is not None else asyncio.get_running_loop()
        self._queue: asyncio.Queue[Item] = asyncio.Queue(maxsize)
        self._lock = threading.Lock()  # Zenoh may call back from several threads
        self.received = 0  # samples seen by the callback
        self.errors = 0  # samples lost in the callback (e.g. loop closed)
        self.overflow = 0  # oldest items dropped because the queue was full

    def callback(self, sample: Any) -> None:
        """Zenoh subscriber callback: never blocks, never raises into Zenoh."""
        try:
            # Copy now: the sample belongs to Zenoh and must not outlive the callback.
            item = (str(sample.key_expr), sample.payload.to_bytes())
            with self._lock:
                self.received += 1
            self._loop.call_soon_threadsafe(self._put, item)
        except Exception:  # e.g. RuntimeError: Event loop is closed
            with self._lock:
                self.errors += 1

    def _put(self, item: Item) -> None:
        # Runs on the loop thread, so it cannot race with get().
        if self._queue.full():
            self._queue.get_nowait()
            self.overflow += 1
        self._queue.put_nowait(item)

    async def get(self) -> Item:
        return await self._queue.get()

    def get_nowait(self) -> Item:
        """Raises ``asyncio.QueueEmpty`` when nothing is waiting."""
        return self._queue.get_nowait()

    def qsize(self) -> int:
        return self._queue.qsize()
