"""Agent liveliness with Zenoh's own tokens under ``hanes/<run>/alive/<id>``.

A token lives as long as its session: it vanishes within milliseconds when the
process dies (the socket closes) and after the *agent's* lease
(``transport/link/tx/lease`` of the session that declared it) when the process hangs.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import zenoh

from .keys import RunKeys

log = logging.getLogger(__name__)


def declare_alive(session: zenoh.Session, keys: RunKeys, agent_id: str) -> zenoh.LivelinessToken:
    """Announce ``agent_id`` until the token is undeclared or the session ends."""
    return session.liveliness().declare_token(keys.alive(agent_id))


def watch_alive(
    session: zenoh.Session, keys: RunKeys, on_change: Callable[[str, bool], None], history: bool = True
) -> zenoh.Subscriber:
    """Call ``on_change(agent_id, alive)`` on every token appearing or vanishing.

    With ``history`` the tokens already alive are reported first.  ``on_change`` runs
    on a Zenoh thread: hand over to asyncio with ``loop.call_soon_threadsafe``.
    """

    def _callback(sample: zenoh.Sample) -> None:
        try:
            _, agent_id, _ = keys.parse(str(sample.key_expr))
            on_change(agent_id, sample.kind == zenoh.SampleKind.PUT)
        except Exception:  # an exception must not escape into Zenoh's thread
            log.exception("liveliness callback failed for %s", sample.key_expr)

    return session.liveliness().declare_subscriber(keys.alive_all(), _callback, history=history)


def alive_now(session: zenoh.Session, keys: RunKeys, timeout: float = 1.0) -> set[str]:
    """Agent ids whose token is alive now (blocks until all replies, at most ``timeout`` s)."""
    alive: set[str] = set()
    for reply in session.liveliness().get(keys.alive_all(), timeout=timeout):
        if reply.ok is not None:
            try:
                alive.add(keys.parse(str(reply.ok.key_expr))[1])
            except ValueError:
                pass
    return alive
