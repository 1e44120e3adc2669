"""Agent liveliness with Zenoh's own tokens under ``hanes/<run>/alive/<id>``.

A token lives as long as its session: it vanishes within milliseconds when the
process dies (the socket closes) and after the *agent's* lease
(``transport/link/tx/lease`` of the session that declared it) when the process hangs.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable

import zenoh

from .keys import RunKeys

log = logging.getLogger(__name__)

# What each open watch_alive reports alive, by (session zid, alive_all() of the run): alive_now
# adds it to the query's replies (see there).  A watcher leaves when Zenoh drops its callback
# (undeclared, session closed or dropped).
_watched: dict[tuple[str, str], list[set[str]]] = {}
_watched_lock = threading.Lock()


def _alive_id(keys: RunKeys, key: str) -> str:
    """The agent id of a key under ``alive/``; ``ValueError`` for any other key."""
    _, agent_id, _ = keys.parse(key)
    if agent_id is None:  # a control key: never matched by ``alive_all()``
        raise ValueError(f"key {key!r} names no agent")
    return agent_id


def _slot(session: zenoh.Session, keys: RunKeys) -> tuple[str, str]:
    # the zid, not the session: a Session takes no weak reference and a strong one would keep it open
    return str(session.info.zid()), keys.alive_all()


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
    slot = _slot(session, keys)
    alive: set[str] = set()  # what this watcher reports alive: alive_now on this session adds it

    def _callback(sample: zenoh.Sample) -> None:
        try:
            agent_id, up = _alive_id(keys, str(sample.key_expr)), sample.kind == zenoh.SampleKind.PUT
            with _watched_lock:  # before on_change: whoever saw the event finds it in alive_now
                (alive.add if up else alive.discard)(agent_id)
            on_change(agent_id, up)
        except Exception:  # an exception must not escape into Zenoh's thread
            log.exception("liveliness callback failed for %s", sample.key_expr)

    def _drop() -> None:
        with _watched_lock:
            rest = [s for s in _watched.get(slot, []) if s is not alive]
            if rest:
                _watched[slot] = rest
            else:
                _watched.pop(slot, None)

    with _watched_lock:  # registered first, so no event comes before it
        _watched.setdefault(slot, []).append(alive)
    try:
        handler = zenoh.handlers.Callback(_callback, _drop)
        return session.liveliness().declare_subscriber(keys.alive_all(), handler, history=history)
    except BaseException:
        _drop()
        raise


def alive_now(session: zenoh.Session, keys: RunKeys, timeout: float = 1.0) -> set[str]:
    """Agent ids whose token is alive now (blocks until all replies, at most ``timeout`` s).

    The replies of a liveliness query, plus what this session's open ``watch_alive``
    watchers report alive.  A client session that watches a token gets it in a query
    only from its own routing layer (the router's copy is dropped as already sent), and
    that local copy can reach the session after the router's final reply has closed the
    query (Zenoh 1.10): the query then misses exactly tokens a watcher already holds.
    """
    alive: set[str] = set()
    for reply in session.liveliness().get(keys.alive_all(), timeout=timeout):
        if reply.ok is not None:
            with contextlib.suppress(ValueError):
                alive.add(_alive_id(keys, str(reply.ok.key_expr)))
    with _watched_lock:
        for watched in _watched.get(_slot(session, keys), []):
            alive |= watched
    return alive
