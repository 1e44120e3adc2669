"""The recorder's own view of its router: away from when its session has none, until it has one again.

The launcher tells the recorder of each outage once the router is back (``control/outage``);
an outage that does not end before the recording does (the router lost for good) only the
recorder can put in the file, as ``router lost`` with ``returned: false``.
"""

from __future__ import annotations

import time
from typing import Any

import zenoh

LOOK_EVERY_S = 0.1


class RouterSight:
    def __init__(self, session: zenoh.Session):
        self.session = session
        self.down: tuple[float, float, int] | None = None  # (monotonic, wall, step) it went
        self.returned = 0  # outages seen to end (the launcher tells of those)
        self.next_look = 0.0

    def look(self, step: int) -> None:
        """At most every ``LOOK_EVERY_S``: is the router there?  (``step``: the run's, as recorded.)"""
        now = time.monotonic()
        if now < self.next_look:
            return
        self.next_look = now + LOOK_EVERY_S
        if self.session.info.routers_zid():
            if self.down is not None:  # back: the launcher tells of the outage (control/outage)
                self.returned += 1
                self.down = None
        elif self.down is None:
            self.down = (now, time.time(), max(step, 0))

    def seen(self, step: int) -> int:
        """Outages seen so far, looking now: ended ones and the one under way (the launcher tells
        of each once its router is back, which this session may not have noticed yet)."""
        self.next_look = 0.0
        self.look(step)
        return self.returned + (self.down is not None)

    def at_end(self, step: int) -> dict[str, Any] | None:
        """The recording ends: the outage still under way, as a ``/faults`` event body (None: none)."""
        self.next_look = 0.0
        self.look(step)
        if self.down is None:
            return None
        t0, wall, s0 = self.down
        return {
            "what": "router lost",
            "seen_by": "recorder",
            "step": s0,
            "to_step": max(step, s0),
            "down_s": time.monotonic() - t0,
            "wall": wall,
            "returned": False,
        }
