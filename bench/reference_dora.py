"""The dora-rs reference for HANES's lockstep runtime: the same work as ``reference_zenoh.py``
in a dora-rs 1.1 dataflow, one Python node per agent.

    pip install '.[bench]'                   # dora-rs and its CLI (bench-only)
    python bench/reference_dora.py SCENARIO [--steps 2000] [--numpy]

The step is ``reference_zenoh.plain_step``'s, in plain Python floats (the least work, as
``reference_zenoh.py --plain``); ``--numpy``: the former numpy step instead.

Writes a dataflow (a node per agent; node ``a<j>`` outputs ``x``; each node takes its
in-neighbours' ``x`` with a queue for the whole run and backpressure, and every node's
``done`` so that nobody exits before the others have finished), runs it with ``dora run``,
and prints the steps per second of the slowest node's loop (start-up excluded).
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


def node_main(args: argparse.Namespace) -> None:
    import numpy as np
    from dora import Node

    from hanes_agents.agent import build_plant
    from hanes_agents.scenario import load_scenario

    sc = load_scenario(args.scenario)
    plant = build_plant(sc)
    i, n = args.node, sc.n
    nbrs = [int(j) for j in plant.in_links(i)]
    x = np.array([a.x0 for a in sc.agents], dtype=float)
    K = 0.5 * np.ones((sc.m, n))
    node = Node()
    if not args.numpy:
        _plain_loop(node, sc, plant, i, nbrs, args)
        return

    def step() -> None:
        e = plant.s[i] * x[i] - sum(plant.nbr_w[i, q] * x[plant.nbr[i, q]] for q in range(plant.nbr.shape[1]))
        x[i] = plant.Phi[i] @ x[i] + plant.Gam[i] @ (-K @ e)

    _loop(node, sc, i, nbrs, args, x, lambda v: v.to_numpy(), step)


def _loop(node, sc, i: int, nbrs: list[int], args: argparse.Namespace, xs, value, step) -> None:
    """The node's lockstep: send x_i, take the in-neighbours' x of the step into ``xs``
    (``value``: an input's array as the step wants it), ``step()``; then finish."""
    import pyarrow as pa

    held: dict[int, dict[int, object]] = {j: {} for j in nbrs}
    done: set[str] = set()
    t0 = time.perf_counter()
    for k in range(args.steps):
        node.send_output("x", pa.array(xs[i]), {"step": k})
        _take(node, i, k, nbrs, held, done, value)
        for j in nbrs:
            xs[j] = held[j].pop(k)
        step()
    _finish(node, sc, time.perf_counter() - t0, args, done)


def _take(node, i: int, k: int, nbrs: list[int], held: dict, done: set[str], value) -> None:
    """Node i's inputs until every in-neighbour's x of step k is held (``value``: an input's
    array as the step wants it); the others' ``done`` go to ``done``."""
    while any(k not in held[j] for j in nbrs):
        ev = node.next()
        if ev is None or ev["type"] == "STOP":
            raise SystemExit(f"node {i}: stopped at step {k}")
        if ev["type"] != "INPUT":
            continue
        if ev["id"].startswith("done"):
            done.add(ev["id"])
            continue
        held[int(ev["id"][1:])][int(ev["metadata"]["step"])] = value(ev["value"])


def _plain_loop(node, sc, plant, i: int, nbrs: list[int], args: argparse.Namespace) -> None:
    """The node's loop with the step in plain floats (reference_zenoh.plain_step)."""
    import numpy as np
    from reference_zenoh import plain_coefficients, plain_step  # bench/, this script's directory

    K = np.array([0.5 * np.ones((sc.m, sc.n)) for _ in range(sc.N)])
    coef = plain_coefficients(plant, K, [i])
    xs = {j: [float(v) for v in sc.agents[j].x0] for j in range(sc.N)}
    _loop(node, sc, i, nbrs, args, xs, lambda v: v.to_pylist(), lambda: plain_step(coef, xs, [i]))


def _finish(node, sc, loop_s: float, args: argparse.Namespace, done: set[str]) -> None:
    import pyarrow as pa

    Path(args.result).write_text(json.dumps({"loop_s": loop_s, "steps": args.steps}))
    node.send_output("done", pa.array([1]))
    while len(done) < sc.N - 1:  # stay until every node is done: its last outputs must be read
        ev = node.next()
        if ev is None or ev["type"] == "STOP":
            break
        if ev["type"] == "INPUT" and ev["id"].startswith("done"):
            done.add(ev["id"])


def dataflow(scenario: Path, steps: int, out: Path, numpy: bool = False) -> Path:
    from hanes_agents.agent import build_plant
    from hanes_agents.scenario import load_scenario

    sc = load_scenario(scenario)
    plant = build_plant(sc)
    lines = ["nodes:"]
    for i in range(sc.N):
        lines += [
            f"  - id: n{i}",
            f"    path: {Path(__file__).resolve()}",
            f"    args: {scenario.resolve()} --steps {steps} --node {i} --result {out / f'n{i}.json'}"
            + (" --numpy" if numpy else ""),
            "    outputs: [x, done]",
            "    inputs:",
        ]
        for j in plant.in_links(i):
            lines += [f"      a{int(j)}:", f"        source: n{int(j)}/x", f"        queue_size: {steps + 16}"]
            lines += ["        queue_policy: backpressure"]
        for j in range(sc.N):
            if j != i:
                lines += [f"      done{j}: n{j}/done"]
    path = out / "dataflow.yml"
    path.write_text("\n".join(lines) + "\n")
    return path


def lockstep(scenario: Path, steps: int, numpy: bool = False) -> float:
    """Steps per second of the slowest node of the dora-rs dataflow over ``scenario`` (the
    step in plain floats; ``numpy``: the former numpy step)."""
    out = Path(tempfile.mkdtemp(prefix="hanes-dora-"))
    flow = dataflow(scenario, steps, out, numpy)
    p = subprocess.run(["dora", "run", str(flow)], capture_output=True, text=True, cwd=out, timeout=600)
    results = sorted(out.glob("n*.json"))
    if p.returncode != 0 or not results:
        raise SystemExit(f"dora run failed ({p.returncode}):\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    return steps / max(json.loads(r.read_text())["loop_s"] for r in results)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--numpy", action="store_true", help="the step with numpy (the former reference)")
    ap.add_argument("--node", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.node is not None:
        node_main(args)
        return
    print(
        f"dora-rs lockstep ({'numpy' if args.numpy else 'plain floats'}), {args.scenario.name}, a node per agent: "
        f"{lockstep(args.scenario, args.steps, args.numpy):.0f} steps/s"
    )


if __name__ == "__main__":
    main()
