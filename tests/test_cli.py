"""The ``hanes`` command line, run as a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


def hanes(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hanes_agents.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def test_help_lists_the_commands():
    out = hanes("--help")
    assert out.returncode == 0
    for cmd in ("validate", "nash", "simulate"):
        assert cmd in out.stdout
    sim = hanes("simulate", "--help")
    assert "--out" in sim.stdout and "--set" in sim.stdout and "--plot" in sim.stdout


@pytest.mark.parametrize(
    "edit, field",
    [
        (("Q = [[1.5]]", "Q = [[-1.5]]"), "Q"),
        (("threshold = 1.0", "treshold = 1.0"), "treshold"),
        (("post_jump = [0.3, 0.5]", "post_jump = [0.9, 1.2]"), "post_jump"),
        (("loss = 0.0", "loss = 1.5"), "loss"),
    ],
)
def test_bad_scenario_is_one_line_exit_2(tmp_path, edit, field):
    text = Path("scenarios/leader_follower.toml").read_text()
    assert edit[0] in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(edit[0], edit[1], 1))
    out = hanes("simulate", str(bad), "--out", str(tmp_path / "o"))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert "bad.toml" in lines[0] and field in lines[0]
    assert not (tmp_path / "o").exists()


def test_a_game_no_solver_here_can_solve_is_one_line_exit_3(tmp_path):
    """The CLI tells a solver's refusal (``SolverError``) without importing the solvers up
    front (`hanes --help` would pay scipy's import): one line, exit 3, nothing written."""
    from hanes_agents.scenario import random_graph_scenario

    big = tmp_path / "r512.toml"
    big.write_text(random_graph_scenario(512, seed=3, t_final=0.1))
    out = hanes("simulate", str(big), "--set", "game.solver=local_nash", "--out", str(tmp_path / "o"))
    assert out.returncode == 3, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hanes: no solution:") and "GiB" in lines[0], out.stderr
    assert not (tmp_path / "o").exists()


def test_help_does_not_import_the_solvers_or_the_host():
    """`hanes --help` and the launcher's own start stay light: the CLI's import leaves scipy,
    the solvers and the agent process's stack for the commands that use them."""
    probe = (
        "import sys, hanes_agents.cli; "
        "print(sorted(m for m in ('scipy', 'hanes_agents.nash', 'hanes_agents.runtime.host.process') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_inputs_that_hung_or_crashed_now_run_or_say_why(tmp_path):
    """A broadcast period beyond any run (it hung in the held-loop check), an agent process with
    no router (a Zenoh traceback), -j far beyond the runs (that many workers)."""
    out = hanes("validate", "scenarios/leader_follower.toml", "--set", "trigger.period=1000000000000000000")
    assert out.returncode == 0 and "beyond the run's 2501 steps" in out.stdout, out.stdout + out.stderr
    for cmd in (["host", "--agents", "1"], ["agent", "--id", "1"]):
        out = hanes(cmd[0], "scenarios/leader_follower.toml", *cmd[1:], "--run", "r1", "--connect", "tcp/127.0.0.1:1")
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
        assert "cannot reach the router at tcp/127.0.0.1:1" in lines[0] and "cargo" not in lines[0], lines
    grid = ["--grid", "faults.default.loss=0,0.1", "--engine", "simulate", "--set", "t_final=3"]
    out = hanes("sweep", "scenarios/leader_follower.toml", "--out", str(tmp_path / "sw"), *grid, "-j", "100000")
    assert out.returncode == 0 and "2 workers (-j 100000 capped at 2: the runs to do)" in out.stderr, out.stderr


def test_bad_override_is_rejected(tmp_path):
    out = hanes("validate", "scenarios/leader_follower.toml", "--set", "faults.default.delay=-3")
    assert out.returncode == 2 and "delay" in out.stderr and "--set" in out.stderr


def test_missing_file(tmp_path):
    out = hanes("validate", str(tmp_path / "nope.toml"))
    assert out.returncode == 2 and "nope.toml" in out.stderr and "Traceback" not in out.stderr


def test_simulate_writes_outputs_and_plot(tmp_path):
    out = hanes("simulate", "scenarios/pursuit_evasion.toml", "--out", str(tmp_path / "pe"), "--plot", "--seed", "3")
    assert out.returncode == 0, out.stderr
    m = json.loads((tmp_path / "pe" / "metrics.json").read_text())
    for key in ("scenario", "seed", "t_conv", "e_final", "jumps", "messages", "nash", "wall_s", "steps_per_s"):
        assert key in m
    assert m["seed"] == 3
    z = np.load(tmp_path / "pe" / "trajectory.npz")
    K = 301
    assert z["t"].shape == (K,) and z["x"].shape == (K, 4, 1) and z["u"].shape == (K, 4, 1)
    assert z["e"].shape == (K, 4, 1) and z["j"].shape == (K,)
    assert (tmp_path / "pe" / "overview.png").stat().st_size > 10_000


def test_nash_json_and_table():
    out = hanes("nash", "scenarios/leader_follower.toml", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data  # one entry per solver
    table = hanes("nash", "scenarios/leader_follower.toml")
    assert table.returncode == 0 and "coupled" in table.stdout and "exact" in table.stdout


def test_a_run_onto_a_full_disk_is_one_line_naming_the_file(tmp_path):
    """`hanes run --out` on a disk that fills up (a 300 kB tmpfs: the recording fills it first):
    a last line with the file and the reason, exit 2, no traceback (its ledger half-written)."""
    import os

    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    full = tmp_path / "full"
    full.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(full)]).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        out = hanes(
            "run", "scenarios/leader_follower.toml", "--out", str(full / "out"), "--set", "t_final=5", "--quiet"
        )
    finally:
        subprocess.run(["umount", "-l", str(full)], check=True)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    # the last line says it; before it, at most the launcher's one report of a recorder that
    # died of the full disk (when the recording fills it first): not started again, it would die too
    assert lines and "No space left on device" in lines[-1] and str(full / "out") in lines[-1], out.stderr
    assert len(lines) <= 2, out.stderr
    if len(lines) == 2:
        assert lines[0].startswith("hanes run: the recorder exited with status"), out.stderr
        assert f"the disk of {full / 'out' / 'run.rrd'} is full" in lines[0] and "not started again" in lines[0]
