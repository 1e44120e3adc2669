"""``hanes sweep --cluster``: campaigns on a real Dask scheduler and workers (127.0.0.1 only)."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import pytest
from runtime_helpers import hanes

SCEN = "scenarios/leader_follower.toml"
GRID = ["--grid", "loss=0,0.3", "--seeds", "3"]
SETS = ["--set", "t_final=5"]
SCHEDULER = [sys.executable, "-m", "distributed.cli.dask_scheduler"]


def rows(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def numbers(out: Path) -> list[dict[str, str]]:
    """results.csv without the wall-clock column (the only one a machine's speed changes)."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows(out)]


def sweep(out: Path, *extra: str, engine: str = "simulate", timeout: float = 300) -> subprocess.CompletedProcess:
    return hanes("sweep", SCEN, "--engine", engine, *GRID, *SETS, "--out", str(out), *extra, timeout=timeout)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(cmd: list[str], log: Path, cwd: Path | None = None) -> subprocess.Popen:
    fh = open(log, "wb")  # noqa: SIM115 - the process writes it until the test stops it
    return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True, cwd=cwd)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=10)


LOCAL = ["--host", "127.0.0.1", "--no-dashboard"]


class Dask:
    """A scheduler on 127.0.0.1 (``dask scheduler``), and the workers and clients a test adds;
    every one of them is stopped when the ``with`` block ends."""

    def __init__(self, logs: Path, scheme: str = "tcp", tls: Sequence[str] = ()):
        self.logs, self.port = logs, _free_port()
        self.address = f"{scheme}://127.0.0.1:{self.port}"
        protocol = ["--protocol", "tls"] if scheme == "tls" else []
        cmd = [*SCHEDULER, "--port", str(self.port), *protocol, *LOCAL, *tls]
        self.procs = [_start(cmd, logs / "scheduler.log")]

    def worker(
        self, name: str, *extra: str, python: str = sys.executable, address: str | None = None, cwd: Path | None = None
    ) -> subprocess.Popen:
        """A ``dask worker --nthreads 1 --no-nanny`` (its log: ``<name>.log``)."""
        cmd = [python, "-m", "distributed.cli.dask_worker", address or self.address, "--nthreads", "1", "--no-nanny"]
        return self.add(_start([*cmd, *LOCAL, *extra], self.logs / f"{name}.log", cwd))

    def add(self, proc: subprocess.Popen) -> subprocess.Popen:
        self.procs.append(proc)
        return proc

    def __enter__(self) -> Dask:
        return self

    def __exit__(self, *exc: object) -> None:
        _stop(self.procs)


def _wait_workers(address: str, n: int, timeout: float = 60.0) -> None:
    import warnings

    from distributed import Client
    from distributed.versions import VersionMismatchWarning

    with warnings.catch_warnings():  # a worker without HANES (and numpy) is the point of one test
        warnings.simplefilter("ignore", VersionMismatchWarning)
        with Client(address, timeout=30) as c:
            c.wait_for_workers(n, timeout=timeout)


@pytest.fixture(scope="module")
def local_reference(tmp_path_factory):
    """The campaign on the local process pool: what every cluster campaign must equal."""
    out = tmp_path_factory.mktemp("local") / "lf"
    res = sweep(out, "-j", "2")
    assert res.returncode == 0, res.stderr
    return out


def test_a_local_cluster_campaign_equals_the_local_sweep(local_reference, tmp_path):
    out = tmp_path / "cl"
    res = sweep(out, "--cluster", "local:2")
    assert res.returncode == 0, res.stderr
    assert "(a local Dask cluster)" in res.stderr and "per worker: 127.0.0.1:" in res.stderr
    assert numbers(out) == numbers(local_reference)  # same seeds, same runs, number for number
    for r in rows(out):
        files = sorted(p.name for p in (out / "runs" / r["run"]).iterdir())
        assert files == ["metrics.json", "run.json", "trajectory.npz"], files
    # resume: the same command again runs nothing
    again = sweep(out, "--cluster", "local:2")
    assert again.returncode == 0 and "6 done, 0 to run" in again.stderr


def test_keep_metrics_sends_back_the_metrics_only(local_reference, tmp_path):
    out = tmp_path / "cl"
    res = sweep(out, "--cluster", "local:1", "--keep", "metrics")
    assert res.returncode == 0, res.stderr
    assert numbers(out) == numbers(local_reference)
    for r in rows(out):
        assert sorted(p.name for p in (out / "runs" / r["run"]).iterdir()) == ["metrics.json", "run.json"]


def test_the_run_engine_on_a_local_cluster(tmp_path):
    """engine run: `hanes run` on the worker, its own embedded router on that machine's loopback."""
    extra = ["--set", "t_final=3", "--set", "events.0.t=0.5", "--set", "game.solver=decoupled"]
    local, cl = tmp_path / "local", tmp_path / "cl"
    args = ["sweep", SCEN, "--engine", "run", "--grid", "loss=0,0.3", "--seeds", "1", *extra]
    a = hanes(*args, "--out", str(local), "-j", "1", timeout=300)
    b = hanes(*args, "--out", str(cl), "--cluster", "local:2", timeout=300)
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr)
    assert numbers(cl) == numbers(local)
    assert (cl / "runs" / "loss=0,seed=0" / "logs").is_dir()


def test_a_run_that_fails_on_a_worker_is_recorded_failed_once(tmp_path):
    """A run that fails (not a lost worker) is a result: status failed, its stderr kept, the
    campaign goes on and ends with exit 1, nothing retried (each run's task ran once: one
    run.json, one stderr tail naming the timeout)."""
    out = tmp_path / "cl"
    args = ["sweep", SCEN, "--engine", "run", "--grid", "loss=0,0.3", "--seeds", "1"]
    # a 0.05 s run timeout, counted from the spawn: every `hanes run` gives up before its agents are up
    res = hanes(*args, "--set", "t_final=3", "--timeout", "0.05", "--out", str(out), "--cluster", "local:2")
    assert res.returncode == 1, res.stderr
    table = rows(out)
    assert [r["status"] for r in table] == ["failed", "failed"], table
    for r in table:
        info = json.loads((out / "runs" / r["run"] / "run.json").read_text())
        assert info["returncode"] == 1 and any("timeout" in ln for ln in info["stderr_tail"]), info
    assert "2 failed" in res.stderr


def test_a_worker_killed_mid_campaign_loses_nothing(tmp_path):
    """A scheduler and two workers (`dask scheduler`, `dask worker --nthreads 1`); one worker is
    SIGKILLed once runs have landed.  The campaign completes, every run lands once, equal to the
    local sweep's."""
    with Dask(tmp_path) as dask:
        address = dask.address
        victim = dask.worker("w0")
        dask.worker("w1")
        _wait_workers(address, 2)
        out = tmp_path / "cl"
        long = ["--set", "t_final=25"]  # runs of ~0.3 s: the kill lands mid-campaign
        cmd = [sys.executable, "-m", "hanes_agents.cli", "sweep", SCEN, "--engine", "simulate", *GRID, *SETS, *long]
        client = subprocess.Popen(
            [*cmd, "--out", str(out), "--cluster", address],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        dask.add(client)
        deadline = time.monotonic() + 120
        while not list((out / "runs").glob("*/run.json")) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.killpg(victim.pid, signal.SIGKILL)  # one worker, mid-campaign
        landed = len(list((out / "runs").glob("*/run.json")))
        _, stderr = client.communicate(timeout=240)
        assert 1 <= landed < 6, landed  # killed while runs were still to come
        assert "Remove worker" in (tmp_path / "scheduler.log").read_text()  # the scheduler saw it go
        assert client.returncode == 0, stderr
        assert not list((out / "runs").glob("*.landing")), "a partial landing was left"
        assert all(r["status"] == "ok" for r in rows(out)) and len(rows(out)) == 6
        ref = hanes(
            "sweep", SCEN, "--engine", "simulate", *GRID, *SETS, *long, "-j", "2", "--out", str(tmp_path / "ref")
        )
        assert ref.returncode == 0, ref.stderr
        assert numbers(out) == numbers(tmp_path / "ref")


def _submissions(address: str) -> dict[str, int]:
    """How many times the scheduler was given each of our run tasks (its transition log)."""
    from distributed import Client

    def count(dask_scheduler) -> dict[str, int]:
        out: dict[str, int] = {}
        for t in dask_scheduler.transition_log:
            key, start = str(t[0]), t[1]
            if key.startswith("hanes-run") and start == "released":
                out[key] = out.get(key, 0) + 1
        return out

    with Client(address, timeout=30) as c:
        return c.run_on_scheduler(count)


def test_a_client_killed_and_started_again_submits_only_the_missing_runs(tmp_path):
    with Dask(tmp_path) as dask:
        address = dask.address
        dask.worker("w")
        _wait_workers(address, 1)
        out = tmp_path / "cl"
        long = ["--set", "t_final=25"]
        cmd = [sys.executable, "-m", "hanes_agents.cli", "sweep", SCEN, "--engine", "simulate", *GRID, *SETS, *long]
        cmd += ["--out", str(out), "--cluster", address]
        first = dask.add(
            subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        )
        deadline = time.monotonic() + 120
        while len(list((out / "runs").glob("*/run.json"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
        landed = {p.parent.name for p in (out / "runs").glob("*/run.json")}
        assert 2 <= len(landed) < 6, landed
        again = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
        assert again.returncode == 0, again.stderr
        assert f"{len(landed)} done, {6 - len(landed)} to run" in again.stderr
        seen = _submissions(address)
        once = {k for k, n in seen.items() if n == 1}
        # every run landed before the kill was given to the scheduler once: by the first client
        assert all(any(k.endswith(name) for k in once) for name in landed), (landed, seen)
        assert len(seen) == 6 and all(r["status"] == "ok" for r in rows(out))


def test_bad_cluster_inputs_are_one_line_and_exit_2(tmp_path):
    bad = hanes("sweep", SCEN, *SETS, "--out", str(tmp_path / "a"), "--cluster", "udp://x:1")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "expected local, local:N, tcp://" in bad.stderr
    t0 = time.monotonic()
    gone = hanes("sweep", SCEN, *SETS, "--out", str(tmp_path / "b"), "--cluster", f"tcp://127.0.0.1:{_free_port()}")
    assert gone.returncode == 2 and "cannot reach a Dask scheduler at tcp://127.0.0.1:" in gone.stderr, gone.stderr
    assert time.monotonic() - t0 < 30
    assert gone.stderr.strip().splitlines()[-1].startswith("hanes: error: --cluster")
    keep = hanes("sweep", SCEN, *SETS, "--out", str(tmp_path / "c"), "--keep", "metrics")
    assert keep.returncode == 2 and "--keep applies to --cluster" in keep.stderr


def test_a_worker_without_hanes_is_named_once_and_exit_2(tmp_path_factory):
    """A worker in a virtual environment with `distributed` only: it would die unpickling the
    first task, and the campaign wait for ever; the sweep asks every worker first."""
    venv = tmp_path_factory.mktemp("venv") / "no-hanes"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    subprocess.run([str(venv / "bin" / "pip"), "install", "-q", "distributed"], check=True, timeout=300)
    tmp = tmp_path_factory.mktemp("nohanes")
    with Dask(tmp) as dask:
        address = dask.address
        # not from the repository's directory: `python -m` would import HANES from there
        dask.worker("w", python=str(venv / "bin" / "python"), cwd=tmp)
        _wait_workers(address, 1)
        res = hanes("sweep", SCEN, *SETS, "--engine", "simulate", "--out", str(tmp / "cl"), "--cluster", address)
        assert res.returncode == 2, res.stderr
        [line] = [ln for ln in res.stderr.splitlines() if "error" in ln]
        assert "HANES is not installed on worker tcp://127.0.0.1:" in line and "Mismatched" not in res.stderr


def test_tls_with_the_deploy_ca_and_nobody_else(tmp_path):
    """A scheduler and a worker with the deploy CA's certificates (deploy/make-certs.sh --dask):
    the campaign runs; a client with another CA's certificates is refused (one line, exit 2),
    and a worker without TLS never joins."""
    certs, other = tmp_path / "certs", tmp_path / "other"
    for d in (certs, other):
        subprocess.run(["bash", "deploy/make-certs.sh", str(d), "--dask"], check=True, capture_output=True)

    def tls(name: str, d: Path = certs) -> list[str]:
        return [
            "--tls-ca-file",
            str(d / "ca.pem"),
            "--tls-cert",
            str(d / f"{name}.pem"),
            "--tls-key",
            str(d / f"{name}.key"),
        ]

    with Dask(tmp_path, "tls", tls("dask-scheduler")) as dask:
        address = dask.address
        dask.worker("w", *tls("dask-worker"))
        plain = dask.worker("p", address=f"tcp://127.0.0.1:{dask.port}")
        ok = hanes("sweep", SCEN, *SETS, "--engine", "simulate", "--seeds", "2", "--out", str(tmp_path / "ok"),
                   "--cluster", address, "--cluster-certs", str(certs))  # fmt: skip
        assert ok.returncode == 0, ok.stderr
        assert [r["status"] for r in rows(tmp_path / "ok")] == ["ok", "ok"]
        assert "per worker:" in ok.stderr and ok.stderr.count("per worker: 127.0.0.1:") >= 1
        # the worker without TLS: still waiting, never registered
        assert "Registered to" in (tmp_path / "w.log").read_text()
        assert plain.poll() is None and "Registered to" not in (tmp_path / "p.log").read_text()
        bad = hanes("sweep", SCEN, *SETS, "--engine", "simulate", "--out", str(tmp_path / "bad"),
                    "--cluster", address, "--cluster-certs", str(other))  # fmt: skip
        assert bad.returncode == 2 and "TLS certificate does not match" in bad.stderr, bad.stderr
        assert not (tmp_path / "bad" / "runs").exists() or not any((tmp_path / "bad" / "runs").iterdir())
        nocert = hanes("sweep", SCEN, *SETS, "--out", str(tmp_path / "nc"), "--cluster", address)
        assert nocert.returncode == 2 and "tls:// needs --cluster-certs DIR" in nocert.stderr
