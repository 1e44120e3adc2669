"""The default runtime is authenticated: only the processes of a run can join its embedded router."""

from __future__ import annotations

import json
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from runtime_helpers import hosts_running, wait_no_hosts

from hanes_bus.auth import AuthError, Credentials, credentials_file, load_credentials, new_credentials
from hanes_bus.session import EmbeddedRouter, client_config, open_session


def test_embedded_router_admits_only_its_credentials():
    d = new_credentials("auth-unit", ["agent-1", "recorder"])
    try:
        assert stat.S_IMODE(d.stat().st_mode) == 0o700
        for f in d.iterdir():
            assert stat.S_IMODE(f.stat().st_mode) == 0o600
        cred, other = (
            load_credentials(credentials_file(d, "agent-1")),
            load_credentials(credentials_file(d, "recorder")),
        )
        assert cred.user == "agent-1" and other.user == "recorder" and cred.password != other.password
        with EmbeddedRouter(users=d / "users.txt") as r:
            for good in (cred, other):
                s = open_session(client_config([r.endpoint], auth=good))
                assert s.info.routers_zid()
                s.close()
            for bad in (None, Credentials(cred.user, "guess"), Credentials(cred.user, other.password)):
                with pytest.raises(zenoh.ZError):
                    open_session(client_config([r.endpoint], auth=bad))
    finally:
        for f in d.iterdir():
            f.unlink()
        d.rmdir()


def test_credentials_readable_by_others_are_refused(tmp_path):
    p = tmp_path / "credentials.json"
    p.write_text(json.dumps({"user": "u", "password": "p"}))
    p.chmod(0o644)
    with pytest.raises(AuthError, match="0600"):
        load_credentials(p)
    p.chmod(0o600)
    assert load_credentials(p) == Credentials("u", "p")
    p.write_text("[]")
    with pytest.raises(AuthError, match="not a credentials file"):
        load_credentials(p)


def test_a_process_without_the_run_credentials_cannot_join(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", "scenarios/leader_follower.toml", "--out", str(out)]
    cmd += ["--quiet", "--no-record", "--set", "t_final=12", "--set", "game.solver=decoupled"]
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        endpoint, lines = None, []
        deadline = time.monotonic() + 60
        while endpoint is None and time.monotonic() < deadline:
            lines = hosts_running()
            for line in lines:
                m = re.search(r"--connect (tcp/127\.0\.0\.1:\d+)", line)
                if m and "t_final=12" in line:
                    endpoint = m.group(1)
            time.sleep(0.1)
        assert endpoint is not None, "the agents never started"
        auth = [re.search(r"--auth-file (\S+)", ln) for ln in lines if "t_final=12" in ln]
        assert auth and all(auth), "every agent process gets the credentials file"
        first = auth[0]
        assert first is not None
        cred_file = Path(first.group(1))
        secret = load_credentials(cred_file).password
        assert not any(secret in ln for ln in lines), "the password is on no command line"
        # an attacker on the same machine: no credentials, or guessed ones, get no session
        for bad in (None, Credentials(load_credentials(cred_file).user, "guess")):
            with pytest.raises(zenoh.ZError):
                open_session(client_config([endpoint], auth=bad))
        _, err = launcher.communicate(timeout=120)
        assert launcher.returncode == 0, err
        assert not cred_file.parent.exists(), "the credentials are removed with the run"
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert json.loads((out / "metrics.json").read_text())["complete"]
    assert wait_no_hosts() == []


def test_each_process_speaks_only_on_its_own_keys():
    """The embedded router's access control (hanes_bus.acl, by user name): agent 4's credentials
    put on agent 4's keys, but not on the leader's, nor on the launcher's control keys."""
    from hanes_bus.acl import access_control
    from hanes_bus.keys import RunKeys

    d = new_credentials("acl-unit", ["agent-1", "agent-4"])
    k = RunKeys("acl-unit")
    got: list[str] = []
    try:
        acl = access_control(["1", "2", "4"], [], {}, by="usernames")
        with EmbeddedRouter(users=d / "users.txt", acl=acl) as r:
            listener = open_session(client_config([r.endpoint], auth=load_credentials(credentials_file(d, "agent-1"))))
            attacker = open_session(client_config([r.endpoint], auth=load_credentials(credentials_file(d, "agent-4"))))
            try:
                sub = listener.declare_subscriber(f"hanes/{k.run_id}/**", lambda smp: got.append(str(smp.key_expr)))
                time.sleep(0.5)  # the subscription reaches the router
                for key in (k.host("2"), k.control("stop"), k.host("2", "result"), k.host("4"), k.host("4", "event")):
                    attacker.put(key, b"x")
                deadline = time.monotonic() + 5
                while len(got) < 2 and time.monotonic() < deadline:
                    time.sleep(0.05)
                time.sleep(0.5)  # anything that was let through has arrived by now
                sub.undeclare()
            finally:
                attacker.close()
                listener.close()
    finally:
        for f in d.iterdir():
            f.unlink()
        d.rmdir()
    assert sorted(got) == sorted([k.host("4"), k.host("4", "event")])


def test_stale_credentials_of_a_dead_launcher_are_removed_and_no_others(tmp_path):
    """A SIGKILLed launcher cannot remove its run's password files; the next one does, and
    only those whose launcher no longer runs (a pid reused by another process does not count)."""
    import os
    import subprocess
    import sys

    from hanes_bus import auth

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    dirs = {name: tmp_path / f"{auth.PREFIX}{name}" for name in ("dead", "alive", "reused", "old", "foreign")}
    for d in dirs.values():
        d.mkdir(mode=0o700)
    (dirs["dead"] / auth.OWNER).write_text(f"{dead.pid} 12345\n")
    (dirs["alive"] / auth.OWNER).write_text(f"{os.getpid()} {auth._start_time(os.getpid())}\n")
    (dirs["reused"] / auth.OWNER).write_text(f"{os.getpid()} 1\n")  # our pid, another start time
    (dirs["foreign"] / auth.OWNER).write_text("not a pid\n")
    removed = auth.remove_stale(tmp_path)
    assert sorted(p.name for p in removed) == sorted(dirs[k].name for k in ("dead", "reused"))
    assert [k for k, d in dirs.items() if d.exists()] == ["alive", "old", "foreign"]
    made = auth.new_credentials("stale-test", ["agent-1"])
    try:
        assert (made / auth.OWNER).read_text().split() == [str(os.getpid()), auth._start_time(os.getpid())]
    finally:
        for f in made.iterdir():
            f.unlink()
        made.rmdir()
