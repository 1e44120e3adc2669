"""One reference run end to end: solve the game, simulate, measure, write the outputs."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hanes_agents.agent import failing, fault_schedule, reconfigured_loops
from hanes_agents.linear import local_error_matrix
from hanes_agents.nash import (
    GAP_MAX_DIM,
    SolverError,
    Strategy,
    care,
    critic_verdict,
    graphical_game,
    initial_error,
    local_gains,
    nash_gaps,
    profile_costs,
    scenario_network,
    scenario_verdict,
    solve,
)
from hanes_agents.results import metrics as metrics_mod
from hanes_agents.scenario import Scenario
from hanes_agents.simulate import SimResult, simulate


def critic_reference(sc: Scenario) -> np.ndarray:
    """Discounted decoupled Riccati solutions the critic should approach, (N, n, n)."""
    if sc.game.critic is None:
        raise ValueError(f"scenario {sc.name!r} has no critic")
    rho = -math.log(sc.game.critic.discount)
    M = local_error_matrix(sc.graph.adjacency, sc.graph.pinning, sc.leaders)
    out = []
    for i, a in enumerate(sc.agents):
        s = M[i, i]
        out.append(care(a.A - 0.5 * rho * np.eye(a.n), a.B, a.Q, a.R / (s * s)).P)
    return np.array(out)


def critic_network_value(sc: Scenario, P_hat: np.ndarray) -> np.ndarray | None:
    """The true discounted value, on the whole network, of the policy the critic runs at the end.

    The actor of ``P_hat`` is ``K_i = s_i R_i^{-1} B_i^T P_hat_i``; on the stacked loop of all
    agents with those gains, agent i's discounted cost ``int e^{-rho t} (e_i^T Q_i e_i + u_i^T R_i
    u_i) dt`` (the cost the critic samples: no neighbour's control) is ``e^T P_i e`` with ``P_i`` from the Lyapunov equation of the loop
    shifted by ``-rho/2`` (:func:`~hanes_agents.nash.profile_costs` on the game with drift
    ``A - rho/2 I``).  Returns each agent's block on its own error, ``P_i[e_i, e_i]`` (N, n, n):
    what ``e_i^T P_hat_i e_i`` estimates when the others' errors are zero.  None when the
    policy is not stabilising (its cost is infinite) or the game is not graphical."""
    if sc.game.critic is None or sc.game.type != "graphical":
        return None
    game = graphical_game(sc)
    rho = -math.log(sc.game.critic.discount)
    # the critic's own cost, e_i'Q_i e_i + u_i'R_i u_i: it does not know its neighbours' controls,
    # so the others' terms u_j'R_ij u_j are in neither what it estimates nor what it is compared with
    shifted = dataclasses.replace(game, A=game.A - 0.5 * rho * np.eye(game.n), R_cross=np.zeros_like(game.R_cross))
    P_hat = np.asarray(P_hat, dtype=float)
    K = local_gains(game, P_hat)  # the actor's gain, K_i = s_i R_i^{-1} B_i^T P_hat_i
    actor = Strategy(
        solver="critic", local=True, K=K, P=P_hat, residual=0.0, iterations=0, eigenvalues=np.array([]), wall_s=0.0
    )
    try:
        P_full = profile_costs(shifted, actor)
    except SolverError:
        return None
    n = game.n
    return np.stack([P_full[i, i * n : (i + 1) * n, i * n : (i + 1) * n] for i in range(game.N)])


# N n above which a run's metrics leave the Nash gaps out: they take a Riccati solve of size
# N n per agent, so their cost grows as (N n)^4 (on this 2-core machine 0.2 s at N n = 32,
# 39 s at 128, where the run itself may take 2 s); `hanes nash` computes them up to GAP_MAX_DIM
RUN_GAP_MAX_DIM = 32


def stability_summary(sc: Scenario, strategy: Strategy) -> dict[str, Any]:
    """What the network-loop check proves for the loop ``sc`` runs with ``strategy``:
    ``{verdict, condition, figures}`` (proven, necessary only, unstable, unknown: nash.verdict)."""
    ns = scenario_network(sc, strategy=strategy) if sc.game.gain_source == "solver" else None
    return (critic_verdict() if ns is None else scenario_verdict(sc, ns, strategy)).as_dict()


def nash_summary(sc: Scenario, strategy: Strategy, solve_s: float) -> dict[str, Any]:
    """``metrics.json`` → ``nash``: the solver, its residual and iterations, and the Nash gaps
    (``None`` above ``RUN_GAP_MAX_DIM``, with the reason in ``gap_skipped``)."""
    d = sc.N * sc.n
    out = {
        "solver": strategy.solver if sc.game.gain_source == "solver" else "critic",
        "residual": strategy.residual,
        "iterations": strategy.iterations,
        "solve_s": solve_s,
        "gap": nash_gaps(sc, strategy, initial_error(sc)) if d <= RUN_GAP_MAX_DIM else None,
    }
    out["stability"] = stability_summary(sc, strategy)
    if d > RUN_GAP_MAX_DIM:
        out["gap_skipped"] = f"N n = {d} > {RUN_GAP_MAX_DIM}: the gaps take a Riccati solve of size N n per agent; " + (
            "`hanes nash SCENARIO` computes them" if d <= GAP_MAX_DIM else f"none above N n = {GAP_MAX_DIM}"
        )
    return out


def build_metrics(sc: Scenario, res: SimResult, nash: dict[str, Any], mode: str = "simulate") -> dict[str, Any]:
    m: dict[str, Any] = {"scenario": sc.name, "scenario_file": sc.path, "seed": sc.seed, "mode": mode}
    m.update(metrics_mod.summarise(res.t, res.e_true, sc.tolerance))
    m["jumps"] = res.jumps
    m["jump_count"] = len(res.jumps)
    m["mode_switches"] = res.mode_switches
    m["mode_switch_count"] = len(res.mode_switches)
    m["faults"] = fault_schedule.planned(sc)
    declined = res.declined
    assert declined is not None  # simulate() and the runtime's assembly always set it
    m["declined_jumps"] = {a.id: int(declined[i]) for i, a in enumerate(sc.agents)}
    m["events"] = res.events
    m["messages"] = res.messages
    m["nash"] = nash
    m["controls"] = {
        a.id: {
            "min": float(np.nanmin(res.u[:, i])),
            "max": float(np.nanmax(res.u[:, i])),
            "mean": float(np.nanmean(res.u[:, i])),
        }
        for i, a in enumerate(sc.agents)
    }
    m["team_cost"] = float(np.trapezoid(metrics_mod.team_cost(np.nan_to_num(res.e_true), sc.game.Q_team), res.t))
    if res.P_hat is not None:
        P_iso = critic_reference(sc)
        P_fin = res.P_hat[-1]
        P_net = critic_network_value(sc, P_fin)

        def rel(P_ref: np.ndarray) -> list[float]:
            return (np.linalg.norm(P_fin - P_ref, axis=(1, 2)) / np.linalg.norm(P_ref, axis=(1, 2))).tolist()

        # the reference is the network's value of the policy the critic runs; the isolated
        # agent's Riccati solution ignores what the neighbours' actions do to e_i
        m["critic"] = {
            "P_hat_final": P_fin.tolist(),
            "P_reference": None if P_net is None else P_net.tolist(),
            "rel_error": None if P_net is None else rel(P_net),
            "reference": "network value of the final critic policy (discounted Lyapunov on the stacked loop)",
            "P_isolated": P_iso.tolist(),
            "rel_error_isolated": rel(P_iso),
        }
    m["steps"] = sc.steps
    m["loop_s"] = res.loop_s
    m["wall_s"] = res.loop_s + nash.get("solve_s", 0.0)
    m["steps_per_s"] = sc.steps / res.loop_s if res.loop_s > 0 else None
    m["complete"], m["reason"], m["complete_to_step"] = True, None, sc.steps - 1
    m["degraded"] = degraded(sc, res)
    # the loop the agents ran together after their emergency reconfigurations (each checked only its own)
    loops = reconfigured_loops(sc, lambda: solve(sc, eigenvalues=False), res.mode_switches)
    m["emergency_loops"] = loops
    for q, lp in enumerate(loops):
        if not failing(lp):
            continue
        what = (
            []
            if lp["stable"]
            else [f"the reconfigured network loop is not asymptotically stable (max Re {lp['max_re']:+.4g})"]
        )
        if lp["cut_off"]:
            held = (
                f" ({', '.join(lp['holding_leader'])} follow a lost leader's held value)"
                if lp["holding_leader"]
                else ""
            )
            what.append(f"agents {', '.join(lp['cut_off'])} are cut off from the reference{held}")
        lost = "; ".join(f"{a} lost {', '.join(v)}" for a, v in lp["lost"].items())
        until = f"to step {loops[q + 1]['step'] - 1}" if q + 1 < len(loops) else "to the end"
        m["degraded"].append(f"from step {lp['step']} {until} ({lost}): {' and '.join(what)}")
    return m


def degraded(sc: Scenario, res: SimResult) -> list[str]:
    """Why a complete run is not the run its scenario describes, as far as its data shows.

    Today: agents that end the run in emergency mode (a lost neighbour never came back, e.g.
    a crash, or every message lost to a router outage).  The runtime adds what only it sees
    (router outages, agents lost, a recorder that died); an empty list is an undisturbed run.
    """
    last = np.flatnonzero(res.mode[-1] != 0)
    if not last.size:
        return []
    who = ", ".join(sc.agents[i].id for i in last)
    since = [int(np.flatnonzero(res.mode[:, i] == 0)[-1]) + 1 if (res.mode[:, i] == 0).any() else 0 for i in last]
    return [f"agent{'s' if last.size > 1 else ''} {who} end the run in emergency mode (since step {min(since)})"]


def partial_metrics(sc: Scenario, res: SimResult, nash: dict[str, Any], mode: str = "simulate") -> dict[str, Any]:
    """What a run that ended early can truthfully say: its records so far, why it ended, and
    ``complete_to_step``, the last step every agent completed (-1: none).  No convergence
    figures: they would describe a run that did not happen."""
    last = -1 if res.last_step is None else res.last_step
    m: dict[str, Any] = {"scenario": sc.name, "scenario_file": sc.path, "seed": sc.seed, "mode": mode, "nash": nash}
    m["jumps"], m["mode_switches"], m["events"] = res.jumps, res.mode_switches, res.events
    m["messages"] = res.messages
    m["steps"] = sc.steps
    m["complete"], m["reason"], m["complete_to_step"] = False, res.stopped, last
    m["t_complete"] = round(last * sc.dt, 12) if last >= 0 else None
    m["loop_s"] = res.loop_s
    return m


def hybrid_arc(res: SimResult, ids: Sequence[str], dwell: float) -> dict[str, np.ndarray]:
    """The jumps as HyEQ's hybrid arcs hold them: at each jump both x(t, j) and x(t, j + 1).

    ``tau`` (K, N) is each agent's dwell timer at the samples, a state of the hybrid system:
    tau' = 1 while flowing, tau+ = 0 at a jump, tau(0) = ``dwell`` (ready to jump); the flow set
    is C u {tau < dwell} and the jump set D n {tau >= dwell} (docs/formulation.md section 4).

    ``jump_t`` (J,) the jump instants (inside a step with ``hybrid.timing = "crossing"``),
    ``jump_step`` (J,) the step whose sample first shows the post-jump state, ``jump_agent``
    (J,) agent indices, ``jump_j`` (J,) the hybrid time j after the jump, and ``x_pre`` /
    ``x_post`` (J, n) the agent's state just before and just after it."""
    n = res.x.shape[2]
    order = {a: i for i, a in enumerate(ids)}
    last = np.full((len(res.t), len(ids)), -float(dwell))  # the last jump time at or before each sample
    for jp in sorted(res.jumps, key=lambda jp: float(jp["t"])):
        last[int(jp["step"]) :, order[str(jp["agent"])]] = float(jp["t"])
    return {
        "tau": res.t[:, None] - last,
        "jump_t": np.array([float(jp["t"]) for jp in res.jumps], dtype=float),
        "jump_step": np.array([int(jp["step"]) for jp in res.jumps], dtype=np.int64),
        "jump_agent": np.array([order[str(jp["agent"])] for jp in res.jumps], dtype=np.int64),
        "jump_j": np.array([int(jp.get("j", 0)) for jp in res.jumps], dtype=np.int64),
        "x_pre": np.array([jp["x_before"] for jp in res.jumps], dtype=float).reshape(-1, n),
        "x_post": np.array([jp["x_after"] for jp in res.jumps], dtype=float).reshape(-1, n),
    }


def write_trajectory_npz(path: Path, res: SimResult, ids: Sequence[str], dwell: float) -> None:
    """``trajectory.npz``: the sampled signals (K rows) and the hybrid arc's jumps (:func:`hybrid_arc`)."""
    # Any, not np.ndarray: numpy's stub checks ``**arrays`` against savez's ``allow_pickle: bool`` too
    arrays: dict[str, Any] = {
        "t": res.t,
        "x": res.x,
        "u": res.u,
        "e": res.e,
        "e_true": res.e_true,
        "j": res.j,
        "V": res.V,
        "ref": res.ref,
        "broadcast": res.broadcast,
    }
    if res.P_hat is not None:
        arrays["P_hat"] = res.P_hat
    arrays["mode"] = res.mode
    # the keys in the order the file has always had them; a record field declared since follows
    arrays.update({k: v for k, v in res.series().items() if k not in arrays})
    if res.lateness is not None:
        arrays["lateness"] = res.lateness
    arrays.update(hybrid_arc(res, ids, dwell))
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        np.savez(fh, **arrays)


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary name beside ``path`` to write to; renamed onto ``path`` only if the writing succeeds.

    A full disk or a crash leaves the previous file (or none), never a truncated one.
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


# What a run writes into its --out directory (and so may replace there).
RUN_OUTPUTS = ("trajectory.npz", "metrics.json", "overview.png", "critic.png", "run.rrd", "logs", "spool")


def clear_outputs(out_dir: Path, record: Path | None = None) -> list[str]:
    """Remove an earlier run's outputs from ``out_dir`` (only the names a run writes); their names.

    A new run in the same directory must not leave an old recording or old logs beside its
    new results.  Other files in the directory are left alone.
    """
    import shutil

    names = [*RUN_OUTPUTS]
    if record is not None:
        names.append(str(record))
    gone = []
    for name in names:
        p = out_dir / name
        for q in (p, Path(f"{p}.ledger.json"), Path(f"{p}.viewer-url"), Path(f"{p}.viewer.log")):
            if q.is_dir() and not q.is_symlink():
                shutil.rmtree(q)
                gone.append(q.name)
            elif q.exists() or q.is_symlink():
                q.unlink()
                gone.append(q.name)
    return gone


def strict_json(o: Any) -> Any:
    """``o`` with every non-finite float replaced by ``None`` (JSON has no NaN or Infinity)."""
    if isinstance(o, float | np.floating):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: strict_json(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [strict_json(v) for v in o]
    if isinstance(o, np.ndarray):
        return strict_json(o.tolist())
    if isinstance(o, np.integer | np.bool_):
        return o.item()
    return o


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Strict JSON (non-finite numbers become null), written atomically."""
    text = json.dumps(strict_json(data), indent=2, default=jsonable, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def solve_timed(sc: Scenario) -> tuple[Strategy, float]:
    """The scenario's strategy profile and the seconds it took: solved once, for the network
    check before a run and for the run itself."""
    t0 = time.perf_counter()
    strategy = solve(sc)
    return strategy, time.perf_counter() - t0


def run_reference(
    sc: Scenario, out_dir: Path, plot: bool = False, solved: tuple[Strategy, float] | None = None
) -> dict[str, Any]:
    """Solve (unless ``solved``, from :func:`solve_timed`, is given), simulate and write
    ``trajectory.npz``, ``metrics.json`` (and figures) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    strategy, solve_s = solve_timed(sc) if solved is None else solved
    res = simulate(sc, strategy)
    nash = nash_summary(sc, strategy, solve_s)
    m = build_metrics(sc, res, nash) if res.stopped is None else partial_metrics(sc, res, nash)
    write_trajectory_npz(out_dir / "trajectory.npz", res, [a.id for a in sc.agents], sc.hybrid.dwell)
    write_json(out_dir / "metrics.json", m)
    if plot and res.stopped is None:
        from hanes_agents.results import plots

        plots.overview(sc, res, out_dir / "overview.png")
        if res.P_hat is not None:
            ref = m["critic"]["P_reference"] or m["critic"]["P_isolated"]
            plots.critic(sc, res, np.array(ref), out_dir / "critic.png", network=m["critic"]["P_reference"] is not None)
    return m
