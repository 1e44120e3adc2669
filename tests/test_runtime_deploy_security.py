"""deploy/: mutual TLS and access control, measured on real Zenoh routers on 127.0.0.1.

The certificates are made by ``deploy/make-certs.sh`` into a temporary directory and the
configs by ``deploy/make-configs.py``, exactly as a deployment would.  "Denied" is always
shown against a positive control: the same session's allowed message sent right after the
forbidden one (a *sentinel*) arrives, the forbidden one does not.  Messages of one session
reach the router in order, so once the sentinel is in, the forbidden message would have been
too.  The observer is the router's own session (which sees everything the router accepts,
ACL applies to transports only) and, where it matters, a client elsewhere.
"""

from __future__ import annotations

import importlib.util
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager, suppress
from pathlib import Path

import numpy as np
import pytest
import zenoh
import zenoh.ext

from hanes_bus.session import client_config, free_port, router_config

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
SCENARIO = ROOT / "scenarios" / "leader_follower.toml"

pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None,
    reason="openssl is not installed: deploy/make-certs.sh needs it to make the test CA and certificates",
)


def make_certs(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(DEPLOY / "make-certs.sh"), *map(str, args)], capture_output=True, text=True, timeout=60
    )


def make_configs(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(DEPLOY / "make-configs.py"), *map(str, args)], capture_output=True, text=True, timeout=60
    )


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    """certs/ (one CA: ids 1-4, host-b, and per-run identities for R1, R2), other/ (another CA),
    any/ (configs for any run), runs/ (configs scoped to runs R1 and R2)."""
    d = tmp_path_factory.mktemp("pki")
    for args in (
        [d / "certs", "1", "2", "3", "4", "--client", "host-b"],
        [d / "certs", "--run", "R1", "1", "2"],
        [d / "certs", "--run", "R2", "1", "2"],
        [d / "other", "1"],
    ):
        out = make_certs(*args)
        assert out.returncode == 0, out.stderr
    for args in (
        [d / "certs", "--agents", "1,2,3,4", "--group", "b=1,2", "--out", d / "any"],
        [d / "certs", "--agents", "1,2", "--run", "R1", "--run", "R2", "--out", d / "runs"],
        [d / "other", "--agents", "1", "--out", d / "other"],
    ):
        out = make_configs(*args)
        assert out.returncode == 0, out.stderr
    return d


@contextmanager
def tls_router(cfg: Path):
    """An in-process router with ``cfg`` (TLS, ACL) on a free tls/127.0.0.1 port."""
    for attempt in range(5):
        ep = f"tls/127.0.0.1:{free_port()}"
        try:
            r = zenoh.open(router_config([ep], file=cfg))
            break
        except zenoh.ZError:
            if attempt == 4:
                raise
    try:
        yield ep, r
    finally:
        r.close()


class Inbox:
    """Collects (key, payload) of the samples of a subscriber or liveliness subscriber."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.cv = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.cv:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.cv.notify_all()

    def keys(self) -> set[str]:
        with self.cv:
            return {k for k, _ in self.items}

    # ``key in inbox`` and ``for key in inbox``: the keys seen so far, like a dict's
    def __contains__(self, key: object) -> bool:
        return key in self.keys()

    def __iter__(self):
        return iter(self.keys())

    def wait_for(self, key: str, payload: bytes | None = None, timeout: float = 5.0) -> bool:
        with self.cv:
            return self.cv.wait_for(
                lambda: any(k == key and (payload is None or p == payload) for k, p in self.items), timeout
            )


def warm_up(pub: zenoh.Session, key: str, inboxes: list[Inbox], timeout: float = 5.0) -> None:
    """Put on ``key`` until every inbox has it (the subscriptions have reached the router)."""
    deadline = time.monotonic() + timeout
    while not all(ib.wait_for(key, b"warm", 0.05) for ib in inboxes):
        pub.put(key, b"warm")
        assert time.monotonic() < deadline, f"{key} never arrived: the allowed path does not work"


def alive_soon(session: zenoh.Session, key: str, timeout: float = 5.0) -> list[str]:
    """The live tokens matching ``key`` once there is at least one (or [] after ``timeout``)."""
    deadline = time.monotonic() + timeout
    while True:
        seen = sorted(str(x.ok.key_expr) for x in session.liveliness().get(key, timeout=0.5) if x.ok)
        if seen or time.monotonic() > deadline:
            return seen
        time.sleep(0.05)


def denied_puts(pub: zenoh.Session, forbidden: list[str], sentinel: str, inboxes: list[Inbox]) -> dict[str, bool]:
    """Put each forbidden key, then the allowed sentinel; {key: arrived somewhere}."""
    for i, key in enumerate(forbidden):
        pub.put(key, b"forbidden")
        pub.put(sentinel, f"s{i}".encode())
        for ib in inboxes:
            assert ib.wait_for(sentinel, f"s{i}".encode()), f"the allowed sentinel {sentinel} did not arrive"
    time.sleep(0.1)
    return {key: any(key in ib for ib in inboxes) for key in forbidden}


# -- (a) TLS ---------------------------------------------------------------------------------


def test_router_refuses_clients_without_a_valid_certificate(pki):
    certs, any_ = pki / "certs", pki / "any"
    with tls_router(any_ / "router.json5") as (ep, r):
        seen = Inbox()
        sub = r.declare_subscriber("hanes/**", seen)
        good = zenoh.open(client_config([ep], file=any_ / "agent-1.json5"))
        warm_up(good, "hanes/R/agent/1/hello", [seen])  # positive control: the right certificate works

        def attempt(cfg: zenoh.Config) -> str:
            t0 = time.monotonic()
            try:
                s = zenoh.open(cfg)
            except zenoh.ZError as exc:
                assert time.monotonic() - t0 < 5.0  # refused at once, during the handshake
                return str(exc)
            s.close()
            return "OPENED"

        no_cert = client_config([ep], file=any_ / "agent-1.json5")
        for k in ("connect_private_key", "connect_certificate"):
            no_cert.insert_json5(f"transport/link/tls/{k}", "null")
        no_cert.insert_json5("transport/link/tls/enable_mtls", "false")
        # a certificate with the right CN from another CA (trusting our CA, so only the router can object)
        foreign = client_config([ep], file=pki / "other" / "agent-1.json5")
        foreign.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem")))
        # our certificate, but the client does not trust the router's CA
        distrust = client_config([ep], file=any_ / "agent-1.json5")
        distrust.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(pki / "other" / "ca.pem")))
        plain_tcp = client_config([ep.replace("tls/", "tcp/")])
        for name, cfg in (
            ("no certificate", no_cert),
            ("certificate of another CA", foreign),
            ("client distrusts the router", distrust),
            ("plain TCP", plain_tcp),
        ):
            assert "Unable to connect" in attempt(cfg), name  # zenoh.open raises: no session at all
        # the router still serves the good client
        good.put("hanes/R/agent/1/hello", b"after")
        assert seen.wait_for("hanes/R/agent/1/hello", b"after")
        good.close()
        sub.undeclare()


# -- (b) agents: their own keys only ----------------------------------------------------------


def test_agent_may_publish_only_its_own_keys(pki):
    any_ = pki / "any"
    with tls_router(any_ / "router.json5") as (ep, r):
        at_router, elsewhere, alive = Inbox(), Inbox(), Inbox()
        subs = [r.declare_subscriber("**", at_router)]
        launcher = zenoh.open(client_config([ep], file=any_ / "launcher.json5"))
        subs += [
            launcher.declare_subscriber("hanes/R/**", elsewhere),
            launcher.liveliness().declare_subscriber("hanes/R/alive/*", alive),
        ]
        a1 = zenoh.open(client_config([ep], file=any_ / "agent-1.json5"))
        a2 = zenoh.open(client_config([ep], file=any_ / "agent-2.json5"))
        hb = zenoh.open(client_config([ep], file=any_ / "host-b.json5"))  # hosts agents 1 and 2
        try:
            warm_up(a1, "hanes/R/agent/1/status", [at_router, elsewhere])
            # its own keys work, the others' do not
            for own in ("hanes/R/agent/1/hello", "hanes/R/host/1/step"):
                a1.put(own, b"own")
                assert elsewhere.wait_for(own, b"own"), own
            forbidden = [
                "hanes/R/agent/2/step",
                "hanes/R/agent/2/hello",
                "hanes/R/host/2/step",
                "hanes/R/control/stop",
                "hanes/R/alive/2",
                "hanes/R/agent/1x/hello",
                "other/key",
            ]
            assert denied_puts(a1, forbidden, "hanes/R/agent/1/nash", [at_router, elsewhere]) == dict.fromkeys(
                forbidden, False
            )
            # another agent receives agent 1's messages (it subscribes to everything of the run)
            got2 = Inbox()
            subs.append(a2.declare_subscriber("hanes/R/agent/*/nash", got2))
            warm_up(a1, "hanes/R/agent/1/nash", [got2])
            # liveliness: its own token only
            tokens = [
                a1.liveliness().declare_token("hanes/R/alive/2"),
                a1.liveliness().declare_token("hanes/R/alive/1"),
            ]
            assert alive.wait_for("hanes/R/alive/1")
            time.sleep(0.1)
            assert "hanes/R/alive/2" not in alive
            # queryable: only its own held key
            subs.append(a1.declare_queryable("hanes/R/host/2/held", lambda q: q.reply("hanes/R/host/2/held", b"fake")))
            subs.append(a1.declare_queryable("hanes/R/host/1/held", lambda q: q.reply("hanes/R/host/1/held", b"real")))
            time.sleep(0.2)
            replies = [
                (str(x.ok.key_expr), x.ok.payload.to_bytes())
                for x in a2.get(
                    "hanes/R/host/*/held",
                    target=zenoh.QueryTarget.ALL,
                    consolidation=zenoh.ConsolidationMode.NONE,
                    timeout=1.0,
                )
                if x.ok
            ]
            assert replies == [("hanes/R/host/1/held", b"real")]
            # a process hosting agents 1 and 2 (CN host-b): both agents' keys, not agent 3's
            warm_up(hb, "hanes/R/host/2/step", [elsewhere])
            assert elsewhere.wait_for("hanes/R/host/2/step") and denied_puts(
                hb, ["hanes/R/host/3/step"], "hanes/R/agent/1/status", [at_router]
            ) == {"hanes/R/host/3/step": False}
            for t in tokens:
                t.undeclare()
        finally:
            for s in subs:
                s.undeclare()
            for s in (a1, a2, hb, launcher):
                s.close()


# -- (c) recorder: read only -------------------------------------------------------------------


def test_recorder_can_read_everything_and_publish_nothing(pki):
    any_ = pki / "any"
    with tls_router(any_ / "router.json5") as (ep, r):
        at_router = Inbox()
        subs = [r.declare_subscriber("hanes/**", at_router)]
        probe = r.declare_queryable("hanes/R/host/9/held", lambda q: q.reply("hanes/R/host/9/held", b"probe"))
        a1 = zenoh.open(client_config([ep], file=any_ / "agent-1.json5"))
        rec = zenoh.open(client_config([ep], file=any_ / "recorder.json5"))
        launcher = zenoh.open(client_config([ep], file=any_ / "launcher.json5"))
        try:
            # it reads: a plain subscription, and Zenoh's advanced subscriber with history on an
            # agent's cached advanced publisher (the <key>/@adv/... keys), late and live
            pub = zenoh.ext.declare_advanced_publisher(
                a1, "hanes/R/agent/1/event", cache=zenoh.ext.CacheConfig(max_samples=10), publisher_detection=True
            )
            for i in range(3):
                pub.put(f"e{i}".encode())
            time.sleep(0.3)
            events = Inbox()
            hist = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=100)
            adv = zenoh.ext.declare_advanced_subscriber(
                rec, "hanes/R/agent/*/event", events, history=hist, subscriber_detection=True
            )
            for i in range(3):
                assert events.wait_for("hanes/R/agent/1/event", f"e{i}".encode()), "history through the ACL"
            pub.put(b"live")
            assert events.wait_for("hanes/R/agent/1/event", b"live")
            token = rec.liveliness().declare_token("hanes/R/alive/recorder")
            assert alive_soon(launcher, "hanes/R/alive/*") == ["hanes/R/alive/recorder"]
            # its advanced subscriber's presence token got through (<key>/@adv/sub/<zid>/<eid>/_),
            # and the launcher's (it reads results with one)
            results = zenoh.ext.declare_advanced_subscriber(
                launcher, "hanes/R/agent/*/result", lambda _s: None, history=hist, subscriber_detection=True
            )
            assert alive_soon(r, "hanes/R/agent/*/event/@adv/sub/**") and alive_soon(
                r, "hanes/R/agent/*/result/@adv/sub/**"
            )
            # it publishes nothing: the router has its query (a sentinel on the same link), not its puts
            forbidden = [
                "hanes/R/agent/1/hello",
                "hanes/R/host/1/record",
                "hanes/R/control/stop",
                "hanes/R/alive/recorder",
            ]
            for key in forbidden:
                rec.put(key, b"forbidden")
            replies = [x.ok.payload.to_bytes() for x in rec.get("hanes/R/host/9/held", timeout=2.0) if x.ok]
            assert replies == [b"probe"]
            time.sleep(0.2)
            assert not set(forbidden) & at_router.keys()
            # nor answers queries, nor announces an agent
            subs.append(rec.declare_queryable("hanes/R/host/1/held", lambda q: q.reply("hanes/R/host/1/held", b"fake")))
            fake = rec.liveliness().declare_token("hanes/R/alive/1")
            time.sleep(0.2)
            assert [x for x in launcher.get("hanes/R/host/1/held", timeout=1.0) if x.ok] == []
            assert [str(x.ok.key_expr) for x in launcher.liveliness().get("hanes/R/alive/*", timeout=1.0) if x.ok] == [
                "hanes/R/alive/recorder"
            ]
            for x in (fake, token, adv, results, pub):
                x.undeclare()
        finally:
            probe.undeclare()
            for s in subs:
                s.undeclare()
            for s in (a1, rec, launcher):
                s.close()


# -- (d) runs ----------------------------------------------------------------------------------


def test_a_run_namespace_does_not_see_another_run(pki):
    """Any-run identities: the key schema keeps R1's subscriptions free of R2's traffic."""
    any_ = pki / "any"
    with tls_router(any_ / "router.json5") as (ep, _r):
        a1 = zenoh.open(client_config([ep], file=any_ / "agent-1.json5"))
        a2 = zenoh.open(client_config([ep], file=any_ / "agent-2.json5"))
        r1 = Inbox()
        sub = a1.declare_subscriber("hanes/R1/**", r1)
        try:
            warm_up(a2, "hanes/R1/agent/2/hello", [r1])
            a2.put("hanes/R2/agent/2/hello", b"R2")
            a2.put("hanes/R2/host/2/step", b"R2")
            a2.put("hanes/R1/agent/2/nash", b"sentinel")
            assert r1.wait_for("hanes/R1/agent/2/nash", b"sentinel")
            time.sleep(0.1)
            assert all(k.startswith("hanes/R1/") for k in r1)
        finally:
            sub.undeclare()
            a1.close()
            a2.close()


def test_run_scoped_identities_cannot_reach_another_run(pki):
    """Per-run certificates (agent-1@R1) and ACL (make-configs.py --run R1 --run R2)."""
    runs = pki / "runs"
    with tls_router(runs / "router.json5") as (ep, r):
        at_router = Inbox()
        subs = [r.declare_subscriber("hanes/**", at_router)]
        s = {
            cn: zenoh.open(client_config([ep], file=runs / f"{cn}.json5"))
            for cn in ("agent-1@R1", "agent-2@R1", "agent-2@R2", "launcher@R2")
        }
        spy_r2, spy_all = (
            zenoh.open(client_config([ep], file=runs / "agent-1@R1.json5")),
            zenoh.open(client_config([ep], file=runs / "agent-1@R1.json5")),
        )
        mine, r2_control, leak_r2, leak_all = Inbox(), Inbox(), Inbox(), Inbox()
        subs += [
            s["agent-1@R1"].declare_subscriber("hanes/R1/**", mine),
            s["launcher@R2"].declare_subscriber("hanes/R2/**", r2_control),
            spy_r2.declare_subscriber("hanes/R2/**", leak_r2),
            spy_all.declare_subscriber("hanes/**", leak_all),
        ]
        try:
            token = s["agent-2@R2"].liveliness().declare_token("hanes/R2/alive/2")
            warm_up(s["agent-2@R1"], "hanes/R1/agent/2/hello", [mine])  # R1 works within R1
            warm_up(s["agent-2@R2"], "hanes/R2/agent/2/hello", [r2_control])  # R2 works within R2
            for i in range(5):
                s["agent-2@R2"].put("hanes/R2/host/2/step", f"{i}".encode())
            assert r2_control.wait_for("hanes/R2/host/2/step", b"4")
            time.sleep(0.3)
            # an R1 identity subscribing to R2 gets nothing; to every run (hanes/**) is refused outright
            assert leak_r2.keys() == set() and leak_all.keys() == set()
            assert not any(k.startswith("hanes/R2/") for k in mine)
            # ... cannot see R2's liveliness tokens (R2's launcher can)
            assert alive_soon(s["launcher@R2"], "hanes/R2/alive/*") == ["hanes/R2/alive/2"]
            assert [x for x in spy_r2.liveliness().get("hanes/R2/alive/*", timeout=1.0) if x.ok] == []
            # ... and cannot publish into R2, even on its own agent id's keys
            forbidden = ["hanes/R2/agent/1/hello", "hanes/R2/host/1/step", "hanes/R2/control/stop"]
            assert denied_puts(s["agent-1@R1"], forbidden, "hanes/R1/agent/1/hello", [at_router]) == dict.fromkeys(
                forbidden, False
            )
            token.undeclare()
        finally:
            for x in subs:
                x.undeclare()
            for x in [*s.values(), spy_r2, spy_all]:
                x.close()


# -- the files themselves ---------------------------------------------------------------------


def test_make_certs_is_idempotent_and_explains_itself(tmp_path):
    d = tmp_path / "c"
    assert make_certs(d, "1").returncode == 0
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    again = make_certs(d, "1", "2")
    assert again.returncode == 0
    after = {p.name: p.read_bytes() for p in d.iterdir()}
    assert set(after) - set(before) == {"agent-2.pem", "agent-2.key"}
    assert all(after[k] == v for k, v in before.items())  # CA and existing certificates kept
    assert oct((d / "agent-1.key").stat().st_mode & 0o777) == "0o600"
    # the router certificate carries the requested addresses
    assert make_certs(d, "--host", "10.1.2.3", "--host", "router.lab", "1").returncode == 0
    san = subprocess.run(
        ["openssl", "x509", "-in", str(d / "router.pem"), "-noout", "-ext", "subjectAltName"],
        capture_output=True,
        text=True,
    ).stdout
    assert "10.1.2.3" in san and "router.lab" in san and (d / "ca.pem").read_bytes() == before["ca.pem"]
    bad = make_certs()
    assert bad.returncode == 2 and "usage: deploy/make-certs.sh OUTDIR" in bad.stderr
    assert make_certs(d, "bad/id").returncode == 2


def test_make_configs_takes_the_ids_from_a_scenario(pki, tmp_path):
    out = make_configs(pki / "certs", "--scenario", ROOT / "scenarios" / "pursuit_evasion.toml", "--out", tmp_path)
    assert out.returncode == 0, out.stderr
    assert {p.name for p in tmp_path.iterdir()} == {
        f"{n}.json5" for n in ("router", "launcher", "recorder", "agent-p1", "agent-p2", "agent-e1", "agent-e2")
    }
    assert "no certificate yet for: agent-e1, agent-e2, agent-p1, agent-p2" in out.stderr
    acl = json.loads(zenoh.Config.from_file(str(tmp_path / "router.json5")).get_json("access_control"))
    assert {s["id"] for s in acl["subjects"]} == {
        "agent-p1",
        "agent-p2",
        "agent-e1",
        "agent-e2",
        "recorder",
        "launcher",
        "router",
    }
    bad = make_configs(pki / "certs", "--agents", "1", "--group", "x=9")
    assert bad.returncode == 2 and "unknown: 9" in bad.stderr


def test_make_configs_with_a_scenario_grants_each_process_what_it_needs(pki, tmp_path):
    """Least privilege from the scenario's graph: on leader_follower agent 4 hears 2 and 3, so
    its identity receives their step messages and not agent 1's; a group's keys are named by
    its first agent; without a scenario every identity receives the whole run."""
    lf = ROOT / "scenarios" / "leader_follower.toml"

    def acl_of(*args: str | Path) -> tuple[dict, dict]:
        d = tmp_path / str(len(list(tmp_path.iterdir())))
        out = make_configs(pki / "certs", "--scenario", lf, *args, "--out", d)
        assert out.returncode == 0, out.stderr
        acl = json.loads(zenoh.Config.from_file(str(d / "router.json5")).get_json("access_control"))
        return {r["id"]: r for r in acl["rules"]}, {p["id"]: p["rules"] for p in acl["policies"]}

    rules, policy = acl_of()
    four = rules["data-agent-4"]
    assert four["flows"] == ["egress"] and sorted(four["messages"]) == ["delete", "put", "reply"]
    assert "hanes/*/host/2/step" in four["key_exprs"] and "hanes/*/host/3/step" in four["key_exprs"]
    assert "hanes/*/host/1/step" not in four["key_exprs"]
    assert "deliver" in policy["recorder"] and "deliver" not in policy["agent-4"]
    rules, _ = acl_of("--group", "b=4,3")
    group = rules["data-host-b"]  # agents 3 and 4 in one process: its keys are host/3/..., it hears 2
    assert "hanes/*/host/3/**" in group["key_exprs"] and "hanes/*/host/2/step" in group["key_exprs"]
    assert "hanes/*/host/4/step" not in group["key_exprs"]
    plain = make_configs(pki / "certs", "--agents", "1,2,3,4", "--out", tmp_path / "plain")
    assert plain.returncode == 0, plain.stderr
    acl = json.loads(zenoh.Config.from_file(str(tmp_path / "plain" / "router.json5")).get_json("access_control"))
    assert not any(r["id"].startswith("data-") for r in acl["rules"])


def test_shipped_configs_match_the_generator():
    """deploy/router.json5 and client.json5 are what make-configs.py writes for ids 1-4."""
    spec = importlib.util.spec_from_file_location("make_configs", DEPLOY / "make-configs.py")
    mc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mc)

    def norm(cfg: zenoh.Config, *keys: str) -> dict:
        return {k: json.loads(cfg.get_json(k)) for k in keys}

    keys = (
        "mode",
        "listen/endpoints",
        "scouting/multicast/enabled",
        "scouting/gossip/enabled",
        "adminspace/enabled",
        "transport/link",
        "access_control",
    )
    gen = mc.router_config("/etc/hanes/certs", ["tls/0.0.0.0:7447"], mc.access_control(["1", "2", "3", "4"], [], {}))
    assert norm(zenoh.Config.from_file(str(DEPLOY / "router.json5")), *keys) == norm(
        zenoh.Config.from_json5(json.dumps(gen)), *keys
    )
    keys = ("mode", "connect/endpoints", "scouting/multicast/enabled", "transport/link")
    gen = mc.client_config("/etc/hanes/certs", "agent-1", ["tls/127.0.0.1:7447"])
    assert norm(zenoh.Config.from_file(str(DEPLOY / "client.json5")), *keys) == norm(
        zenoh.Config.from_json5(json.dumps(gen)), *keys
    )


# -- (e) a whole run over TLS and ACL ---------------------------------------------------------


def _procs_mentioning(tag: str) -> list[str]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit() and int(p.name) != os.getpid():
            try:
                cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if tag in cmd:
                out.append(f"{p.name}: {cmd}")
    return out


def test_hanes_run_over_tls_and_acl_equals_simulate(pki, tmp_path):
    """Router, launcher (collector) and four agent processes, each with its own certificate."""
    cfg = pki / "any"
    run = "tls" + secrets.token_hex(3)
    sets = ["--set", "t_final=3"]
    hanes = [sys.executable, "-m", "hanes_agents.cli"]
    sim = subprocess.run(
        [*hanes, "simulate", str(SCENARIO), *sets, "--out", str(tmp_path / "sim")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert sim.returncode == 0, sim.stderr
    procs: list[subprocess.Popen] = []
    logs = tmp_path / "logs"
    logs.mkdir()

    def start(name: str, *args: str) -> subprocess.Popen:
        with open(logs / f"{name}.log", "wb") as fh:
            p = subprocess.Popen(
                [*hanes, *args],
                stdout=fh,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                cwd=ROOT,
                start_new_session=True,
            )
        procs.append(p)
        return p

    def log(name: str) -> str:
        return (logs / f"{name}.log").read_text(errors="replace")

    try:
        port = free_port()
        ep = f"tls/127.0.0.1:{port}"
        ready = tmp_path / "router.ready"
        router = start(
            "router", "router", "--config", str(cfg / "router.json5"), "--listen", ep, "--ready-file", str(ready)
        )
        deadline = time.monotonic() + 20
        while not ready.exists():
            assert router.poll() is None and time.monotonic() < deadline, log("router")
            time.sleep(0.05)
        launcher = start(
            "launcher",
            "run",
            str(SCENARIO),
            *sets,
            "--connect",
            ep,
            "--zenoh-config",
            str(cfg / "launcher.json5"),
            "--spawn",
            "none",
            "--run",
            run,
            "--no-record",
            "--out",
            str(tmp_path / "out"),
            "--quiet",
            "--timeout",
            "60",
        )
        # agents start once the collector listens (its liveliness token), watched with the recorder identity
        with zenoh.open(client_config([ep], file=cfg / "recorder.json5")) as watcher:
            deadline = time.monotonic() + 30
            while not [x for x in watcher.liveliness().get(f"hanes/{run}/alive/launcher", timeout=0.5) if x.ok]:
                assert launcher.poll() is None and time.monotonic() < deadline, log("launcher")
                time.sleep(0.1)
        hosts = [
            start(
                f"host-{i}",
                "host",
                str(SCENARIO),
                *sets,
                "--agents",
                i,
                "--run",
                run,
                "--connect",
                ep,
                "--zenoh-config",
                str(cfg / f"agent-{i}.json5"),
            )
            for i in ("1", "2", "3", "4")
        ]
        assert launcher.wait(timeout=70) == 0, log("launcher") + "".join(log(f"host-{i}") for i in "1234")
        for h in hosts:
            assert h.wait(timeout=20) == 0
        m = json.loads((tmp_path / "out" / "metrics.json").read_text())
        assert m["complete"] and m["run_id"] == run and m["processes"] == 0  # every agent came from outside
        x = np.load(tmp_path / "out" / "trajectory.npz")["x"]
        assert np.array_equal(x, np.load(tmp_path / "sim" / "trajectory.npz")["x"])
        assert x.shape[0] == 301 and np.isfinite(x).all()
    finally:
        for p in procs:
            if p.poll() is None:
                with suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()

    def leftovers() -> list[str]:  # the router and launcher name tmp_path, the agents the run id
        return _procs_mentioning(str(tmp_path)) + _procs_mentioning(f"--run {run} ")

    deadline = time.monotonic() + 5
    while leftovers() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert leftovers() == []


def test_hanes_run_spawns_each_process_under_its_own_identity(pki, tmp_path):
    """`hanes run --connect tls/... --zenoh-config 'DIR/{cn}.json5'`: agents and recorder are
    started by the launcher, each with its own certificate; the ACL lets every one do its job."""
    cfg = pki / "any"
    hanes = [sys.executable, "-m", "hanes_agents.cli"]
    sets = ["--set", "t_final=3"]
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    ready = tmp_path / "router.ready"
    with open(tmp_path / "router.log", "wb") as fh:
        router = subprocess.Popen(
            [*hanes, "router", "--config", str(cfg / "router.json5"), "--listen", ep, "--ready-file", str(ready)],
            stdout=fh,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + 20
        while not ready.exists():
            assert router.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        run = subprocess.run(
            [
                *hanes,
                "run",
                str(SCENARIO),
                *sets,
                "--connect",
                ep,
                "--zenoh-config",
                str(cfg / "{cn}.json5"),
                "--out",
                str(tmp_path / "out"),
                "--quiet",
                "--timeout",
                "60",
            ],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
        )
        assert run.returncode == 0, run.stderr
        m = json.loads((tmp_path / "out" / "metrics.json").read_text())
        assert m["complete"] and m["processes"] == 4 and m["recorder"]["missing"] == 0
        sim = subprocess.run(
            [*hanes, "simulate", str(SCENARIO), *sets, "--out", str(tmp_path / "sim")],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
        )
        assert sim.returncode == 0
        assert np.array_equal(
            np.load(tmp_path / "out" / "trajectory.npz")["x"], np.load(tmp_path / "sim" / "trajectory.npz")["x"]
        )
        # one placeholder too many is a clear error, not a hang
        bad = subprocess.run(
            [
                *hanes,
                "run",
                str(SCENARIO),
                *sets,
                "--connect",
                ep,
                "--zenoh-config",
                str(cfg / "{cn}-nope.json5"),
                "--out",
                str(tmp_path / "bad"),
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
        assert bad.returncode == 2 and "launcher-nope.json5: no such Zenoh config" in bad.stderr
    finally:
        if router.poll() is None:
            os.killpg(router.pid, signal.SIGTERM)
            router.wait(timeout=10)
    assert _procs_mentioning(str(tmp_path)) == []
