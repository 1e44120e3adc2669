"""Time of the network stability check versus the number of agents, dense against ARPACK.

    python bench/network_stability.py [--max-n 1024] [--repeats 3]

Agents as in ``bench/nash_scaling.py``: ``A = [[0, 1], [-4, -4]]``, ``B = [[0], [1]]``,
``Q_i = I``, ``R_i = 1``, on a seeded random sparse graph (a random spanning tree from the
pinned agent 0 plus one extra in-edge per agent with probability 1/2); decoupled gains;
``dt = 0.01``.  For each N it prints the best of ``--repeats`` timings of
:func:`network_stability` (which is dense up to N n = 512 and ARPACK beyond) and, up to
``--dense-max`` states, of a dense eigen-decomposition of the same loops, with the
difference between the two answers (rightmost Re, sampled spectral radius).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hanes_agents.linear import random_spanning_graph, zoh
from hanes_agents.nash import GraphicalGame, closed_loop, network_stability, solve_decoupled


def random_game(N: int, seed: int = 0) -> GraphicalGame:
    return GraphicalGame.uniform(
        np.array([[0.0, 1.0], [-4.0, -4.0]]), np.array([[0.0], [1.0]]), random_spanning_graph(N, seed)
    )


def best(f, repeats: int) -> tuple[float, object]:
    t_best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        t_best = min(t_best, time.perf_counter() - t0)
    return t_best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-n", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dense-max", type=int, default=2048, help="largest N n for the dense cross-check")
    args = ap.parse_args()
    dt = 0.01
    print(
        f"{'N':>5} {'N n':>5} {'method':>7} {'check s':>8} {'dense s':>8} {'max Re':>10} {'rho':>10} {'|dRe|':>9} {'|drho|':>9}"
    )
    n_agents = 16
    while n_agents <= args.max_n:
        N = n_agents
        game = random_game(N)
        st = solve_decoupled(game, eigenvalues=False)
        t_chk, ns = best(lambda g=game, s=st: network_stability(g, s, dt), args.repeats)
        assert ns is not None
        d = N * game.n
        t_dense = dre = drho = float("nan")
        if d <= args.dense_max:

            def dense(g=game, s=st):
                Phi, Gam = zoh(g.A, g.B[0], dt)  # one B: (M kron Gamma), independent of the code's blkdiag form
                from scipy.linalg import block_diag

                samp = np.kron(np.eye(g.N), Phi) - np.kron(g.M, Gam) @ block_diag(*s.K)
                return np.linalg.eigvals(closed_loop(g, s.K, local=True)), np.linalg.eigvals(samp)

            t_dense, (ev, mu) = best(dense, 1)
            dre = abs(ev.real.max() - ns.rightmost.real)
            drho = abs(np.abs(mu).max() - (ns.rho or 0.0))
        print(
            f"{N:>5} {d:>5} {ns.method:>7} {t_chk:>8.3f} {t_dense:>8.3f} {ns.rightmost.real:>10.5f} "
            f"{ns.rho:>10.7f} {dre:>9.1e} {drho:>9.1e}"
        )
        n_agents *= 2


if __name__ == "__main__":
    main()
