"""The reference for HANES's lockstep runtime: the least a Python program on Zenoh does per step.

    python bench/reference_zenoh.py SCENARIO [--steps 2000] [--agents-per-process 1] [--plain] [--mesh]

The scenario's graph and linear agents (x' = Phi x + Gam u with a fixed feedback on the
local error, no hybrid logic, no faults), one process per group of agents, all clients of
one router on 127.0.0.1.  Each step a process publishes its agents' states (a struct
header and a float64 block) on one key, then takes its in-neighbours' messages of that
step from a FIFO channel with a blocking ``recv()`` (no callbacks, no asyncio), and
steps.  Prints the steps per second of the slowest process's loop (start-up excluded),
as ``bench/runtime.py`` does for HANES, and the CPU time per process and step.

``--plain``: the least work at all, the step in plain Python floats (no numpy: a struct
unpack into floats, the local error, u = -K e and the flow as sums of products), so the
figure is what Zenoh, the router and one Python loop per process cost.

``--mesh``: the processes are Zenoh peers connected to each other directly (each listens on
its own loopback port), so a message takes one hop instead of two through the router; the
router only starts them.  The fastest transport a Python program on Zenoh has here, to say
what a target set against another runtime would ask of HANES.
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

HEADER = struct.Struct("<qi")  # step, sender process


def linear_step(plant, K, x, mine: list[int]) -> None:
    """One step of ``mine``'s agents, in place: u = -K e on the local error, x <- Phi x + Gam u.
    Shared by the references (this one, bench/reference_zmq.py), so they do the same work."""
    import numpy as np

    e = plant.s[mine, None] * x[mine] - np.einsum("iq,iqn->in", plant.nbr_w[mine], x[plant.nbr[mine]])
    u = -np.einsum("imn,in->im", K[mine], e)
    x[mine] = np.einsum("inj,ij->in", plant.Phi[mine], x[mine]) + np.einsum("inm,im->in", plant.Gam[mine], u)


def plain_step(coef: dict[int, tuple], xs: dict[int, list[float]], mine: list[int]) -> None:
    """``linear_step`` in plain floats, in place on ``xs`` (agent -> its state as a list);
    ``coef`` from :func:`plain_coefficients`."""
    for i in mine:
        s_i, nbrs, Phi, Gam, K = coef[i]
        xi = xs[i]
        e = [s_i * v for v in xi]
        for j, w in nbrs:
            xj = xs[j]
            e = [a - w * b for a, b in zip(e, xj, strict=True)]
        u = [-sum(kr * ea for kr, ea in zip(row, e, strict=True)) for row in K]
        xs[i] = [
            sum(p * v for p, v in zip(prow, xi, strict=True)) + sum(g * uu for g, uu in zip(grow, u, strict=True))
            for prow, grow in zip(Phi, Gam, strict=True)
        ]


def plain_coefficients(plant, K, mine: list[int]) -> dict[int, tuple]:
    """Per agent of ``mine``: (s_i, [(neighbour, weight)], Phi_i, Gam_i, K_i) as Python floats and lists."""
    out = {}
    for i in mine:
        nbrs = [(int(j), float(w)) for j, w in zip(plant.nbr[i], plant.nbr_w[i], strict=True) if w != 0.0]
        out[i] = (float(plant.s[i]), nbrs, plant.Phi[i].tolist(), plant.Gam[i].tolist(), K[i].tolist())
    return out


def setup(scenario: Path, per: int, child: int) -> tuple:
    """A reference process's view of the run: the scenario and plant, the groups of ``per``
    agents, its own (``mine``), the processes it hears (``senders``), every agent's state as
    it knows it (``x``, from x0) and the fixed feedback ``K``.  Shared by the references."""
    import numpy as np

    from hanes_agents.agent import build_plant
    from hanes_agents.scenario import load_scenario

    sc = load_scenario(scenario)
    plant = build_plant(sc)
    groups = [list(range(g, min(sc.N, g + per))) for g in range(0, sc.N, per)]
    mine = groups[child]
    where = {i: g for g, grp in enumerate(groups) for i in grp}
    senders = sorted({where[int(j)] for i in mine for j in plant.in_links(i)} - {child})
    x = np.array([a.x0 for a in sc.agents], dtype=float)
    K = np.array([0.5 * np.ones((sc.m, sc.n)) for _ in range(sc.N)])  # a fixed feedback: the work, not its value
    return sc, plant, groups, mine, senders, x, K


def child(args: argparse.Namespace) -> None:
    import numpy as np
    import zenoh

    from hanes_bus.session import client_config, open_session, peer_config

    sc, plant, groups, mine, senders, x, K = setup(args.scenario, args.agents_per_process, args.child)
    n = sc.n
    if args.mesh:  # a peer of every other process: one hop
        ports = [int(p) for p in args.mesh.split(",")]
        others = [f"tcp/127.0.0.1:{p}" for g, p in enumerate(ports) if g != args.child]
        s = open_session(peer_config([args.connect, *others], listen=[f"tcp/127.0.0.1:{ports[args.child]}"]))
    else:
        s = open_session(client_config([args.connect]))
    pub = s.declare_publisher(f"ref/{args.run}/{args.child}", congestion_control=zenoh.CongestionControl.BLOCK)
    subs = [s.declare_subscriber(f"ref/{args.run}/{g}", zenoh.handlers.FifoChannel(args.steps + 16)) for g in senders]
    ready = s.declare_publisher(f"ref/{args.run}/ready/{args.child}")
    go = s.declare_subscriber(f"ref/{args.run}/go", zenoh.handlers.FifoChannel(4))
    while True:  # the start: every process subscribed
        ready.put(b"r")
        if go.try_recv() is not None:
            break
        time.sleep(0.02)
    t0, cpu0 = time.perf_counter(), time.process_time()
    if args.plain:
        coef = plain_coefficients(plant, K, mine)
        xs = {j: [float(v) for v in x[j]] for j in range(sc.N)}
        mine_floats = struct.Struct(f"<{len(mine) * n}d")
        floats = {g: struct.Struct(f"<{len(groups[g]) * n}d") for g in senders}
        for k in range(args.steps):
            pub.put(HEADER.pack(k, args.child) + mine_floats.pack(*(v for i in mine for v in xs[i])))
            for g, sub in zip(senders, subs, strict=True):
                data = sub.recv().payload.to_bytes()
                step, _ = HEADER.unpack_from(data)
                assert step == k, (step, k)
                vals = floats[g].unpack_from(data, HEADER.size)
                for q, j in enumerate(groups[g]):
                    xs[j] = list(vals[q * n : (q + 1) * n])
            plain_step(coef, xs, mine)
    else:
        for k in range(args.steps):
            pub.put(HEADER.pack(k, args.child) + x[mine].tobytes())
            for sub in subs:  # one message per sender and step, in order (FIFO, one router)
                data = bytes(sub.recv().payload.to_bytes())
                step, g = HEADER.unpack_from(data)
                assert step == k, (step, k)
                x[groups[g]] = np.frombuffer(data, dtype=np.float64, offset=HEADER.size).reshape(len(groups[g]), n)
            linear_step(plant, K, x, mine)
    loop_s, cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    print(json.dumps({"loop_s": loop_s, "cpu_s": cpu_s, "steps": args.steps}), flush=True)
    s.close()


def collect(kids: list[subprocess.Popen], timeout: float = 600.0) -> list[dict]:
    """Each child's last stdout line as JSON; a child that fails ends the others at once
    (they would wait for its messages until the timeout)."""
    deadline = time.monotonic() + timeout
    while any(k.poll() is None for k in kids):
        failed = next((k for k in kids if k.poll() not in (None, 0)), None)
        if failed is not None or time.monotonic() > deadline:
            for k in kids:
                k.kill()
            raise SystemExit(
                f"reference child {failed.args if failed else 'timeout'} failed: status {failed and failed.returncode}"
            )
        time.sleep(0.05)
    return [json.loads(k.communicate()[0].strip().splitlines()[-1]) for k in kids]


def lockstep(
    scenario: Path, steps: int, per: int, plain: bool = False, cpu: list[float] | None = None, mesh: bool = False
) -> float:
    """Steps per second of the slowest process (the reference's lockstep over ``scenario``;
    ``plain``: the step in plain floats; ``mesh``: peers connected directly); ``cpu``, if
    given, gets each process's CPU seconds per step."""
    import zenoh

    from hanes_agents.scenario import load_scenario
    from hanes_bus.keys import new_run_id
    from hanes_bus.session import EmbeddedRouter, client_config, open_session

    sc = load_scenario(scenario)
    procs = -(-sc.N // per)
    run = new_run_id()
    with EmbeddedRouter() as router:
        s = open_session(client_config([router.endpoint]))
        seen: set[str] = set()
        sub = s.declare_subscriber(f"ref/{run}/ready/*", lambda smp: seen.add(str(smp.key_expr)))
        argv = [sys.executable, __file__, str(scenario), "--steps", str(steps), "--agents-per-process", str(per)]
        argv += ["--plain"] if plain else []
        if mesh:
            argv += ["--mesh", ",".join(map(str, _free_ports(procs)))]
        kids = [
            subprocess.Popen(
                [*argv, "--child", str(g), "--connect", router.endpoint, "--run", run],
                stdout=subprocess.PIPE,
                text=True,
                cwd=ROOT,
            )
            for g in range(procs)
        ]
        try:
            deadline = time.monotonic() + 120
            while len(seen) < procs and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)  # every subscription through the router
            go = s.declare_publisher(f"ref/{run}/go", congestion_control=zenoh.CongestionControl.BLOCK)
            go.put(b"go")
            outs = collect(kids)
        finally:
            for k in kids:
                if k.poll() is None:
                    k.kill()
                    k.wait()
            sub.undeclare()
            s.close()
    if cpu is not None:
        cpu.extend(o["cpu_s"] / steps for o in outs)
    return steps / max(o["loop_s"] for o in outs)


def _free_ports(count: int) -> list[int]:
    """Loopback ports free now, one per process (bound once to learn them, then released)."""
    import socket

    socks = [socket.socket() for _ in range(count)]
    try:
        for so in socks:
            so.bind(("127.0.0.1", 0))
        return [so.getsockname()[1] for so in socks]
    finally:
        for so in socks:
            so.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--agents-per-process", type=int, default=1)
    ap.add_argument("--plain", action="store_true", help="the step in plain Python floats (the least work)")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    ap.add_argument("--run", help=argparse.SUPPRESS)
    ap.add_argument("--mesh", nargs="?", const="auto", default="", help="peers connected directly: one hop")
    args = ap.parse_args()
    if args.child is not None:
        child(args)
        return
    cpu: list[float] = []
    rate = lockstep(args.scenario, args.steps, args.agents_per_process, args.plain, cpu, mesh=bool(args.mesh))
    what = ("plain floats" if args.plain else "numpy step") + (", peer mesh" if args.mesh else ", router clients")
    print(
        f"reference lockstep ({what}), {args.scenario.name}, {args.agents_per_process} agents a process: "
        f"{rate:.0f} steps/s, {max(cpu) * 1e6:.0f} us CPU per process and step (the most)"
    )


if __name__ == "__main__":
    main()
