"""``simulate`` against a plain numpy loop doing the same work, records included.

    python bench/simulate.py [--repeat 3]

For random graphs (``random_graph_scenario``) of N = 4 and N = 1024 agents (n = 2),
times :func:`hanes_agents.simulate.simulate` (the solve excluded; the whole call, and its step
loop alone) and a plain loop over
the same ZOH plant and gains: local errors from the held neighbour states (every agent
broadcasting every step, perfect links), u = -K e, x' = Phi x + Gam u, and per-step
records of x, u, e and V = e'Pe.  Interleaved, ``--repeat`` times; prints the medians and
the ratio simulate / plain in steps per second.  The plain loop's final states are
checked against simulate's where the two do the same (no jumps, no faults): the ratio is
of equal work only if they agree.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def plain(sc, strategy) -> tuple[float, np.ndarray]:  # type: ignore[no-untyped-def]
    """Seconds of the plain loop, and its state records (K, N, n)."""
    from hanes_agents.agent import build_plant, reference

    plant = build_plant(sc)
    N, n, m, K = sc.N, sc.n, sc.m, sc.steps
    Kg, P = np.asarray(strategy.K), np.asarray(strategy.P)
    rec_x, rec_u = np.zeros((K, N, n)), np.zeros((K, N, m))
    rec_e, rec_V = np.zeros((K, N, n)), np.zeros((K, N))
    x = np.array([a.x0 for a in sc.agents], dtype=float)
    A = np.array([a.A for a in sc.agents])
    ff = sc.reference.feedforward and (plant.g > 0).any()
    pinned = (plant.g > 0)[:, None]
    t0 = time.perf_counter()
    for k in range(K):
        x0, dx0 = reference(sc, k * sc.dt, n)
        held = x[plant.nbr]  # (N, D, n): every agent broadcasts every step, on perfect links
        e = plant.s[:, None] * x - np.einsum("id,idn->in", plant.nbr_w, held) - plant.g[:, None] * x0[None, :]
        u = -np.einsum("imn,in->im", Kg, e)
        if ff:  # the pinned agents' feedforward of the reference
            u = u + np.where(pinned, np.einsum("imn,in->im", plant.Bpinv, dx0[None, :] - A @ x0), 0.0)
        rec_x[k], rec_u[k], rec_e[k] = x, u, e
        rec_V[k] = np.einsum("in,inm,im->i", e, P, e)
        x = np.einsum("inj,ij->in", plant.Phi, x) + np.einsum("inm,im->in", plant.Gam, u)
    return time.perf_counter() - t0, rec_x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from hanes_agents.nash import solve
    from hanes_agents.scenario import load_scenario_text, random_graph_scenario
    from hanes_agents.simulate import simulate

    plain_sets = ["hybrid.enabled=false", "trigger.rule=periodic", "trigger.period=1", "faults.default.loss=0"]
    cases = [
        ("N=4 random", load_scenario_text(random_graph_scenario(4, seed=3, t_final=20.0), overrides=plain_sets)),
        ("N=1024 random", load_scenario_text(random_graph_scenario(1024, seed=3, t_final=1.0), overrides=plain_sets)),
    ]
    print("simulate against a plain numpy loop of the same work (records included), steps per second, medians")
    print("(whole: simulate()'s whole call, its set-up and e_true included; loop: its step loop alone)")
    print(
        f"{'case':22s} {'steps':>6s} {'whole':>9s} {'loop':>9s} {'plain':>9s} {'ratio':>6s} {'loop':>6s}"
        "  max |x_sim - x_plain|"
    )
    for name, sc in cases:
        strategy = solve(sc, eigenvalues=False)
        t_sim, t_loop, t_plain = [], [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            res = simulate(sc, strategy)
            t_sim.append(time.perf_counter() - t0)
            t_loop.append(res.loop_s)
            dt, xs = plain(sc, strategy)
            t_plain.append(dt)
        diff = float(np.nanmax(np.abs(res.x - xs)))
        s, p = sc.steps / statistics.median(t_sim), sc.steps / statistics.median(t_plain)
        lo = sc.steps / statistics.median(t_loop)
        print(f"{name:22s} {sc.steps:6d} {s:9.0f} {lo:9.0f} {p:9.0f} {s / p:6.2f} {lo / p:6.2f}  {diff:.1e}")


if __name__ == "__main__":
    main()
