"""HANES transport layer: keys, codec, sessions and fault injection.

This package knows nothing about control; ``hanes_agents`` builds on it, never the
other way round.
"""

from __future__ import annotations

import importlib
from typing import Any

# Exported lazily, so that ``import hanes_bus.faults`` (the simulator) does not pull in
# zenoh and asyncio.
_EXPORTS = {
    "AsyncInbox": "bridge",
    "CodecError": "codec",
    "Decoder": "codec",
    "Message": "codec",
    "SCHEMA_VERSION": "codec",
    "decode": "codec",
    "encode": "codec",
    "RunKeys": "keys",
    "new_run_id": "keys",
    "validate_id": "keys",
    "Delivery": "link",
    "LinkLayer": "link",
    "alive_now": "liveliness",
    "declare_alive": "liveliness",
    "watch_alive": "liveliness",
    "EmbeddedRouter": "session",
    "client_config": "session",
    "config_from_file": "session",
    "free_port": "session",
    "open_session": "session",
    "peer_config": "session",
    "router_config": "session",
}

# A literal list, so that linters and ``from hanes_bus import *`` see the names; it must
# name exactly the lazy exports above.
__all__ = [
    "SCHEMA_VERSION",
    "AsyncInbox",
    "CodecError",
    "Decoder",
    "Delivery",
    "EmbeddedRouter",
    "LinkLayer",
    "Message",
    "RunKeys",
    "alive_now",
    "client_config",
    "config_from_file",
    "declare_alive",
    "decode",
    "encode",
    "free_port",
    "new_run_id",
    "open_session",
    "peer_config",
    "router_config",
    "validate_id",
    "watch_alive",
]
assert sorted(__all__) == sorted(_EXPORTS), "__all__ and _EXPORTS disagree"


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
