"""Agent liveliness with Zenoh's own tokens under ``hanes/<run>/alive/<id>``.

A token lives as long as its session: it vanishes within milliseconds when the
process dies (the socket closes) and after the *agent's* lease
(``transport/link/tx/lease`` of the session that declared it) when the process hangs.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable

import zenoh

from .keys import RunKeys

log = logging.getLogger(__name__)


def _alive_id(keys: RunKeys, key: str) -> str:
    """The agent id of a key under ``alive/``; ``ValueError`` for any other key."""
    _, agent_id, _ = keys.parse(key)
    if agent_id is None:  # a control key: never matched by ``alive_all()``
        raise ValueError(f"key {key!r} names no agent")
    return agent_id


def declare_alive(session: zenoh.Session, keys: RunKeys, agent_id: str) -> zenoh.LivelinessToken:
    """Announce ``agent_id`` until the token is undeclared or the session ends."""
    return session.liveliness().declare_token(keys.alive(agent_id))


def watch_alive(
    session: zenoh.Session, keys: RunKeys, on_change: Callable[[str, bool], None], history: bool = True
) -> zenoh.Subscriber:
    """Call ``on_change(agent_id, alive)`` on every token appearing or vanishing.

    With ``history`` the tokens already alive are reported first.  ``on_change`` runs
    on a Zenoh thread: hand over to asyncio with :func:`hanes_bus.bridge.hand_over`.
    """

    def _callback(sample: zenoh.Sample) -> None:
        try:
            on_change(_alive_id(keys, str(sample.key_expr)), sample.kind == zenoh.SampleKind.PUT)
        except Exception:  # an exception must not escape into Zenoh's thread
            log.exception("liveliness callback failed for %s", sample.key_expr)

    return session.liveliness().declare_subscriber(keys.alive_all(), _callback, history=history)


def alive_now(session: zenoh.Session, keys: RunKeys, timeout: float = 1.0) -> set[str]:
    """Agent ids whose token is alive now (blocks until all replies, at most ``timeout`` s)."""
    alive: set[str] = set()
    for reply in session.liveliness().get(keys.alive_all(), timeout=timeout):
        if reply.ok is not None:
            with contextlib.suppress(ValueError):
                alive.add(_alive_id(keys, str(reply.ok.key_expr)))
    return alive
