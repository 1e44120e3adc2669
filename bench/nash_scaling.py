"""Solve time of the graphical-game solvers versus the number of agents.

    python bench/nash_scaling.py [--max-n 1024] [--repeats 3] [--exact-budget 30]

Agents: ``x' = A x + B u`` with ``A = [[0, 1], [-4, -4]]`` (critically damped, double pole
at -2), ``B = [[0], [1]]``, ``Q_i = I``, ``R_i = 1``; agent 0 is the leader, pinned with g = 1.
Graphs: a bidirectional ring, and a seeded random sparse graph made of a random spanning
tree (agent i hears a random earlier agent) plus, for each agent, one extra random
in-edge with probability 1/2.

Why this A: under the consensus closure an unpinned follower whose neighbours have the
same degree d sees ``A_eff - s^2 B R^-1 B^T P = A`` at the fixed point, so the coupled
fixed point needs ``d ||Q^1/2 (jw - A)^-1 B R^-1/2||_inf < 1`` (bounded-real lemma).  On the
ring (d = 2) the lightly damped oscillator ``[[0, 1], [-1, -0.5]]`` and the double
integrator violate it (the iteration diverges and raises NotConverged), and
``[[0, 1], [-2, -3]]`` sits exactly on the boundary (contraction -> 1 as N grows).

Timings are the best of ``--repeats`` runs (time.perf_counter) of the solve itself;
closed-loop eigenvalues are skipped (``eigenvalues=False``) so that no O((N n)^3) step
hides in the local solvers.  ``exact`` is skipped once its predicted time (last time x
(N / N_last)^p, p = max(4, observed slope): O(N^4 n^3) per iteration) exceeds the budget.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hanes_agents.linear import random_spanning_graph
from hanes_agents.nash import (
    GraphicalGame,
    NotConverged,
    solve_coupled,
    solve_decoupled,
    solve_exact,
)
from hanes_agents.scenario import CoupledSolver

A = np.array([[0.0, 1.0], [-4.0, -4.0]])
B = np.array([[0.0], [1.0]])


def ring(N: int) -> np.ndarray:
    W = np.zeros((N, N))
    idx = np.arange(N)
    W[idx, (idx - 1) % N] = 1.0
    W[idx, (idx + 1) % N] = 1.0
    return W


def make_game(W: np.ndarray) -> GraphicalGame:
    return GraphicalGame.uniform(A, B, W)


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def slope(Ns, ts) -> float:
    pts = [(math.log(n), math.log(t)) for n, t in zip(Ns, ts, strict=True) if t is not None and t > 0]
    if len(pts) < 2:
        return float("nan")
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def run(max_n: int, repeats: int, budget: float) -> str:
    c = CoupledSolver()
    Ns = [4 * 2**k for k in range(int(math.log2(max_n // 4)) + 1)]
    lines = [
        (
            f"A = {A.tolist()}, B = {B.tolist()}, Q = I, R = 1; coupled: relaxation {c.relaxation}, tol {c.tol:g}; "
            f"best of {repeats}; exact budget {budget:g} s"
        ),
        "",
        (
            f"{'graph':<7} {'N':>5} {'edges':>6} | {'decoupled ms':>12} | {'coupled ms':>10} {'it':>4} {'rho':>5} {'resid':>8} | "
            f"{'exact ms':>10} {'it':>3} {'resid':>8}"
        ),
        "-" * 100,
    ]
    summary = []
    for gname, build in (("ring", ring), ("random", random_spanning_graph)):
        td, tc, te, Ne = [], [], [], []
        exact_stop = None
        for N in Ns:
            game = make_game(build(N))
            edges = int(np.count_nonzero(game.M) - N)
            t_d, _ = best_of(lambda game=game: solve_decoupled(game, eigenvalues=False), repeats)
            try:
                t_c, sc = best_of(
                    lambda game=game: solve_coupled(
                        game, relaxation=c.relaxation, tol=c.tol, max_iter=c.max_iter, eigenvalues=False
                    ),
                    repeats,
                )
                cpl = f"{t_c * 1e3:10.2f} {sc.iterations:4d} {sc.info['contraction']:5.2f} {sc.residual:8.1e}"
            except NotConverged as exc:
                t_c, cpl = None, f"{'NotConverged':>10} {exc.iterations:4d}"
            td.append(t_d)
            tc.append(t_c)
            ex = ""
            if exact_stop is None:
                if te:
                    p = max(4.0, slope(Ne[-2:], te[-2:]) if len(te) >= 2 else 4.0)
                    predicted = te[-1] * (N / Ne[-1]) ** p
                else:
                    predicted = 0.0
                if predicted > budget:
                    exact_stop = (N, predicted)
                    ex = f"skip (~{predicted:.0f} s)"
                else:
                    reps = repeats if predicted < 1.0 else 1
                    t_e, se = best_of(lambda game=game: solve_exact(game, eigenvalues=False), reps)
                    te.append(t_e)
                    Ne.append(N)
                    ex = f"{t_e * 1e3:10.1f} {se.iterations:3d} {se.residual:8.1e}"
            lines.append(f"{gname:<7} {N:5d} {edges:6d} | {t_d * 1e3:12.2f} | {cpl} | {ex}")
        big = [i for i, N in enumerate(Ns) if N >= 64]
        summary.append(
            f"{gname:<7} log-log slope (all N / N >= 64): decoupled {slope(Ns, td):.2f} / {slope([Ns[i] for i in big], [td[i] for i in big]):.2f}, "
            f"coupled {slope(Ns, tc):.2f} / {slope([Ns[i] for i in big], [tc[i] for i in big]):.2f}, "
            f"exact {slope(Ne, te):.2f} / {slope(Ne[-3:], te[-3:]):.2f} (N = {Ne[0]}..{Ne[-1]} / last 3)"
            + (f"; exact impractical from N = {exact_stop[0]} (predicted {exact_stop[1]:.0f} s)" if exact_stop else "")
        )
        lines.append("-" * 100)
    return "\n".join([*lines, "", *summary])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-n", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--exact-budget", type=float, default=30.0, help="skip exact when its predicted time exceeds this (s)"
    )
    a = ap.parse_args(argv)
    print(run(a.max_n, a.repeats, a.exact_budget))
    return 0


if __name__ == "__main__":
    sys.exit(main())
