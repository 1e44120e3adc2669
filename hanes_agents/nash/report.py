"""Side-by-side comparison of every solver that applies to a scenario's game (``hanes nash``).

:func:`compare` returns plain data (lists, floats, None; complex eigenvalues as
``[re, im]`` pairs) so it can be printed as JSON; :func:`format_table` renders it for a
terminal.  A solver that fails is reported with its error instead of aborting the
comparison.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hanes_agents.nash.game import GraphicalGame, game_of, initial_error
from hanes_agents.nash.gap import nash_gaps, side_gaps
from hanes_agents.nash.local_nash import CRITERIA, initial_covariance, local_gaps
from hanes_agents.nash.riccati import SolverError
from hanes_agents.nash.solvers import SOLVERS_BY_GAME, solve
from hanes_agents.nash.stability import network_stability, scenario_network
from hanes_agents.nash.verdict import Verdict, scenario_verdict
from hanes_agents.scenario import Scenario

__all__ = ["EXACT_MAX_DIM", "GAP_MAX_DIM", "compare", "format_table"]

GAP_MAX_DIM = 256  # N n above which Nash gaps (N global Lyapunov + Riccati solves) are skipped
EXACT_MAX_DIM = 256  # N n above which the exact solver (O(N (N n)^3) per iteration) is skipped


def _eigs(ev: np.ndarray) -> list[list[float]]:
    return [[float(z.real), float(z.imag)] for z in np.asarray(ev, dtype=complex)]


def _info(info: dict) -> dict:
    out: dict[str, Any] = {}
    for k, v in info.items():
        if k in ("history", "residuals", "local_eigenvalues"):
            continue  # long arrays: the summary is enough here
        out[k] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


def compare(scenario: Scenario) -> dict[str, Any]:
    """Run every solver applicable to ``scenario.game.type`` and collect, per solver: gains,
    value matrices, residual, iterations, closed-loop eigenvalues, Nash gaps at the
    scenario's initial error (and side gaps for zero-sum games) and wall time.

    A failing solver is recorded (``ok = False``, ``error``); if *every* solver fails the
    first SolverError is raised, since then the game itself has no solution."""
    N, n = scenario.N, scenario.n
    d = N * n
    z0 = initial_error(scenario)
    result: dict[str, Any] = {
        "scenario": scenario.name,
        "path": scenario.path,
        "game": scenario.game.type,
        "default_solver": scenario.game.solver,
        "N": N,
        "n": n,
        "m": scenario.m,
        "m_i": [a.m_own for a in scenario.agents],  # each agent's own inputs (the rest are padding)
        "agents": [a.id for a in scenario.agents],
        "roles": [a.role for a in scenario.agents],
        "covariance": scenario.game.covariance,
        "initial": z0.tolist(),
        "dt": scenario.dt,
        "solvers": {},
    }
    failures: list[SolverError] = []
    game = game_of(scenario)
    ids = [a.id for a in scenario.agents]
    for name in SOLVERS_BY_GAME[scenario.game.type]:
        entry: dict[str, Any] = {"ok": False, "error": None}
        result["solvers"][name] = entry
        if name == "exact" and d > EXACT_MAX_DIM:
            entry["error"] = f"skipped: N n = {d} > {EXACT_MAX_DIM} (O(N (N n)^3) work per iteration)"
            continue
        try:
            st = solve(scenario, name)
        except SolverError as exc:
            entry["error"] = f"{type(exc).__name__}: {exc}"
            failures.append(exc)
            continue
        ev = st.eigenvalues
        entry.update(
            ok=True,
            local=st.local,
            K=st.K.tolist(),
            P=st.P.tolist(),
            residual=st.residual,
            iterations=st.iterations,
            eigenvalues=_eigs(ev),
            max_real_eigenvalue=float(ev.real.max()) if ev.size else None,
            wall_s=st.wall_s,
            info=_info(st.info),
        )
        try:
            ns = network_stability(game, st, scenario.dt)
            entry["network"] = {**ns.as_dict(), "problem": ns.problem(ids)}
            # what the check proves for this profile as the scenario would run it (its trigger, faults)
            held = scenario_network(scenario, strategy=st) if scenario.game.gain_source == "solver" else None
            entry["stability"] = (
                scenario_verdict(scenario, held, st) if held is not None else _verdict_of(ns, ids)
            ).as_dict()
        except (SolverError, np.linalg.LinAlgError, ValueError) as exc:  # its figures stay; this one is said
            entry["network"] = {"error": f"{type(exc).__name__}: {exc}"}
            entry["stability"] = {"verdict": "unknown", "condition": entry["network"]["error"], "figures": {}}
        if d <= GAP_MAX_DIM:
            t0 = time.perf_counter()
            # each figure on its own: a best response that does not converge for one solver's
            # profile must not hide that solver's other figures, nor the other solvers
            for key, compute in _gap_figures(scenario, game, st, z0):
                try:
                    value = compute()
                except (SolverError, np.linalg.LinAlgError, ValueError) as exc:
                    entry.setdefault("gap_errors", {})[key] = f"{type(exc).__name__}: {exc}"
                    continue
                if value is not None:
                    entry[key] = value
            entry.setdefault("gaps", None)
            entry["gap_s"] = time.perf_counter() - t0
        else:
            entry["gaps"] = None
            entry["gap_skipped"] = f"N n = {d} > {GAP_MAX_DIM}"
    if failures and not any(e["ok"] for e in result["solvers"].values()):
        raise failures[0]  # nothing to compare: the game itself has no solution (``hanes nash`` exits 3)
    return result


def _verdict_of(ns, ids: list[str]) -> Verdict:
    """A profile's verdict on the loop alone (critic scenarios: the profile is not what runs)."""
    if ns.unknown is not None:
        return Verdict("unknown", ns.unknown)
    problem = ns.problem(ids)
    if problem is not None:
        return Verdict("unstable", problem)
    return Verdict("necessary only", "this profile's loop is stable; the scenario runs the critic's gains instead")


def _gap_figures(scenario: Scenario, game, st, z0: np.ndarray) -> list[tuple[str, Callable[[], Any]]]:
    """The gap figures of one solver's profile, each a key and how to compute it."""
    out: list[tuple[str, Callable[[], Any]]] = [("gaps", lambda: nash_gaps(scenario, st, z0))]
    if st.local and isinstance(game, GraphicalGame):  # the same E tr units as trace / trace_rel
        X0 = initial_covariance(game, scenario.game.covariance)
        out.append(("local_gaps", lambda: st.info.get("local_gaps") or local_gaps(game, st.K, X0)))
        # beside the expectation: what each agent gains from the scenario's own initial error
        out.append(("local_gaps_at_e0", lambda: local_gaps(game, st.K, np.outer(z0, z0))))
    elif "class_gaps" in st.info:  # a wider class than local errors: the gap within it
        out.append(("class_gaps", lambda: st.info["class_gaps"]))
    if scenario.game.type == "zero_sum":
        out.append(("side_gaps", lambda: side_gaps(scenario, st, z0)))
    return out


# --------------------------------------------------------------------------- table


def _num(x: float | None, fmt: str = ".4g") -> str:
    if x is None:
        return "-"
    return format(x, fmt)


def _vec(v: np.ndarray, limit: int = 3) -> str:
    v = np.ravel(v)
    body = " ".join(f"{x:.4g}" for x in v[:limit])
    return body + (" ..." if v.size > limit else "")


def _gain_cell(entry: dict, i: int, n: int) -> str:
    K = np.asarray(entry["K"][i])
    if entry["local"]:
        return _vec(K)
    own = K[:, i * n : (i + 1) * n]
    off = K.copy()
    off[:, i * n : (i + 1) * n] = 0.0
    return f"{_vec(own, 2)} |{np.linalg.norm(off):.2g}|"


def _value_cell(entry: dict, i: int, n: int) -> str:
    P = np.asarray(entry["P"][i])
    blk = P if entry["local"] else P[i * n : (i + 1) * n, i * n : (i + 1) * n]
    return f"{blk[0, 0]:.4g}" if n == 1 else f"tr {np.trace(blk):.4g}"


def _gap_cell(g: dict | None) -> str:
    if g is None:
        return "-"
    if g["abs"] is None:
        return "n/a"
    return f"{g['abs']:.1e} ({g['rel']:.0e})"


def _gap_pair(entry: dict, i: int) -> str:
    if not entry["ok"] or not entry.get("gaps"):
        return "-"
    full = _rel(entry["gaps"][i]["trace_rel"])
    if entry.get("class_gaps"):  # own gains on own and neighbours' errors
        return f"{_rel(entry['class_gaps'][i]['rel'])} | {full}"
    if not entry["local"]:
        return f"global | {full}"
    return f"{_rel(entry['local_gaps'][i]['rel'] if entry.get('local_gaps') else None)} | {full}"


def _at_e0(entry: dict, i: int) -> str:
    gaps = entry.get("local_gaps_at_e0") if entry["ok"] else None
    return _rel(gaps[i]["rel"]) if gaps else "-"


def _rel(x: float | None) -> str:
    """A relative gap; below 1e-12 in size it is rounding (a gap is >= 0 in exact arithmetic)."""
    return "n/a" if x is None else ("~0" if abs(x) < 1e-12 else f"{x:.1e}")


def _widths(result: dict) -> str:
    """``m`` when every agent has it, else the per-agent widths the solvers pad to m."""
    own = result.get("m_i", [])
    return str(result["m"]) if len(set(own)) <= 1 else f"{result['m']} (m_i = {', '.join(map(str, own))}: padded)"


_W0, _W = 14, 18  # label and solver column widths


def format_table(result: dict[str, Any], width: int = 122) -> str:
    """The comparison as a terminal table: one column per solver, in panels of as many
    solvers as fit in ``width`` columns (seven solvers: two panels of 4 and 3)."""
    names = list(result["solvers"])
    S = result["solvers"]
    lines = [
        (
            f"{result['scenario']}: {result['game']} game, N = {result['N']}, n = {result['n']}, m = {_widths(result)} "
            f"(scenario solver: {result['default_solver']})"
        ),
        f"initial {'error e0' if result['game'] == 'graphical' else 'state z0'} = {_vec(np.array(result['initial']), 8)}",
    ]
    fit = max(1, (width - _W0) // _W)
    panels = -(-len(names) // fit)
    size = -(-len(names) // panels)  # balanced: 7 in two panels of 4 and 3
    for p in range(panels):
        lines.append("")
        lines.extend(_panel(result, names[p * size : (p + 1) * size]))
    for s in names:
        if not S[s]["ok"]:
            lines.append(f"{s}: {S[s]['error']}")
            continue
        net = S[s]["network"]
        if net.get("problem") or net.get("error"):
            lines.append(f"{s}: {net.get('problem') or 'network loop not checked: ' + net['error']}")
        for key, why in S[s].get("gap_errors", {}).items():
            lines.append(f"{s}: {key} not computed: {why}")
    return "\n".join(lines)


def _panel(result: dict[str, Any], names: list[str]) -> list[str]:
    """The table's rows for the solvers ``names``."""
    S = result["solvers"]
    n = result["n"]
    w0, w = _W0, _W
    lines: list[str] = []

    def row(label: str, cells: list[str]) -> None:
        lines.append(
            f"{label:<{w0}}" + "".join(f"{c:>{w}}"[-w:] if len(c) <= w else " " + c[: w - 2] + "…" for c in cells)
        )

    row("", names)
    row("", ["-" * (w - 2)] * len(names))
    # the verdict of the network-loop check (nash.verdict), not a bare "ok"
    row("network loop", [S[s]["stability"]["verdict"] if S[s]["ok"] else "FAILED" for s in names])
    ok = [s for s in names if S[s]["ok"]]
    if ok:
        row("time ms", [_num(S[s]["wall_s"] * 1e3, ".3g") if S[s]["ok"] else "-" for s in names])
        row("iterations", [str(S[s]["iterations"]) if S[s]["ok"] else "-" for s in names])
        row("residual", [_num(S[s]["residual"], ".1e") if S[s]["ok"] else "-" for s in names])
        row("network max Re", [_num(S[s]["network"].get("max_re"), ".4g") if S[s]["ok"] else "-" for s in names])
        row(
            f"rho, dt={result['dt']:g}",
            [_num(S[s]["network"]["rho_sampled"], ".6g") if S[s]["ok"] else "-" for s in names],
        )
        if any("contraction" in S[s].get("info", {}) for s in ok):
            row("contraction", [_num(S[s]["info"].get("contraction"), ".3g") if S[s]["ok"] else "-" for s in names])
        lines.append("")
        lines.append("gains K_i (global strategies: own block |off-block norm|)")
        for i, aid in enumerate(result["agents"]):
            row(f"  {aid} ({result['roles'][i]})", [_gain_cell(S[s], i, n) if S[s]["ok"] else "-" for s in names])
        lines.append("values P_i (own block)")
        for i, aid in enumerate(result["agents"]):
            row(f"  {aid}", [_value_cell(S[s], i, n) if S[s]["ok"] else "-" for s in names])
        if any(S[s].get("gaps") for s in ok):
            lines.append("Nash gap at the initial point: abs (rel), >= 0 = what a unilateral deviation gains")
            for i, aid in enumerate(result["agents"]):
                row(f"  {aid}", [_gap_cell(S[s]["gaps"][i]) if S[s]["ok"] and S[s].get("gaps") else "-" for s in names])
            if any(S[s].get("side_gaps") for s in ok):
                for k, sg in enumerate(S[ok[0]]["side_gaps"]):
                    row(
                        f"  {sg['side']} (joint)",
                        [_gap_cell(S[s]["side_gaps"][k]) if S[s]["ok"] else "-" for s in names],
                    )
            if any(S[s].get("local_gaps") for s in ok):
                crit = CRITERIA[result.get("covariance", "error")]
                lines.append(f"Nash gap, relative, {crit}: local (own K_i only, others fixed) | full information")
                if any(S[s].get("class_gaps") for s in names if S[s]["ok"]):
                    lines.append(
                        "  (neighbour_nash's left figure: own gains on own and in-neighbours' errors; ~0: below 1e-12)"
                    )
                for i, aid in enumerate(result["agents"]):
                    row(f"  {aid}", [_gap_pair(S[s], i) for s in names])
                lines.append("local Nash gap, relative, at the scenario's own e0 (own K_i only, others fixed)")
                for i, aid in enumerate(result["agents"]):
                    row(f"  {aid}", [_at_e0(S[s], i) for s in names])
            reasons = [(s, g["agent"], g["reason"]) for s in ok for g in (S[s].get("gaps") or []) if g["reason"]]
            for s, i, why in reasons:
                lines.append(f"  note: {s}, agent {result['agents'][i]}: {why}")
    return lines
