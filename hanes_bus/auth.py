"""Per-run, per-process credentials for the embedded router (Zenoh's user/password authentication).

``hanes run`` makes a fresh password for each process of each run (user names are the
identities of :mod:`hanes_bus.acl`: ``agent-<id>``, ``host-<id>``, ``recorder``) and hands
each process its own through a file that only the user can read (mode 0600, in a directory
of mode 0700), never on a command line.  The router accepts only sessions that present one
of them, so another local process cannot join a run; and its access control lets each
identity speak only on its own keys, so a process of the run cannot speak for another.

Zenoh reads the router's side from a dictionary file of ``user:password`` lines
(``transport/auth/usrpwd/dictionary_file``) and the client's from
``transport/auth/usrpwd/{user,password}``.
"""

from __future__ import annotations

import json
import os
import secrets
import stat
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

DICTIONARY = "users.txt"
OWNER = "owner"  # in each run's directory: "<pid> <start time>" of the launcher that made it
PREFIX = "hanes-auth-"


class AuthError(ValueError):
    """A credentials file that must not or cannot be used (the message says why)."""


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str

    def apply(self, config: zenoh.Config) -> zenoh.Config:
        """Make ``config`` (a client's) present these credentials."""
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))
        return config


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)


def new_credentials(run_id: str, identities: Sequence[str]) -> Path:
    """Fresh credentials for each identity of one run, in a new private directory (returned).

    The directory holds ``<identity>.json`` per identity (for that process; see
    :func:`credentials_file`) and ``users.txt`` (for the router); the caller removes it
    when the run is over.
    """
    d = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{run_id[:16]}-"))  # mode 0700
    _write_private(d / OWNER, f"{os.getpid()} {_start_time(os.getpid())}\n")
    lines = []
    for who in identities:
        cred = Credentials(user=who, password=secrets.token_urlsafe(24))
        _write_private(credentials_file(d, who), json.dumps({"user": cred.user, "password": cred.password}) + "\n")
        lines.append(f"{cred.user}:{cred.password}\n")
    _write_private(d / DICTIONARY, "".join(lines))
    return d


def _start_time(pid: int) -> str | None:
    """When process ``pid`` started (clock ticks since boot, from /proc), or None if it is gone:
    with the pid, it tells a launcher from a later process that reuses its pid."""
    try:
        stat_line = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat_line.rsplit(")", 1)[1].split()[19]  # field 22; the name before ")" may hold spaces


def remove_stale(parent: Path | None = None) -> list[Path]:
    """Remove the credentials directories of launchers that died without removing them (e.g.
    SIGKILLed), in ``parent`` (default: the temporary directory); returns those removed.  Only
    directories of this user with an owner file naming a process that no longer runs."""
    import shutil

    removed = []
    for d in Path(parent or tempfile.gettempdir()).glob(f"{PREFIX}*"):
        try:
            if not d.is_dir() or d.is_symlink() or d.stat().st_uid != os.getuid():
                continue
            pid, started = (d / OWNER).read_text().split()
        except (OSError, ValueError):
            continue  # not ours, or an older layout without an owner: left alone
        if _start_time(int(pid)) != started:
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def credentials_file(directory: Path, identity: str) -> Path:
    return directory / f"{identity}.json"


def load_credentials(path: str | Path) -> Credentials:
    """Read a credentials file written by :func:`new_credentials`; refuse one others could read."""
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise AuthError(f"{p}: not a regular file")
        if st.st_uid != os.getuid() or st.st_mode & 0o077:
            raise AuthError(f"{p}: credentials must belong to this user and be readable by nobody else (mode 0600)")
        data = json.loads(p.read_text())
    except OSError as exc:
        raise AuthError(f"{p}: cannot read the credentials: {exc.strerror or exc}") from None
    except json.JSONDecodeError:
        raise AuthError(f"{p}: not a credentials file") from None
    if not (isinstance(data, dict) and isinstance(data.get("user"), str) and isinstance(data.get("password"), str)):
        raise AuthError(f"{p}: not a credentials file")
    return Credentials(data["user"], data["password"])


def require_credentials(config: zenoh.Config, dictionary: Path) -> zenoh.Config:
    """Make ``config`` (a router's) accept only the users listed in ``dictionary``."""
    config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary)))
    return config
