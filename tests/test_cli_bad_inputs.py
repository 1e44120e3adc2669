"""Bad input of every kind: exit 2, one line on stderr, no traceback, no hang, nothing left running.

All cases run in one child interpreter (``_DRIVER``), each through ``hanes_agents.cli.main``
with an alarm, so the table stays fast; the child runs in its own process group, and the
test checks that nothing of that group is left when it is done.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hanes_agents.recording.writer import RunRecording

ROOT = Path(__file__).resolve().parents[1]
LF = "scenarios/leader_follower.toml"
COMMANDS_WITH_SCENARIO = ("validate", "nash", "simulate", "run", "sweep")

_DRIVER = r"""
import contextlib, io, json, signal, sys, traceback
from hanes_agents.cli import main

class Hung(BaseException):
    pass

def _alarm(*_):
    raise Hung()

signal.signal(signal.SIGALRM, _alarm)
cases = json.load(open(sys.argv[1]))
log = open(sys.argv[2], "a")
for argv in cases[int(sys.argv[3]):]:
    err = io.StringIO()
    rc, tb, hung = None, "", False
    signal.alarm(10)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(argv)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    except Hung:
        hung = True
    except BaseException:
        tb = traceback.format_exc()
    finally:
        signal.alarm(0)
    log.write(json.dumps({"argv": argv, "rc": rc, "stderr": err.getvalue(), "traceback": tb, "hung": hung}) + "\n")
    log.flush()
"""


def _scenario_cases(tmp: Path) -> dict[str, list[str]]:
    """name -> (scenario path, --set overrides ...): each is a bad scenario for every command."""
    lf = (ROOT / LF).read_text()
    files = {
        "missing file": tmp / "nope.toml",
        "a directory": tmp,
        "an empty file": tmp / "empty.toml",
        "binary garbage": tmp / "garbage.toml",
        "not TOML": tmp / "broken.toml",
        "a FIFO": tmp / "fifo.toml",
        "/dev/zero": Path("/dev/zero"),
        "an id with a newline": tmp / "id_newline.toml",
        "an id starting with -": tmp / "id_dash.toml",
        "a 300-character id": tmp / "id_long.toml",
        "an .npz file": tmp / "traj.npz",
    }
    (tmp / "empty.toml").write_text("")
    (tmp / "garbage.toml").write_bytes(bytes(range(256)) * 4)
    (tmp / "broken.toml").write_text("name = [\n")
    os.mkfifo(tmp / "fifo.toml")
    (tmp / "id_newline.toml").write_text(
        lf.replace('id = "1"', 'id = "f\\n"', 1).replace("[1, 0, 1, 1]", "[1, 0, 1, 1]")
    )
    (tmp / "id_dash.toml").write_text(lf.replace('id = "1"', 'id = "-x"', 1))
    (tmp / "id_long.toml").write_text(lf.replace('id = "1"', f'id = "{"a" * 300}"', 1))
    np.savez(tmp / "traj.npz", x=np.zeros(3))
    cases = {name: [str(p)] for name, p in files.items()}
    overrides = {
        "10^9 steps": "t_final=1e7",
        "dt = 1e-300": "dt=1e-300",
        "t_final = 1e300": "t_final=1e300",
        "seed 10^23": "seed=100000000000000000000000",
        "negative seed": "seed=-1",
        "x0 = 1e308": "agents.1.x0=[1e308]",
        "x0 = inf": "agents.1.x0=[inf]",
        "x0 = nan": "agents.1.x0=[nan]",
        "R = 1e-300": "defaults.R=[[1e-300]]",
        "A = 1e308": "defaults.A=[[1e308]]",
        "A = 10^23, an integer (its sampling overflows)": "defaults.A=[[99999999999999999999999]]",
        "dt = 0": "dt=0",
        "dt negative": "dt=-0.01",
        "t_final negative": "t_final=-1",
        "unknown field": "nonsense=1",
        "bad override syntax": "t_final",
        "static rule with floor 0": "trigger.rule='static'",
    }
    for name, o in overrides.items():
        cases[name] = [LF, "--set", o]
    cases["static rule with floor 0"] += ["--set", "trigger.floor=0"]
    return cases


def _argument_cases(tmp: Path) -> dict[str, list[str]]:
    rrd_dir = tmp / "rrd_dir"
    rrd_dir.mkdir()
    garbage = tmp / "garbage.rrd"
    garbage.write_bytes(os.urandom(4096))
    empty = tmp / "empty.rrd"
    empty.write_bytes(b"")
    metrics = tmp / "metrics.json"
    metrics.write_text('{"not": "a recording"}\n')
    npz = tmp / "traj.npz"
    np.savez(npz, x=np.zeros(3))
    a_file = tmp / "a_file"
    a_file.write_text("x")
    fifo = tmp / "fifo.rrd"
    os.mkfifo(fifo)
    foreign = tmp / "foreign.rrd"  # a sound Rerun file without the scenario document
    with RunRecording(foreign, "not-hanes") as r:
        r.scalars("/x", np.arange(3), np.arange(3) * 0.1, np.zeros(3), np.ones(3))
    broken_cfg = tmp / "broken.json5"
    broken_cfg.write_text("{ listen: ")
    out = str(tmp / "out")
    run = ["run", LF, "--out", out]
    host = ["host", LF, "--agents", "1"]
    rec = ["record", LF, "--out", str(tmp / "r.rrd")]
    c = {}
    for v in ("0", "-1", "x", "1.5"):
        c[f"run --agents-per-process {v}"] = [*run, "--agents-per-process", v]
    for v in ("0", "-1", "nan", "inf", "x"):
        c[f"run --time-scale {v}"] = [*run, "--mode", "realtime", "--time-scale", v]
        c[f"host --time-scale {v}"] = [*host, "--time-scale", v]
    for v in ("nan", "0", "-1", "inf", "x"):
        c[f"run --timeout {v}"] = [*run, "--timeout", v]
        c[f"record --timeout {v}"] = [*rec, "--timeout", v]
    for v in ("0", "-5", "x", "nan"):
        c[f"run --lease-ms {v}"] = [*run, "--lease-ms", v]
        c[f"host --lease-ms {v}"] = [*host, "--lease-ms", v]
        c[f"router --lease-ms {v}"] = ["router", "--listen", "tcp/127.0.0.1:0", "--lease-ms", v]
    for v in ("a/b", "a*", "a\nb", "", "-x", "$x", "a?b", "r" * 300):
        c[f"run --run {v!r}"] = [*run, "--run", v, "--spawn", "none"]
        c[f"host --run {v!r}"] = [*host, "--run", v]
        c[f"record --run {v!r}"] = [*rec, "--run", v]
    for v in ("200", "-1", "100", "x"):
        c[f"run --rt-priority {v}"] = [*run, "--mode", "realtime", "--rt-priority", v]
    for v in ("-2", "nan", "inf"):
        c[f"run --router-grace {v}"] = [*run, "--connect", "tcp/127.0.0.1:1", "--router-grace", v]
        c[f"host --launcher-grace {v}"] = [*host, "--launcher-grace", v]
        c[f"record --linger {v}"] = [*rec, "--serve", "--linger", v]
    for v in ("-1", "x", "1.5"):
        c[f"run --recorder-restarts {v}"] = [*run, "--recorder-restarts", v]
    c["run --spawn unknown agent"] = [*run, "--spawn", "99"]
    c["run --spawn empty"] = [*run, "--spawn", ","]
    c["run --zenoh-config missing"] = [*run, "--zenoh-config", str(tmp / "none.json5")]
    c["run --zenoh-config broken"] = [*run, "--zenoh-config", str(broken_cfg)]
    c["run --connect garbage"] = [*run, "--connect", "garbage"]
    c["run --out is a file"] = ["run", LF, "--out", str(a_file)]
    c["simulate --out is a file"] = ["simulate", LF, "--out", str(a_file)]
    c["run --record into a directory"] = [*run, "--record", str(rrd_dir)]
    c["run --record in a missing directory"] = [*run, "--record", str(tmp / "missing" / "x.rrd")]
    c['host --agents ""'] = ["host", LF, "--agents", ""]
    c["host --agents ,"] = ["host", LF, "--agents", ","]
    c["host --agents unknown"] = ["host", LF, "--agents", "99"]
    c["host --agents twice"] = ["host", LF, "--agents", "1,1"]
    c["host --rejoin -1"] = [*host, "--rejoin", "-1"]
    c["host --connect garbage"] = [*host, "--connect", "garbage"]
    c["host --zenoh-config broken"] = [*host, "--zenoh-config", str(broken_cfg)]
    for name, p in {
        "a directory": rrd_dir,
        "garbage": garbage,
        "an empty file": empty,
        "an npz": npz,
        "a JSON file": metrics,
        "missing": tmp / "none.rrd",
        "a FIFO": fifo,
    }.items():
        c[f"report on {name}"] = ["report", str(p)]
        c[f"record --repair on {name}"] = ["record", LF, "--repair", str(p)]
    c["report on a recording HANES did not write"] = ["report", str(foreign)]  # or an older HANES did
    c["router --listen garbage"] = ["router", "--listen", "garbage"]
    c["router --listen port 99999"] = ["router", "--listen", "tcp/127.0.0.1:99999"]
    c["router --listen not loopback-parsable"] = ["router", "--listen", "tcp/not an address:7447"]
    c["router --config broken"] = ["router", "--listen", "tcp/127.0.0.1:0", "--config", str(broken_cfg)]
    c["router --config missing"] = ["router", "--listen", "tcp/127.0.0.1:0", "--config", str(tmp / "none.json5")]
    c["record --connect garbage"] = [*rec, "--connect", "garbage"]
    for v in ("0", "-1", "x"):
        c[f"sweep --seeds {v}"] = ["sweep", LF, "--out", out, "--seeds", v]
        c[f"sweep --jobs {v}"] = ["sweep", LF, "--out", out, "--grid", "loss=0,0.1", "--jobs", v]
    c["sweep --grid no values"] = ["sweep", LF, "--out", out, "--grid", "loss="]
    c["sweep --grid unknown field"] = ["sweep", LF, "--out", out, "--grid", "bogus=1,2"]
    c["sweep --grid bad value"] = ["sweep", LF, "--out", out, "--grid", "loss=2,3"]
    c["sweep --seed-list bad"] = ["sweep", LF, "--out", out, "--seed-list", "1,x"]
    c["unknown command"] = ["bogus"]
    c["unknown option"] = ["validate", LF, "--bogus"]
    c["no arguments"] = []
    return c


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    cases: dict[str, list[str]] = {}
    scen = tmp / "scen"
    scen.mkdir()
    for k, (name, (path, *rest)) in enumerate(_scenario_cases(scen).items()):
        for cmd in COMMANDS_WITH_SCENARIO:
            extra = ["--out", str(tmp / f"out-{cmd}-{k}")] if cmd in ("simulate", "run", "sweep") else []
            cases[f"{cmd} on {name}"] = [cmd, path, *extra, *rest]
    cases.update(_argument_cases(tmp))
    names = list(cases)
    argv_file, out_file = tmp / "cases.json", tmp / "results.json"
    argv_file.write_text(json.dumps([cases[n] for n in names]))
    done: list[dict] = []
    left: list[int] = []
    while len(done) < len(names):  # a case that kills the interpreter is recorded, the rest go on
        driver = subprocess.Popen(
            [sys.executable, "-c", _DRIVER, str(argv_file), str(out_file), str(len(done))],
            cwd=ROOT,
            start_new_session=True,
            stdin=subprocess.DEVNULL,
        )
        try:  # the driver's own alarm ends a hung case after 10 s; this catches what it cannot interrupt
            progress, seen = time.monotonic(), len(done)
            while driver.poll() is None and time.monotonic() - progress < 30:
                time.sleep(0.2)
                n = len(out_file.read_text().splitlines()) if out_file.exists() else 0
                if n > seen:
                    progress, seen = time.monotonic(), n
        finally:
            if driver.poll() is None:
                driver.kill()
                driver.wait()
        left += _reap_group(driver.pid)
        lines = out_file.read_text().splitlines() if out_file.exists() else []
        done = [json.loads(ln) for ln in lines]
        if len(done) < len(names):
            crashed = {
                "argv": cases[names[len(done)]],
                "rc": driver.returncode,
                "stderr": "",
                "traceback": "",
                "hung": False,
            }
            crashed["traceback"] = f"the interpreter died or hung past its alarm (status {driver.returncode})"
            with out_file.open("a") as fh:
                fh.write(json.dumps(crashed) + "\n")
            done.append(crashed)
    return dict(zip(names, done, strict=True)), left


def _reap_group(pgid: int) -> list[int]:
    """Members of process group ``pgid`` still there after 10 s (then killed): leftovers."""
    deadline = time.monotonic() + 10
    left = _group_members(pgid)
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = _group_members(pgid)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


def _group_members(pgid: int) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid:
                pids.append(int(d.name))
    return pids


def test_the_table_is_large(table):
    results, _ = table
    assert len(results) >= 150


def test_every_bad_input_exits_2_with_one_line(table):
    results, _ = table
    wrong = []
    for name, r in results.items():
        lines = [ln for ln in r["stderr"].splitlines() if ln.strip()]
        problems = []
        if r["hung"]:
            problems.append("hung")
        if r["traceback"] or "Traceback" in r["stderr"]:
            problems.append("traceback: " + (r["traceback"] or r["stderr"]).strip().splitlines()[-1])
        if r["rc"] != 2:
            problems.append(f"exit {r['rc']}")
        if len(lines) != 1:
            problems.append(f"{len(lines)} lines on stderr: {r['stderr'][:200]!r}")
        if problems:
            wrong.append(f"{name}: {'; '.join(problems)}")
    assert not wrong, f"{len(wrong)} of {len(results)} cases:\n" + "\n".join(wrong)


def test_nothing_is_left_running(table):
    _, left = table
    assert left == []


def test_repair_never_overwrites_what_is_not_a_recording(table):
    results, _ = table
    assert results["record --repair on a JSON file"]["rc"] == 2
    # the file the table handed to --repair is untouched
    r = results["record --repair on a JSON file"]
    path = Path(r["argv"][-1])
    assert path.read_text() == '{"not": "a recording"}\n'
