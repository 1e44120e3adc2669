"""Receiver-side link layer: the shared seeded fault decisions, applied and counted.

Each receiving agent asks ``decide(src, dst, send_step)`` for every message it gets.
The answer comes from :func:`hanes_bus.faults.dropped` and
:func:`hanes_bus.faults.delay_steps` with the same keys the reference simulator uses,
so both drop and delay exactly the same messages.  A message sent at step ``s`` on a
link with delay ``d`` is available from step ``s + d`` on, unless it is dropped.

Not thread-safe: use it from the agent's event loop only.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from . import faults as _faults
from .faults import FaultModel

EventCallback = Callable[[str, int, int, int, int], None]  # (kind, src, dst, send_step, delay_steps)

# One scalar fault decision costs ~20 us of numpy overhead, a vector of BLOCK steps
# about the same, so decisions are drawn per link in blocks of BLOCK steps.
BLOCK = 256


@dataclass(frozen=True, slots=True)
class Delivery:
    """The fate of one message.  ``delay_steps``/``arrival_step`` are moot when ``dropped``."""

    dropped: bool
    delay_steps: int
    arrival_step: int


@dataclass(slots=True)
class LinkStats:
    received: int = 0  # messages decided (= delivered + dropped)
    delivered: int = 0
    dropped: int = 0
    delayed: int = 0  # delivered with delay_steps > 0
    delay_steps: int = 0  # total delay of the delivered messages, in steps


class LinkLayer:
    """Seeded drop/delay decisions per directed link ``src -> dst``, with counters."""

    def __init__(self, seed: int, faults: FaultModel, on_event: EventCallback | None = None) -> None:
        self.seed = seed
        self.faults = faults
        self.on_event = on_event
        self._stats: dict[tuple[int, int], LinkStats] = {}
        self._blocks: dict[tuple[int, int], tuple[int, list[bool], list[int]]] = {}  # newest block per link

    def decide(self, src: int, dst: int, send_step: int) -> Delivery:
        lost, d = self._decisions(src, dst, send_step)
        st = self._stats.get((src, dst))
        if st is None:
            st = self._stats[(src, dst)] = LinkStats()
        st.received += 1
        if lost:
            st.dropped += 1
            self._emit("drop", src, dst, send_step, d)
        else:
            st.delivered += 1
            if d:
                st.delayed += 1
                st.delay_steps += d
                self._emit("delay", src, dst, send_step, d)
        return Delivery(lost, d, send_step + d)

    def _decisions(self, src: int, dst: int, send_step: int) -> tuple[bool, int]:
        b, i = divmod(send_step, BLOCK)
        cached = self._blocks.get((src, dst))
        if cached is None or cached[0] != b:
            link = self.faults.link(src, dst)
            steps = np.arange(b * BLOCK, (b + 1) * BLOCK)
            # Exactly the simulator's functions, vectorised over the block's steps.
            lost = _faults.dropped(self.seed, src, dst, steps, link.loss)
            delay = _faults.delay_steps(src, dst, steps, link.delay)
            cached = self._blocks[(src, dst)] = (b, lost.tolist(), delay.tolist())
        return cached[1][i], cached[2][i]

    def delay_seconds(self, src: int, dst: int, send_step: int, dt: float) -> float:
        """Real-time mode: how long to hold the message (``delay_steps * dt`` for now)."""
        return self._decisions(src, dst, send_step)[1] * dt

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per link seen so far, keyed ``"src->dst"``."""
        return {f"{s}->{d}": asdict(st) for (s, d), st in sorted(self._stats.items())}

    def totals(self) -> dict[str, int]:
        """The counters summed over all links."""
        out = asdict(LinkStats())
        for st in self._stats.values():
            for k, v in asdict(st).items():
                out[k] += v
        return out

    def _emit(self, kind: str, src: int, dst: int, send_step: int, d: int) -> None:
        if self.on_event is not None:
            self.on_event(kind, src, dst, send_step, d)
