"""Event-triggered broadcasting rules."""

import json

import numpy as np
import pytest

from hanes_agents.hybrid import advance_eta, fires
from hanes_agents.scenario import Trigger


def test_periodic_rule():
    tr = Trigger(rule="periodic", period=3)
    x = np.zeros((2, 1))
    assert [bool(fires(tr, k, x, x, x, np.zeros(2))[0]) for k in range(7)] == [
        True,
        False,
        False,
        True,
        False,
        False,
        True,
    ]


def test_static_rule_threshold():
    tr = Trigger(rule="static", sigma=0.5, floor=0.01)
    x = np.array([[1.0], [1.0]])
    x_hat = np.array([[0.8], [0.9]])
    e = np.array([[0.3], [0.3]])  # threshold 0.5 * 0.3 + 0.01 = 0.16
    assert fires(tr, 5, x, x_hat, e, np.zeros(2)).tolist() == [True, False]


def test_dynamic_rule_fires_later_than_static_with_eta():
    tr = Trigger(rule="dynamic", sigma=0.5, floor=0.0, theta=1.0, eta0=0.05)
    x = np.array([[1.0]])
    e = np.array([[0.3]])
    # |eps|^2 = 0.04 > sigma |e|^2 = 0.045? no: 0.04 < 0.045 -> no fire; with eps 0.25: 0.0625 - 0.045 = 0.0175 < eta0
    assert not fires(tr, 0, x, np.array([[0.8]]), e, np.array([0.05]))[0]
    assert not fires(tr, 0, x, np.array([[0.75]]), e, np.array([0.05]))[0]  # eta absorbs the excess
    assert fires(tr, 0, x, np.array([[0.75]]), e, np.array([0.0]))[0]  # static-like once eta is spent
    eta = advance_eta(tr, np.array([0.05]), x, np.array([[0.75]]), e, 0.01)
    assert eta[0] == pytest.approx(0.05 + 0.01 * (-0.05 + 0.045 - 0.0625))
    assert advance_eta(tr, np.array([0.0]), x, np.array([[0.0]]), np.zeros((1, 1)), 0.01)[0] == 0.0  # kept >= 0


# -- time regularisation and the held loop ------------------------------------------------


def ring_text(period: int | None = None, miet: float | None = None, t_final: float = 10.0) -> str:
    """Six double integrators on an undirected ring, agent a0 pinned, decoupled gains: stable
    when everybody hears everybody every step, unstable when they hear each other every 126."""
    N = 6
    agents = "\n".join(
        f'[[agents]]\nid = "a{i}"\nrole = "{"leader" if i == 0 else "follower"}"\nx0 = [{np.cos(i):.3f}, 0.0]\n'
        for i in range(N)
    )
    adj = np.zeros((N, N))
    for i in range(1, N):
        adj[i, (i - 1) % N] = adj[i, (i + 1) % N] = 1
    rows = ",\n".join("[" + ", ".join(f"{v:g}" for v in r) + "]" for r in adj)
    trig = (
        f'rule = "periodic"\nperiod = {period}'
        if period is not None
        else f'rule = "static"\nsigma = 0.05\nfloor = 1e-3\nmiet = {miet or 0.0}'
    )
    return f"""dt = 0.01
t_final = {t_final}
[game]
solver = "decoupled"
[defaults]
A = [[0.0, 1.0], [0.0, 0.0]]
B = [[0.0], [1.0]]
{agents}
[graph]
adjacency = [{rows}]
[reference]
kind = "constant"
value = 0.0
[hybrid]
enabled = false
[trigger]
{trig}
"""


def test_the_held_loop_is_the_engines_period_map(tmp_path):
    from hanes_agents.nash import game_of, held_loop_matrix, longest_stable_period, network_stability, solve
    from hanes_agents.scenario import load_scenario_text
    from hanes_agents.simulate import simulate

    h = 40
    sc = load_scenario_text(ring_text(period=h, t_final=2.0), "ring.toml")
    game, st = game_of(sc), solve(sc)
    assert held_loop_matrix(game, st, sc.dt, 1) is not None
    rho1 = float(np.abs(np.linalg.eigvals(held_loop_matrix(game, st, sc.dt, 1))).max())
    assert rho1 == pytest.approx(network_stability(game, st, sc.dt).rho, abs=1e-12)
    T = held_loop_matrix(game, st, sc.dt, h)
    x = simulate(sc, st).x.reshape(sc.steps, -1)  # the engine: periodic broadcasts, no delay
    for k in range(0, sc.steps - h, h):
        assert x[k + h] == pytest.approx(T @ x[k], abs=1e-12)
    limit, rho_next = longest_stable_period(game, st, sc.dt, 500)
    assert limit == 125 and rho_next > 1.0  # rho(T_126) = 1.0014


@pytest.mark.parametrize(
    ("h", "sets"),
    [(100, ["trigger.predict=model"]), (40, ["game.solver=exact"]), (40, ["game.solver=neighbour_nash"])],
    ids=["predicted", "exact", "neighbour_nash"],
)
def test_the_held_loop_is_the_engines_period_map_with_prediction_and_global_gains(tmp_path, h, sets):
    """The loop that runs: held values moved on along the senders' drift (``predict = "model"``:
    T_h = F^h + sum F^(h-1-l) G Psi^l), and the global profiles, whose every error is made from
    held neighbour states; each against the engine's trajectory, period by period."""
    from hanes_agents.nash import game_of, held_loop_matrix, solve
    from hanes_agents.scenario import load_scenario
    from hanes_agents.simulate import simulate

    path = tmp_path / "ring.toml"
    path.write_text(ring_text(period=h, t_final=3 * h * 0.01))
    sc = load_scenario(path, sets)
    game, st = game_of(sc), solve(sc)
    T = held_loop_matrix(game, st, sc.dt, h, predict=sc.trigger.predict == "model")
    x = simulate(sc, st).x.reshape(sc.steps, -1)
    for k in range(0, sc.steps - h, h):
        assert x[k + h] == pytest.approx(T @ x[k], abs=1e-12)


@pytest.mark.parametrize(
    ("h", "sets", "rho"),
    [(100, ["trigger.predict=model"], "1.3047"), (200, ["game.solver=exact"], "1.11918")],
    ids=["predicted", "exact"],
)
def test_a_held_loop_that_diverges_with_prediction_or_global_gains_is_refused(tmp_path, capsys, h, sets, rho):
    """Period 100 with the model prediction (without it the hold loop's radius is 0.913) and
    period 200 with exact gains (the check used to skip global profiles): both diverge, both refused."""
    from hanes_agents.cli import main

    path = tmp_path / "ring.toml"
    path.write_text(ring_text(period=h))
    rc = main(["validate", str(path), *[a for o in sets for a in ("--set", o)]])
    out, err = capsys.readouterr()
    assert rc == 2 and f"broadcasting only every {h} steps" in err and f"spectral radius {rho}" in err, out + err


@pytest.mark.parametrize(
    ("sets", "ok"),
    [
        ({"period": 125}, True),
        ({"period": 126}, False),
        ({"miet": 1.25}, True),
        ({"miet": 1.26}, False),
    ],
)
def test_a_broadcast_period_that_destabilises_the_network_is_refused(tmp_path, capsys, sets, ok):
    from hanes_agents.cli import main  # in process: the command itself, without a Python start-up each

    path = tmp_path / "ring.toml"
    path.write_text(ring_text(**sets))
    rc = main(["validate", str(path)])
    out, err = capsys.readouterr()
    assert (rc == 0) == ok, out + err
    if ok and "miet" in sets:
        assert "stable for each h <= 125 (1.25 s), not at h = 126" in out and "network loop necessary only" in out
    if not ok:
        assert rc == 2 and "broadcasting only every 126 steps" in err and "spectral radius 1.00138" in err


def test_the_minimum_inter_event_time_holds_in_every_trajectory():
    from hanes_agents.nash import solve
    from hanes_agents.scenario import load_scenario
    from hanes_agents.simulate import simulate

    base = ["trigger.rule=static", "trigger.sigma=0.05"]
    free = simulate(sc := load_scenario("scenarios/leader_follower.toml", base), solve(sc)).broadcast
    reg = simulate(
        sc := load_scenario("scenarios/leader_follower.toml", [*base, "trigger.miet=0.05"]), solve(sc)
    ).broadcast
    gaps_free = [np.diff(np.flatnonzero(free[:, i])) for i in range(free.shape[1])]
    gaps_reg = [np.diff(np.flatnonzero(reg[:, i])) for i in range(reg.shape[1])]
    assert min(g.min() for g in gaps_free) == 1  # back to back without it (the leader's threshold collapses)
    assert min(g.min() for g in gaps_reg) >= 5  # 0.05 s at dt = 0.01, the jump's broadcast included
    assert reg.sum() < free.sum()


def test_miet_is_for_the_event_triggered_rules():
    from hanes_agents.scenario import ScenarioError, load_scenario

    with pytest.raises(ScenarioError, match=r"trigger.miet.*static and dynamic rules"):
        load_scenario("scenarios/leader_follower.toml", ["trigger.miet=0.05"])


@pytest.mark.parametrize("predict", ["hold", "model"])
def test_what_a_receiver_holds_is_its_neighbours_last_broadcast_or_its_model(predict):
    """Rebuild every agent's local error from the recorded states and broadcast instants alone:
    the held value of a neighbour j is x_j(s) at its last broadcast s ("hold"), or that value
    moved along j's drift, e^{A_j (k - s) dt} x_j(s) ("model")."""
    import scipy.linalg as sla

    from hanes_agents.linear import local_error_matrix
    from hanes_agents.nash import solve
    from hanes_agents.scenario import load_scenario
    from hanes_agents.simulate import simulate

    sets = ["trigger.rule=static", "trigger.sigma=0.2", f"trigger.predict={predict}", "t_final=6.0"]
    sc = load_scenario("scenarios/leader_follower.toml", sets)
    res = simulate(sc, solve(sc))
    M = local_error_matrix(sc.graph.adjacency, sc.graph.pinning, sc.leaders)
    K, N = sc.steps, sc.N
    Phi = [sla.expm(a.A * sc.dt) for a in sc.agents]
    last = np.zeros(N, dtype=int)
    for k in range(K):
        last[res.broadcast[k]] = k
        held = np.array(
            [
                np.linalg.matrix_power(Phi[j], k - last[j]) @ res.x[last[j], j]
                if predict == "model"
                else res.x[last[j], j]
                for j in range(N)
            ]
        )
        for i in range(N):
            e = M[i, i] * res.x[k, i] + sum(M[i, j] * held[j] for j in range(N) if j != i)
            e = e - M[i].sum() * res.ref[k]  # the pinning gain g_i is M's row sum
            assert res.e[k, i] == pytest.approx(e, abs=1e-9), (k, i)
    assert res.broadcast.sum() < res.broadcast.size  # the rule was silent at times


@pytest.mark.parametrize(
    ("sets", "verdict", "condition"),
    [
        (
            {"period": 40},
            "proven",
            "synchronous broadcasts every 40 steps (trigger.period = 40): the exact period map T_40 has spectral radius",
        ),
        ({"period": 1}, "proven", "every agent broadcasts every step: the sampled loop's spectral radius"),
        ({"miet": 0.4}, "necessary only", "trigger.rule = 'static': T_40 (broadcasts at every chance) has spectral"),
    ],
    ids=["periodic-40", "every-step", "static"],
)
def test_validate_says_what_the_check_proves(tmp_path, capsys, sets, verdict, condition):
    """A stable periodic loop is proven (its exact period map); the static rule's check is only
    necessary, whatever its figures; faults make a proven loop necessary only."""
    from hanes_agents.cli import main

    path = tmp_path / "ring.toml"
    path.write_text(ring_text(**sets))
    assert main(["validate", str(path), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)["stability"]
    assert st["verdict"] == verdict and condition in st["condition"], st
    if verdict == "proven":
        assert main(["validate", str(path), "--json", "--set", "faults.default.loss=0.1"]) == 0
        st = json.loads(capsys.readouterr().out)["stability"]
        assert st["verdict"] == "necessary only" and "faults" in st["condition"], st


def test_metrics_say_the_verdict_of_the_loop_that_ran(tmp_path, capsys):
    from hanes_agents.cli import main

    path = tmp_path / "ring.toml"
    path.write_text(ring_text(miet=0.4, t_final=1.0))
    assert main(["simulate", str(path), "--out", str(tmp_path / "sim")]) == 0
    st = json.loads((tmp_path / "sim" / "metrics.json").read_text())["nash"]["stability"]
    assert st["verdict"] == "necessary only" and st["figures"]["rho_hold"] < 1
