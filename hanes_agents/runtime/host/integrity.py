"""The integrity of each sender process's stream of step messages, as one receiver sees it.

An honest process sends exactly one step message per step (a broadcast or a heartbeat), on
its own key; nothing else on the bus may send on that key but a session holding the same
credentials.  So two *different* messages for one (process, step) mean a second sender: a
**conflict**.  It is counted, kept (the first few, with both messages' sequence numbers and
wall times) and reported in the process's result, and the launcher ends the run as not
complete (``reason: "integrity: …"``).  The same message twice is a duplicate, dropped.

A message far ahead of this receiver is refused as well (``ahead``) before it can move the
barrier's view of its sender: in lockstep a sender publishes step ``s`` only once every
listener (us among them) has published ``s - W`` (the lead window, ``--lead-window``), so
it is never more than ``W`` steps ahead of our step, plus a little for the steps in flight
(``SLACK``).  In real time every process steps with the wall clock from one start, so a
message is never more than ``SLACK`` steps ahead of the step our clock is at.

What is remembered: the digest (Python's hash of the message's bytes, which differ whenever
the content does) of each step of the last ``keep`` steps per sender.  A sender whose
liveliness token went away (it died, and a restarted life re-sends steps it had sent) starts
afresh: :meth:`StreamIntegrity.forget`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

from hanes_agents.runtime.step_message import HEADER, MAGIC

SLACK = 64  # steps a message may be ahead of the bound the barrier keeps (in flight, clock skew)
KEPT_CONFLICTS = 20  # conflicts described in full (the rest are counted)
CONFLICT = "conflict"  # check(): a second, different message for a step already taken
_SEQ_STEP_WALL = struct.Struct("<qqd")  # the header's seq, step and wall, after magic, G and 0
_AT = HEADER.size - _SEQ_STEP_WALL.size


@dataclass
class StreamIntegrity:
    """Per sender process: the messages of its last ``keep`` steps, and what did not add up."""

    keep: int
    ahead_by: int  # the most steps a message may be ahead of this receiver's step
    seen: dict[str, dict[int, tuple[int, int, float]]] = field(
        default_factory=dict
    )  # sender -> step -> (digest, seq, wall)
    counts: dict[str, int] = field(default_factory=lambda: {"conflicts": 0, "ahead": 0, "duplicates": 0})
    conflicts: list[dict[str, Any]] = field(default_factory=list)
    _pruned_at: int = 0
    _pending: tuple[dict[int, tuple[int, int, float]], int, tuple[int, int, float], int] | None = None

    def check(self, sender: str, data: bytes, k: int) -> str | None:
        """None: the first message of its step from ``sender``, go on (and :meth:`accepted` once
        the receiver took it); :data:`CONFLICT`: different from the one of its step taken
        before (a conflict if the message is valid: :meth:`conflict`; a malformed or invalid
        one is the decoder's to refuse); else why it is dropped (``"duplicate"``,
        ``"ahead: ..."``).  ``k``: our step.  A message that is not a step message at all is
        left to the decoder (None)."""
        self._pending = None
        if len(data) < HEADER.size or data[:4] != MAGIC:
            return None
        seq, step, wall = _SEQ_STEP_WALL.unpack_from(data, _AT)
        if step > k + self.ahead_by:
            self.counts["ahead"] += 1
            return f"ahead: step {step} while this process is at {k} (at most {self.ahead_by} ahead)"
        steps = self.seen.get(sender)
        if steps is None:
            steps = self.seen[sender] = {}
        digest = hash(data)
        before = steps.get(step)
        if before is None:
            self._pending = (steps, step, (digest, seq, wall), k)
            return None
        if before[0] == digest:
            self.counts["duplicates"] += 1
            return "duplicate"
        self._pending = (steps, step, (digest, seq, wall), k)
        return CONFLICT  # if it is valid: the receiver decodes it, then calls conflict()

    def conflict(self, sender: str) -> str:
        """The message :meth:`check` found different from its step's first one is valid: a
        conflict, counted and kept; returns why it is dropped."""
        assert self._pending is not None  # check() said CONFLICT
        steps, step, (_, seq, wall), k = self._pending
        self._pending = None
        before = steps[step]
        self.counts["conflicts"] += 1
        if len(self.conflicts) < KEPT_CONFLICTS:
            self.conflicts.append(
                {
                    "process": sender,
                    "step": step,
                    "at_step": k,
                    "first": {"seq": before[1], "wall": before[2]},
                    "second": {"seq": seq, "wall": wall},
                }
            )
        return f"conflict: a second, different step message of process {sender} for step {step}"

    def accepted(self) -> None:
        """The message :meth:`check` passed last was valid and taken: it is the one of its step
        (one that the decoder or the identity check refused is not remembered: it proves nothing
        against the real one)."""
        if self._pending is None or self._pending[1] in self._pending[0]:
            return
        steps, step, entry, k = self._pending
        steps[step] = entry
        self._pending = None
        if k - self._pruned_at > self.keep:
            self._prune(k)

    def forget(self, sender: str) -> None:
        """``sender`` died (its token went): a restarted life may send its steps again."""
        self.seen.pop(sender, None)

    def _prune(self, k: int) -> None:
        """Forget the steps older than ``keep`` behind ours (a message that old is the
        barrier's "old copy": dropped without a comparison)."""
        floor = k - self.keep
        for steps in self.seen.values():
            for s in [s for s in steps if s < floor]:
                del steps[s]
        self._pruned_at = k

    def report(self) -> dict[str, Any]:
        """For the process's result (``integrity``)."""
        return {**self.counts, "conflict_list": list(self.conflicts)}
