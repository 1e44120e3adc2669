"""An agent's result and the run's metrics, without processes: AgentResult through the codec
and the schema, the launcher's assembly of a trajectory, and run_metrics over a RunOutcome."""

from __future__ import annotations

import numpy as np
import pytest

from hanes_agents.agent import FIELDS, Group, fields_of
from hanes_agents.nash import solve
from hanes_agents.results import build_metrics
from hanes_agents.runtime import RunSchema
from hanes_agents.runtime.agent_result import AgentResult
from hanes_agents.runtime.assemble import assemble
from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.runtime.run_metrics import RunOutcome, run_metrics, startup_milestones
from hanes_agents.scenario import load_scenario
from hanes_agents.simulate import simulate
from hanes_bus.codec import Decoder, encode

LF = "scenarios/leader_follower.toml"


@pytest.fixture(scope="module")
def run():
    """The leader-follower simulation, and each agent's result as its process would report it."""
    sc = load_scenario(LF, ["t_final=4.0"])
    strategy = solve(sc, eigenvalues=False)
    res = simulate(sc, strategy)
    results = {}
    for i, a in enumerate(sc.agents):
        series = {f.name: getattr(res, f.name)[:, i].copy() for f in fields_of(sc)}
        results[a.id] = AgentResult(
            index=i,
            first_step=0,
            series=series,
            jumps=[jp for jp in res.jumps if jp["agent"] == a.id],
            events=[],
            declined=int(res.declined[i]),
            broadcasts=int(res.broadcast[:, i].sum()),
            links_sent=0,
            delivered=0,
            dropped=0,
            nash={"solver": strategy.solver, "residual": 1e-12, "iterations": 3, "distributed": False},
            wall={
                "hello_s": 0.1,
                "nash_s": 0.2,
                "recorder_wait_s": 0.0,
                "loop_s": 1.0 + i,
                "loop_start": 100.0 + i,
                "hello_start": 99.0 + i,
            },
            mode_switches=[sw for sw in res.mode_switches if sw["agent"] == a.id],
            profile={"loop_s": 1.0, "publish_s": 0.1, "wait_s": 0.2, "compute_s": 0.7, "cpu_s": 0.9},
            states=int(res.broadcast[:, i].sum()),
        )
    return sc, strategy, res, results


def test_a_result_survives_the_codec_and_the_schema(run):
    sc, _, _, results = run
    check = RunSchema(sc).checker("host", "2", "result")  # on its process's key (process "2")
    sent = results["2"]
    msg = Decoder().try_decode(encode("result", "2", 1, sc.steps, 0.0, sent.to_body()), check)
    assert msg is not None, "the schema refused a result as a host sends it"
    back = AgentResult.from_body(sc, msg.body)
    assert set(back.series) == {f.name for f in fields_of(sc)}
    for name, v in sent.series.items():
        assert np.array_equal(back.series[name], v), name
    assert (back.index, back.wall, back.profile, back.states) == (sent.index, sent.wall, sent.profile, sent.states)
    body = sent.to_body()
    del body["broadcast"]  # a record field missing: refused by name
    assert Decoder().try_decode(encode("result", "2", 1, sc.steps, 0.0, body), check) is None


def test_assembly_gives_back_the_simulation_bit_for_bit(run):
    sc, _, res, results = run
    rows = Checkpoints(sc)
    got = assemble(sc, results, rows, gone=set())
    for f in FIELDS:
        a, b = getattr(got, f.name), getattr(res, f.name)
        assert (a is None) == (b is None), f.name
        if a is not None:
            assert a.dtype == b.dtype and np.array_equal(a, b), f.name
    assert np.array_equal(got.e_true, res.e_true)
    assert [jp["j"] for jp in got.jumps] == [jp["j"] for jp in res.jumps]


def test_rows_fill_an_agent_without_a_result(run):
    sc, _, res, results = run
    rows = Checkpoints(sc)
    K = 50  # agent 3's process sent its first 50 rows, then died
    body = {"ids": ["3"], "first": 0, "final": True}
    body |= {f.name: getattr(res, f.name)[:K, 2:3] for f in fields_of(sc)}
    rows.file(body)
    partial = {a: r for a, r in results.items() if a != "3"}
    got = assemble(sc, partial, rows, gone=set())
    assert np.array_equal(got.x[:K, 2], res.x[:K, 2])
    assert np.isnan(got.x[K:, 2]).all() and not got.broadcast[K:, 2].any()
    assert rows.complete_to({a.id for a in sc.agents}, set(partial)) == K - 1


def _outcome(sc, res, results, **kw) -> RunOutcome:
    base = {
        "sc": sc,
        "mode": "lockstep",
        "run_id": "r",
        "res": res,
        "nash": {"solver": sc.game.solver},
        "results": results,
        "complete": True,
        "reason": None,
        "wall_s": 3.0,
        "agent_steps": {a.id: sc.steps - 1 for a in sc.agents},
        "gone": set(),
        "faulty": set(),
        "executed": [],
        "processes": 4,
        "forked": True,
        "startup": {},
        "router": "tcp/127.0.0.1:1",
        "router_outages": [],
        "losses": [],
        "recorder_deaths": [],
        "launcher_codec": {},
        "launcher_rejected": {},
        "launcher_handler_errors": 0,
    }
    return RunOutcome(**{**base, **kw})


def test_run_metrics_are_simulates_plus_what_the_runtime_saw(run):
    sc, _, res, results = run
    m = run_metrics(_outcome(sc, res, results))
    sim = build_metrics(sc, res, {"solver": sc.game.solver}, mode="lockstep")
    for key in ("t_conv", "e_final", "jumps", "mode_switches", "team_cost", "mode"):
        assert m[key] == sim[key], key
    assert m["complete"] and m["missing_agents"] == [] and m["processes"] == 4
    assert m["agents"]["1"]["profile"]["loop_s"] == 1.0 and m["agents"]["1"]["timing"] is None
    assert "realtime" not in m and "record" not in m

    degraded = run_metrics(
        _outcome(
            sc,
            res,
            results,
            router_outages=[{"down_s": 2.5, "wall": 0.0, "step": 10, "to_step": 30, "returned": True}],
            recorder_deaths=[{"status": -9, "step": 7, "restarted": True}],
            losses=["agent 4 disappeared"],
        )
    )
    said = " | ".join(degraded["degraded"])
    assert (
        "away for 2.5 s" in said
        and "agent 4 disappeared" in said
        and "recorder died (status -9) at about step 7" in said
    )


def test_an_incomplete_run_says_only_what_happened(run):
    sc, _, res, results = run
    partial = {a: r for a, r in results.items() if a != "4"}
    m = run_metrics(_outcome(sc, res, partial, complete=False, reason="agent 4 disappeared"))
    assert not m["complete"] and m["reason"] == "agent 4 disappeared" and m["missing_agents"] == ["4"]
    assert "t_conv" not in m  # no convergence figures for a run that did not finish


def test_real_time_figures_are_gathered_over_the_processes(run):
    sc, _, res, results = run
    for q, r in enumerate(results.values()):
        r.timing = {
            "period_s": sc.dt,
            "missed": q,
            "lateness_p50_s": 0.001 * (q + 1),
            "lateness_p99_s": 0.01 * (q + 1),
            "lateness_max_s": 0.1 * (q + 1),
            "lateness": np.zeros(sc.steps),
        }
    try:
        m = run_metrics(_outcome(sc, res, results, mode="realtime"))
    finally:
        for r in results.values():
            r.timing = None
    rt = m["realtime"]
    assert rt["miss_rate"] == pytest.approx((0 + 1 + 2 + 3) / (4 * sc.steps))
    assert rt["lateness_p99_s"] == pytest.approx(0.04) and rt["lateness_max_s"] == pytest.approx(0.4)
    assert "lateness" not in m["agents"]["1"]["timing"]


def test_startup_milestones_are_seconds_since_the_launcher_started(run):
    _, _, _, results = run
    s = startup_milestones({"start": 90.0, "run": 91.5, "spawned": 92.0}, results, now=110.0)
    assert s["run_s"] == 1.5 and s["spawned_s"] == 2.0 and s["recorder_up_s"] is None
    assert s["loop_start_s"] == 13.0  # the last process to start its loop: 100 + 3
    assert s["loop_end_s"] == 17.0 and s["written_s"] == 20.0


def test_the_group_writes_every_field_of_the_record(run):
    sc, strategy, _, _ = run
    grp = Group(sc, strategy, range(sc.N))
    assert set(grp.rec.series()) == {f.name for f in fields_of(sc)}
