"""What one agent's step costs in the group's phases alone (no bus): an agent process's compute.

    python bench/group_step.py [SCENARIO] [--agent INDEX] [--repeat 5]

Runs the phases of :class:`hanes_agents.agent.Group` for one hosted agent over the whole
scenario, its in-neighbours' values handed over every step as an agent process would, and
prints the CPU time per step of each phase (the thread's CPU clock; the least over
``--repeat`` runs, as this shared machine's speed drifts).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path and "hanes_agents" not in sys.modules:
    sys.path.append(str(ROOT))  # after PYTHONPATH: a baseline checkout on it is measured instead

from hanes_agents.agent import Group, build_plant  # noqa: E402
from hanes_agents.nash.solvers import solve  # noqa: E402
from hanes_agents.scenario import load_scenario  # noqa: E402

PHASES = ("before send", "hear", "deliver", "control", "nonfinite")  # before send: network, jump, broadcast


def phases_once(sc, strategy, plant, who: int) -> np.ndarray:
    grp = Group(sc, strategy, [who], plant)
    nb = np.flatnonzero(plant.uses[who])
    rows = np.zeros(len(nb), dtype=np.int64)
    x0 = np.array([sc.agents[j].x0 for j in nb], dtype=float)
    jc = np.zeros(len(nb), dtype=np.int64)
    T = np.zeros(len(PHASES))
    clock = time.thread_time
    quiet = getattr(grp, "quiet_phases", lambda _k: None)  # a baseline checkout may have no quiet path
    with np.errstate(all="ignore"):
        for k in range(sc.steps):
            t0 = clock()
            if quiet(k) is None:  # as the engines do: the phases before the send, or their quiet path
                grp.set_gone(())
                grp.network(k)
                grp.jump(k)
                grp.take_declines()
                grp.broadcast(k)
            t1 = clock()
            grp.hear(rows, nb, k)
            t2 = clock()
            grp.deliver(rows, nb, np.full(len(nb), k), x0, jc, k)
            t3 = clock()
            grp.control(k)
            t4 = clock()
            grp.nonfinite(k)
            t5 = clock()
            T += (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    return T / sc.steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", type=Path, default=ROOT / "scenarios/leader_follower.toml")
    ap.add_argument("--agent", type=int, default=2, help="the hosted agent's index (default 2: a follower)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a scenario override")
    args = ap.parse_args()
    sc = load_scenario(args.scenario, args.set)
    strategy, plant = solve(sc), build_plant(sc)
    best = np.min([phases_once(sc, strategy, plant, args.agent) for _ in range(args.repeat)], axis=0)
    cells = ", ".join(f"{p} {us:.1f}" for p, us in zip(PHASES, best * 1e6, strict=True))
    print(f"{args.scenario.name}, agent index {args.agent}, {sc.steps} steps: us of CPU per step: {cells}; ")
    print(f"all phases {best.sum() * 1e6:.1f} us per step")


if __name__ == "__main__":
    main()
