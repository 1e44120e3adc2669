"""StreamIntegrity on its own: what a receiver makes of the step messages of one sender process."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from hanes_agents.runtime import step_message
from hanes_agents.runtime.host.integrity import CONFLICT, StreamIntegrity
from hanes_agents.runtime.stream_digest import BlockSums, SentDigests, digest, mismatches


def _msg(step: int, x: float, seq: int | None = None) -> bytes:
    return step_message.encode(
        step + 1 if seq is None else seq, step, 1.0, np.array([3]), np.ones(1, bool), np.zeros(1, int), np.array([[x]])
    )


def _taken(si: StreamIntegrity, data: bytes, k: int) -> str | None:
    why = si.check("4", data, k)
    if why is None:
        si.accepted()
    return why


def test_a_second_different_message_for_a_step_is_a_conflict_the_same_one_a_duplicate():
    si = StreamIntegrity(keep=100, ahead_by=10)
    assert _taken(si, _msg(5, 1.0), 5) is None
    assert _taken(si, _msg(5, 1.0), 6) == "duplicate"
    assert si.check("4", _msg(5, 1.5), 7) == CONFLICT
    assert si.conflict("4") == "conflict: a second, different step message of process 4 for step 5"
    assert si.counts == {"conflicts": 1, "ahead": 0, "duplicates": 1}
    [c] = si.report()["conflict_list"]
    assert (c["process"], c["step"], c["at_step"], c["first"]["seq"]) == ("4", 5, 7, 6)
    # another sender's step 5 is its own
    assert si.check("2", _msg(5, 1.5), 7) is None


def test_a_message_too_far_ahead_is_refused_and_remembers_nothing():
    si = StreamIntegrity(keep=100, ahead_by=10)
    assert si.check("4", _msg(21, 9.0), 10).startswith("ahead: step 21 while this process is at 10")
    assert si.counts["ahead"] == 1
    assert _taken(si, _msg(21, 1.0), 11) is None  # the real one, once it may be: nothing to conflict with


def test_only_a_message_the_receiver_took_is_remembered():
    si = StreamIntegrity(keep=100, ahead_by=10)
    assert si.check("4", _msg(5, 9.0), 5) is None  # refused later (by the decoder, say): accepted() not called
    assert _taken(si, _msg(5, 1.0), 5) is None  # the real one is then the first


def test_old_steps_are_forgotten_and_so_is_a_sender_that_died():
    si = StreamIntegrity(keep=10, ahead_by=10)
    for s in range(40):
        assert _taken(si, _msg(s, float(s)), s) is None
    assert max(si.seen["4"]) == 39 and min(si.seen["4"]) >= 39 - 2 * 10  # pruned as it goes
    si.forget("4")  # its token went: a restarted life sends its steps again
    assert _taken(si, _msg(39, -1.0), 40) is None
    assert si.check("4", b"not a step message", 40) is None  # the decoder's to refuse


def test_a_step_before_the_newest_taken_is_a_conflict():
    """One sender's messages arrive in order: a far-ahead step taken first (a second sender's)
    makes the real messages of the steps before it conflicts, not old copies."""
    si = StreamIntegrity(keep=100, ahead_by=50)
    assert _taken(si, _msg(5, 1.0), 5) is None
    assert _taken(si, _msg(40, 9.0), 5) is None  # within reach: taken
    assert si.check("4", _msg(6, 1.0), 6) == CONFLICT
    assert si.conflict("4") == "conflict: a step message of process 4 for step 6 after one for step 40"
    [c] = si.report()["conflict_list"]
    assert (c["step"], c["after_step"], c["first"]["seq"]) == (6, 40, 41)
    si.forget("4")  # it died: a restarted life starts again from an earlier step
    assert _taken(si, _msg(6, 1.0), 41) is None


def test_what_a_receiver_took_is_held_against_what_its_sender_sent():
    """The steps a receiver took, each block's digests summed, against the sender's digest of
    each step: the same messages match (a step it did not get is simply not among them); a
    message the sender never sent, in place of its own, in addition to it, or for a step it
    did not send, is found in its block."""
    sent = SentDigests.over(300)
    real = {s: _msg(s, float(s)) for s in range(200)}  # the sender got to step 199
    for s, data in real.items():
        sent.add(s, digest(data))

    def took(steps, forged=None) -> list[tuple[int, int]]:
        sums = BlockSums()
        for s in steps:
            sums.add(s, digest(real[s]))
        for s, data in (forged or {}).items():
            sums.add(s, digest(data))
        return mismatches(sent.of, sums.to_array())

    assert took(s for s in range(200) if s not in (130, 140)) == []  # lost on the way: nothing to say
    assert took(range(190)) == []  # it finished before the last ones came
    assert took([s for s in range(200) if s != 199], {199: _msg(199, 1e3)}) == [(192, 199)]  # won the race
    assert took(range(100), {70: _msg(70, 1e3)}) == [(64, 99)]  # a second one for step 70
    assert took(range(150), {250: _msg(250, 1.0)}) == [(250, 250)]  # a step the sender never sent
    assert took([3], {130: _msg(130, 1e3)}) == [(130, 130)]  # one forged step alone in its block


def test_a_digest_is_the_same_in_every_process():
    """Sender and receivers compare digests made in different processes (str/bytes hashing is salted)."""
    code = "from hanes_agents.runtime.stream_digest import digest; print(digest(bytes(range(100))))"
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert int(out.stdout) == digest(bytes(range(100)))
