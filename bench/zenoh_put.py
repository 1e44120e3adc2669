"""What a Zenoh ``put`` costs a Python process, and why it costs HANES's agents more.

    python bench/zenoh_put.py [--puts 5000]

One process puts 200-byte messages (``CongestionControl.BLOCK``, a client of one router on
127.0.0.1), with 200 us of busy work between puts (a step's own work), and times each
call, in four setups, interleaved:

* ``alone``: nothing else in the process;
* ``fifo``: the process also receives another process's stream (2 messages per put) into a
  FIFO channel, read with ``try_recv`` between puts (the minimal lockstep program's way);
* ``callback``: the same stream, delivered to a Python callback on Zenoh's thread (HANES's
  ``AsyncInbox.handler``, ``indirect=False``), with the switch interval HANES sets (100 us);
* ``callback, 5 ms``: the same with Python's default switch interval.

Prints the median and 90th percentile of the put call, and of the loop per put less the
work (the put and, with ``fifo``, taking in what arrived).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WORK_S = 200e-6

SENDER = r"""
import sys, time, zenoh
sys.path.insert(0, sys.argv[3])
from hanes_bus.session import client_config, open_session
s = open_session(client_config([sys.argv[1]]))
p = s.declare_publisher(f"putbench/{sys.argv[2]}/stream", congestion_control=zenoh.CongestionControl.BLOCK)
payload = bytes(200)
t_end = time.monotonic() + float(sys.argv[4])
while time.monotonic() < t_end:
    for _ in range(100):
        p.put(payload)
    time.sleep(0.001)  # about 50-100 k messages/s: more than the measured process takes in
s.close()
"""


def measure(endpoint: str, run: str, puts: int, setup: str) -> tuple[list[float], list[float]]:
    import zenoh

    from hanes_bus.session import client_config, open_session

    sys.setswitchinterval(0.005 if setup == "callback, 5 ms" else 1e-4)
    s = open_session(client_config([endpoint]))
    pub = s.declare_publisher(f"putbench/{run}/out", congestion_control=zenoh.CongestionControl.BLOCK)
    got = [0]
    sub = None
    sender = None
    if setup != "alone":
        if setup == "fifo":
            sub = s.declare_subscriber(f"putbench/{run}/stream", zenoh.handlers.FifoChannel(1 << 16))
        else:

            def on_sample(sample: zenoh.Sample) -> None:
                got[0] += len(sample.payload.to_bytes()) > 0

            sub = s.declare_subscriber(f"putbench/{run}/stream", zenoh.handlers.Callback(on_sample, indirect=False))
        sender = subprocess.Popen([sys.executable, "-c", SENDER, endpoint, run, str(ROOT), "30"])
        time.sleep(1.5)  # the stream flows
    payload = bytes(200)
    put_s, loop_s = [], []
    clock = time.perf_counter
    for _ in range(puts):
        t0 = clock()
        pub.put(payload)
        t1 = clock()
        while clock() - t1 < WORK_S:  # a step's own work, while the stream comes in
            pass
        if setup == "fifo":
            assert sub is not None
            while sub.try_recv() is not None:
                got[0] += 1
        loop_s.append(clock() - t0 - WORK_S)
        put_s.append(t1 - t0)
    if sender is not None:
        sender.kill()
        sender.wait()
    if sub is not None:
        sub.undeclare()
    s.close()
    return put_s, loop_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--puts", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    from hanes_bus.keys import new_run_id
    from hanes_bus.session import EmbeddedRouter

    setups = ("alone", "fifo", "callback", "callback, 5 ms")
    res: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in setups}
    with EmbeddedRouter() as router:
        for _ in range(args.repeat):
            for setup in setups:
                put_s, loop_s = measure(router.endpoint, new_run_id(), args.puts, setup)
                res[setup][0].extend(put_s)
                res[setup][1].extend(loop_s)
    print(f"{args.puts} puts x {args.repeat} per setup, interleaved; microseconds")
    print(f"{'setup':16s} {'put p50':>8s} {'put p90':>8s} {'loop p50':>9s} {'loop p90':>9s}")
    for setup, (put_s, loop_s) in res.items():
        q = lambda v, p: statistics.quantiles(v, n=10)[p] * 1e6  # noqa: E731
        print(
            f"{setup:16s} {statistics.median(put_s) * 1e6:8.1f} {q(put_s, 8):8.1f} "
            f"{statistics.median(loop_s) * 1e6:9.1f} {q(loop_s, 8):9.1f}"
        )


if __name__ == "__main__":
    main()
