"""Linux network namespaces as stand-in machines for multi-host runs.

A :class:`Lab` makes a star of namespaces: a hub (the router's "machine") and leaves,
each leaf joined to the hub by its own veth pair on a /30 point-to-point link
``10.213.<k>.0/30`` (hub ``.1``, leaf ``.2``).  Both veth ends are created directly in
their namespaces (``ip -n HUB link add ... peer name ... netns LEAF``), so nothing is
made in, or moved through, the root namespace.  A leaf can reach only the hub's address
on its own link: leaves talk to each other only through the router.

Every process is started in its own process group and is stopped by its group id in
:meth:`Lab.close`, which then kills whatever is still inside the lab's namespaces
(``ip netns pids``: only processes this lab started can be there) and deletes them.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SUBNET = "10.213"  # private test range: 10.213.<k>.0/30 per link


def unavailable() -> str | None:
    """Why namespaces cannot be used here (None: they can)."""
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None:
        return "the iproute2 `ip` command is missing"
    if shutil.which("ss") is None:
        return "the iproute2 `ss` command is missing"
    return None


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and r.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {r.stderr.strip() or r.returncode}")
    return r


class NetnsError(RuntimeError):
    pass


@dataclass
class Proc:
    name: str
    ns: str
    popen: subprocess.Popen
    log: Path

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log.read_text(errors="replace").strip().splitlines()
        except FileNotFoundError:
            return f"[{self.name}: no log]"
        return f"--- {self.name} ({self.ns}), exit {self.popen.poll()} ---\n" + "\n".join(text[-lines:])


@dataclass
class Lab:
    tag: str  # e.g. the pytest pid: namespaces are hanes-<tag>-<role>
    logs: Path
    namespaces: list[str] = field(default_factory=list)
    links: dict[str, tuple[str, str, str, str]] = field(
        default_factory=dict
    )  # leaf -> (hub dev, hub addr, leaf dev, leaf addr)
    procs: list[Proc] = field(default_factory=list)
    hub: str | None = None

    def ns(self, role: str) -> str:
        return f"hanes-{self.tag}-{role}"

    def add_ns(self, role: str) -> str:
        name = self.ns(role)
        ip("netns", "add", name)
        self.namespaces.append(name)
        ip("-n", name, "link", "set", "lo", "up")
        return name

    def star(self, hub: str, leaves: list[str]) -> None:
        """Hub namespace plus one /30 veth link per leaf (created inside the namespaces)."""
        self.hub = self.add_ns(hub)
        for k, role in enumerate(leaves, start=1):
            leaf = self.add_ns(role)
            hub_dev, leaf_dev = f"to-{role}", "eth0"
            hub_addr, leaf_addr = f"{SUBNET}.{k}.1", f"{SUBNET}.{k}.2"
            ip("-n", self.hub, "link", "add", hub_dev, "type", "veth", "peer", "name", leaf_dev, "netns", leaf)
            ip("-n", self.hub, "addr", "add", f"{hub_addr}/30", "dev", hub_dev)
            ip("-n", leaf, "addr", "add", f"{leaf_addr}/30", "dev", leaf_dev)
            ip("-n", self.hub, "link", "set", hub_dev, "up")
            ip("-n", leaf, "link", "set", leaf_dev, "up")
            self.links[leaf] = (hub_dev, hub_addr, leaf_dev, leaf_addr)

    def hub_addr(self, leaf: str) -> str:
        return self.links[leaf][1]

    def leaf_addr(self, leaf: str) -> str:
        return self.links[leaf][3]

    # -- processes ------------------------------------------------------------------------

    def spawn(self, name: str, ns: str, *args: str, env: dict[str, str] | None = None) -> Proc:
        """``ip netns exec NS python ARGS`` in a new session (ip execs python: same pid)."""
        self.logs.mkdir(parents=True, exist_ok=True)
        log = self.logs / f"{name}.log"
        with open(log, "wb") as fh:
            p = subprocess.Popen(
                ["ip", "netns", "exec", ns, sys.executable, *args],
                cwd=REPO,
                stdout=fh,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                env=env,
            )
        proc = Proc(name, ns, p, log)
        self.procs.append(proc)
        return proc

    def hanes(self, name: str, ns: str, *args: str) -> Proc:
        return self.spawn(name, ns, "-m", "hanes_agents.cli", *args)

    def run_in(self, ns: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["ip", "netns", "exec", ns, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
        )

    def tails(self) -> str:
        return "\n".join(p.tail() for p in self.procs)

    # -- observation ----------------------------------------------------------------------

    def counters(self, ns: str, dev: str) -> tuple[int, int]:
        """(rx bytes, tx bytes) of ``dev`` in ``ns``."""
        info = json.loads(ip("-n", ns, "-s", "-j", "link", "show", "dev", dev).stdout)[0]["stats64"]
        return int(info["rx"]["bytes"]), int(info["tx"]["bytes"])

    def established(self, ns: str, port: int) -> list[tuple[str, str, str]]:
        """(local address, peer address, peer port) of the established TCP connections to local ``port`` in ``ns``."""
        out = self.run_in(ns, "ss", "-Htn", timeout=10).stdout
        conns = []
        for line in out.splitlines():
            parts = line.split()
            if len(parts) >= 5 and parts[0] == "ESTAB" and parts[3].endswith(f":{port}"):
                conns.append((parts[3].rsplit(":", 1)[0], *parts[4].rsplit(":", 1)))
        return conns

    # -- teardown -------------------------------------------------------------------------

    def stop_all(self, grace: float = 5.0) -> None:
        """SIGTERM each started process group, wait up to ``grace`` s, then SIGKILL."""
        for p in self.procs:
            if p.popen.poll() is None:
                _killpg(p.popen.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
        for p in self.procs:
            if p.popen.poll() is None:
                _killpg(p.popen.pid, signal.SIGKILL)
                p.popen.wait(timeout=10)
            # children left in a group whose leader exited already
            _killpg(p.popen.pid, signal.SIGKILL)

    def close(self) -> list[str]:
        """Stop every process, delete every namespace; returns what could not be cleaned."""
        problems = []
        self.stop_all()
        for name in reversed(self.namespaces):
            # a backstop: anything still running inside one of our namespaces was started by us
            pids = ip("netns", "pids", name, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                    problems.append(f"pid {pid} was still running in {name}")
                except (ProcessLookupError, ValueError):
                    pass
            r = ip("netns", "del", name, check=False)
            if r.returncode != 0:
                problems.append(f"ip netns del {name}: {r.stderr.strip()}")
        left = set(ip("netns", "list", check=False).stdout.split()) & set(self.namespaces)
        problems += [f"namespace {n} still exists" for n in sorted(left)]
        self.namespaces = []
        return problems


def _killpg(pgid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


# A liveliness probe, run inside a namespace: waits until every wanted token of the run is up.
PROBE = r"""
import sys, time
from hanes_bus.keys import RunKeys
from hanes_bus.liveliness import alive_now
from hanes_bus.session import client_config, open_session
ep, run, want, timeout = sys.argv[1], sys.argv[2], set(sys.argv[3].split(",")), float(sys.argv[4])
s = open_session(client_config([ep]))
deadline = time.monotonic() + timeout
have = set()
try:
    while time.monotonic() < deadline:
        have = alive_now(s, RunKeys(run), timeout=0.5)
        if want <= have:
            print("alive:", ",".join(sorted(have)))
            break
        time.sleep(0.05)
    else:
        print(f"not alive after {timeout} s: {sorted(want - have)} (alive: {sorted(have)})", file=sys.stderr)
        sys.exit(1)
finally:
    s.close()
"""


def wait_alive(
    lab: Lab, ns: str, endpoint: str, run: str, ids: list[str], timeout: float = 20.0
) -> subprocess.CompletedProcess:
    return lab.run_in(ns, sys.executable, "-c", PROBE, endpoint, run, ",".join(ids), str(timeout), timeout=timeout + 20)


def hanes_procs(run: str) -> list[str]:
    """Command lines of hanes processes that mention ``run``."""
    out = subprocess.run(
        ["pgrep", "-af", "hanes_agents.(cli (host|record|router|run)|runtime.prestart)"], capture_output=True, text=True
    ).stdout
    return [line for line in out.splitlines() if run in line and "pgrep" not in line]


def wait_file(path: Path, proc: Proc, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().strip():
            return True
        if proc.popen.poll() is not None:
            return False
        time.sleep(0.05)
    return False


@contextlib.contextmanager
def star_lab(logs: Path, tag: str, hub: str, leaves: list[str], leak_tag: str) -> Iterator[Lab]:
    """A :class:`Lab` star (``hub`` and its ``leaves``) for one test: skipped where namespaces
    cannot be made; on exit every process is stopped and every namespace deleted, and the test
    fails if something could not be cleaned or a hanes process mentioning ``leak_tag`` is left."""
    why = unavailable()
    if why:
        pytest.skip(why)
    lab = Lab(tag=tag, logs=logs)
    try:
        lab.star(hub, leaves)
    except NetnsError as err:
        lab.close()
        pytest.skip(f"cannot make network namespaces / veth links here: {err}")
    try:
        yield lab
    finally:
        problems = lab.close()
        leaks = hanes_procs(leak_tag)
        assert not problems and not leaks, f"cleanup: {problems} leaked processes: {leaks}"
