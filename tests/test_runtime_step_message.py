"""The binary step message: what a process sends comes back bit for bit; anything else is refused."""

from __future__ import annotations

import numpy as np
import pytest

from hanes_agents.runtime import step_message as sm

N, n, K = 6, 2, 100


def _good(**kw):
    args = {
        "seq": 7,
        "step": 5,
        "wall": 1.25,
        "agents": np.array([1, 3, 4]),
        "bc": np.array([True, False, True]),
        "jc": np.array([0, 2, 1]),
        "x": np.array([[0.1, -2.0], [3.5, 1e-300]]),
    }
    return args | kw


def test_a_step_message_round_trips_bit_for_bit():
    a = _good()
    msg = sm.decode(sm.encode(**a), N, n, K)
    assert (msg.seq, msg.step, msg.wall) == (7, 5, 1.25)
    assert msg.agents == (1, 3, 4) and list(msg.bc) == [1, 0, 1]
    assert msg.jc == (0, 2, 1)
    assert msg.x.tobytes() == a["x"].tobytes()
    # heartbeats only: no state block at all
    hb = sm.decode(sm.encode(**_good(bc=np.zeros(3, bool), x=np.zeros((0, n)))), N, n, K)
    assert hb.x.shape == (0, n) and hb.bc == bytes(3)


@pytest.mark.parametrize(
    ("data", "reason", "why"),
    [
        (b"\x00garbage", "malformed", "not a step message"),
        (sm.encode(**_good())[:-8], "malformed", "bytes for 3 agents"),
        (sm.encode(**_good()) + b"\x00" * 8, "malformed", "bytes for 3 agents"),
        (sm.encode(**_good(bc=np.array([True, True, True]))), "malformed", "3 states"),  # x holds 2 rows
        (sm.encode(**_good(step=K + 1)), "invalid", "outside the run"),
        (sm.encode(**_good(seq=0)), "invalid", "sequence"),
        (sm.encode(**_good(agents=np.array([1, 4, 3]))), "invalid", "ascending"),
        (sm.encode(**_good(agents=np.array([1, 3, N]))), "invalid", "ascending"),
        (sm.encode(**_good(agents=np.array([-1, 3, 4]))), "invalid", "ascending"),
        (sm.encode(**_good(jc=np.array([0, -1, 0]))), "invalid", "jump count"),
        (sm.encode(**_good(x=np.array([[0.1, np.inf], [0.0, 0.0]]))), "invalid", "not finite"),
        (sm.encode(**_good(x=np.array([[0.1, 0.0], [np.nan, 0.0]]))), "invalid", "not finite"),
    ],
)
def test_a_broken_or_forged_step_message_is_refused_with_its_reason(data, reason, why):
    with pytest.raises(sm.StepError) as err:
        sm.decode(data, N, n, K)
    assert err.value.reason == reason and why in str(err.value)


def test_a_bc_byte_other_than_0_or_1_is_refused():
    data = bytearray(sm.encode(**_good()))
    o_bc = sm.HEADER.size + 4 * 3
    data[o_bc] = 2
    with pytest.raises(sm.StepError, match="bc"):
        sm.decode(bytes(data), N, n, K)


def test_encoder_writes_what_encode_writes():
    agents, jc = np.array([2, 5]), np.array([0, 3])
    x = np.array([[1.0, 2.0], [3.0, 4.0]])
    enc = sm.Encoder(agents)
    for bc in (np.array([True, False]), np.array([True, True]), np.array([False, False])):
        assert enc.encode(7, 11, 1.5, bc, jc, x) == sm.encode(7, 11, 1.5, agents, bc, jc, x[bc])


def test_few_states_checked_in_floats_refuse_non_finite_and_keep_large_finite():
    one, yes, none = np.array([1]), np.array([True]), np.array([0])
    for bad in (np.inf, -np.inf, np.nan):
        with pytest.raises(sm.StepError, match="not finite"):
            sm.decode(sm.encode(1, 0, 0.0, one, yes, none, np.array([[1.0, bad]])), 4, 2, 10)
    big = np.array([[1e308, 1e308]])  # their sum overflows; each is finite
    assert (sm.decode(sm.encode(1, 0, 0.0, one, yes, none, big), 4, 2, 10).x == big).all()


def test_pace_message_round_trip_and_refusals():
    assert sm.pace_of(sm.pace(41), 100) == 41
    with pytest.raises(sm.StepError, match="not a pace message"):
        sm.pace_of(b"HPC1" + bytes(3), 100)
    with pytest.raises(sm.StepError, match="outside the run"):
        sm.pace_of(sm.pace(100), 100)


def _known_cases() -> list[bytes]:
    """Valid and broken messages, of the agents (1, 3, 4) and of others."""
    good = sm.encode(**_good())
    flipped = bytearray(good)
    flipped[sm.HEADER.size + 4 * 3] = 2  # a bc byte other than 0 or 1
    return [
        good,
        sm.encode(**_good(bc=np.ones(3, bool), x=np.arange(6.0).reshape(3, 2))),
        sm.encode(**_good(bc=np.zeros(3, bool), x=np.zeros((0, n)))),
        sm.encode(**_good(x=np.array([[1e308, 1e308], [0.0, 0.0]]))),
        bytes(flipped),
        b"\x00garbage",
        good[:-8],
        good + bytes(8),
        sm.encode(**_good(bc=np.array([True, True, True]))),
        sm.encode(**_good(step=K + 1)),
        sm.encode(**_good(seq=0)),
        sm.encode(**_good(agents=np.array([1, 3, 5]))),  # valid, but other agents
        sm.encode(**_good(agents=np.array([1, 3]), bc=np.array([True, True]), jc=np.array([0, 0]))),
        sm.encode(**_good(jc=np.array([0, -1, 0]))),
        sm.encode(**_good(x=np.array([[0.1, np.inf], [0.0, 0.0]]))),
        sm.encode(**_good(x=np.array([[0.1, 0.0], [np.nan, 0.0]]))),
    ]


def test_a_known_senders_reader_accepts_exactly_what_decode_accepts_of_those_agents():
    reader = sm.KnownSender((1, 3, 4), n, K)
    for data in _known_cases():
        try:
            msg = sm.decode(data, N, n, K)
        except sm.StepError:
            msg = None
        got = reader.read(data)
        if msg is None or msg.agents != (1, 3, 4):
            assert got is None, data
            continue
        assert got is not None, data
        step, bc, jc, x, floats, wall = got
        assert (step, bc, jc, wall) == (msg.step, msg.bc, msg.jc, msg.wall) and x.tobytes() == msg.x.tobytes()
        assert floats == tuple(msg.x.flat)  # a few states: as Python floats too


def test_a_known_senders_reader_of_many_agents_reads_jump_counts_as_decode_does():
    """More than ``FEW`` agents: the jump counts come as an int64 view, with the same values
    and the same refusals as decode's."""
    G, NN = sm.FEW + 8, 2 * sm.FEW + 16
    agents = np.arange(0, 2 * G, 2)
    reader = sm.KnownSender(tuple(agents.tolist()), n, K)
    rng = np.random.default_rng(5)
    jc = rng.integers(0, 9, G)
    cases = [
        sm.encode(3, 4, 0.5, agents, np.ones(G, bool), jc, rng.normal(size=(G, n))),
        sm.encode(4, 5, 0.5, agents, np.arange(G) % 3 == 0, jc, rng.normal(size=((G + 2) // 3, n))),
        sm.encode(5, 6, 0.5, agents, np.ones(G, bool), np.where(np.arange(G) == 7, -1, jc), np.zeros((G, n))),
    ]
    for data in cases:
        try:
            msg = sm.decode(data, NN, n, K)
        except sm.StepError:
            msg = None
        got = reader.read(data)
        if msg is None:
            assert got is None
            continue
        assert got is not None
        step, bc, jcs, x, floats, _ = got
        assert isinstance(jcs, np.ndarray) and tuple(jcs.tolist()) == msg.jc
        assert (step, bc) == (msg.step, msg.bc) and x.tobytes() == msg.x.tobytes()
        assert floats == (tuple(msg.x.flat) if msg.x.size <= sm.FEW else None)
