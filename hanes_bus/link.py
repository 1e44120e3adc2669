"""Receiver-side link layer: the shared seeded fault decisions, applied and counted.

Each receiving agent asks ``decide(src, dst, send_step)`` for every message it gets.
The answer comes from :class:`hanes_bus.faults.LinkFates` with the same keys the
reference simulator uses, so both lose, delay and duplicate exactly the same messages.

Not thread-safe: use it from the agent's event loop only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import numpy as np

from . import faults as _faults
from .faults import FaultModel

EventCallback = Callable[[str, int, int, int, int], None]  # (kind, src, dst, send_step, delay_steps)

# One scalar fault decision costs ~20 us of numpy overhead, a vector of BLOCK steps
# about the same, so decisions are drawn per link in blocks of BLOCK steps.
BLOCK = 256
_NO_DELAY = (0.0,)


@dataclass(frozen=True, slots=True)
class Delivery:
    """The fate of one message: the copies that arrive (none when ``dropped``).

    ``delays`` are real steps (a real-time receiver holds a copy ``delay * period``
    seconds); ``arrivals`` the lockstep steps at which the copies become available.
    """

    dropped: bool
    delays: tuple[float, ...]
    arrivals: tuple[int, ...]


@dataclass(slots=True)
class LinkStats:
    received: int = 0  # messages decided (= delivered + dropped + in_flight)
    delivered: int = 0
    dropped: int = 0
    in_flight: int = 0  # due after the run's last step
    delayed: int = 0  # delivered with a lockstep delay > 0
    delay_steps: int = 0  # total lockstep delay of the delivered messages, in steps
    duplicated: int = 0  # delivered twice


class LinkLayer:
    """Seeded fates per directed link ``src -> dst`` (:mod:`hanes_bus.faults`), with counters.

    Heartbeats (``count=False``) get the same fates as states -- a link that is down is down
    for both -- but only states are counted.
    """

    def __init__(
        self, seed: int, faults: FaultModel, on_event: EventCallback | None = None, horizon: int | None = None
    ) -> None:
        """``horizon``: steps in the run; a copy due at or after it is counted in flight, not delivered."""
        self.seed = seed
        self.horizon = horizon
        self.faults = faults
        self.on_event = on_event
        self._stats: dict[tuple[int, int], LinkStats] = {}
        # trivial links counted many at once (count_many): (src, dst, received, in flight), folded into _stats when read
        self._many: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.dropped = 0  # states dropped on every link so far (the progress line's figure)
        self._links: dict[tuple[int, int], _faults.LinkFates] = {}
        self._blocks: dict[tuple[int, int], tuple[int, _faults.Fates]] = {}  # newest block per link
        self._trivial: dict[tuple[int, int], bool] = {}

    def fates_of(self, src: int, dst: int) -> _faults.LinkFates:
        lf = self._links.get((src, dst))
        if lf is None:
            lf = self._links[(src, dst)] = _faults.LinkFates(self.seed, self.faults, src, dst)
        return lf

    def min_delay(self, src: int, dst: int) -> int:
        """The fewest whole steps any copy on this link takes (what a lockstep receiver waits for)."""
        return self.faults.link(src, dst).min_delay_steps()

    def is_trivial(self, src: int, dst: int) -> bool:
        """:meth:`FaultModel.is_trivial`, cached per link: every copy arrives at once, no draw needed."""
        trivial = self._trivial.get((src, dst))
        if trivial is None:
            trivial = self._trivial[(src, dst)] = self.faults.is_trivial(src, dst)
        return trivial

    def count_trivial(self, src: int, dst: int, send_step: int) -> None:
        """Count a state on a trivial link (:meth:`is_trivial`) without building its :class:`Delivery`."""
        st = self._stats.get((src, dst))
        if st is None:
            st = self._stats[(src, dst)] = LinkStats()
        st.received += 1
        if self.horizon is not None and send_step >= self.horizon:
            st.in_flight += 1
        else:
            st.delivered += 1

    def many(self, src: np.ndarray, dst: np.ndarray) -> int:
        """Register trivial links (:meth:`is_trivial`) to be counted together (:meth:`count_many`)."""
        n = len(src)
        self._many.append((np.asarray(src), np.asarray(dst), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)))
        return len(self._many) - 1

    def count_many(self, handle: int, states: np.ndarray, send_step: int) -> None:
        """:meth:`count_trivial` of a state sent at ``send_step`` on each of the registered links
        where ``states`` (bool, one per link) is true, in one array operation."""
        _, _, received, in_flight = self._many[handle]
        received += states
        if self.horizon is not None and send_step >= self.horizon:
            in_flight += states

    def _fold(self) -> None:
        """The counts of :meth:`count_many` into the per-link counters."""
        for src, dst, received, in_flight in self._many:
            for q in np.flatnonzero(received):
                key = (int(src[q]), int(dst[q]))
                st = self._stats.get(key)
                if st is None:
                    st = self._stats[key] = LinkStats()
                st.received += int(received[q])
                st.in_flight += int(in_flight[q])
                st.delivered += int(received[q] - in_flight[q])
            received[:] = 0
            in_flight[:] = 0

    def decide(self, src: int, dst: int, send_step: int, count: bool = True) -> Delivery:
        if self.is_trivial(src, dst):
            out = Delivery(False, _NO_DELAY, (send_step,))
            if count:
                self.count_trivial(src, dst, send_step)
            return out
        f, q = self._block(src, dst, send_step)
        if f.lost[q]:
            out = Delivery(True, (), ())
        else:
            arrivals = tuple(f.lockstep(q))
            delays = (float(f.delay[q]),) if len(arrivals) == 1 else (float(f.delay[q]), float(f.copy_delay[q]))
            out = Delivery(False, delays, arrivals)
        if count:
            self._count(src, dst, send_step, out)
        return out

    def _count(self, src: int, dst: int, send_step: int, out: Delivery) -> None:
        st = self._stats.get((src, dst))
        if st is None:
            st = self._stats[(src, dst)] = LinkStats()
        st.received += 1
        if out.dropped:
            st.dropped += 1
            self.dropped += 1
            self._emit("drop", src, dst, send_step, 0)
            return
        if self.horizon is not None and out.arrivals[0] >= self.horizon:
            st.in_flight += 1
            return
        st.delivered += 1
        d = out.arrivals[0] - send_step
        if len(out.arrivals) > 1:
            st.duplicated += 1
        if d:
            st.delayed += 1
            st.delay_steps += d
            self._emit("delay", src, dst, send_step, d)

    def _block(self, src: int, dst: int, send_step: int) -> tuple[_faults.Fates, int]:
        b, i = divmod(send_step, BLOCK)
        cached = self._blocks.get((src, dst))
        if cached is None or cached[0] != b:
            # Exactly the simulator's function, vectorised over the block's steps.
            cached = self._blocks[(src, dst)] = (
                b,
                self.fates_of(src, dst).fates(np.arange(b * BLOCK, (b + 1) * BLOCK)),
            )
        return cached[1], i

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per link seen so far, keyed ``"src->dst"``."""
        self._fold()
        return {f"{s}->{d}": asdict(st) for (s, d), st in sorted(self._stats.items())}

    def totals(self) -> dict[str, int]:
        """The counters summed over all links."""
        # by attribute: asdict deep-copies, 85 ms a call for the 3 000 links of 256 agents
        self._fold()
        names = [f.name for f in fields(LinkStats)]
        stats = self._stats.values()
        return {k: sum(getattr(st, k) for st in stats) for k in names}

    def _emit(self, kind: str, src: int, dst: int, send_step: int, d: int) -> None:
        if self.on_event is not None:
            self.on_event(kind, src, dst, send_step, d)
