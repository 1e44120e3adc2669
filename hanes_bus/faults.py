"""Communication fault model: pure, seeded decisions per directed link.

A message is identified by its directed link ``src -> dst`` (node numbers) and the
step at which it was sent.  Whether it is lost, and by how many steps it is delayed,
is a pure function of ``(seed, src, dst, step)`` (see :mod:`hanes_bus.seeded`), so the
reference simulator and the distributed runtime drop exactly the same messages.

Semantics (lockstep): a message sent at step ``s`` on a link with delay ``d`` is
available to the receiver from step ``s + d`` on, unless it is dropped.  The receiver
keeps the newest message it has (update-and-hold).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from .seeded import uniform

STREAM_LOSS = 1
STREAM_DELAY = 2


@dataclass(frozen=True)
class LinkFault:
    """Faults on one directed link: a fixed delay in steps and Bernoulli loss."""

    delay: int = 0
    loss: float = 0.0

    def __post_init__(self) -> None:
        if int(self.delay) != self.delay or self.delay < 0:
            raise ValueError(f"delay must be a whole number of steps >= 0, got {self.delay!r}")
        if not 0.0 <= float(self.loss) <= 1.0:
            raise ValueError(f"loss must lie in [0, 1], got {self.loss!r}")


@dataclass(frozen=True)
class FaultModel:
    """Scenario-wide default link faults with per-link overrides ``{(src, dst): LinkFault}``."""

    default: LinkFault = field(default_factory=LinkFault)
    overrides: Mapping[tuple[int, int], LinkFault] = field(default_factory=dict)

    def link(self, src: int, dst: int) -> LinkFault:
        return self.overrides.get((src, dst), self.default)

    @property
    def is_perfect(self) -> bool:
        links = [self.default, *self.overrides.values()]
        return all(l.delay == 0 and l.loss == 0.0 for l in links)


def dropped(seed: int, src, dst, step, loss) -> np.ndarray | bool:
    """True where the message sent on ``src -> dst`` at ``step`` is lost (Bernoulli ``loss``).

    All arguments broadcast, so one call decides a whole vector of links or steps.
    """
    u = uniform(seed, STREAM_LOSS, src, dst, step)
    out = np.asarray(u) < np.asarray(loss)
    return bool(out) if out.ndim == 0 else out


def delay_steps(src, dst, step, link_delay) -> np.ndarray | int:
    """Delay in steps of the message sent on ``src -> dst`` at ``step``.

    Fixed per link for now; jitter (a later fault model) will draw from
    ``STREAM_DELAY`` with the same keys, so callers already pass them.
    """
    out = np.broadcast_to(np.asarray(link_delay, dtype=np.int64), np.broadcast(src, dst, step, link_delay).shape)
    return int(out) if out.ndim == 0 else out.copy()
