"""The integrity of each sender process's stream of step messages, as one receiver sees it.

An honest process sends exactly one step message per step (a broadcast or a heartbeat), on
its own key; nothing else on the bus may send on that key but a session holding the same
credentials.  So two *different* messages for one (process, step) mean a second sender: a
**conflict**.  It is counted, kept (the first few, with both messages' sequence numbers and
wall times) and reported in the process's result, and the launcher ends the run as not
complete (``reason: "integrity: …"``).  The same message twice is a duplicate, dropped.
One sender's messages arrive in the order it sent them, so a message for a step before the
newest one taken, and not seen before, is a conflict too: a second sender's far-ahead step
was taken first (``order``).

A message far ahead of this receiver is refused as well (``ahead``) before it can move the
barrier's view of its sender: in lockstep a sender publishes step ``s`` only once every
listener (us among them) has published ``s - W`` (the lead window, ``--lead-window``), so
it is never more than ``W`` steps ahead of our step, plus a little for the steps in flight
(``SLACK``).  In real time every process steps with the wall clock from one start, so a
message is never more than ``SLACK`` steps ahead of the common clock's step (the receiver
passes that one when it lags the clock: a late receiver's own step is behind it).  So a message
beyond that was not sent by the real process as it ran: a second sender's, or the real
process's pushed ahead by a second sender's pace (``pace``: a process that only listens to
its sender says how far it got).  Either way the run is marked, as for a conflict; the
message itself changes nothing.

What is remembered: the digest (:func:`~hanes_agents.runtime.stream_digest.digest`) of each
step of the last ``keep`` steps per sender, and per block of steps the sum of the digests
taken (:class:`~hanes_agents.runtime.stream_digest.BlockSums`), which the launcher compares
with what the sender says it sent.  A sender whose liveliness token went away (it died, and
a restarted life re-sends steps it had sent) starts afresh: :meth:`StreamIntegrity.forget`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

from hanes_agents.runtime.step_message import HEADER, MAGIC
from hanes_agents.runtime.stream_digest import BlockSums, digest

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
    steps: int = 1 << 62  # the run's: a step outside it is the decoder's to refuse (invalid, not ahead)
    seen: dict[str, dict[int, tuple[int, int, float]]] = field(
        default_factory=dict
    )  # sender -> step -> (digest, seq, wall)
    counts: dict[str, int] = field(default_factory=lambda: {"conflicts": 0, "ahead": 0, "duplicates": 0})
    conflicts: list[dict[str, Any]] = field(default_factory=list)
    aheads: list[dict[str, Any]] = field(default_factory=list)  # the first messages refused as ahead
    ends: dict[str, int] = field(default_factory=dict)  # sender -> the step of its scheduled crash
    newest: dict[str, int] = field(default_factory=dict)  # sender -> the newest step taken
    taken: dict[str, BlockSums] = field(default_factory=dict)  # sender -> what was taken, per block
    _pruned_at: int = 0
    _pending: tuple[str, dict[int, tuple[int, int, float]], int, tuple[int, int, float], int] | None = None

    def check(self, sender: str, data: bytes, k: int) -> str | None:
        """None: the first message of its step from ``sender``, go on (and :meth:`accepted` once
        the receiver took it); :data:`CONFLICT`: different from the one of its step taken
        before, or for a step before the newest one taken (a conflict if the message is
        valid: :meth:`conflict`; a malformed or invalid one is the decoder's to refuse); else
        why it is dropped (``"duplicate"``, ``"ahead: ..."``).  ``k``: our step.  A message
        that is not a step message at all is left to the decoder (None)."""
        self._pending = None
        if len(data) < HEADER.size or data[:4] != MAGIC:
            return None
        seq, step, wall = _SEQ_STEP_WALL.unpack_from(data, _AT)
        if step > self.steps or step < 0:  # outside the run (0 .. steps, as the decoder has it)
            return None
        if step > k + self.ahead_by:
            return self.ahead(sender, "step", step, k)
        if step >= self.ends.get(sender, 1 << 62):
            return self.after_end(sender, step, k)
        steps = self.seen.get(sender)
        if steps is None:
            steps = self.seen[sender] = {}
        d = digest(data)
        before = steps.get(step)
        if before is not None and before[0] == d:
            self.counts["duplicates"] += 1
            return "duplicate"
        self._pending = (sender, steps, step, (d, seq, wall), k)
        if before is None and step >= self.newest.get(sender, -1):
            return None
        return CONFLICT  # if it is valid: the receiver decodes it, then calls conflict()

    def ahead(self, sender: str, what: str, step: int, k: int) -> str:
        """A ``what`` message (``step``, ``pace``) of ``sender`` for a step further ahead of our
        step k than it can be: counted and kept; returns why it is dropped."""
        self.counts["ahead"] += 1
        if len(self.aheads) < KEPT_CONFLICTS:
            self.aheads.append({"process": sender, "what": what, "step": step, "at_step": k, "reach": self.ahead_by})
        return f"ahead: {what} {step} while this process is at {k} (at most {self.ahead_by} ahead)"

    def after_end(self, sender: str, step: int, k: int) -> str:
        """A step message of ``sender`` for a step at or after its scheduled crash (it crashes
        before it sends that step's): a second sender's, a conflict; returns why it is dropped."""
        end = self.ends[sender]
        self._count_conflict({"kind": "crashed", "process": sender, "step": step, "at_step": k, "crash": end})
        return f"conflict: a step message of process {sender} for step {step}, after its scheduled crash at step {end}"

    def held_conflict(self, sender: str, answers: int, k: int) -> None:
        """Process ``sender`` gave ``answers`` different answers to one held-value query (a
        restarted process's): a conflict; none of them is used."""
        self._count_conflict({"kind": "held", "process": sender, "step": k, "answers": answers})

    def _count_conflict(self, entry: dict[str, Any]) -> None:
        """One more conflict, described by ``entry`` while fewer than KEPT_CONFLICTS are kept."""
        self.counts["conflicts"] += 1
        if len(self.conflicts) < KEPT_CONFLICTS:
            self.conflicts.append(entry)

    def conflict(self, sender: str) -> str:
        """The message :meth:`check` found different from its step's first one (or out of
        order) is valid: a conflict, counted and kept; returns why it is dropped."""
        assert self._pending is not None  # check() said CONFLICT
        _, steps, step, (_, seq, wall), k = self._pending
        self._pending = None
        before = steps.get(step)
        newest = self.newest.get(sender, -1)
        if before is None:  # after a later step's: ours or the later one is a second sender's
            before = steps.get(newest, (0, -1, float("nan")))
        last = self.conflicts[-1] if self.conflicts else None
        if step not in steps and last is not None and last.get("after_step") == newest and last["process"] == sender:
            self.counts["conflicts"] += 1
            last["through"] = step  # the real messages before a forged far-ahead one: one entry for them all
        else:
            entry = {
                "process": sender,
                "step": step,
                "at_step": k,
                "first": {"seq": before[1], "wall": before[2]},
                "second": {"seq": seq, "wall": wall},
            }
            self._count_conflict(entry if step in steps else {**entry, "after_step": newest, "through": step})
        if step not in steps:
            return f"conflict: a step message of process {sender} for step {step} after one for step {newest}"
        return f"conflict: a second, different step message of process {sender} for step {step}"

    def accepted(self) -> None:
        """The message :meth:`check` passed last was valid and taken: it is the one of its step
        (one that the decoder or the identity check refused is not remembered: it proves nothing
        against the real one)."""
        if self._pending is None or self._pending[2] in self._pending[1]:
            return
        sender, steps, step, entry, k = self._pending
        steps[step] = entry
        self._pending = None
        self.newest[sender] = max(step, self.newest.get(sender, -1))
        sums = self.taken.get(sender)
        if sums is None:
            sums = self.taken[sender] = BlockSums()
        sums.add(step, entry[0])
        if k - self._pruned_at > self.keep:
            self._prune(k)

    def forget(self, sender: str) -> None:
        """``sender`` died (its token went): a restarted life may send its steps again."""
        self.seen.pop(sender, None)
        self.newest.pop(sender, None)

    def _prune(self, k: int) -> None:
        """Forget the steps older than ``keep`` behind ours (a message that old is the
        barrier's "old copy": dropped without a comparison)."""
        floor = k - self.keep
        for steps in self.seen.values():
            for s in [s for s in steps if s < floor]:
                del steps[s]
        self._pruned_at = k

    def report(self) -> dict[str, Any]:
        """For the process's result (``integrity``): the counts, the conflicts kept, and what was
        taken of each sender per block (``received``)."""
        received = {sender: sums.to_array() for sender, sums in self.taken.items()}
        return {
            **self.counts,
            "conflict_list": list(self.conflicts),
            "ahead_list": list(self.aheads),
            "received": received,
        }
