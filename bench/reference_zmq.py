"""A second reference for HANES's lockstep runtime: the same loop as bench/reference_zenoh.py on pyzmq.

    python bench/reference_zmq.py SCENARIO [--steps 2000] [--agents-per-process 1]

The scenario's graph and linear agents (bench/reference_zenoh.py's ``linear_step``), one
process per group of agents.  Each process binds a PUB socket on 127.0.0.1 and connects
one SUB socket to each in-neighbour process's PUB (brokerless, so one hop where Zenoh's
clients take two through the router).  Each step it publishes its agents' states (a struct
header and a float64 block), takes its in-neighbours' messages of that step with blocking
``recv()``, and steps.  Before the first step every process sends probes until each of its
subscribers has heard every sender (ZeroMQ's slow joiner: a PUB drops what it sends before a
subscriber is connected), then waits for "go".  Prints the steps per second of the slowest
process's loop, start-up excluded.  pyzmq is a bench-only extra (pip install '.[bench]').
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

HEADER = struct.Struct("<qi")  # step (-1: a probe before the start), sender process


def child(args: argparse.Namespace) -> None:
    import numpy as np
    import zmq
    from reference_zenoh import linear_step, setup

    sc, plant, groups, mine, senders, x, K = setup(args.scenario, args.agents_per_process, args.child)
    n = sc.n
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 0)  # lockstep bounds what is in flight; never drop
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    ctl = ctx.socket(zmq.DEALER)  # to the parent: my port, "ready"; from it: the ports, "go"
    ctl.connect(args.connect)
    ctl.send_json({"child": args.child, "port": port})
    ports = ctl.recv_json()
    subs = []
    for g in senders:
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.RCVHWM, 0)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(f"tcp://127.0.0.1:{ports[str(g)]}")
        subs.append(sub)
    poller = zmq.Poller()
    for sock in (*subs, ctl):
        poller.register(sock, zmq.POLLIN)
    heard: set[int] = set()
    early: list[list[bytes]] = [[] for _ in subs]  # step messages of senders that got "go" first
    said_ready = False
    while True:  # probes until every sender is heard, then "ready"; the start is the parent's "go"
        pub.send(HEADER.pack(-1, args.child))
        events = dict(poller.poll(20))
        for i, sub in enumerate(subs):
            while events.get(sub) and sub.poll(0):
                data = sub.recv()
                heard.add(i)
                if HEADER.unpack_from(data)[0] >= 0:
                    early[i].append(data)
        if len(heard) == len(subs) and not said_ready:
            ctl.send_json({"ready": args.child})
            said_ready = True
        if events.get(ctl) and ctl.recv_json().get("go"):
            break
    t0 = time.perf_counter()
    for k in range(args.steps):
        pub.send(HEADER.pack(k, args.child) + x[mine].tobytes())
        for i, sub in enumerate(subs):  # one message per sender and step, in order (one TCP connection each)
            while True:
                data = early[i].pop(0) if early[i] else sub.recv()
                step, g = HEADER.unpack_from(data)
                if step >= 0:  # the probes sent before "go" come first
                    break
            assert step == k, (step, k)
            x[groups[g]] = np.frombuffer(data, dtype=np.float64, offset=HEADER.size).reshape(len(groups[g]), n)
        linear_step(plant, K, x, mine)
    loop_s = time.perf_counter() - t0
    print(json.dumps({"loop_s": loop_s, "steps": args.steps}), flush=True)
    ctx.destroy(linger=0)


def lockstep(scenario: Path, steps: int, per: int) -> float:
    """Steps per second of the slowest process (this reference's lockstep over ``scenario``)."""
    import zmq
    from reference_zenoh import collect

    from hanes_agents.scenario import load_scenario

    sc = load_scenario(scenario)
    procs = -(-sc.N // per)
    ctx = zmq.Context()
    ctl = ctx.socket(zmq.ROUTER)
    endpoint = f"tcp://127.0.0.1:{ctl.bind_to_random_port('tcp://127.0.0.1')}"
    argv = [sys.executable, __file__, str(scenario), "--steps", str(steps), "--agents-per-process", str(per)]
    kids = [
        subprocess.Popen([*argv, "--child", str(g), "--connect", endpoint], stdout=subprocess.PIPE, text=True, cwd=ROOT)
        for g in range(procs)
    ]
    try:
        if not ctl.poll(120_000):
            raise SystemExit("reference_zmq: no child reported its port")
        peers, ports = {}, {}
        while len(ports) < procs:  # every child's port, then everybody gets all of them
            ident, msg = ctl.recv_multipart()
            got = json.loads(msg)
            peers[got["child"]], ports[str(got["child"])] = ident, got["port"]
        for ident in peers.values():
            ctl.send_multipart([ident, json.dumps(ports).encode()])
        ready: set[int] = set()
        while len(ready) < procs:
            if not ctl.poll(120_000):
                raise SystemExit(f"reference_zmq: only {len(ready)} of {procs} children ready")
            ready.add(json.loads(ctl.recv_multipart()[1])["ready"])
        for ident in peers.values():
            ctl.send_multipart([ident, b'{"go": true}'])
        outs = collect(kids)
    finally:
        for k in kids:
            if k.poll() is None:
                k.kill()
                k.wait()
        ctx.destroy(linger=0)
    return steps / max(o["loop_s"] for o in outs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--agents-per-process", type=int, default=1)
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        child(args)
        return
    rate = lockstep(args.scenario, args.steps, args.agents_per_process)
    print(
        f"pyzmq reference lockstep, {args.scenario.name}, {args.agents_per_process} agents a process: {rate:.0f} steps/s"
    )


if __name__ == "__main__":
    main()
