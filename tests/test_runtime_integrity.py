"""StreamIntegrity on its own: what a receiver makes of the step messages of one sender process."""

from __future__ import annotations

import numpy as np

from hanes_agents.runtime import step_message
from hanes_agents.runtime.host.integrity import CONFLICT, StreamIntegrity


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
