"""``hanes router``: a Zenoh router in a Python session, for runs that span machines.

zenohd is not on PyPI; a session in router mode is the same router.  It listens where it
is told (``--listen`` or the config file's ``listen/endpoints``), optionally connects to
other routers, and runs until SIGINT or SIGTERM.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from hanes_bus.session import open_session, router_config


def run_router(
    listen: Sequence[str],
    connect: Sequence[str] = (),
    config: Path | None = None,
    lease_ms: int | None = None,
    ready_file: Path | None = None,
) -> int:
    cfg = router_config(listen, lease_ms=lease_ms, file=config, connect=connect)
    where = json.loads(cfg.get_json("listen/endpoints"))
    if not where:
        print(
            "hanes: error: router: nowhere to listen: give --listen ENDPOINT or listen/endpoints in --config",
            file=sys.stderr,
        )
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(cfg)
    try:
        print(
            f"hanes router: listening on {', '.join(where)} (zid {session.zid()}); Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        if ready_file is not None:
            ready_file.write_text("\n".join(where) + "\n")
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    print("hanes router: stopped", file=sys.stderr)
    return 0
