"""A group of one agent computes bit for bit what the whole-network group computes.

This is what lets separate agent processes reproduce the reference simulator exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from hanes_agents.core import Group, build_plant
from hanes_agents.nash import solve
from hanes_agents.scenario import load_scenario
from hanes_agents.simulate import links, simulate
from hanes_bus.faults import delay_steps, dropped


def partitioned(sc, parts):
    """Run the scenario with one Group per part, messages moved by hand (as the bus will)."""
    strategy = solve(sc)
    plant = build_plant(sc)
    groups = [Group(sc, strategy, p, plant) for p in parts]
    owner = {int(i): (g, r) for g in groups for r, i in enumerate(g.idx)}
    src, dst, ldelay, lloss = links(sc, plant)
    sent = {}
    for k in range(sc.steps):
        for g in groups:
            g.jump(k)
        for g in groups:
            bc = g.broadcast(k)
            for r in np.flatnonzero(bc):
                sent[(int(g.idx[r]), k)] = g.x[r].copy()
        for s_, d_, dl, ls in zip(src, dst, ldelay, lloss):
            s_step = k - int(delay_steps(s_, d_, k, dl))
            if s_step < 0 or (int(s_), s_step) not in sent or dropped(sc.seed, int(s_), int(d_), s_step, ls):
                continue
            g, r = owner[int(d_)]
            g.deliver(np.array([r]), np.array([s_]), np.array([s_step]), sent[(int(s_), s_step)][None])
        for g in groups:
            g.control(k)
    x = np.zeros((sc.steps, sc.N, sc.n))
    u = np.zeros((sc.steps, sc.N, sc.m))
    for g in groups:
        x[:, g.idx], u[:, g.idx] = g.rec_x, g.rec_u
    return x, u


@pytest.mark.parametrize(
    "path, overrides",
    [
        ("scenarios/leader_follower.toml", []),
        ("scenarios/leader_follower.toml", ["faults.default.loss=0.3", "faults.default.delay=3", "trigger.rule=static"]),
        ("scenarios/pursuit_evasion.toml", ["faults.default.loss=0.2", "faults.default.delay=2"]),
        ("scenarios/leader_follower.toml", ["game.gain_source=critic", "t_final=5.0"]),
    ],
)
def test_groups_of_one_equal_the_whole_network_bit_for_bit(path, overrides):
    sc = load_scenario(path, overrides)
    ref = simulate(sc, solve(sc))
    x, u = partitioned(sc, [[i] for i in range(sc.N)])
    assert np.array_equal(x, ref.x) and np.array_equal(u, ref.u)
    x2, u2 = partitioned(sc, [[0, 2], [1, 3]])  # hosted groups of two
    assert np.array_equal(x2, ref.x) and np.array_equal(u2, ref.u)
