"""The spool file on its own (no bus): what a process wrote survives its SIGKILL, a damaged or
foreign file is refused by name, and the launcher's merge lays later lives over earlier ones."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hanes_agents.runtime.checkpoints import Checkpoints
from hanes_agents.runtime.spool import SpoolError, SpoolWriter, merge, read_spool, read_spools, spool_name
from hanes_agents.runtime.spool.file import write_spool
from hanes_agents.scenario import load_scenario

SCENARIO = "scenarios/leader_follower.toml"


@pytest.fixture(scope="module")
def sc():
    return load_scenario(SCENARIO, ["t_final=3"])


def _fill(rec, k: int, value: float) -> None:
    rec.x[k], rec.u[k], rec.e[k], rec.V[k] = value, value + 0.5, -value, value * 2
    rec.mode[k], rec.broadcast[k] = k % 2, True


def test_rows_written_before_a_sigkill_are_read_back(tmp_path, sc):
    """A process that dies by SIGKILL right after step 122 leaves steps 0..122, each as written."""
    path = tmp_path / spool_name("3")
    child = textwrap.dedent(
        f"""
        import os, signal
        from hanes_agents.runtime.spool import SpoolWriter
        from hanes_agents.scenario import load_scenario
        sc = load_scenario({SCENARIO!r}, ["t_final=3"])
        w = SpoolWriter(__import__("pathlib").Path({str(path)!r}), sc, "run-a", "3", ["3"])
        w.begin(0)
        for k in range(sc.steps):
            w.rec.x[k] = k; w.rec.u[k] = k + 0.5; w.rec.broadcast[k] = k % 3 == 0
            if k == 123:
                os.kill(os.getpid(), signal.SIGKILL)  # step 123's rows are written, not marked done
            w.done(k)
        """
    )
    run = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=60)
    assert run.returncode == -9, run.stderr
    s = read_spool(path, sc)
    assert (s.run_id, s.host, s.ids, s.first, s.done_to) == ("run-a", "3", ["3"], 0, 122)
    assert s.rows["x"].shape == (123, 1, sc.n)
    assert np.array_equal(s.rows["x"][:, 0, 0], np.arange(123.0))
    assert np.array_equal(s.rows["u"][:, 0, 0], np.arange(123.0) + 0.5)
    assert np.array_equal(s.rows["broadcast"][:, 0], np.arange(123) % 3 == 0)


def test_a_damaged_or_foreign_spool_is_refused_by_name(tmp_path, sc):
    w = SpoolWriter(tmp_path / "1.spool", sc, "run-a", "1", ["1"])
    w.done(5)
    data = (tmp_path / "1.spool").read_bytes()
    (tmp_path / "cut.spool").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.spool").write_bytes(b"not a spool at all")
    other = load_scenario(SCENARIO, ["t_final=4"])
    with pytest.raises(SpoolError, match=r"cut\.spool: truncated"):
        read_spool(tmp_path / "cut.spool", sc)
    with pytest.raises(SpoolError, match=r"junk\.spool: not a HANES spool file"):
        read_spool(tmp_path / "junk.spool", sc)
    with pytest.raises(SpoolError, match=r"1\.spool: written for another scenario"):
        read_spool(tmp_path / "1.spool", other)
    spools, refused = read_spools([tmp_path], sc, "run-b")
    assert spools == [] and any("a spool of run 'run-a', not of 'run-b'" in r for r in refused)
    assert len(refused) == 3


def test_merge_lays_a_restart_over_its_earlier_life_and_keeps_the_launchers_rows(tmp_path, sc):
    ids = [a.id for a in sc.agents]
    first = SpoolWriter(tmp_path / spool_name("2"), sc, "r", "2", ["2"])
    for k in range(60):
        _fill(first.rec, k, 1.0)
    first.done(59)
    again = SpoolWriter(tmp_path / spool_name("2", 1), sc, "r", "2", ["2"], life=1)
    again.begin(40)
    for k in range(40, 90):
        _fill(again.rec, k, 2.0)
    again.done(89)
    # the launcher's own rows: agent 1 to step 150 (from the bus), agent 2 to step 10
    bus = Checkpoints(sc)
    bus.rec.x[:151, 0] = 7.0
    bus.rec.x[:11, 1] = 1.0
    write_spool(tmp_path / "launcher.spool", sc, "r", "launcher", bus.rec, ids, {"1": 150, "2": 10})
    spools, refused = read_spools([tmp_path], sc, "r")
    assert refused == [] and len(spools) == 3
    rows = Checkpoints(sc)
    merged = merge(rows, spools)
    assert [(m["host"], m["life"]) for m in merged] == [("launcher", 0), ("2", 0), ("2", 1)]
    assert rows.upto == {"1": 150, "2": 89}
    assert (rows.rec.x[:151, 0] == 7.0).all() and np.isnan(rows.rec.x[151:, 0]).all()
    assert (rows.rec.x[:40, 1] == 1.0).all() and (rows.rec.x[40:90, 1] == 2.0).all()  # the later life from 40 on
    assert np.isnan(rows.rec.x[90:, 1]).all()
    assert merged[1]["added"] == {"2": 49} and merged[2]["added"] == {"2": 30}
