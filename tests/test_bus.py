"""hanes_bus: codec, key schema, real Zenoh sessions on 127.0.0.1, liveliness, link layer."""

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from hanes_bus import faults
from hanes_bus.bridge import AsyncInbox
from hanes_bus.codec import SCHEMA_VERSION, CodecError, Decoder, decode, encode
from hanes_bus.faults import FaultModel, LinkFault
from hanes_bus.fifo import FifoInbox
from hanes_bus.keys import TOPICS, RunKeys, new_run_id, validate_id
from hanes_bus.link import LinkLayer
from hanes_bus.liveliness import alive_now, declare_alive, watch_alive
from hanes_bus.session import (
    EmbeddedRouter,
    client_config,
    config_from_file,
    free_port,
    open_session,
    peer_config,
    router_config,
)

REPO = Path(__file__).resolve().parents[1]


def wait_for(pred, timeout=2.0):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


# ---------------------------------------------------------------- codec


def test_codec_round_trip_nested_and_bit_exact():
    rng = np.random.default_rng(1)
    # Random bit patterns cover subnormals, -0.0 and infinities; NaN patterns are masked out.
    bits = rng.integers(0, 2**63, size=(3, 4), dtype=np.int64).view(np.float64)
    bits[np.isnan(bits)] = -0.0
    body = {
        "x": bits,
        "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
        "ints": {"i8": np.arange(-3, 3, dtype=np.int8), "u64": np.array([2**64 - 1], dtype=np.uint64)},
        "flags": np.array([True, False]),
        "c": np.array([1 + 2j], dtype=np.complex128),
        "empty": np.zeros((0, 3)),
        "scalar0d": np.array(3.5),
        "nested": [1, 2.5, None, True, "s", b"raw", {"deep": [np.eye(2, dtype=np.float32)]}],
        7: "int key",
        "np_scalars": [np.float64(1.25), np.int64(-4), np.bool_(True)],
        "inf": float("inf"),
    }
    m = decode(encode("step", "a1", 5, 12, 0.12, body, wall=123.5))
    assert (m.version, m.kind, m.sender, m.seq, m.step, m.t, m.wall) == (
        SCHEMA_VERSION,
        "step",
        "a1",
        5,
        12,
        0.12,
        123.5,
    )
    b = m.body
    assert b["x"].dtype == np.float64 and b["x"].shape == (3, 4)
    assert b["x"].tobytes() == bits.tobytes()  # bit exact, -0.0 included
    np.testing.assert_array_equal(b["fortran"], body["fortran"])
    for k, v in body["ints"].items():
        assert b["ints"][k].dtype == v.dtype and np.array_equal(b["ints"][k], v)
    assert b["flags"].dtype == bool and b["flags"].tolist() == [True, False]
    assert b["c"].dtype == np.complex128 and b["c"][0] == 1 + 2j
    assert b["empty"].shape == (0, 3)
    assert b["scalar0d"].shape == () and b["scalar0d"] == 3.5
    assert b["nested"][:6] == [1, 2.5, None, True, "s", b"raw"]
    deep = b["nested"][6]["deep"][0]
    assert deep.dtype == np.float32 and np.array_equal(deep, np.eye(2))
    assert b[7] == "int key"
    assert b["np_scalars"] == [1.25, -4, True]
    assert b["inf"] == float("inf")
    b["x"][0, 0] = 1.0  # decoded arrays are ordinary writable arrays


def test_codec_header_defaults_and_byte_order():
    before = time.time()
    m = decode(encode("hello", "n", 0, 0, 0.0, {"be": np.arange(3, dtype=">i4")}))
    assert before <= m.wall <= time.time()
    assert m.body["be"].dtype == np.dtype("<i4") and m.body["be"].tolist() == [0, 1, 2]
    with pytest.raises(TypeError):
        encode("k", "s", 0, 0, 0.0, {"o": np.array([object()])})
    with pytest.raises(TypeError):
        encode("k", "s", 0, 0, 0.0, [1, 2])  # body must be a dict


def test_codec_rejects_and_counts_bad_messages():
    good = encode("step", "a", 1, 1, 0.01, {"x": np.ones(2)})
    header = [SCHEMA_VERSION, "step", "a", 1, 1, 0.01, 1.0]
    cases = {
        "malformed": [
            b"",
            b"\xc1",  # a byte msgpack never uses
            good[:-3],  # truncated
            good + b"\x00",  # trailing data
            msgpack.packb({"not": "a list"}),
            msgpack.packb(["1", "step"]),  # version not an int
            msgpack.packb([*header]),  # body missing
            msgpack.packb([SCHEMA_VERSION, "step", "a", "1", 1, 0.01, 1.0, {}]),  # seq not an int
            msgpack.packb([*header, {"x": msgpack.ExtType(9, b"??")}]),  # unknown extension
            msgpack.packb([*header, {"x": msgpack.ExtType(1, msgpack.packb(["<f8", [3], b"\0" * 8]))}]),
            msgpack.packb([*header, {"x": msgpack.ExtType(1, msgpack.packb(["|O", [1], b"\0" * 8]))}]),
        ],
        "version": [
            msgpack.packb([SCHEMA_VERSION + 1, "step", "a", 1, 1, 0.01, 1.0, {}]),
            msgpack.packb([0, "anything", "else"]),
        ],
        "nan": [
            encode("step", "a", 1, 1, float("nan"), {}),
            encode("step", "a", 1, 1, 0.0, {}, wall=float("nan")),
            encode("step", "a", 1, 1, 0.0, {"v": float("nan")}),
            encode("step", "a", 1, 1, 0.0, {"deep": [{"v": [1.0, float("nan")]}]}),
            encode("step", "a", 1, 1, 0.0, {"x": np.array([[0.0, np.nan]])}),
            encode("step", "a", 1, 1, 0.0, {"x": np.array([np.nan], dtype=np.float32)}),
            encode("step", "a", 1, 1, 0.0, {"c": np.array([complex(0, np.nan)])}),
        ],
    }
    dec = Decoder()
    for reason, payloads in cases.items():
        for p in payloads:
            with pytest.raises(CodecError) as err:
                decode(p)
            assert err.value.reason == reason, (reason, p)
            assert dec.try_decode(p) is None
    assert dec.counts == {**{k: len(v) for k, v in cases.items()}, "invalid": 0}
    assert dec.try_decode(good).body["x"].tolist() == [1.0, 1.0] and dec.ok == 1


def test_decoder_runs_the_receivers_check_and_counts_refusals_by_source():
    dec = Decoder()
    good = encode("step", "a1", 1, 0, 0.0, {"x": np.ones(2)})
    assert dec.try_decode(good, lambda _m: None) is not None
    assert dec.try_decode(good, lambda _m: "x: shape (2,), expected (3,)") is None
    assert dec.counts["invalid"] == 1 and dec.ok == 1
    assert dec.invalid == {"a1/step": 1} and dec.last_invalid == "a1/step: x: shape (2,), expected (3,)"
    # senders are untrusted text: bounded in number of entries and in length
    for i in range(Decoder.MAX_SOURCES + 10):
        dec.try_decode(encode("k" * 100, f"s{i}" + "z" * 100, 1, 0, 0.0, {}), lambda _m: "no")
    assert len(dec.invalid) == Decoder.MAX_SOURCES + 1 and "(others)" in dec.invalid
    assert max(len(k) for k in dec.invalid) <= 64 + 1 + 32


# ---------------------------------------------------------------- keys


def test_keys_format_and_parse():
    k = RunKeys("r1")
    assert k.agent("7", "step") == "hanes/r1/agent/7/step"
    assert k.agents("nash") == "hanes/r1/agent/*/nash"
    assert k.alive("7") == "hanes/r1/alive/7" and k.alive_all() == "hanes/r1/alive/*"
    assert k.control("stop") == "hanes/r1/control/stop"
    assert k.namespace() == "hanes/r1/**"
    for topic in TOPICS:
        assert k.parse(k.agent("a_b-3", topic)) == ("agent", "a_b-3", topic)
    assert k.parse(k.alive("x")) == ("alive", "x", None)
    assert k.parse(k.control("stop")) == ("control", None, "stop")
    for bad in [
        "hanes/r2/agent/7/step",
        "hanes/r1/agent/7/bogus",
        "hanes/r1/agent/*/step",
        "hanes/r1/alive",
        "hanes/r1",
    ]:
        with pytest.raises(ValueError):
            k.parse(bad)
    with pytest.raises(ValueError, match="unknown topic"):
        k.agent("7", "steps")
    for bad in ["", "a/b", "*", "**", "a*", "$*", "a b", "é", None, 3]:
        with pytest.raises(ValueError, match="letters, digits"):
            validate_id(bad)
    with pytest.raises(ValueError):
        RunKeys("run/1")
    with pytest.raises(ValueError):
        k.agent("a/b", "step")


def test_new_run_id_is_key_safe_and_unique():
    ids = {new_run_id() for _ in range(200)}
    assert len(ids) == 200
    for r in ids:
        validate_id(r)
        date, clock, tail = r.split("-")
        assert len(date) == 8 and len(clock) == 6 and len(tail) == 6


def test_runs_do_not_intersect():
    runs = ["a", "ab", "a-b", "a_b", new_run_id(), new_run_id()]
    for ra in runs:
        ka = RunKeys(ra)
        exprs = [
            ka.agent("1", "step"),
            ka.agents("step"),
            ka.alive("1"),
            ka.alive_all(),
            ka.control("stop"),
            ka.namespace(),
        ]
        assert zenoh.KeyExpr(ka.namespace()).includes(ka.agent("1", "step"))
        for rb in runs:
            if rb == ra:
                continue
            other = zenoh.KeyExpr(RunKeys(rb).namespace())
            assert not any(other.intersects(e) for e in exprs), (ra, rb)


# ---------------------------------------------------------------- sessions


def test_configs_are_explicit():
    r = router_config(["tcp/127.0.0.1:7000"], lease_ms=500)
    assert json.loads(r.get_json("mode")) == "router"
    assert json.loads(r.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7000"]
    assert json.loads(r.get_json("connect/endpoints")) == []
    assert json.loads(r.get_json("transport/link/tx/lease")) == 500
    c = client_config(["tcp/127.0.0.1:7000"])
    assert json.loads(c.get_json("mode")) == "client"
    assert json.loads(c.get_json("listen/endpoints")) == []
    p = peer_config(["tcp/127.0.0.1:7000"])
    assert json.loads(p.get_json("listen/endpoints")) == []  # not all interfaces
    for cfg in (r, c, p):
        assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
        assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
    with pytest.raises(TypeError):
        client_config("tcp/127.0.0.1:7000")  # a bare string, not a list
    with pytest.raises(ValueError):
        client_config(["127.0.0.1:7000"])
    with pytest.raises(ValueError):
        router_config(["tcp/127.0.0.1:7000"], lease_ms=0)


def test_config_from_file(tmp_path):
    f = tmp_path / "zenoh.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } } // json5\n')
    c = config_from_file(f)
    assert json.loads(c.get_json("mode")) == "client"
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False


@pytest.fixture
def router():
    with EmbeddedRouter() as r:
        yield r


@pytest.fixture
def open_client(router):
    opened = []

    def _open(**kw):
        s = open_session(client_config([router.endpoint], **kw))
        opened.append(s)
        return s

    try:
        yield _open
    finally:
        for s in opened:
            s.close()


def test_embedded_router_is_on_loopback():
    with EmbeddedRouter() as r:
        assert r.endpoint.startswith("tcp/127.0.0.1:")
        s = open_session(client_config([r.endpoint]))
        try:
            assert [str(z) for z in s.info.routers_zid()] == [str(r.session.info.zid())]
        finally:
            s.close()
        sess = r.session
    assert sess.is_closed() and r.session is None
    with pytest.raises(zenoh.ZError):  # nothing listens there any more
        open_session(client_config([r.endpoint])).close()


def test_pub_sub_through_router_and_run_isolation(open_client):
    run_a, run_b = RunKeys("runA"), RunKeys("runB")
    pub_s, sub_s = open_client(), open_client()
    got_a, got_b = [], []
    sub_b = sub_s.declare_subscriber(run_b.namespace(), lambda s: got_b.append(str(s.key_expr)))
    sub_a = sub_s.declare_subscriber(
        run_a.agents("step"), lambda s: got_a.append((str(s.key_expr), s.payload.to_bytes()))
    )
    pub = pub_s.declare_publisher(run_a.agent("1", "step"))
    assert wait_for(lambda: pub.matching_status.matching)
    payload = encode("step", "1", 0, 0, 0.0, {"x": np.arange(3.0)})
    pub.put(payload)
    pub_s.put(run_a.control("stop"), b"")
    assert wait_for(lambda: len(got_a) == 1)
    key, data = got_a[0]
    assert key == run_a.agent("1", "step") and decode(data).body["x"].tolist() == [0.0, 1.0, 2.0]
    time.sleep(0.05)
    assert got_b == []
    sub_a.undeclare()
    sub_b.undeclare()


def test_peers_meshed_explicitly(router):
    # A router does not relay between two peers of its region (Zenoh >= 1.9), so peers
    # must be connected to each other: here b connects to a's loopback listener.
    a_ep = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(peer_config([router.endpoint], [a_ep]))
    b = None
    try:
        b = open_session(peer_config([router.endpoint, a_ep]))
        got = []
        b.declare_subscriber("hanes/p/**", lambda s: got.append(s.payload.to_bytes()))
        pub = a.declare_publisher("hanes/p/x")
        assert wait_for(lambda: pub.matching_status.matching)
        pub.put(b"hi")
        assert wait_for(lambda: got == [b"hi"])
    finally:
        if b is not None:
            b.close()
        a.close()


# ---------------------------------------------------------------- asyncio bridge


def test_async_inbox_delivers_in_order(open_client):
    keys = RunKeys("inbox")
    pub_s, sub_s = open_client(), open_client()
    n = 300

    async def main():
        inbox = AsyncInbox(asyncio.get_running_loop())
        sub = sub_s.declare_subscriber(keys.agents("step"), inbox.callback)
        pub = pub_s.declare_publisher(keys.agent("3", "step"))
        while not pub.matching_status.matching:
            await asyncio.sleep(0.002)
        caller = threading.get_ident()
        threads = set()
        sub2 = sub_s.declare_subscriber(keys.agents("step"), lambda _s: threads.add(threading.get_ident()))
        # Publish from another thread so the loop is free to receive meanwhile.
        t = threading.Thread(target=lambda: [pub.put(encode("step", "3", k, k, 0.0, {})) for k in range(n)])
        t.start()
        got = [await asyncio.wait_for(inbox.get(), 2.0) for _ in range(n)]
        t.join()
        assert [decode(p).seq for _, p in got] == list(range(n))
        assert {k for k, _ in got} == {keys.agent("3", "step")}
        assert inbox.received == n and inbox.errors == 0 and inbox.qsize() == 0
        assert caller not in threads  # callbacks really ran on Zenoh's threads
        with pytest.raises(asyncio.QueueEmpty):
            inbox.get_nowait()
        sub.undeclare()
        sub2.undeclare()

    asyncio.run(main())


def test_async_inbox_overflow_and_closed_loop(open_client):
    keys = RunKeys("inbox2")
    pub_s, sub_s = open_client(), open_client()
    pub = pub_s.declare_publisher(keys.agent("1", "step"))
    inbox_box, subs = [], []

    async def main():
        inbox = AsyncInbox(asyncio.get_running_loop(), maxsize=2)
        inbox_box.append(inbox)
        subs.append(sub_s.declare_subscriber(keys.agents("step"), inbox.callback))
        while not pub.matching_status.matching:
            await asyncio.sleep(0.002)
        for k in range(5):
            pub.put(encode("step", "1", k, k, 0.0, {}))
        # Blocking the loop lets all five land before it runs the scheduled puts.
        assert wait_for(lambda: inbox.received == 5)
        await asyncio.sleep(0.01)
        assert inbox.qsize() == 2 and inbox.overflow == 3
        assert [decode(inbox.get_nowait()[1]).seq for _ in range(2)] == [3, 4]  # newest kept

    asyncio.run(main())  # closes the loop; the subscriber is still declared
    inbox = inbox_box[0]
    pub.put(encode("step", "1", 9, 9, 0.0, {}))
    assert wait_for(lambda: inbox.errors == 1)  # counted, not raised into Zenoh


def test_hand_over_to_a_closed_loop_is_not_an_error():
    """A Zenoh callback that comes after ``asyncio.run`` returned (a token vanishing as the
    sessions close) once printed "RuntimeError: Event loop is closed" in agent logs."""
    from hanes_bus.bridge import hand_over

    loop = asyncio.new_event_loop()
    got = []
    assert hand_over(loop, got.append, 1)
    loop.run_until_complete(asyncio.sleep(0))
    loop.close()
    assert hand_over(loop, got.append, 2) is False  # nobody to tell: no exception
    assert got == [1]


# ---------------------------------------------------------------- liveliness

CHILD = """
import sys
from hanes_bus.keys import RunKeys
from hanes_bus.liveliness import declare_alive
from hanes_bus.session import client_config, open_session
endpoint, run, agent, lease = sys.argv[1:5]
s = open_session(client_config([endpoint], lease_ms=int(lease) if lease != "-" else None))
token = declare_alive(s, RunKeys(run), agent)
print("ready", flush=True)
sys.stdin.read()  # until the test closes stdin (or kills us)
"""


@pytest.fixture
def spawn_agent(router):
    procs = []

    def _spawn(run, agent, lease="-"):
        env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        p = subprocess.Popen(
            [sys.executable, "-c", CHILD, router.endpoint, run, agent, str(lease)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            cwd=REPO,
        )
        procs.append(p)
        assert p.stdout.readline().strip() == b"ready"
        return p

    try:
        yield _spawn
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()  # SIGKILL also ends a SIGSTOPped process
            p.wait(5)
            p.stdin.close()
            p.stdout.close()


def _watch(session, keys):
    events, cond = [], threading.Condition()

    def on_change(agent, alive):
        with cond:
            events.append((agent, alive))
            cond.notify_all()

    def wait_event(ev, timeout=2.0):
        with cond:
            return cond.wait_for(lambda: ev in events, timeout)

    return watch_alive(session, keys, on_change), events, wait_event


def test_liveliness_of_a_killed_process(open_client, spawn_agent):
    keys = RunKeys("live")
    s, bystander = open_client(), open_client()  # s watches, the bystander only asks
    sub, _events, wait_event = _watch(s, keys)
    p = spawn_agent("live", "7")
    assert wait_event(("7", True))
    # One query each, no retry.  The router registers a token before it tells any watcher; on
    # the watching s, Zenoh may close the query before its own copy of the token arrives,
    # and alive_now has it from the watcher (test_alive_now_on_a_watching_session).
    assert alive_now(s, keys) == {"7"} and alive_now(bystander, keys) == {"7"}
    t0 = time.monotonic()
    p.send_signal(signal.SIGKILL)
    assert wait_event(("7", False), timeout=2.0)
    assert time.monotonic() - t0 < 2.0
    assert alive_now(s, keys) == set() and alive_now(bystander, keys) == set()
    sub.undeclare()


def test_alive_now_on_a_watching_session(router):
    """A client's first query just after its watcher saw the tokens: the query alone misses them.

    Zenoh 1.10 drops the router's copy of a token the session already watches and the
    session's own copy can arrive after the router's final reply closed the query (all
    tokens at once, in 2 % to 20 % of the rounds here, by load); alive_now adds what the
    watcher holds.
    """
    keys, ids = RunKeys("live4"), {str(i) for i in range(10)}
    for _ in range(60):
        s, agents = (open_session(client_config([router.endpoint])) for _ in range(2))
        try:
            sub, _events, wait_event = _watch(s, keys)
            _tokens = [declare_alive(agents, keys, a) for a in sorted(ids)]  # held: a dropped token ends
            assert all(wait_event((a, True)) for a in ids)
            assert alive_now(s, keys) == ids
            sub.undeclare()
        finally:
            s.close()
            agents.close()


def test_alive_now_forgets_an_undeclared_watcher(open_client):
    keys = RunKeys("live5")
    s, agents, bystander = open_client(), open_client(), open_client()
    sub, _events, wait_event = _watch(s, keys)
    _token = declare_alive(agents, keys, "a")
    assert wait_event(("a", True))
    sub.undeclare()  # s hears nothing more: what its watcher saw last must not stay alive
    other, _other_events, other_event = _watch(bystander, keys)
    assert other_event(("a", True))  # the bystander's watcher is in place before the token goes
    agents.close()
    assert other_event(("a", False))
    # Zenoh drops the watcher's callback moments after undeclare() returns, and s may hear of
    # the token's end after the bystander: a bounded wait, where a lingering watcher fails
    assert wait_for(lambda: alive_now(s, keys) == set())
    other.undeclare()


def test_liveliness_history_undeclare_and_other_runs(open_client, spawn_agent):
    keys = RunKeys("live2")
    s, other = open_client(), open_client()
    token = declare_alive(other, keys, "a")
    declare_alive(other, RunKeys("elsewhere"), "b")
    sub, events, wait_event = _watch(s, keys)
    assert wait_event(("a", True))  # history: announced before the watcher existed
    token.undeclare()
    assert wait_event(("a", False))
    assert alive_now(s, keys) == set() and ("b", True) not in events
    sub.undeclare()


def test_liveliness_lease_of_a_stopped_process(open_client, spawn_agent):
    keys = RunKeys("live3")
    s = open_client()
    sub, _events, wait_event = _watch(s, keys)
    p = spawn_agent("live3", "9", lease=300)
    assert wait_event(("9", True))
    t0 = time.monotonic()
    p.send_signal(signal.SIGSTOP)  # socket stays open: only the lease can tell
    assert wait_event(("9", False), timeout=2.0)
    assert 0.1 < time.monotonic() - t0 < 1.0
    sub.undeclare()


# ---------------------------------------------------------------- link layer


def test_link_layer_matches_shared_fault_decisions():
    seed = 42
    fm = FaultModel(
        default=LinkFault(delay=2, loss=0.3),
        overrides={
            (1, 0): LinkFault(),
            (0, 2): LinkFault(delay=1, loss=1.0),
            (2, 1): LinkFault(delay=4, jitter=2, duplicate=0.2),
        },
    )
    events = []
    ll = LinkLayer(seed, fm, on_event=lambda *e: events.append(e))
    steps = np.arange(400)
    for src, dst in [(0, 1), (1, 0), (0, 2), (2, 1)]:
        want = faults.LinkFates(seed, fm, src, dst).fates(steps)
        got = [ll.decide(src, dst, int(s)) for s in steps]
        assert [g.dropped for g in got] == want.lost.tolist()
        for s, g in zip(steps, got, strict=True):  # scalar calls agree with the vector, across block boundaries
            if not g.dropped:
                assert g.arrivals[0] == s + faults.lockstep_steps(want.delay[s]) and g.delays[0] == want.delay[s]
                assert len(g.arrivals) == 1 + (not np.isnan(want.copy_delay[s]))
                assert min(g.arrivals) - s >= ll.min_delay(src, dst)
    st = ll.stats()
    assert list(st) == ["0->1", "0->2", "1->0", "2->1"]
    assert st["1->0"] == {
        "received": 400,
        "delivered": 400,
        "dropped": 0,
        "in_flight": 0,
        "delayed": 0,
        "delay_steps": 0,
        "duplicated": 0,
    }
    assert st["0->2"]["dropped"] == 400 and st["0->2"]["delivered"] == 0
    for s in st.values():
        assert s["received"] == s["delivered"] + s["dropped"] == 400
    lossy = st["0->1"]
    assert 80 < lossy["dropped"] < 160  # ~30 % of 400
    assert lossy["delayed"] == lossy["delivered"] and lossy["delay_steps"] == 2 * lossy["delivered"]
    assert 40 < st["2->1"]["duplicated"] < 120  # ~20 %
    tot = ll.totals()
    assert tot["received"] == 1600 and tot["dropped"] == sum(s["dropped"] for s in st.values())
    drops = [e for e in events if e[0] == "drop"]
    delays = [e for e in events if e[0] == "delay"]
    assert len(drops) == tot["dropped"] and len(delays) == tot["delayed"]
    assert all(e[4] == 2 for e in delays if (e[1], e[2]) == (0, 1))
    # heartbeats get the same fates but are not counted
    assert ll.decide(0, 1, 5, count=False) == ll.decide(0, 1, 5, count=False) and ll.stats()["0->1"]["received"] == 400
    # A fresh layer decides the same in any order: decisions are pure functions of the keys.
    again = LinkLayer(seed, fm)
    assert [again.decide(0, 1, int(s)).dropped for s in steps[::-1]] == faults.dropped(
        seed, 0, 1, steps[::-1], 0.3
    ).tolist()


def test_drain_survives_a_handler_that_raises(capsys):
    async def main():
        inbox = AsyncInbox(asyncio.get_running_loop())
        for i in range(5):
            inbox._items.append(("k", bytes([i])))  # as the Zenoh callback files them
        seen = []

        def consume(item):
            if item[1] == b"\x02":
                raise KeyError("t0")  # e.g. a body without the field a handler reads
            seen.append(item[1])

        assert inbox.drain(consume) == 5
        return seen, inbox.handler_errors

    seen, errors = asyncio.run(main())
    assert seen == [b"\x00", b"\x01", b"\x03", b"\x04"] and errors == 1
    assert "KeyError: 't0'" in capsys.readouterr().err


# ---------------------------------------------------------------- FIFO-channel inbox


def test_fifo_inbox_takes_in_order_blocks_and_wakes(open_client):
    """Samples wait in the channel until taken; a block returns with the next sample, or is woken
    by its deadline, by poke() or by wake() from another thread; the wake-up never leaves the
    session, and a refused or failing sample is counted, not raised."""
    keys = RunKeys("fifo")
    pub_s, sub_s, other = open_client(), open_client(), open_client()
    poked = threading.Event()
    inbox = FifoInbox(sub_s, capacity=10_000, accept=lambda b: not b.startswith(b"junk"), poke=poked.is_set)
    try:
        inbox.subscribe("3", keys.host("3"))
        with pytest.raises(ValueError, match="wake_key"):
            inbox.subscribe("*", "hanes/fifo/host/*/step")
        spy = other.declare_subscriber(keys.host("3"), zenoh.handlers.FifoChannel(1000))
        pub = pub_s.declare_publisher(keys.host("3"), congestion_control=zenoh.CongestionControl.BLOCK)
        while not pub.matching_status.matching:
            time.sleep(0.002)
        time.sleep(0.2)  # the spy's subscription too
        got: list[tuple[str, str, bytes]] = []
        for k in range(200):
            pub.put(k.to_bytes(4, "little"))
        pub.put(b"junk")
        pub.put(b"boom")
        deadline = time.monotonic() + 5
        while inbox.received < 202 and time.monotonic() < deadline:  # 200, junk and boom
            inbox.take(lambda *a: got.append(a) if a[2] != b"boom" else 1 / 0)
        assert [int.from_bytes(p, "little") for _, _, p in got[:200]] == list(range(200))
        assert {(name, key) for name, key, _ in got} == {("3", keys.host("3"))}
        assert inbox.refused == 1 and inbox.handler_errors == 1  # junk refused, boom raised
        # nothing waiting: the deadline wakes the block (the watchdog looks every 20 ms)
        t0 = time.monotonic()
        assert inbox.block("3", 0.1, lambda *a: got.append(a)) is False
        assert 0.09 <= time.monotonic() - t0 < 1.0
        # a sample ends the block at once
        threading.Timer(0.05, lambda: pub.put(b"late")).start()
        assert inbox.block("3", 5.0, lambda *a: got.append(a)) is True and got[-1][2] == b"late"
        # wake() from another thread, and poke()
        threading.Timer(0.05, inbox.wake).start()
        t0 = time.monotonic()
        assert inbox.block("3", 5.0, lambda *a: got.append(a)) is False and time.monotonic() - t0 < 1.0
        poked.set()
        t0 = time.monotonic()
        assert inbox.block("3", 5.0, lambda *a: got.append(a)) is False and time.monotonic() - t0 < 1.0
        assert inbox.wakes >= 2
        time.sleep(0.2)
        seen = []
        while (s := spy.try_recv()) is not None:
            seen.append(bytes(s.payload.to_bytes()))
        assert len(seen) == 203 and seen[-1] == b"late"  # the other session saw no wake-up
        spy.undeclare()
    finally:
        inbox.close()
