"""What a process sent on its step key against what each receiver took from it.

A receiver sees a second sender of a process's step messages when both messages of one step
reach it (a conflict, :mod:`hanes_agents.runtime.host.integrity`).  A forgery that wins the
race at a receiver that never sees the real message (the receiver ran ahead on forged steps
and finished first) would pass that check.  So every process also keeps the digest of each
step message it sent (:class:`SentDigests`), and every receiver, per block of :data:`BLOCK`
steps, which steps it took of each sender, how many messages, and the sum of their digests
(:class:`BlockSums`).  Both go into the results, and the launcher compares them
(:func:`mismatches`): a receiver took a message its sender never sent when the sum differs
from that of the sender's digests of the same steps, when it took two for one step, or one
for a step the sender never sent.  A message a receiver did not get (lost with a router,
sent before it subscribed) is simply not among its steps.

The digest is BLAKE2b (8 bytes): the same in every process (Python's ``hash`` of bytes is
salted per process), and no one can make a message with the digest of one not yet sent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from hashlib import blake2b

import numpy as np

BLOCK = 64  # steps per block: a block's steps are the bits of one 64-bit mask
_MASK = (1 << 64) - 1


def digest(data: bytes) -> int:
    """A step message's digest, as every process computes it (never 0: that is "not sent")."""
    return int.from_bytes(blake2b(data, digest_size=8).digest(), "little") or 1


@dataclass
class SentDigests:
    """The digest of each step message a process sent (0: none for that step)."""

    of: np.ndarray  # (steps,) uint64

    @classmethod
    def over(cls, steps: int) -> SentDigests:
        return cls(np.zeros(steps, dtype=np.uint64))

    def add(self, step: int, d: int) -> None:
        self.of[step] = d


@dataclass
class BlockSums:
    """Per block of steps: the sum (mod 2**64) of the digests of the messages taken, how many,
    and which steps (bit i: step ``block * BLOCK + i``)."""

    of: dict[int, list[int]] = field(default_factory=dict)  # block -> [sum, count, steps mask]

    def add(self, step: int, d: int) -> None:
        b, i = divmod(step, BLOCK)
        entry = self.of.get(b)
        if entry is None:
            self.of[b] = [d, 1, 1 << i]
        else:
            entry[0] = (entry[0] + d) & _MASK
            entry[1] += 1
            entry[2] |= 1 << i

    def to_array(self) -> np.ndarray:
        """(blocks, 4) uint64: block, sum, count, steps mask, by block (how a result carries them)."""
        rows = [(b, *v) for b, v in sorted(self.of.items())]
        return np.array(rows, dtype=np.uint64).reshape(-1, 4)


def mismatches(sent: np.ndarray, received: np.ndarray) -> list[tuple[int, int]]:
    """The blocks (their first and last step taken) in which the receiver took a message the
    sender did not send.  ``sent``: :attr:`SentDigests.of`; ``received``: :meth:`BlockSums.to_array`."""
    steps = len(sent)
    out = []
    for b, s, count, mask in received.tolist():
        taken = [b * BLOCK + i for i in range(BLOCK) if mask >> i & 1]
        if not taken or taken[-1] >= steps:
            out.append((b * BLOCK, b * BLOCK + BLOCK - 1))
            continue
        theirs = sent[taken]
        if count != len(taken) or not theirs.all() or int(theirs.sum(dtype=np.uint64)) != s:
            out.append((taken[0], taken[-1]))
    return out
