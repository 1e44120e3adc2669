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
import struct
from typing import NamedTuple

import numpy as np

MAGIC = b"HST1"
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
    """G little-endian ints (``i``: int32, ``q``: int64): struct reads a few agents' fields
    several times faster than numpy calls do."""
    return struct.Struct(f"<{G}{code}")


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
    agents = _ints(G, "i").unpack_from(data, HEADER.size)
    if agents[0] < 0 or agents[-1] >= N or any(b <= a for a, b in itertools.pairwise(agents)):
        raise StepError("invalid", "agents: not ascending indices of the run's agents")
    jc = _ints(G, "q").unpack_from(data, o_jc)
    if min(jc) < 0:
        raise StepError("invalid", "jc: a negative jump count")
    x = np.frombuffer(data, _F64, B * n, o_x).reshape(B, n)
    if B and not np.isfinite(x).all():
        raise StepError("invalid", "x: not finite")
    return StepMessage(seq, step, wall, agents, flags, jc, x)
