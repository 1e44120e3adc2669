"""Agent faults in real multi-process runs: detection latency, re-stabilisation, final error.

    python bench/faults.py               # every case, 3 repeats (about 5 minutes on 2 cores)
    python bench/faults.py --quick       # 1 repeat
    python bench/faults.py --only pause  # the cases whose name contains "pause"

Every run is ``python -m hanes_agents.cli run SCENARIO --out DIR --quiet [--mode realtime]
[--no-record]`` on the leader-follower scenario shortened to ``--t-final`` (8 s) with one
``[[faults.agents]]`` table appended (agent 4 at t = 2 s), as tests/test_runtime_faults.py
does.  Agent 3 hears agent 4, so the fault is seen as agent 3's switch to emergency
mode (``metrics.json`` -> ``mode_switches``: agent "3", lost ["4"]) and its return as
agent 3's switch back (rejoined ["4"]).

Definitions (printed again with the tables):

* fault: ``metrics.json`` -> ``faults.executed[0]`` (step, and ``wall`` = the faulted
  process's clock when it announced the fault; it kills / stops itself 50 ms later).
* detection, steps: (step of agent 3's switch to emergency) - (fault step).
* detection, wall s: real time: steps x dt (the ticks are on the wall clock).  Lockstep
  (recorded runs): the ``wall_time`` of agent 3's ``/agents/3/mode`` sample at the switch
  step in ``run.rrd`` (agent 3's clock when it published that step) - fault ``wall``.
* down: (agent 3 back to normal - agent 3 to emergency) x dt, simulated time.
* back: wall time from SIGCONT (pause, ``resumed_wall``) or the new process's spawn
  (restart, ``restarted_wall``) to agent 3's switch back to normal.
* recover: time from agent 3's switch back to normal until the run's true errors
  (``trajectory.npz`` -> ``e_true``, norm per agent) stay within the scenario tolerance
  of the fault-free run's (``max_i |e_i(t) - e_i^ref(t)| < tol`` from then to the end; a
  NaN counts as outside).  The reference is ``hanes simulate`` of the fault-free
  scenario (bit-identical to lockstep); the fault-free runs' own distance from it is
  printed as the floor.  ``peak`` = max of that distance from the switch back on.
* e_final, t_conv: ``metrics.json`` (over the agents alive at the end; for a crash the
  survivors' errors are over the graph without the crashed agent).
* extra: mode switches other than agent 3 losing / regaining agent 4.

Every process a run starts is stopped: each run has a timeout (SIGINT to the launcher,
then SIGKILL), processes left with this run's scenario path on their command line are
killed by pid, and ``pgrep -f "hanes_agents.cli (host|record)"`` is reported at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LF = ROOT / "scenarios" / "leader_follower.toml"
T_FINAL_LINE = "t_final = 25.0     # [paper]"
FAULTED, NEIGHBOUR = "4", "3"  # agent 3 hears agent 4 (and the leader 2)
RUN_TIMEOUT_S = 120.0


@dataclass
class Case:
    name: str
    mode: str  # lockstep | realtime
    fault: str  # "" (fault-free), crash | pause | restart
    duration: float = 0.0
    emergency: str = ""  # an [emergency] table's body
    record: bool = False  # a recording (lockstep: for the wall times)
    repeats: int | None = None  # None: --repeats
    t_final: float | None = None  # None: --t-final


CASES = [
    Case("base lockstep", "lockstep", "", record=True, repeats=1),  # deterministic
    Case("base realtime", "realtime", ""),
    Case("crash lockstep", "lockstep", "crash", record=True),
    Case("crash realtime", "realtime", "crash"),
    Case("restart realtime", "realtime", "restart", duration=1.0),
    Case("pause realtime silence=0.5", "realtime", "pause", duration=1.5),
    Case("pause realtime silence=0.1", "realtime", "pause", duration=1.5, emergency="silence = 0.1"),
    Case("pause lockstep stall=1.0", "lockstep", "pause", duration=1.5, emergency="stall = 1.0", record=True),
    # In lockstep the three others run on at 1000+ steps/s once they stop waiting for agent 4:
    # they finish before it resumes (tried up to t_final = 40 s: a rejoin in 1 of 5 runs), so
    # these two measure detection and the final error, not a rejoin.
    Case("pause lockstep stall=0.2", "lockstep", "pause", duration=1.5, emergency="stall = 0.2", record=True),
]


def scenario_text(case: Case, t_final: float) -> str:
    text = LF.read_text()
    if T_FINAL_LINE not in text:
        raise SystemExit(f"{LF}: no line {T_FINAL_LINE!r} to shorten")
    text = text.replace(T_FINAL_LINE, f"t_final = {t_final}") + "\n"
    if case.emergency:
        text += f"\n[emergency]\n{case.emergency}\n"
    if case.fault:
        text += f'\n[[faults.agents]]\nagent = "{FAULTED}"\nkind = "{case.fault}"\nt = 2.0\n'
        if case.duration:
            text += f"duration = {case.duration}\n"
    return text


# -- running ---------------------------------------------------------------------------


def _ours(tag: str) -> list[int]:
    """PIDs of processes whose command line holds ``tag`` (a path under our temp dir)."""
    out = subprocess.run(["pgrep", "-f", tag], capture_output=True, text=True).stdout
    return [int(p) for p in out.split() if int(p) != os.getpid()]


def run_once(scenario: Path, out: Path, case: Case) -> tuple[int, float, str]:
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", str(scenario), "--out", str(out), "--quiet"]
    cmd += ["--mode", case.mode] if case.mode != "lockstep" else []
    cmd += [] if case.record else ["--no-record"]
    t0 = time.monotonic()
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        _, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGINT)  # the launcher stops its children on Ctrl-C
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _, err = proc.communicate()
        err = f"timed out after {RUN_TIMEOUT_S:.0f} s; " + (err or "")
    # the agent processes run in sessions of their own: anything left of this run (its
    # command line names our scenario file) is ours to stop
    for _ in range(50):
        if not _ours(str(scenario)):
            break
        time.sleep(0.1)
    for pid in _ours(str(scenario)):
        try:
            os.kill(pid, signal.SIGKILL)
            err = (err or "") + f"\n[bench] killed leftover pid {pid}"
        except ProcessLookupError:
            pass
    return proc.returncode, time.monotonic() - t0, (err or "").strip()


# -- measuring -------------------------------------------------------------------------


def _switch(m: dict, lost: bool, after_step: int) -> dict | None:
    key = "lost" if lost else "rejoined"
    for s in m["mode_switches"]:
        if s["agent"] == NEIGHBOUR and FAULTED in s[key] and s["step"] >= after_step:
            return s
    return None


def _settle(dev: np.ndarray, tol: float, k_from: int) -> int | None:
    """First step k >= k_from from which dev stays < tol to the end (NaN: not settled)."""
    bad = ~(dev < tol)
    bad[:k_from] = True
    if bad[-1]:
        return None
    above = np.flatnonzero(bad)
    return int(above[-1]) + 1 if above.size else k_from


@dataclass
class Result:
    case: str
    rep: int
    ok: bool
    rc: int
    run_s: float
    error: str = ""
    det_steps: int | None = None
    det_s: float | None = None
    back_s: float | None = None  # rejoin after SIGCONT / respawn
    down_s: float | None = None
    recover_s: float | None = None
    peak: float | None = None
    floor: float | None = None  # fault-free: max distance from the lockstep reference
    e_final: float | None = None
    t_conv: float | None = None
    extra: list = field(default_factory=list)
    notes: list = field(default_factory=list)


def measure(
    case: Case, rep: int, out: Path, rc: int, run_s: float, err: str, ref: np.ndarray | None, dt: float, tol: float
) -> Result:
    r = Result(case.name, rep, False, rc, run_s)
    mpath = out / "metrics.json"
    if rc != 0 or not mpath.exists():
        r.error = (err.splitlines() or ["no metrics.json"])[-1][:200]
        return r
    m = json.loads(mpath.read_text())
    r.ok = bool(m.get("complete"))
    if not r.ok:
        r.error = f"incomplete: {m.get('reason')}"
    r.e_final, r.t_conv = m.get("e_final"), m.get("t_conv")
    z = np.load(out / "trajectory.npz")
    e = np.linalg.norm(z["e_true"], axis=2)  # (K, N), NaN for missing agents
    if ref is not None and ref.shape != e.shape:
        ref = None
    if not case.fault:
        r.extra = [(s["agent"], s["step"], s["mode_after"]) for s in m["mode_switches"]]
        if ref is not None:
            r.floor = float(np.nanmax(np.abs(e - ref)))
        return r
    ex = m["faults"]["executed"]
    if not ex:
        r.ok, r.error = False, "no fault executed"
        return r
    f = ex[0]
    k_f, w_f = int(f["step"]), float(f["wall"])
    det = _switch(m, True, k_f)
    back = _switch(m, False, det["step"]) if det else None
    r.extra = [
        (s["agent"], s["step"], s["mode_after"], s["lost"] or s["rejoined"])
        for s in m["mode_switches"]
        if s is not det and s is not back
    ]

    wall_of = None  # step -> agent 3's wall clock when it published that step
    if case.mode == "realtime":  # ticks on the wall clock: t0 + k dt, with t0 ~ fault wall - k_f dt
        wall_of = lambda k: w_f + (k - k_f) * dt  # noqa: E731
    elif case.record and (out / "run.rrd").exists():
        from hanes_agents.recording import read_rrd

        rec = read_rrd(out / "run.rrd")
        steps, _ = rec.scalars(f"/agents/{NEIGHBOUR}/mode")
        wall = rec.index(f"/agents/{NEIGHBOUR}/mode", "wall_time")
        table_ = dict(zip(steps.tolist(), wall.tolist(), strict=True))
        wall_of = table_.get
    early = [
        s["step"] for s in m["mode_switches"] if s["agent"] == NEIGHBOUR and FAULTED in s["lost"] and s["step"] < k_f
    ]
    if early:
        r.notes.append(f"agent {NEIGHBOUR} lost agent {FAULTED} before the fault, at step(s) {early}")
    if det is None:
        r.notes.append(f"no emergency switch of agent {NEIGHBOUR} at or after the fault")
    else:
        r.det_steps = int(det["step"]) - k_f
        w = wall_of(int(det["step"])) if wall_of else None
        # lockstep: the neighbour's own log of when it counted agent 4 gone is the direct measure
        seen = [
            g["wall"]
            for g in m["agents"].get(NEIGHBOUR, {}).get("network", [])
            if g.get("agent") == FAULTED and "wall" in g and g.get("why") != "back"
        ]
        if case.mode == "lockstep" and seen:
            w = seen[0]
        r.det_s = None if w is None else w - w_f
    if back is not None:
        k_b = int(back["step"])
        r.down_s = (k_b - int(det["step"])) * dt
        w_ret = f.get("resumed_wall") or f.get("restarted_wall")
        w = wall_of(k_b) if wall_of else None
        if w_ret and w is not None:
            r.back_s = w - float(w_ret)
        if ref is not None and case.fault != "crash":
            dev = np.max(np.abs(e - ref), axis=1)
            dev = np.where(np.isnan(e).any(axis=1), np.nan, dev)
            k_s = _settle(dev, tol, k_b)
            r.recover_s = None if k_s is None else (k_s - k_b) * dt
            r.peak = float(np.nanmax(dev[k_b:]))
    elif det is not None:
        r.notes.append(f"agent {FAULTED} not back before the end")
    if case.fault == "pause" and case.mode == "realtime" and np.all(z["x"][k_f, int(FAULTED) - 1] == 0):
        r.notes.append(f"x[{k_f}] of agent {FAULTED} is 0 (the paused tick has no row)")
    if case.fault == "restart" and back is not None:
        gap = np.flatnonzero(np.isnan(z["x"][:, int(FAULTED) - 1, 0]))
        others = np.isnan(e[:, [0, 1]]).any(axis=1).sum()
        if others:
            r.notes.append(
                f"agent {FAULTED}'s x NaN for {gap.size} steps; e_true of agents 1, 2 (which do not hear it) NaN for {others}"
            )
    return r


# -- printing --------------------------------------------------------------------------


def stat(vals: list, fmt: str = "{:.3f}") -> str:
    v = [x for x in vals if x is not None]
    miss = len(vals) - len(v)
    if not v:
        return "-" if not vals else "never" if miss else "-"
    a = np.array(v, dtype=float)
    s = (
        fmt.format(np.median(a))
        if len(a) == 1
        else f"{fmt.format(np.median(a))} [{fmt.format(a.min())}..{fmt.format(a.max())}]"
    )
    return s + (f" +{miss} never" if miss else "")


def table(rows: list[list[str]], head: list[str]) -> str:
    w = [max(len(r[i]) for r in [*rows, head]) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r))  # noqa: E731
    return "\n".join([line(head), "  ".join("-" * x for x in w)] + [line(r) for r in rows])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per case (default 3)")
    ap.add_argument("--quick", action="store_true", help="one run per case")
    ap.add_argument(
        "--only",
        action="append",
        default=[],
        help="run only the cases whose name contains this (repeatable); the lockstep baseline always runs",
    )
    ap.add_argument("--t-final", type=float, default=8.0, help="scenario length, s (default 8)")
    ap.add_argument("--keep", type=Path, help="keep the runs' directories here (default: a temp dir, removed)")
    ap.add_argument("--json", type=Path, help="also write every run's numbers to this file")
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats

    from hanes_agents.scenario import load_scenario

    sc = load_scenario(LF)
    dt, tol = sc.dt, sc.tolerance
    cases = [c for c in CASES if c.name == "base lockstep" or not args.only or any(o in c.name for o in args.only)]
    work = Path(tempfile.mkdtemp(prefix="hanes-bench-faults-")) if args.keep is None else args.keep
    work.mkdir(parents=True, exist_ok=True)
    print(
        f"bench/faults.py: leader_follower, t_final {args.t_final} s, dt {dt}, tolerance {tol}; agent {FAULTED} faulted at t = 2 s, "
        f"{repeats} repeat(s); runs in {work}",
        flush=True,
    )
    results: list[Result] = []
    refs: dict[float, np.ndarray | None] = {}  # t_final -> fault-free ||e_true||, (K, N), from `hanes simulate`
    foreign: set[str] = set()  # hanes host/record processes of other runs seen while we ran
    t_start = time.monotonic()

    def reference(t_final: float) -> np.ndarray | None:
        if t_final not in refs:
            base = Case("ref", "lockstep", "")
            scen, out = work / f"ref-T{t_final:g}.toml", work / f"ref-T{t_final:g}"
            scen.write_text(scenario_text(base, t_final))
            p = subprocess.run(
                [sys.executable, "-m", "hanes_agents.cli", "simulate", str(scen), "--out", str(out)],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=RUN_TIMEOUT_S,
            )
            refs[t_final] = (
                np.linalg.norm(np.load(out / "trajectory.npz")["e_true"], axis=2) if p.returncode == 0 else None
            )
            if p.returncode != 0:
                print(f"  reference simulate (t_final {t_final:g}) failed: {p.stderr.strip()[-200:]}")
        return refs[t_final]

    def note_foreign() -> None:
        out = subprocess.run(
            ["pgrep", "-af", "hanes_agents.cli (host|record|run)"], capture_output=True, text=True
        ).stdout
        foreign.update(ln for ln in out.splitlines() if "pgrep" not in ln and str(work) not in ln)

    try:
        for case in cases:
            tag = case.name.replace(" ", "_").replace("=", "")
            t_final = case.t_final or args.t_final
            scenario = work / f"{tag}.toml"
            scenario.write_text(scenario_text(case, t_final))
            load_scenario(scenario)  # a bad table fails here, not in six processes
            ref = reference(t_final)
            for rep in range(case.repeats or repeats):
                out = work / f"{tag}-{rep}"
                shutil.rmtree(out, ignore_errors=True)
                note_foreign()
                rc, run_s, err = run_once(scenario, out, case)
                r = measure(case, rep, out, rc, run_s, err, ref, dt, tol)
                results.append(r)
                bits = [f"{case.name} #{rep}: rc {rc}, {run_s:.1f} s"]
                if r.error:
                    bits.append(f"FAILED: {r.error}")
                if r.det_steps is not None:
                    bits.append(f"detect {r.det_steps} steps" + (f" / {r.det_s:.3f} s" if r.det_s is not None else ""))
                if r.down_s is not None:
                    bits.append(f"down {r.down_s:.2f} s")
                if r.back_s is not None:
                    bits.append(f"back {r.back_s:.3f} s after SIGCONT/respawn")
                if r.recover_s is not None or r.peak is not None:
                    bits.append(
                        f"recover {'never' if r.recover_s is None else f'{r.recover_s:.2f} s'} (peak after return {r.peak:.3f})"
                    )
                if r.floor is not None:
                    bits.append(f"max |e - e_ref| {r.floor:.2e}")
                bits.append(f"e_final {r.e_final:.4f}" if r.e_final is not None else "e_final -")
                bits.append(f"t_conv {r.t_conv}")
                if r.extra:
                    bits.append(f"extra switches {r.extra}")
                bits += r.notes
                print("  " + "; ".join(bits), flush=True)
    finally:
        time.sleep(0.5)
        left = subprocess.run(["pgrep", "-af", "hanes_agents.cli (host|record)"], capture_output=True, text=True).stdout
        left = [ln for ln in left.splitlines() if "pgrep" not in ln]
        ours = [ln for ln in left if str(work) in ln]
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)

    by = {c.name: [r for r in results if r.case == c.name] for c in cases}
    print(
        f"\n{len(results)} runs in {time.monotonic() - t_start:.0f} s; median [min..max] over the runs that completed (ok)"
    )
    print(
        f"\nDetection: agent {NEIGHBOUR} -> emergency (lost {FAULTED}) after agent {FAULTED}'s fault at step 200 (t = 2 s)"
    )
    rows = []
    for c in cases:
        if not c.fault:
            continue
        rs = by[c.name]
        good = [r for r in rs if r.ok]
        returns = c.fault != "crash"
        backs = [r for r in good if r.down_s is not None]
        rows.append(
            [
                c.name,
                f"{len(good)}/{len(rs)}",
                stat([r.det_steps for r in good], "{:.0f}"),
                stat([r.det_s for r in good]),
                "-" if not returns else stat([r.down_s for r in backs], "{:.2f}") if backs else "not back",
                "-" if not returns else stat([r.back_s for r in backs], "{:.3f}") if backs else "not back",
            ]
        )
    print(table(rows, ["case", "ok", "steps", "wall s", "down (sim s)", "back s"]))

    print(f"\nRe-stabilisation and final error (tolerance {tol}; e_ref = fault-free `hanes simulate`, = lockstep)")
    rows = []
    for c in cases:
        rs = by[c.name]
        good = [r for r in rs if r.ok]
        backs = [r for r in good if r.down_s is not None]
        if c.fault in ("", "crash"):
            rec = peak = "-"
            if not c.fault:
                peak = stat([r.floor for r in good], "{:.1e}") + " (floor)"
        elif not backs:
            rec = peak = "not back"
        else:
            rec, peak = stat([r.recover_s for r in backs], "{:.2f}"), stat([r.peak for r in backs])
        rows.append(
            [
                c.name,
                f"{len(good)}/{len(rs)}",
                rec,
                peak,
                stat([r.e_final for r in good], "{:.4f}"),
                stat([r.t_conv for r in good], "{:.2f}"),
                stat([len(r.extra) for r in good], "{:.0f}") if good else "-",
            ]
        )
    print(table(rows, ["case", "ok", "recover s", "peak |e-e_ref|", "e_final", "t_conv s", "extra"]))
    print(f"""
steps   : agent 3's emergency switch step - the fault step (metrics.json mode_switches, faults.executed[0])
wall s  : from faults.executed[0].wall (the faulted process announces the fault, then SIGKILLs / SIGSTOPs itself
          50 ms later) to the switch: realtime: steps x dt; lockstep: run.rrd wall_time of /agents/3/mode at the switch step
down    : (agent 3 back to normal - agent 3 to emergency) steps x dt (simulated time; in realtime = wall time)
back s  : wall time from SIGCONT (pause: resumed_wall) / the new process's spawn (restart: restarted_wall) to agent 3's
          switch back to normal (realtime: fault wall + steps x dt; lockstep: run.rrd wall_time)
recover : from agent 3's switch back to normal until max_i |e_true_i(t) - e_ref_i(t)| < {tol} holds to the end
          (e_true: trajectory.npz, norm per agent; NaN = not recovered); "never" = still above at t_final
peak    : max of that distance from agent 3's switch back on; (floor): a fault-free run's max distance from e_ref
          over the whole run (lockstep: 0 = bit-identical to simulate; realtime: timing noise)
e_final, t_conv : metrics.json (after a crash: the survivors, over the graph without agent 4); "never" = t_conv None
extra   : mode switches other than agent 3 losing / regaining agent 4 (listed per run above)""")
    print(
        f"\nleftover hanes host/record processes of this benchmark: {len(ours)}" + "".join(f"\n  {ln}" for ln in ours)
    )
    if len(left) > len(ours) or foreign:
        print(
            f"other hanes processes (not started by this benchmark) running now: {len(left) - len(ours)}; "
            f"seen at run starts: {len(foreign)} distinct - they share the CPU with these runs"
        )
    if args.json:
        args.json.write_text(json.dumps([r.__dict__ for r in results], indent=1, default=str))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
