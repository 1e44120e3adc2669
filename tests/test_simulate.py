"""Reference simulator: step semantics, faults, triggering, determinism."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scenario_text import chain

from hanes_agents.nash import solve
from hanes_agents.results import run_reference
from hanes_agents.scenario import load_scenario, load_scenario_text
from hanes_agents.simulate import simulate


def _run(text: str):
    sc = load_scenario_text(text, "chain.toml")
    return sc, simulate(sc, solve(sc))


def test_delay_holds_the_value_sent_d_steps_earlier():
    d = 7
    sc, r = _run(chain(delay=d))
    # agent 2 hears only the leader: e_2(k) = x_2(k) - x_1(k - d)
    for k in (0, 3, d, 50, 200):
        held = r.x[max(k - d, 0), 0, 0] if k >= d else sc.agents[0].x0[0]
        assert r.e[k, 1, 0] == pytest.approx(r.x[k, 1, 0] - held, abs=1e-15)
    m = r.messages
    assert m["sent"] == m["delivered"] + m["dropped"] + m["in_flight"]
    assert m["in_flight"] == 2 * d  # the last d broadcasts on each of the two links


def test_total_loss_leaves_followers_with_the_announced_initial_state():
    _sc, r = _run(chain(loss=1.0))
    assert r.messages["delivered"] == 0 and r.messages["dropped"] == r.messages["sent"] > 0
    assert np.allclose(r.e[:, 1, 0], r.x[:, 1, 0] - 2.0)  # agent 2 still holds x_1(0) = 2


def test_bernoulli_loss_rate_and_true_vs_held_errors():
    _sc, r = _run(chain(loss=0.3, t_final=20.0))
    m = r.messages
    rate = m["dropped"] / m["sent"]
    assert abs(rate - 0.3) < 4 * math.sqrt(0.3 * 0.7 / m["sent"])
    assert not np.allclose(r.e, r.e_true)  # stale held values differ from the true errors
    assert np.linalg.norm(r.e_true[-1]) < 1e-3  # still converges


def test_static_trigger_sends_fewer_messages_than_periodic():
    _, per = _run(chain(t_final=10.0))
    _, sta = _run(chain(t_final=10.0, rule="static"))
    assert sta.messages["sent"] < 0.5 * per.messages["sent"]
    assert np.linalg.norm(sta.e_true[-1]) < 0.05


@pytest.mark.parametrize("timing", ["crossing", "sample"])
def test_jump_happens_at_the_analytic_crossing_time(timing):
    # leader alone with zero gain: x(t) = 2 e^{-t}.  "crossing" (the default): the jump is at
    # x = mu = 1, t* = ln 2, inside step ceil(t* / dt); "sample": the jump set |x - 1| <= 0.05 is
    # entered at t* = ln(2 / 1.05), and the first sample at or after it jumps.
    text = (
        chain(solver="fixed", hybrid="true", t_final=2.0)
        + "\n[game.fixed]\ntracking_gain = 0.0\nconsensus_gain = 0.0\n"
    )
    text = text.replace(
        "[hybrid]\nenabled = true",
        f'[hybrid]\nenabled = true\nroles = ["leader"]\ndecision = "always"\ntiming = "{timing}"',
    )
    sc, r = _run(text)
    t_star = math.log(2.0) if timing == "crossing" else math.log(2.0 / 1.05)
    leader_jumps = [j for j in r.jumps if j["agent"] == "1"]
    assert len(leader_jumps) == 1
    assert leader_jumps[0]["step"] == math.ceil(t_star / sc.dt - 1e-9)
    if timing == "crossing":
        assert abs(leader_jumps[0]["t"] - t_star) < 1e-9 and leader_jumps[0]["x_before"][0] == 1.0
    assert 0.3 <= leader_jumps[0]["x_after"][0] <= 0.5
    assert r.j[-1] == len(r.jumps)


def test_dwell_time_blocks_a_second_jump():
    text = chain(solver="fixed", hybrid="true", t_final=1.0) + (
        "\n[game.fixed]\ntracking_gain = 0.0\nconsensus_gain = 0.0\n"
        '[[events]]\nt = 0.10\nkind = "jump"\nagent = "1"\n'
        '[[events]]\nt = 0.15\nkind = "jump"\nagent = "1"\n'
        '[[events]]\nt = 0.30\nkind = "jump"\nagent = "1"\n'
    )
    text = text.replace("[hybrid]\nenabled = true", "[hybrid]\nenabled = true\ndwell = 0.1")
    _, r = _run(text)
    assert [j["step"] for j in r.jumps if j["agent"] == "1"] == [10, 30]


def test_same_seed_same_outputs_bit_for_bit(tmp_path):
    sc = load_scenario("scenarios/pursuit_evasion.toml")
    a = run_reference(sc, tmp_path / "a")
    b = run_reference(sc, tmp_path / "b")
    assert (tmp_path / "a" / "trajectory.npz").read_bytes() == (tmp_path / "b" / "trajectory.npz").read_bytes()
    timing = {"wall_s", "loop_s", "steps_per_s", "nash"}
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
    c = run_reference(load_scenario("scenarios/pursuit_evasion.toml", ["seed=2"]), tmp_path / "c")
    assert [j["x_after"] for j in c["jumps"]] != [j["x_after"] for j in a["jumps"]]  # the draw depends on the seed
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["seed"] == 1


def test_dynamic_trigger_sends_fewer_messages_than_periodic():
    _, per = _run(chain(t_final=10.0))
    _, dyn = _run(chain(t_final=10.0, rule="dynamic"))
    assert dyn.messages["sent"] < 0.5 * per.messages["sent"]
    assert np.linalg.norm(dyn.e_true[-1]) < 0.05


def test_pairwise_flow_constraint_forces_a_jump_when_violated():
    # agent 3 starts 0.5 away from agent 2, outside the flow set |x_3 - x_2| <= 0.3: it must jump
    extra = '\n[[hybrid.constraints]]\nlevel = "pair"\nkind = "max_gap"\nset = "flow"\nbound = 0.3\n'
    text = chain(hybrid="true", t_final=1.0, extra=extra).replace(
        "[hybrid]\nenabled = true", '[hybrid]\nenabled = true\nroles = ["leader"]'
    )
    _, r = _run(text)
    first = r.jumps[0]
    assert first["step"] == 0 and first["reason"] == "left flow set"
    assert {j["agent"] for j in r.jumps if j["step"] == 0} >= {"3"}


def test_run_metrics_carry_the_nash_gaps_up_to_N_n_32_only():
    """The gaps cost (N n)^4 (a Riccati solve of size N n per agent): a run's metrics leave them
    out above N n = 32, and say why and where to get them."""
    from hanes_agents.results import nash_summary
    from hanes_agents.scenario import random_graph_scenario

    for N, computed in ((16, True), (17, False)):  # n = 2: N n = 32, 34
        sc = load_scenario_text(random_graph_scenario(N, seed=3, t_final=0.1))
        s = nash_summary(sc, solve(sc, eigenvalues=False), 0.0)
        if computed:
            assert len(s["gap"]) == N and "gap_skipped" not in s
        else:
            assert (
                s["gap"] is None and s["gap_skipped"].startswith("N n = 34 > 32") and "hanes nash" in s["gap_skipped"]
            )
