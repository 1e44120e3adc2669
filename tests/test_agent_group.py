"""A group of one agent computes bit for bit what the whole-network group computes.

This is what lets separate agent processes reproduce the reference simulator exactly.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from hanes_agents.agent import Group, build_plant
from hanes_agents.nash import solve
from hanes_agents.scenario import load_scenario, load_scenario_text, random_graph_scenario
from hanes_agents.simulate import links, simulate
from hanes_bus.link import LinkLayer


def partitioned(sc, parts):
    """Run the scenario with one Group per part, messages moved by hand (as the bus will).

    Fates come per message from the receiver-side LinkLayer, not from the simulator's
    vectorised blocks, so this also checks that the two agree.
    """
    strategy = solve(sc)
    plant = build_plant(sc)
    groups = [Group(sc, strategy, p, plant) for p in parts]
    owner = {int(i): (g, r) for g in groups for r, i in enumerate(g.idx)}
    src, dst = links(plant)
    layer = LinkLayer(sc.seed, sc.faults)
    queue = defaultdict(list)
    for k in range(sc.steps):
        bcs = {}
        for g in groups:  # as the engines do: the quiet path where nothing discrete can happen
            bcs[id(g)] = g.quiet_phases(k)
            if bcs[id(g)] is None:
                g.network(k)
                g.jump(k)
        states = {}
        for g in groups:
            bc = bcs[id(g)] if bcs[id(g)] is not None else g.broadcast(k)
            for r, i in enumerate(g.idx):
                states[int(i)] = (g.x[r].copy(), int(g.jump_count[r])) if bc[r] else None
        for s_, d_ in zip(src, dst, strict=True):
            fate = layer.decide(int(s_), int(d_), k, count=states[int(s_)] is not None)
            for when in fate.arrivals:
                queue[when].append((int(s_), int(d_), k, states[int(s_)]))
        for s_, d_, sent, x in queue.pop(k, []):
            g, r = owner[d_]
            if g.in_floats:  # a small group of one: in floats, as an agent process's fast lane lands it
                g.hear_flat([r * sc.N + s_], k)
                if x is not None:
                    g.deliver_fresh([r * sc.N + s_], [sent], [tuple(x[0].tolist())], [x[1]])
                continue
            g.hear(np.array([r]), np.array([s_]), k)
            if x is not None:
                g.deliver(np.array([r]), np.array([s_]), np.array([sent]), x[0][None], np.array([x[1]]), k)
        for g in groups:
            g.control(k)
    stale = sum(g.stale for g in groups)
    x, e = np.zeros((sc.steps, sc.N, sc.n)), np.zeros((sc.steps, sc.N, sc.n))
    u, V = np.zeros((sc.steps, sc.N, sc.m)), np.zeros((sc.steps, sc.N))
    for g in groups:
        x[:, g.idx], u[:, g.idx], e[:, g.idx], V[:, g.idx] = g.rec.x, g.rec.u, g.rec.e, g.rec.V
    return x, u, e, V, stale


@pytest.mark.parametrize(
    "path, overrides",
    [
        ("scenarios/leader_follower.toml", ["t_final=6.0"]),  # the scheduled jump at 2.5 s
        (
            "scenarios/leader_follower.toml",
            ["faults.default.loss=0.3", "faults.default.delay=3", "trigger.rule=static", "t_final=6.0"],
        ),
        ("scenarios/pursuit_evasion.toml", ["faults.default.loss=0.2", "faults.default.delay=2"]),
        ("scenarios/leader_follower.toml", ["game.gain_source=critic", "t_final=3.0"]),  # past the jump at 2.5 s
        (
            "scenarios/leader_follower.toml",
            [
                "faults.default.jitter=2.5",
                "faults.default.delay=2",
                "faults.default.duplicate=0.3",
                "faults.default.reorder=0.2",
                "t_final=6.0",
            ],
        ),
        (
            "scenarios/leader_follower.toml",
            [
                "faults.default.burst.p=0.05",
                "faults.default.burst.r=0.3",
                "faults.default.jitter=1.5",
                "faults.default.jitter_dist=normal",
                "t_final=6.0",
            ],
        ),
        ("scenarios/leader_follower_partition.toml", ["t_final=10.0"]),  # cut at 4 s, healed at 8 s
        # a lost leader's line through its last two values (the values held before the latest)
        ("scenarios/leader_follower_partition.toml", ["t_final=10.0", "emergency.leader=extrapolate"]),
        ("scenarios/pursuit_evasion.toml", ["hybrid.timing=sample"]),  # jumps at the first sample in the band
        (
            "scenarios/leader_follower.toml",
            ["trigger.rule=static", "trigger.predict=model", "faults.default.delay=2", "t_final=4.0"],
        ),
        ("scenarios/leader_follower.toml", ["hybrid.timing=sample", "hybrid.decision=choose", "t_final=4.0"]),
        # agents of order 2 (one and two inputs): their control in floats too
        ("scenarios/graphical_game_five_agents.toml", ["faults.default.loss=0.2", "faults.default.delay=1"]),
        ("random6", ["trigger.rule=static", "t_final=2.0"]),
    ],
)
def test_groups_of_one_equal_the_whole_network_bit_for_bit(path, overrides):
    if path == "random6":
        sc = load_scenario_text(random_graph_scenario(6), overrides=overrides)
    else:
        sc = load_scenario(path, overrides)
    ref = simulate(sc, solve(sc))
    # bit for bit: the bytes, signed zeros included (a scalar agent's control runs in floats)
    want = [ref.x, ref.u, ref.e, ref.V]
    pairs = [list(range(i, min(i + 2, sc.N))) for i in range(0, sc.N, 2)]
    for parts in ([[i] for i in range(sc.N)], pairs):  # groups of one, hosted groups of two
        *got, stale = partitioned(sc, parts)
        assert all(a.tobytes() == b.tobytes() for a, b in zip(got, want, strict=True)), parts
        assert stale == ref.messages["stale"]  # the same copies found older than the value held


def test_a_coasted_step_still_takes_its_scheduled_disturbance():
    """A paused controller (a coasted real-time tick) does not stop the plant: the scenario's
    disturbance at that step hits it all the same, and is recorded; so does a scheduled jump."""
    text = Path("scenarios/leader_follower.toml").read_text()
    text += '\n[[events]]\nt = 0.5\nkind = "disturbance"\nagent = "3"\ndx = [0.25]\n'
    sc = load_scenario_text(text, "lf-kick.toml")
    plant = build_plant(sc)
    g = Group(sc, solve(sc), list(range(sc.N)), plant)
    k = 50
    for s in range(k):  # the controller never ran: the plant flows open loop
        g.coast(s)
    x_before = g.x.copy()
    g.coast(k)
    assert [(e["step"], e["agent"], e["kind"]) for e in g.events] == [(k, "3", "disturbance")]
    assert g.rec.x[k][2] == pytest.approx(x_before[2] + 0.25, abs=1e-15)  # recorded after the kick
    u = g.rec.u[k][2]
    assert g.x[2] == pytest.approx(plant.Phi[2] @ (x_before[2] + 0.25) + plant.Gam[2] @ u, abs=1e-15)
    assert g.x[0] == pytest.approx(plant.Phi[0] @ x_before[0] + plant.Gam[0] @ g.rec.u[k][0], abs=1e-15)
    for s in range(k + 1, 251):  # the scenario's scheduled jump of the leader at 2.5 s happens too
        g.coast(s)
    assert [(j["agent"], j["step"], j["reason"]) for j in g.jumps] == [("2", 250, "scheduled")]


def test_the_float_path_is_numpys_arithmetic_on_this_machine_and_only_for_small_agents():
    from hanes_agents.agent import floats

    # the check the group relies on: true here for the orders it allows, false beyond them
    assert floats.einsum_is_dot(1, 1) and floats.einsum_is_dot(2, 1) and floats.einsum_is_dot(2, 2)
    assert not floats.einsum_is_dot(3, 1) and not floats.einsum_is_dot(2, 3)
    # an einsum adds its products to 0.0: a -0.0 product gives +0.0, and dot does the same
    assert np.signbit(-1.0 * 0.0) and not np.signbit(floats.dot([-1.0], [0.0]))
    sc = load_scenario("scenarios/leader_follower.toml")
    g = Group(sc, solve(sc), [1])
    assert g.in_floats and not Group(sc, solve(sc), [0, 1]).in_floats  # one agent a group only
