"""The step message: one per process and step, a fixed binary layout.

It is the message a lockstep barrier waits for, thousands of times a second, so it is not
msgpack (:mod:`hanes_bus.codec`) but a struct header and numpy blocks, read with
``np.frombuffer`` and checked with one ``np.isfinite``::

    header  magic "HST1" | G: uint16 | 0: uint16 | seq: int64 | step: int64 | wall: float64
    agents  int32[G]      the sender process's agents (indices into the scenario), ascending
    bc      uint8[G]      1: the agent broadcast its state at this step; 0: a heartbeat
    pad     to 8 bytes
    jc      int64[G]      each agent's jump count (a receiver can tell a value from after a jump)
    x       float64[B, n] the states of the B agents that broadcast, in agent order

Little-endian throughout.  The sender is the process whose key it arrives on
(``host/<id>/step``); which agents that process may speak for is the receiver's check
(:meth:`hanes_agents.runtime.messages.RunSchema.owns`).  :func:`decode` refuses, with a
reason, anything that is not exactly this layout or whose values are outside the run.
"""

from __future__ import annotations

import functools
import itertools
import math
import struct
from typing import NamedTuple

import numpy as np

MAGIC = b"HST1"
FEW = 32  # numbers: up to this many states' entries are checked in plain floats
HEADER = struct.Struct("<4sHHqqd")
_I32, _U8, _I64, _F64 = np.dtype("<i4"), np.dtype("u1"), np.dtype("<i8"), np.dtype("<f8")  # for encode


class StepError(ValueError):
    """A step message that must be dropped; ``reason`` is ``"malformed"`` or ``"invalid"``."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


class StepMessage(NamedTuple):
    seq: int
    step: int
    wall: float
    agents: tuple[int, ...]  # (G,) ascending
    bc: bytes  # (G,) 1: broadcast, 0: heartbeat
    jc: tuple[int, ...]  # (G,)
    x: np.ndarray  # float64 (B, n), B = bc.count(1)


@functools.cache
def _ints(G: int, code: str) -> struct.Struct:
    """G little-endian numbers (``i``: int32, ``q``: int64, ``d``: float64): struct reads a
    few agents' fields several times faster than numpy calls do."""
    return struct.Struct(f"<{G}{code}")


@functools.cache
def _offsets(G: int) -> tuple[int, int, int]:
    """Where bc, jc and x start, for G agents."""
    o_bc = HEADER.size + 4 * G
    o_jc = -(-(o_bc + G) // 8) * 8
    return o_bc, o_jc, o_jc + 8 * G


def encode(
    seq: int, step: int, wall: float, agents: np.ndarray, bc: np.ndarray, jc: np.ndarray, x: np.ndarray
) -> bytes:
    """The message for ``agents`` (ascending indices); ``x``: the rows of those that broadcast."""
    G = len(agents)
    o_bc, o_jc, _ = _offsets(G)
    pad = bytes(o_jc - o_bc - G)
    return b"".join(
        (
            HEADER.pack(MAGIC, G, 0, seq, step, wall),
            np.asarray(agents, dtype=_I32).tobytes(),
            np.asarray(bc, dtype=_U8).tobytes(),
            pad,
            np.asarray(jc, dtype=_I64).tobytes(),
            np.asarray(x, dtype=_F64).tobytes(),
        )
    )


PACE = struct.Struct("<4sq")  # magic "HPC1" | step: int64 (``host/<id>/pace``)
PACE_MAGIC = b"HPC1"


def pace(step: int) -> bytes:
    """A pace message: the process has published its step messages up to ``step``."""
    return PACE.pack(PACE_MAGIC, step)


def pace_of(data: bytes, steps: int) -> int:
    """The step of a pace message; :class:`StepError` if it is not one."""
    if len(data) != PACE.size or data[:4] != PACE_MAGIC:
        raise StepError("malformed", "not a pace message")
    step = PACE.unpack(data)[1]
    if not 0 <= step < steps:
        raise StepError("invalid", f"step {step} outside the run (0..{steps - 1})")
    return step


class Encoder:
    """:func:`encode` for one process's agents, with what does not change between its
    messages (the agents' block, the padding) made once: a step's message is built thousands
    of times a second."""

    def __init__(self, agents: np.ndarray):
        G = len(agents)
        o_bc, o_jc, _ = _offsets(G)
        self.G = G
        self.agents = np.asarray(agents, dtype=_I32).tobytes()
        self.pad = bytes(o_jc - o_bc - G)
        self.all_sent = b"\x01" * G

    def encode(self, seq: int, step: int, wall: float, bc: np.ndarray, jc: np.ndarray, x: np.ndarray) -> bytes:
        """The message: ``bc`` (G,) bool, ``jc`` (G,) int, ``x`` (G, n) every agent's state (only
        the broadcast rows travel)."""
        flags = bc.tobytes() if bc.dtype == np.bool_ else bc.astype(_U8).tobytes()  # a bool is one byte, 0 or 1
        states = x if flags == self.all_sent else x[bc]
        return b"".join(
            (
                HEADER.pack(MAGIC, self.G, 0, seq, step, wall),
                self.agents,
                flags,
                self.pad,
                jc.tobytes() if jc.dtype == _I64 else np.asarray(jc, dtype=_I64).tobytes(),
                states.tobytes() if states.dtype == _F64 else np.asarray(states, dtype=_F64).tobytes(),
            )
        )


_checked: dict[tuple[bytes, int], tuple[int, ...]] = {}  # agents blocks already found valid, by run size N


def decode(data: bytes, N: int, n: int, steps: int) -> StepMessage:
    """Read a step message of a run with ``N`` agents of order ``n`` and ``steps`` steps;
    :class:`StepError` if it must be dropped."""
    if len(data) < HEADER.size or data[:4] != MAGIC:
        raise StepError("malformed", "not a step message")
    _, G, _, seq, step, wall = HEADER.unpack_from(data)
    o_bc, o_jc, o_x = _offsets(G)
    if not 1 <= G <= N or len(data) < o_x:
        raise StepError("malformed", f"{len(data)} bytes for {G} agents")
    flags = data[o_bc : o_bc + G]
    B = flags.count(1)  # bytes methods: far cheaper than numpy calls at a few agents
    if B + flags.count(0) != G:
        raise StepError("invalid", "bc: not 0 or 1")
    if len(data) != o_x + 8 * B * n:
        raise StepError("malformed", f"{len(data)} bytes for {G} agents, {B} states of order {n}")
    if not 0 <= step <= steps:
        raise StepError("invalid", f"step {step} outside the run (0..{steps})")
    if seq <= 0:
        raise StepError("invalid", f"sequence number {seq}")
    block = data[HEADER.size : o_bc]
    agents = _checked.get((block, N))  # a sender names the same agents in every message
    if agents is None:
        agents = _ints(G, "i").unpack_from(data, HEADER.size)
        if agents[0] < 0 or agents[-1] >= N or any(b <= a for a, b in itertools.pairwise(agents)):
            raise StepError("invalid", "agents: not ascending indices of the run's agents")
        if len(_checked) < 4096:  # bounded: garbage cannot grow it without end
            _checked[(block, N)] = agents
    jc = _ints(G, "q").unpack_from(data, o_jc)
    if min(jc) < 0:
        raise StepError("invalid", "jc: a negative jump count")
    x, _, finite = _states(data, B, n, o_x)
    if not finite:
        raise StepError("invalid", "x: not finite")
    return StepMessage(seq, step, wall, agents, flags, jc, x)


def _states(data: bytes, B: int, n: int, o_x: int) -> tuple[np.ndarray, tuple[float, ...] | None, bool]:
    """The B states of order n at ``o_x``: (a view of them (B, n), the same as floats when there
    are at most ``FEW`` numbers, else None, whether every one is finite)."""
    x = np.frombuffer(data, _F64, B * n, o_x).reshape(B, n)
    if B * n > FEW:
        return x, None, bool(np.isfinite(x).all())
    # a few states: struct and math are several times cheaper than numpy here; a finite sum
    # means every value is, an infinite one may be an overflow: look at each
    vals = _ints(B * n, "d").unpack_from(data, o_x)
    return x, vals, math.isfinite(sum(vals)) or all(map(math.isfinite, vals))


# what KnownSender.read gives of a message: (step, bc, jc, x, floats, wall)
Read = tuple[int, bytes, tuple[int, ...] | np.ndarray, np.ndarray, tuple[float, ...] | None, float]


class KnownSender:
    """Reads the step messages of a sender whose agents are known (they passed :func:`decode`
    once): the agents block is compared as bytes, the fields are read with structs made once,
    and no :class:`StepMessage` is built.  It accepts exactly what :func:`decode` accepts with
    these agents; anything else is ``None``, and :func:`decode` then says why."""

    def __init__(self, agents: tuple[int, ...], n: int, steps: int):
        G = len(agents)
        self.agents, self.G, self.n, self.steps = agents, G, n, steps
        self.o_bc, self.o_jc, self.o_x = _offsets(G)
        self.block = _ints(G, "i").pack(*agents)
        self.all_sent = b"\x01" * G
        self.full = self.o_x + 8 * G * n  # the size of a message in which every agent broadcast
        self.jc = _ints(G, "q")
        self.many = G > FEW  # jump counts as an int64 view: cheaper than a tuple of G ints there

    def read(self, data: bytes) -> Read | None:
        """(step, bc, jc, x, floats, wall) of a valid message of these agents (``jc``: a tuple,
        or for more than ``FEW`` agents an int64 view of ``data``; ``x``: the B broadcast
        states, (B, n), a view of ``data``; ``floats``: the same as Python floats when there
        are at most ``FEW`` numbers, else None; ``wall``: when it was sent); None for anything
        else."""
        o_bc, o_x, G, n = self.o_bc, self.o_x, self.G, self.n
        if data[:4] != MAGIC or data[HEADER.size : o_bc] != self.block:
            return None
        _, g, _, seq, step, wall = HEADER.unpack_from(data)
        if g != G or seq <= 0 or not 0 <= step <= self.steps:
            return None
        flags = data[o_bc : o_bc + G]
        if flags == self.all_sent:
            if len(data) != self.full:
                return None
            B = G
        else:
            B = flags.count(1)
            if B + flags.count(0) != G or len(data) != o_x + 8 * B * n:
                return None
        jc: tuple[int, ...] | np.ndarray
        if self.many:
            jc = np.frombuffer(data, _I64, G, self.o_jc)
            if jc.min() < 0:
                return None
        else:
            jc = self.jc.unpack_from(data, self.o_jc)
            if min(jc) < 0:
                return None
        x, vals, finite = _states(data, B, n, o_x)
        return (step, flags, jc, x, vals, wall) if finite else None
