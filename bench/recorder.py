"""Recorder throughput: can `hanes record` keep up with N = 64 agents, and how close does it
come to raw ``send_columns``?

    python bench/recorder.py [--seconds 5] [--rate 1000]

A publisher process plays 4 hosts x 16 agents (n = 2, m = 1), each host sending one
telemetry message per step (x, u, e, V of its 16 agents) at ``--rate`` steps per second
(``--rate 0``: as fast as it can), through an embedded router to a real `hanes record`
process.  Prints the scalars per second the recorder filed and wrote, end to end (from
the first message sent to the file closed), its largest backlog (messages received but
not yet filed), how long after the last message it finished, the ledger's missing count
and the file size.

Then the reference, side by side: the same scalars written by raw ``send_columns`` calls
(one per agent and series, at the recorder's own chunking: the steps it wrote per flush)
into a file, end to end, and the ratio recorder / raw.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PUBLISHER = r"""
import sys, time, numpy as np, zenoh
from hanes_bus import codec
from hanes_bus.keys import RunKeys
from hanes_bus.session import client_config, open_session
ep, run, steps, rate = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
keys = RunKeys(run)
s = open_session(client_config([ep]))
hosts = [[f"a{h * 16 + q}" for q in range(16)] for h in range(4)]
pubs = [s.declare_publisher(keys.host(ids[0], "record"), congestion_control=zenoh.CongestionControl.BLOCK) for ids in hosts]
stop = s.declare_publisher(keys.control("stop"), congestion_control=zenoh.CongestionControl.BLOCK)
rng = np.random.default_rng(0)
time.sleep(0.5)
t0 = time.perf_counter()
for k in range(steps):
    for h, (ids, p) in enumerate(zip(hosts, pubs)):
        body = {"ids": ids, "x": rng.normal(size=(16, 2)), "u": rng.normal(size=(16, 1)), "e": rng.normal(size=(16, 2)), "V": rng.random(16)}
        p.put(codec.encode("record", ids[0], k + 1, k, k * 0.01, body))
    lag = t0 + (k + 1) / rate - time.perf_counter() if rate > 0 else 0.0
    if lag > 0:
        time.sleep(lag)
sent_s = time.perf_counter() - t0
# the launcher's stop ends the recording (a result message must carry a whole run's series)
stop.put(codec.encode("stop", "launcher", 1, steps, 0.0, {}))
print(sent_s, time.time(), time.time() - sent_s, flush=True)
time.sleep(0.5)
s.close()
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--seconds", type=float, default=5.0, help="how long to publish (default 5; with --rate 0, 1000 steps each)"
    )
    ap.add_argument(
        "--rate", type=float, default=1000.0, help="steps per second (default 1000; 0: as fast as possible)"
    )
    args = ap.parse_args()
    from hanes_agents.scenario import random_graph_scenario
    from hanes_bus.keys import new_run_id
    from hanes_bus.session import EmbeddedRouter

    steps = int(args.seconds * args.rate) if args.rate > 0 else int(args.seconds * 1000)  # 1000 steps a "second"
    tmp = Path(tempfile.mkdtemp(prefix="hanes-bench-rec-"))
    scen = tmp / "r64.toml"
    scen.write_text(random_graph_scenario(64, seed=3, t_final=(steps - 1) * 0.01))
    out = tmp / "bench.rrd"
    run = new_run_id()
    with EmbeddedRouter() as router:
        rec = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hanes_agents.cli",
                "record",
                str(scen),
                "--out",
                str(out),
                "--run",
                run,
                "--connect",
                router.endpoint,
            ],
            cwd=ROOT,
        )
        time.sleep(2.0)  # recorder subscribed
        pub = subprocess.run(
            [sys.executable, "-c", PUBLISHER, router.endpoint, run, str(steps), str(args.rate)],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        if pub.returncode != 0:
            raise SystemExit(pub.stderr)
        sent_s, t_last, t_first = map(float, pub.stdout.split())
        rec.wait(timeout=300)
        t_done = time.time()
    ledger = json.loads(Path(str(out) + ".ledger.json").read_text())
    scalars = ledger["samples"] * (2 + 1 + 2 + 1)
    end_to_end = scalars / (t_done - t_first)
    target = f"target {args.rate:.0f}" if args.rate > 0 else "as fast as possible"
    print(f"published {steps} steps x 64 agents in {sent_s:.2f} s ({steps / sent_s:.0f} steps/s, {target})")
    print(
        f"recorder: {ledger['samples']} samples = {scalars} scalars, {end_to_end / 1e3:.0f} k scalars/s end to end "
        f"({t_done - t_first:.2f} s from the first message to the file closed; {ledger['flushes']} flushes)"
    )
    print(
        f"  largest backlog {ledger['max_backlog']} messages ({ledger['max_backlog'] / 4:.0f} steps); finished {t_done - t_last:.2f} s after the last message"
    )
    print(
        f"  ledger: received {ledger['received']}, missing {ledger['missing']}; file {out.stat().st_size / 1e6:.1f} MB"
    )
    chunk = max(1, round(steps / max(1, ledger["flushes"])))
    raw = raw_send_columns(tmp / "raw.rrd", steps, chunk)
    print(
        f"raw send_columns, the same {scalars} scalars in chunks of {chunk} steps: {raw / 1e3:.0f} k scalars/s end to end"
    )
    print(f"recorder / raw = {end_to_end / raw:.2f}")


def raw_send_columns(path: Path, steps: int, chunk: int) -> float:
    """Scalars per second of bare ``send_columns`` writes of 64 agents' x, u, e, V (one call per
    agent, series and chunk, on the recorder's timelines) into a file, until it is closed."""
    import numpy as np
    import rerun as rr

    rng = np.random.default_rng(0)
    shapes = {"x": 2, "u": 1, "e": 2, "V": 1}
    data = {leaf: rng.normal(size=(steps, 64, d)) for leaf, d in shapes.items()}
    t0 = time.perf_counter()
    rec = rr.RecordingStream("hanes-bench-raw", make_default=False, make_thread_default=False)
    rec.save(path)
    for k0 in range(0, steps, chunk):
        s = np.arange(k0, min(steps, k0 + chunk))
        idx = [
            rr.TimeColumn("step", sequence=s),
            rr.TimeColumn("sim_time", duration=s * 0.01),
            rr.TimeColumn("jump", sequence=np.zeros(len(s), dtype=np.int64)),
            rr.TimeColumn("wall_time", timestamp=1.7e9 + s * 1e-3),
        ]
        for i in range(64):
            for leaf in shapes:
                vals = np.ascontiguousarray(data[leaf][s, i])
                rr.send_columns(
                    f"/agents/a{i}/{leaf}", indexes=idx, columns=rr.Scalars.columns(scalars=vals), recording=rec
                )
    rec.flush()
    rec.disconnect()
    return steps * 64 * sum(shapes.values()) / (time.perf_counter() - t0)


if __name__ == "__main__":
    main()
