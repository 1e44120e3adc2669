"""Communication fault model: pure, seeded decisions per directed link and send step.

A message is identified by its directed link ``src -> dst`` (node numbers) and the step
``s`` at which it was sent.  Its fate -- lost or not, its delay, whether a duplicate
follows and when -- is a pure function of ``(seed, src, dst, s)`` and the link's
parameters (see :mod:`hanes_bus.seeded`), so the reference simulator and every agent
process decide exactly the same fates, in whatever order they ask.

Per link (:class:`LinkFault`), applied in this order:

* **outage**: a scheduled window ``[start, end)`` of send steps in which the link is
  down (by link, or a partition into groups of agents) -- everything sent is lost;
* **loss**: Bernoulli ``loss``, or Gilbert-Elliott bursts (:class:`GilbertElliott`,
  netem's ``p, r, 1-h, 1-k``);
* **delay**: ``delay`` steps plus jitter (``uniform`` on ``[delay - jitter, delay +
  jitter]`` or ``normal`` with standard deviation ``jitter``), clipped at 0;
* **reorder**: with probability ``reorder`` the message is held ``reorder_gap`` more
  steps, so later messages overtake it;
* **duplicate**: with probability ``duplicate`` a second copy arrives, with its own
  jitter draw.

Delays are real numbers of steps.  Lockstep runs round them to whole steps
(:func:`lockstep_steps`); real-time runs hold a message ``delay * dt * time_scale``
wall seconds.  Semantics (lockstep): a copy sent at step ``s`` with rounded delay ``d``
is available to the receiver from step ``s + d`` on; the receiver keeps the newest by
send step (update-and-hold), so late copies and duplicates are stale and ignored.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import overload

import numpy as np

from .seeded import uniform

STREAM_LOSS = 1
STREAM_DELAY = 2  # jitter, first uniform
STREAM_DELAY_2 = 3  # jitter, second uniform (normal draws)
STREAM_BURST = 4  # Gilbert-Elliott sojourn lengths
STREAM_REORDER = 5
STREAM_DUPLICATE = 6
STREAM_DUP_DELAY = 7
STREAM_DUP_DELAY_2 = 8

JITTER_KINDS = ("uniform", "normal")
AGENT_FAULT_KINDS = ("crash", "pause", "restart")


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst-loss chain (netem ``gemodel p r 1-h 1-k``), stepped once per send step.

    ``p``: P(good -> bad), ``r``: P(bad -> good), ``loss_bad`` = 1-h: loss probability
    in the bad state, ``loss_good`` = 1-k: loss probability in the good state.
    """

    p: float
    r: float
    loss_bad: float = 1.0
    loss_good: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p", "r", "loss_bad", "loss_good"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {v!r}")
        if self.r == 0.0 and self.p > 0.0:
            raise ValueError("r must be > 0 (with r = 0 the chain never leaves the bad state)")

    @property
    def bad_fraction(self) -> float:
        """Stationary probability of the bad state, p / (p + r)."""
        return 0.0 if self.p == 0.0 else self.p / (self.p + self.r)

    @property
    def loss_rate(self) -> float:
        """Stationary loss rate: pi_G (1-k) + pi_B (1-h)."""
        b = self.bad_fraction
        return (1.0 - b) * self.loss_good + b * self.loss_bad

    @property
    def mean_burst(self) -> float:
        """Mean length of a run of consecutive losses, for the Gilbert case (1-k = 0, 1-h = 1): 1/r."""
        return math.inf if self.r == 0.0 else 1.0 / self.r


@dataclass(frozen=True)
class LinkFault:
    """Faults on one directed link (delays in steps, probabilities in [0, 1])."""

    delay: float = 0.0
    jitter: float = 0.0
    jitter_dist: str = "uniform"
    loss: float = 0.0
    burst: GilbertElliott | None = None
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_gap: float = 2.0

    def __post_init__(self) -> None:
        for name in ("delay", "jitter", "reorder_gap"):
            v = float(getattr(self, name))
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number of steps >= 0, got {v!r}")
        for name in ("loss", "duplicate", "reorder"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {v!r}")
        if self.jitter_dist not in JITTER_KINDS:
            raise ValueError(f"jitter_dist must be one of {', '.join(JITTER_KINDS)}, got {self.jitter_dist!r}")
        if self.burst is not None and self.loss > 0.0:
            raise ValueError("set either loss (Bernoulli) or burst (Gilbert-Elliott), not both")

    @property
    def is_perfect(self) -> bool:
        return (
            self.delay == 0
            and self.jitter == 0
            and self.loss == 0
            and self.burst is None
            and self.duplicate == 0
            and self.reorder == 0
        )

    @property
    def lossy(self) -> bool:
        """Whether messages on this link can be lost outside outages."""
        return self.loss > 0.0 or (self.burst is not None and self.burst.loss_rate > 0.0)

    def min_delay_steps(self) -> int:
        """A lower bound of the rounded delay of any copy: what a lockstep receiver may wait for."""
        if self.jitter == 0.0:
            return lockstep_steps(self.delay)
        if self.jitter_dist == "normal":
            return 0
        return lockstep_steps(self.delay - self.jitter)


@dataclass(frozen=True)
class Outage:
    """Links down for the messages sent in steps ``[start, end)``."""

    start: int
    end: int
    links: frozenset[tuple[int, int]]
    name: str = ""

    def covers(self, src: int, dst: int, steps: np.ndarray) -> np.ndarray:
        if (src, dst) not in self.links:
            return np.zeros(np.shape(steps), dtype=bool)
        s = np.asarray(steps)
        return (s >= self.start) & (s < self.end)


@dataclass(frozen=True)
class AgentFault:
    """A process fault on a schedule: ``crash`` (SIGKILL), ``pause`` (SIGSTOP, SIGCONT after
    ``duration`` s) or ``restart`` (SIGKILL, started again after ``duration`` s), at sim time ``t``."""

    agent: int
    kind: str
    t: float
    duration: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in AGENT_FAULT_KINDS:
            raise ValueError(f"kind must be one of {', '.join(AGENT_FAULT_KINDS)}, got {self.kind!r}")


@dataclass(frozen=True)
class FaultModel:
    """Scenario-wide default link faults, per-link overrides, outages and agent faults."""

    default: LinkFault = field(default_factory=LinkFault)
    overrides: Mapping[tuple[int, int], LinkFault] = field(default_factory=dict)
    outages: Sequence[Outage] = ()
    agent_faults: Sequence[AgentFault] = ()

    def link(self, src: int, dst: int) -> LinkFault:
        return self.overrides.get((src, dst), self.default)

    def down(self, src: int, dst: int, steps: np.ndarray) -> np.ndarray:
        """(S,) True where ``src -> dst`` is in a scheduled outage at these send steps."""
        out = np.zeros(np.shape(steps), dtype=bool)
        for o in self.outages:
            out |= o.covers(src, dst, steps)
        return out

    def has_outage(self, src: int, dst: int) -> bool:
        return any((src, dst) in o.links for o in self.outages)

    def is_trivial(self, src: int, dst: int) -> bool:
        """A perfect link without outages: every message on it arrives at once, exactly once,
        whatever the seed (its fates need no draw)."""
        return self.link(src, dst).is_perfect and not self.has_outage(src, dst)

    @property
    def is_perfect(self) -> bool:
        links = [self.default, *self.overrides.values()]
        return all(l.is_perfect for l in links) and not self.outages and not self.agent_faults


# -- pure decisions ------------------------------------------------------------------------


def dropped(seed: int, src, dst, step, loss) -> np.ndarray | bool:
    """True where the message sent on ``src -> dst`` at ``step`` is lost (Bernoulli ``loss``).

    All arguments broadcast, so one call decides a whole vector of links or steps.
    """
    u = uniform(seed, STREAM_LOSS, src, dst, step)
    out = np.asarray(u) < np.asarray(loss)
    return bool(out) if out.ndim == 0 else out


@overload
def lockstep_steps(delay: float) -> int: ...
@overload
def lockstep_steps(delay: np.ndarray) -> np.ndarray | int: ...
def lockstep_steps(delay: float | np.ndarray) -> np.ndarray | int:
    """A real delay in steps rounded to whole steps (>= 0), as lockstep delivers it."""
    out = np.rint(np.maximum(np.asarray(delay, dtype=float), 0.0)).astype(np.int64)
    return int(out) if out.ndim == 0 else out


def _jittered(seed: int, s1: int, s2: int, f: LinkFault, src: int, dst: int, steps: np.ndarray) -> np.ndarray:
    if f.jitter == 0.0:
        return np.full(steps.shape, float(f.delay))
    u = np.asarray(uniform(seed, s1, src, dst, steps))
    if f.jitter_dist == "uniform":
        d = f.delay + f.jitter * (2.0 * u - 1.0)
    else:  # Box-Muller; 1 - u lies in (0, 1]
        v = np.asarray(uniform(seed, s2, src, dst, steps))
        d = f.delay + f.jitter * np.sqrt(-2.0 * np.log1p(-u)) * np.cos(2.0 * np.pi * v)
    return np.maximum(d, 0.0)


class BurstChain:
    """The Gilbert-Elliott state of one link over send steps, from seeded sojourn lengths.

    Sojourn n (n = 0, 1, ...) has a geometric length drawn from ``uniform(seed, BURST,
    src, dst, n)``; the first state is drawn from the stationary distribution.  The
    boundaries are extended on demand, so any step can be asked for in any order.
    """

    def __init__(self, seed: int, src: int, dst: int, ge: GilbertElliott):
        self.seed, self.src, self.dst, self.ge = seed, src, dst, ge
        self.first_bad = bool(uniform(seed, STREAM_BURST, src, dst, -1) < ge.bad_fraction)
        self.ends = np.zeros(0, dtype=np.int64)  # exclusive end step of each sojourn
        self.n = 0

    def _extend(self, upto: int) -> None:
        while self.ends.size == 0 or self.ends[-1] <= upto:
            n = np.arange(self.n, self.n + 256)
            bad = (n % 2 == 0) == self.first_bad
            q = np.where(bad, self.ge.r, self.ge.p)  # probability of leaving the state per step
            u = np.asarray(uniform(self.seed, STREAM_BURST, self.src, self.dst, n))
            with np.errstate(divide="ignore"):
                length = np.where(q >= 1.0, 1.0, np.ceil(np.log1p(-u) / np.log1p(-np.minimum(q, 1.0 - 1e-16))))
            length = np.where(q <= 0.0, 2**40, np.maximum(length, 1.0)).astype(np.int64)
            start = self.ends[-1] if self.ends.size else 0
            self.ends = np.concatenate([self.ends, start + np.cumsum(length)])
            self.n += n.size

    def bad(self, steps: np.ndarray) -> np.ndarray:
        steps = np.asarray(steps, dtype=np.int64)
        if steps.size == 0:
            return np.zeros(0, dtype=bool)
        self._extend(int(steps.max()))
        sojourn = np.searchsorted(self.ends, steps, side="right")
        return (sojourn % 2 == 0) == self.first_bad


@dataclass(frozen=True)
class Fates:
    """What happens to the messages sent at ``steps`` on one link (arrays of the same length)."""

    steps: np.ndarray
    down: np.ndarray  # in a scheduled outage
    lost: np.ndarray  # lost for any reason (outage included)
    delay: np.ndarray  # steps (real); moot where lost
    copy_delay: np.ndarray  # steps (real) of the duplicate; NaN where there is none

    def lockstep(self, q: int) -> list[int]:
        """Arrival steps of the copies of message ``q`` in lockstep (empty when lost)."""
        if self.lost[q]:
            return []
        s = int(self.steps[q])
        # Python's round() is round-half-even like np.rint: the same steps as lockstep_steps,
        # without numpy's per-call overhead on scalars
        d = float(self.delay[q])
        out = [s + (round(d) if d > 0 else 0)]
        c = float(self.copy_delay[q])
        if not math.isnan(c):
            out.append(s + (round(c) if c > 0 else 0))
        return out


class LinkFates:
    """Fates of one directed link for any send steps; pure in ``(seed, model, src, dst)``."""

    def __init__(self, seed: int, model: FaultModel, src: int, dst: int):
        self.seed, self.model, self.src, self.dst = seed, model, src, dst
        self.fault = f = model.link(src, dst)
        self.chain = BurstChain(seed, src, dst, f.burst) if f.burst is not None else None

    def loss_probability(self, steps: np.ndarray, down: np.ndarray | None = None) -> np.ndarray:
        """(S,) the probability that a message sent at each step is lost (1 in an outage;
        ``down``: the outage mask, if the caller has it already)."""
        steps = np.asarray(steps, dtype=np.int64)
        f = self.fault
        if self.chain is not None:
            ge = self.chain.ge  # f.burst, which made the chain
            p = np.where(self.chain.bad(steps), ge.loss_bad, ge.loss_good)
        else:
            p = np.full(steps.shape, float(f.loss))
        return np.where(self.model.down(self.src, self.dst, steps) if down is None else down, 1.0, p)

    def fates(self, steps: np.ndarray) -> Fates:
        steps = np.asarray(steps, dtype=np.int64)
        f, src, dst, seed = self.fault, self.src, self.dst, self.seed
        down = self.model.down(src, dst, steps)
        # the Bernoulli decision of `dropped`, with a per-step probability (1 when down)
        lost = np.asarray(dropped(seed, src, dst, steps, self.loss_probability(steps, down)), dtype=bool)
        delay = _jittered(seed, STREAM_DELAY, STREAM_DELAY_2, f, src, dst, steps)
        if f.reorder > 0.0:
            delay = delay + np.where(
                np.asarray(uniform(seed, STREAM_REORDER, src, dst, steps)) < f.reorder, f.reorder_gap, 0.0
            )
        copy = np.full(steps.shape, np.nan)
        if f.duplicate > 0.0:
            dup = np.asarray(uniform(seed, STREAM_DUPLICATE, src, dst, steps)) < f.duplicate
            copy = np.where(dup, _jittered(seed, STREAM_DUP_DELAY, STREAM_DUP_DELAY_2, f, src, dst, steps), np.nan)
        return Fates(steps, down, lost, delay, copy)


def link_state(fates: LinkFates, steps: np.ndarray) -> np.ndarray:
    """(S,) configured state of the link at these steps: 0 up, 1 lossy, 2 down.

    Down in an outage; lossy where a message may be lost (Bernoulli loss > 0, or the
    Gilbert-Elliott chain in a state with loss > 0); up otherwise.
    """
    p = fates.loss_probability(steps)
    return np.where(p >= 1.0, 2, np.where(p > 0.0, 1, 0)).astype(np.int8)


LINK_STATES = ("up", "lossy", "down")
