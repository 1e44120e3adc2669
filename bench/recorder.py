"""Recorder throughput: can `hanes record` keep up with N = 64 agents, and how close does it
come to raw ``send_columns``?

    python bench/recorder.py [--seconds 5] [--rate 0] [--batch 20]

A publisher process plays 4 processes x 16 agents (n = 2, m = 1, a random graph), sending
the telemetry records agent processes send (:mod:`hanes_agents.runtime.telemetry`: a record
of ``--batch`` steps per process, which is what a process at 1000 steps/s sends every 20 ms),
through an embedded router to a real `hanes record` process, at ``--rate`` steps per second
(default 0: as fast as it can, the records encoded beforehand).  Prints the scalars per
second the recorder filed and wrote, end to end (from the first record sent to the file
closed), its largest backlog, how long after the last record it finished, the ledger's
missing count and the file size.

Then the reference, side by side: the same series, with the same values' shapes, written by
raw ``send_columns`` calls (one per entity and chunk, at the recorder's own chunking: the
steps it wrote per flush) into a file, end to end, and the ratio recorder / raw.  The series
are every one the recorder writes per agent and step (x, u, e, V, mode, the held values and
their ages, e_true and |e|); the ratio is also given for x, u, e and V alone.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RECORD = [sys.executable, "-m", "hanes_agents.cli", "record"]
PUBLISHER = r"""
import sys, time, numpy as np, zenoh
from hanes_bus import codec
from hanes_bus.keys import RECORDER_ID, RunKeys
from hanes_bus.liveliness import alive_now
from hanes_bus.session import client_config, open_session
from hanes_agents.runtime.telemetry import RecordLayout
from hanes_agents.scenario import load_scenario
ep, run, steps, rate, scen, batch = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), sys.argv[5], int(sys.argv[6])
keys = RunKeys(run)
layout = RecordLayout.of(load_scenario(scen))
s = open_session(client_config([ep]))
hosts = [[f"a{h * 16 + q}" for q in range(16)] for h in range(4)]
pubs = [s.declare_publisher(keys.host(ids[0], "record"), congestion_control=zenoh.CongestionControl.BLOCK) for ids in hosts]
stop = s.declare_publisher(keys.control("stop"), congestion_control=zenoh.CongestionControl.BLOCK)
rng = np.random.default_rng(0)
D = layout.slots
records = []  # (last step, one record per process)
for k0 in range(0, steps, batch):
    S = min(batch, steps - k0)
    out = []
    for ids in hosts:
        rows = np.stack([layout.pack({"x": rng.normal(size=(16, 2)), "u": rng.normal(size=(16, 1)),
                                      "e": rng.normal(size=(16, 2)), "V": rng.random(16), "mode": np.zeros(16),
                                      "broadcast": rng.random(16) < 0.2, "wall": np.full(16, 1.7e9 + k * 1e-3),
                                      "held": rng.normal(size=(16, D, 2)), "held_step": np.full((16, D), k - 1)})
                         for k in range(k0, k0 + S)])
        body = {"ids": ids, "first": k0, "rows": rows, "drops": [], "delays": []}
        out.append(codec.encode("record", ids[0], k0 + 1, k0 + S - 1, (k0 + S - 1) * 0.01, body))
    records.append((k0 + S - 1, out))
deadline = time.monotonic() + 60
while RECORDER_ID not in alive_now(s, keys) and time.monotonic() < deadline:  # it has subscribed
    time.sleep(0.1)
time.sleep(0.3)  # its subscriptions reach the router
t0 = time.perf_counter()
w0 = time.time()
for last, out in records:
    for p, data in zip(pubs, out):
        p.put(data)
    lag = t0 + (last + 1) / rate - time.perf_counter() if rate > 0 else 0.0
    if lag > 0:
        time.sleep(lag)
sent_s = time.perf_counter() - t0
# the launcher's stop ends the recording (a result message must carry a whole run's series)
stop.put(codec.encode("stop", "launcher", 1, steps, 0.0, {}))
print(sent_s, time.time(), w0, len(records) * len(pubs), flush=True)
time.sleep(0.5)
s.close()
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="steps to publish, in seconds of 1000 steps (default 5)")
    ap.add_argument("--rate", type=float, default=0.0, help="steps per second (default 0: as fast as possible)")
    ap.add_argument("--batch", type=int, default=20, help="steps per record (default 20: a process at 1000 steps/s)")
    ap.add_argument("--repeat", type=int, default=3, help="recorder and raw runs, interleaved (default 3)")
    args = ap.parse_args()
    from hanes_agents.recording import layout as L
    from hanes_agents.scenario import load_scenario, random_graph_scenario

    steps = int(args.seconds * 1000)
    tmp = Path(tempfile.mkdtemp(prefix="hanes-bench-rec-"))
    scen = tmp / "r64.toml"
    scen.write_text(random_graph_scenario(64, seed=3, t_final=(steps - 1) * 0.01))
    sc = load_scenario(scen)
    degree = [len(L.in_neighbours(sc, i)) for i in range(sc.N)]
    core = 2 + 1 + 2 + 1  # x, u, e, V
    per_step = sum(core + 1 + 3 * d + 2 + 1 for d in degree)  # + mode, held (n = 2) and ages, e_true, |e|
    print(
        f"{steps} steps x 64 agents in records of {args.batch} steps, "
        + (f"paced at {args.rate:.0f} steps/s" if args.rate > 0 else "as fast as possible")
        + f"; {steps * per_step} scalars in all ({steps * core * sc.N} of x, u, e, V)"
    )
    ratios, core_ratios = [], []
    for r in range(args.repeat):
        wall, chunk = trial(args, scen, steps, tmp / f"bench{r}.rrd", per_step)
        raw_all = raw_send_columns(tmp / "raw.rrd", steps, chunk, degree, everything=True)
        raw_core = raw_send_columns(tmp / "raw-core.rrd", steps, chunk, degree, everything=False)
        print(
            f"  raw send_columns, the same series in chunks of {chunk} steps: "
            f"{steps * per_step / raw_all / 1e3:.0f} k scalars/s ({raw_all:.2f} s); x, u, e, V alone: "
            f"{steps * core * sc.N / raw_core / 1e3:.0f} k ({raw_core:.2f} s)"
        )
        ratios.append(raw_all / wall)
        core_ratios.append(raw_core / wall)
        if args.rate == 0:
            print(f"  recorder / raw = {ratios[-1]:.2f}")
    if args.rate > 0:  # the ratio is bounded by the publishing time; what counts is keeping up
        print("paced: see 'finished ... after the last record' (run with --rate 0 for the ratio)")
        return
    print(
        f"recorder / raw, median of {args.repeat}: {statistics.median(ratios):.2f} (range {min(ratios):.2f} to "
        f"{max(ratios):.2f}) writing the same series; {statistics.median(core_ratios):.2f} against raw writing "
        f"x, u, e, V only ({per_step / (core * sc.N):.1f}x fewer scalars than the recorder writes)"
    )


def trial(args: argparse.Namespace, scen: Path, steps: int, out: Path, per_step: int) -> tuple[float, int]:
    """One recorder run: its end-to-end seconds, and the steps it wrote per flush."""
    from hanes_bus.keys import new_run_id
    from hanes_bus.session import EmbeddedRouter

    run = new_run_id()
    with EmbeddedRouter() as router:
        rec = subprocess.Popen(
            [*RECORD, str(scen), "--out", str(out), "--run", run, "--connect", router.endpoint],
            cwd=ROOT,
        )
        pub_args = [router.endpoint, run, str(steps), str(args.rate), str(scen), str(args.batch)]
        pub = subprocess.run([sys.executable, "-c", PUBLISHER, *pub_args], capture_output=True, text=True, cwd=ROOT)
        if pub.returncode != 0:
            raise SystemExit(pub.stderr)
        sent_s, t_last, t_first, _ = map(float, pub.stdout.split())
        rec.wait(timeout=600)
        t_exit = time.time()
    t_done = out.stat().st_mtime  # the file's last write: its footer, as the recorder closed it
    ledger = json.loads(Path(str(out) + ".ledger.json").read_text())
    assert ledger["samples"] == steps * 64 and ledger["missing"] == 0, ledger
    wall = t_done - t_first
    busy = ledger["busy"]
    print(
        f"recorder: {steps * per_step / wall / 1e3:.0f} k scalars/s end to end ({wall:.2f} s from the first record "
        f"to the file closed, {t_exit - t_done:.2f} s more to exit; published in {sent_s:.2f} s); finished "
        f"{t_done - t_last:.2f} s after the last record; main thread {busy['filing_s']:.2f} s filing, "
        f"{busy['flushing_s']:.2f} s in {ledger['flushes']} flushes; largest backlog {ledger['max_backlog']} records; "
        f"missing {ledger['missing']}; file {out.stat().st_size / 1e6:.0f} MB"
    )
    return wall, max(1, round(steps / max(1, ledger["flushes"])))


def raw_send_columns(path: Path, steps: int, chunk: int, degree: list[int], everything: bool) -> float:
    """Seconds for bare ``send_columns`` writes of 64 agents' series (one call per entity and
    chunk, on the recorder's timelines) into a file, until it is closed."""
    import numpy as np
    import rerun as rr

    rng = np.random.default_rng(0)
    shapes = {"x": 2, "u": 1, "e": 2, "V": 1}
    if everything:
        shapes |= {"mode": 1, "e_true": 2, "e_norm": 1}
    data = {leaf: rng.normal(size=(steps, 64, d)) for leaf, d in shapes.items()}
    held = [rng.normal(size=(steps, d, 2)) for d in degree] if everything else []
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

        def send(entity: str, vals: np.ndarray) -> None:
            rr.send_columns(entity, indexes=idx, columns=rr.Scalars.columns(scalars=vals), recording=rec)  # noqa: B023

        for i in range(64):
            for leaf in shapes:
                send(f"/agents/a{i}/{leaf}", np.ascontiguousarray(data[leaf][s, i]))
            if everything and degree[i]:
                send(f"/agents/a{i}/held", np.ascontiguousarray(held[i][s].reshape(len(s), -1)))
                send(f"/agents/a{i}/held_age", np.ascontiguousarray(held[i][s, :, 0]))
    rec.flush()
    rec.disconnect()
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
