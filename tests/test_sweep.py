"""``hanes sweep``: real runs (``hanes run`` agent processes and the reference simulator), no mocks.

The lockstep sweep of 2 loss values x 2 delays x 2 seeds is run once per module, with two
agent processes of two agents per run (about 25 s with -j 2 on a 2-core machine); the
other tests copy or compare against it.  Every
process a test starts carries a unique ``description`` override, so the leak checks see
only this module's processes even while other runs share the machine.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from runtime_helpers import hanes, hosts_running

SCEN = "scenarios/leader_follower.toml"
TAG = f"sweep-test-{os.getpid()}"
# 301 steps; the scheduled leader jump moved into the run; a tolerance the runs reach;
# decoupled gains (no distributed Nash rounds) keep each `hanes run` to about 2.5 s.
BASE = ["t_final=3", "events.0.t=0.5", "metrics.tolerance=0.2", "game.solver=decoupled", f"description={TAG}"]
GRID = ["--grid", "loss=0,0.3", "--grid", "delay=0,5", "--seeds", "2"]
NUMBERS = ("t_conv", "e_final", "jumps", "sent", "dropped", "delivered", "broadcasts")


def _sets(items):
    return [a for o in items for a in ("--set", o)]


def sweep(out: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return hanes("sweep", SCEN, *GRID, *_sets(BASE), "--out", str(out), *extra, timeout=timeout)


def rows(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def mine() -> list[str]:
    return hosts_running(f"hanes_agents.cli (run|host|record|sweep) .*{TAG}")


def wait_none_mine(timeout: float = 10.0) -> list[str]:
    deadline = time.monotonic() + timeout
    while (left := mine()) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


@pytest.fixture(scope="module")
def lf_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "lf"
    t0 = time.monotonic()
    res = sweep(out, "-j", "2", "--agents-per-process", "2")
    elapsed = time.monotonic() - t0
    print(f"\n8-run lockstep sweep with -j 2: {elapsed:.1f} s")
    assert wait_none_mine() == []
    return out, res, elapsed


def test_lockstep_sweep_2x2x3(lf_sweep):
    out, res, _elapsed = lf_sweep
    assert res.returncode == 0, res.stderr
    assert "8 runs (4 grid points x 2 seeds): 0 done, 8 to run; engine run, 2 workers" in res.stderr
    table = rows(out)
    assert len(table) == 8
    assert list(table[0])[:4] == ["loss", "delay", "seed", "status"]
    assert {(r["loss"], r["delay"], r["seed"]) for r in table} == {
        (l, d, s) for l in ("0", "0.3") for d in ("0", "5") for s in "01"
    }
    for r in table:
        assert r["status"] == "ok", r
        assert (int(r["dropped"]) == 0) if r["loss"] == "0" else (int(r["dropped"]) > 0), r
        assert int(r["sent"]) >= int(r["delivered"]) + int(r["dropped"])  # the rest is still in flight at the end
        assert float(r["t_conv"]) > 0 and float(r["wall_s"]) > 0
        # every-step broadcasting: proven without faults; losses or delays change the loop
        faulted = r["loss"] != "0" or r["delay"] != "0"
        assert r["stability"] == ("necessary only" if faulted else "proven"), r
        run = out / "runs" / r["run"]
        assert r["run"] == f"loss={r['loss']},delay={r['delay']},seed={r['seed']}"
        m = json.loads((run / "metrics.json").read_text())
        assert m["complete"] and m["seed"] == int(r["seed"]) and m["processes"] == 2
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["seeds"] == [0, 1] and manifest["engine"] == "run" and manifest["overrides"] == BASE
    assert [(g["name"], g["key"], g["values"]) for g in manifest["grid"]] == [
        ("loss", "faults.default.loss", ["0", "0.3"]),
        ("delay", "faults.default.delay", ["0", "5"]),
    ]
    assert (out / "summary.png").stat().st_size > 10_000
    # the summary table on stdout: one line per grid point
    lines = res.stdout.strip().splitlines()
    assert lines[0].split() == [
        "loss",
        "delay",
        "n",
        "failed",
        "conv",
        "t_conv",
        "e_final",
        "sent",
        "dropped",
        "stability",
    ]
    assert len(lines) == 5 and all(ln.split()[2] == "2/2" for ln in lines[1:])


def test_resume_skips_finished_runs(lf_sweep, tmp_path):
    src, _, _ = lf_sweep
    out = tmp_path / "lf"
    shutil.copytree(src, out)
    before = (out / "results.csv").read_text()

    t0 = time.monotonic()
    again = sweep(out, "-j", "2")
    assert again.returncode == 0, again.stderr
    assert "8 done, 0 to run" in again.stderr
    assert time.monotonic() - t0 < 15  # no run started (each takes seconds)
    assert (out / "results.csv").read_text() == before

    victim = "loss=0.3,delay=5,seed=1"
    stamps = {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/run.json")}
    (out / "runs" / victim / "metrics.json").unlink()
    third = sweep(out, "-j", "2")
    assert third.returncode == 0, third.stderr
    assert "7 done, 1 to run" in third.stderr
    after = {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/run.json")}
    assert [k for k in stamps if after[k] != stamps[k]] == [victim]
    old, new = rows(src), rows(out)
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in new] == [
        {k: v for k, v in r.items() if k != "wall_s"} for r in old
    ]
    assert [r for r in new if r["run"] != victim] == [r for r in old if r["run"] != victim]

    # a different sweep in the same directory is refused, unless --force (which reuses what still fits)
    other = hanes(
        "sweep", SCEN, "--grid", "loss=0,0.3", "--grid", "delay=0,5", "--seeds", "1", *_sets(BASE), "--out", str(out)
    )
    assert other.returncode == 2
    assert (
        other.stderr.count("\n") == 1
        and "sweep.json" in other.stderr
        and "the seeds" in other.stderr
        and "--force" in other.stderr
    )
    forced = hanes(
        "sweep",
        SCEN,
        "--grid",
        "loss=0,0.3",
        "--grid",
        "delay=0,5",
        "--seeds",
        "1",
        *_sets(BASE),
        "--out",
        str(out),
        "--force",
    )
    assert forced.returncode == 0, forced.stderr
    assert "4 done, 0 to run" in forced.stderr and len(rows(out)) == 4
    assert wait_none_mine() == []


def test_bad_grid_is_one_line_exit_2(tmp_path, capsys):
    from hanes_agents.cli import main  # in process: each case is the command itself, without a Python start-up

    out = tmp_path / "bad"
    cases = {
        ("--grid", "los=0,0.1"): ["los", "unknown key", "(from --grid los=0)", "did you mean 'loss'"],
        ("--grid", "loss=0,1.5"): ["faults.default.loss", "[0, 1]", "(from --grid loss=1.5)"],
        ("--grid", "faults.default.dealy=1"): ["faults.default.dealy", "did you mean 'delay'"],
        ("--grid", "loss"): ["--grid", "expected NAME=V1,V2,..."],
        ("--grid", "seed=1,2"): ["--grid", "--seeds"],
        ("--grid", "loss=0", "--set", "t_final=-1"): ["t_final", "(from --set t_final=-1)"],
    }
    for args, words in cases.items():
        rc = main(["sweep", SCEN, *args, "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2, (args, err)
        assert err.startswith(f"hanes: error: {SCEN}: ") and err.count("\n") == 1, err
        for w in words:
            assert w in err, (w, err)
    assert not out.exists()  # validated before anything was written or run


def test_same_seed_same_results_simulate_and_run(lf_sweep, tmp_path):
    src, _, _ = lf_sweep
    out = tmp_path / "sim"
    res = sweep(out, "--engine", "simulate", "-j", "2")
    assert res.returncode == 0, res.stderr
    assert "engine simulate" in res.stderr
    sim, run = rows(out), rows(src)
    assert [r["run"] for r in sim] == [r["run"] for r in run]
    lossy = [(s, r) for s, r in zip(sim, run, strict=True) if s["loss"] == "0.3"]
    assert len(lossy) == 4 and all(int(s["dropped"]) > 0 for s, _ in lossy)
    for s, r in zip(sim, run, strict=True):  # every number but the wall time, to the last digit
        assert s["status"] == r["status"] == "ok"
        assert {k: s[k] for k in NUMBERS} == {k: r[k] for k in NUMBERS}, s["run"]
    seeds = {r["dropped"] for r in sim if r["loss"] == "0.3" and r["delay"] == "0"}
    assert len(seeds) > 1  # the seed changes the losses


def test_failed_runs_are_recorded_and_the_sweep_goes_on(tmp_path):
    out = tmp_path / "fail"
    # a 0.05 s run timeout (counted from the processes' spawn): every `hanes run` gives up
    # before its agents are up (a Python process alone takes longer to start) and exits 1
    res = hanes(
        "sweep",
        SCEN,
        "--grid",
        "loss=0,0.3",
        "--seed-list",
        "4",
        *_sets(BASE),
        "--timeout",
        "0.05",
        "-j",
        "2",
        "--out",
        str(out),
    )
    assert res.returncode == 1, res.stderr
    table = rows(out)
    assert [(r["loss"], r["seed"], r["status"]) for r in table] == [("0", "4", "failed"), ("0.3", "4", "failed")]
    assert all(r["t_conv"] == "" for r in table)
    for r in table:
        run = out / "runs" / r["run"]
        assert "timeout" in (run / "stderr.txt").read_text()
        info = json.loads((run / "run.json").read_text())
        assert (
            info["status"] == "failed"
            and info["returncode"] == 1
            and any("timeout" in ln for ln in info["stderr_tail"])
        )
        assert f"run {r['run']} failed (exit 1)" in res.stderr
    assert "(2 failed)" in res.stderr
    assert wait_none_mine() == []


def test_sigterm_stops_every_child(tmp_path):
    out = tmp_path / "term"
    cmd = [sys.executable, "-m", "hanes_agents.cli", "sweep", SCEN, "--grid", "loss=0,0.3", "--seeds", "2", "-j", "2"]
    cmd += [*_sets([*BASE, "t_final=60"]), "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while sum("cli host" in ln for ln in mine()) < 8 and time.monotonic() < deadline:  # both runs' agents are up
            time.sleep(0.2)
        assert sum("cli host" in ln for ln in mine()) == 8, mine()
        time.sleep(1.0)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        assert time.monotonic() - t0 < 20
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted; stopping 2 run(s)" in err and "re-run the same command to resume" in err
    assert wait_none_mine() == []
    assert [r["status"] for r in rows(out)] == ["incomplete"] * 4
