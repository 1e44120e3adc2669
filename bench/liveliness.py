"""How soon a watcher sees a process's liveliness token vanish: killed (SIGKILL) and hung (SIGSTOP).

A router on 127.0.0.1, a watching client, and a child process that declares a token with a
given lease; the child is then killed or stopped, and the time until the watcher is told is
printed, ``--repeat`` times per case:

    python bench/liveliness.py [--leases 200,500,10000] [--repeat 3]

A killed process closes its socket, so its token goes at once; a stopped one keeps it open,
and only its lease (``transport/link/tx/lease``, the one its own session announced) ends it.
Exit 0 whatever the figures (it measures, it does not judge).
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import subprocess
import sys
import time

import zenoh

from hanes_bus.keys import RunKeys
from hanes_bus.liveliness import watch_alive
from hanes_bus.session import client_config, free_port, open_session, router_config

CHILD = """
import sys
from hanes_bus.keys import RunKeys
from hanes_bus.liveliness import declare_alive
from hanes_bus.session import client_config, open_session
endpoint, lease = sys.argv[1], int(sys.argv[2])
s = open_session(client_config([endpoint], lease_ms=lease))
token = declare_alive(s, RunKeys("bench"), "7")
print("ready", flush=True)
sys.stdin.read()
"""


def once(endpoint: str, watcher: zenoh.Session, lease: int, sig: int) -> float:
    """Seconds from the signal to the watcher's news that the token went."""
    events: queue.Queue[tuple[str, bool]] = queue.Queue()
    sub = watch_alive(watcher, RunKeys("bench"), lambda a, alive: events.put((a, alive)))
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, endpoint, str(lease)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        while events.get(timeout=10) != ("7", True):
            pass
        t0 = time.monotonic()
        os.kill(child.pid, sig)
        while events.get(timeout=lease / 1000 * 3 + 10) != ("7", False):
            pass
        return time.monotonic() - t0
    finally:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait()
        sub.undeclare()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--leases", default="200,500,10000", help="leases to try, ms (default 200,500,10000)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(router_config([endpoint]))
    watcher = open_session(client_config([endpoint]))
    try:
        kills = [once(endpoint, watcher, 10_000, signal.SIGKILL) for _ in range(args.repeat)]
        print(f"SIGKILL: the token vanished after {', '.join(f'{1000 * t:.1f} ms' for t in kills)}", flush=True)
        for lease in (int(x) for x in args.leases.split(",")):
            stops = [once(endpoint, watcher, lease, signal.SIGSTOP) for _ in range(args.repeat)]
            said = ", ".join(f"{t:.2f} s ({1000 * t / lease:.2f} lease)" for t in stops)
            print(f"SIGSTOP, lease {lease} ms: the token vanished after {said}", flush=True)
    finally:
        watcher.close()
        router.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
