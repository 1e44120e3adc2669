"""Zenoh session builders: router, client and peer configs, and an in-process router.

Every config made here names its endpoints exactly and turns multicast and gossip
scouting off: HANES's topology is explicit (agents connect to a router), so nothing
joins a run by discovery and nothing listens where it was not told to.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence
from pathlib import Path

import zenoh

from .auth import Credentials, require_credentials

# Zenoh sends keep-alives lease / KEEP_ALIVE apart; 4 is its own default ratio.
KEEP_ALIVE = 4


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _base(
    mode: str, connect: Sequence[str], listen: Sequence[str], lease_ms: int | None, file: str | Path | None = None
) -> zenoh.Config:
    # A user's json5 file (TLS, access control, ...) is the base; the endpoints given here
    # replace the file's, and when none are given the file's stay.
    c = config_from_file(file) if file else zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    if connect or not file:
        c.insert_json5("connect/endpoints", json.dumps(_endpoints(connect, "connect")))
    if listen or not file:
        c.insert_json5("listen/endpoints", json.dumps(_endpoints(listen, "listen")))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    # Routers and peers otherwise wait scouting/delay (500 ms for a router) in open()
    # for scouted peers; with scouting off there is nothing to wait for.
    c.insert_json5("scouting/delay", "0")
    # Zenoh's advanced publishers (cache, history for late subscribers) need timestamps.
    c.insert_json5("timestamping/enabled", "true")
    if lease_ms is not None:
        if int(lease_ms) != lease_ms or lease_ms <= 0:
            raise ValueError(f"lease_ms must be a positive integer, got {lease_ms!r}")
        # The lease is announced to the other side: it bounds how long a peer that
        # stopped (not crashed: a crash closes the socket at once) is still seen alive.
        c.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
        c.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    return c


def _endpoints(eps: Sequence[str], what: str) -> list[str]:
    # A bare string is a Sequence too; iterating it would give one endpoint per character.
    if isinstance(eps, str):
        raise TypeError(f"{what} endpoints must be a list of strings, got the string {eps!r}")
    out = list(eps)
    for e in out:
        if not isinstance(e, str) or "/" not in e:
            raise ValueError(f"{what} endpoint must look like 'tcp/127.0.0.1:7447', got {e!r}")
    return out


def router_config(
    listen: Sequence[str],
    lease_ms: int | None = None,
    file: str | Path | None = None,
    connect: Sequence[str] = (),
    users: Path | None = None,
    acl: dict | None = None,
) -> zenoh.Config:
    """Router listening exactly on ``listen`` (and connecting to other routers at ``connect``).

    With ``users`` (a ``user:password`` dictionary file) it accepts only sessions that
    present one of those credentials; with ``acl`` (:func:`hanes_bus.acl.access_control`)
    it lets each of them do only what that allows.
    """
    c = _base("router", connect, listen, lease_ms, file)
    if acl is not None:
        c.insert_json5("access_control", json.dumps(acl))
    return require_credentials(c, users) if users is not None else c


def client_config(
    connect: Sequence[str],
    lease_ms: int | None = None,
    file: str | Path | None = None,
    auth: Credentials | None = None,
) -> zenoh.Config:
    """Client connecting to the routers at ``connect``; it never listens; ``auth``: credentials to present."""
    c = _base("client", connect, (), lease_ms, file)
    if file:  # a client never listens, whatever the shared file says
        c.insert_json5("listen/endpoints", "[]")
    return auth.apply(c) if auth is not None else c


def peer_config(connect: Sequence[str], listen: Sequence[str] = (), lease_ms: int | None = None) -> zenoh.Config:
    """Peer connecting to ``connect`` and listening only on ``listen`` (default: nowhere).

    Since Zenoh 1.9 a peer does not forward for other peers: route through a router.
    """
    return _base("peer", connect, listen, lease_ms)


def config_from_file(path: str | Path) -> zenoh.Config:
    """Load a user's Zenoh json5 config (multi-host setups).

    Multicast scouting stays off unless the file turns it on explicitly.
    """
    try:
        c = zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh raises its own error type with the parser's message
        raise ConfigError(f"{path}: not a valid Zenoh config: {exc}") from None
    if json.loads(c.get_json("scouting/multicast/enabled")) is None:
        c.insert_json5("scouting/multicast/enabled", "false")
    return c


class ConfigError(ValueError):
    """A Zenoh config file that cannot be used (the message names the file and why)."""


def open_session(config: zenoh.Config) -> zenoh.Session:
    """Open a Zenoh session (raises ``zenoh.ZError`` if, e.g., no router answers)."""
    return zenoh.open(config)


class EmbeddedRouter:
    """A Zenoh router inside this process on ``tcp/<host>:<free port>``.

    ::

        with EmbeddedRouter() as r:
            s = open_session(client_config([r.endpoint]))
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int | None = None,
        lease_ms: int | None = None,
        users: Path | None = None,
        acl: dict | None = None,
    ) -> None:
        self.host = host
        self.port = port
        self.lease_ms = lease_ms
        self.users = users  # a user:password dictionary: only sessions with those credentials get in
        self.acl = acl  # and then each may do only what this access control allows
        self.session: zenoh.Session | None = None

    @property
    def endpoint(self) -> str:
        if self.port is None:
            raise RuntimeError("router is not open")
        return f"tcp/{self.host}:{self.port}"

    def open(self) -> EmbeddedRouter:
        if self.port is not None:
            self.session = zenoh.open(router_config([self.endpoint], self.lease_ms, users=self.users, acl=self.acl))
            return self
        # free_port() races with any other process binding ports: retry on a fresh one.
        for attempt in range(5):
            self.port = free_port(self.host)
            try:
                self.session = zenoh.open(router_config([self.endpoint], self.lease_ms, users=self.users, acl=self.acl))
                return self
            except zenoh.ZError:
                self.port = None
                if attempt == 4:
                    raise
        raise AssertionError("unreachable")

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> EmbeddedRouter:
        return self.open()

    def __exit__(self, *_exc) -> None:
        self.close()
