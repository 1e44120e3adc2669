"""Key schema: every key of one run lives under ``hanes/<run>/``.

::

    hanes/<run>/agent/<id>/<topic>   agent -> everyone (topics in TOPICS)
    hanes/<run>/host/<id>/step       one process's agents' step messages, batched
    hanes/<run>/host/<id>/record     the same agents' telemetry (x, u, e, V) for the recorder
    hanes/<run>/host/<id>/rows       the same agents' rows so far, in batches (the launcher's checkpoint)
    hanes/<run>/host/<id>/event      the same agents' events (jumps, mode switches, ...), each naming its agent
    hanes/<run>/host/<id>/result     the same agents' results, one each at the end
    hanes/<run>/host/<id>/held       queryable: what the process holds of every agent (a restart's state)
    hanes/<run>/host/<id>/pace       the newest step the process has published, every few steps (lead windows)
    hanes/<run>/alive/<id>           liveliness token of agent <id>
    hanes/<run>/control/<name>       launcher -> agents (e.g. "stop")

Run ids and agent ids are single key chunks of ``[A-Za-z0-9_-]``: no ``/``, ``*``,
``$`` or ``?``, so no id is a wildcard and two runs never share a key.
"""

from __future__ import annotations

import re
import secrets
import time

ROOT = "hanes"
# Liveliness ids of the two processes that are not agents: hanes/<run>/alive/launcher, .../recorder.
LAUNCHER_ID = "launcher"
RECORDER_ID = "recorder"
TOPICS = ("hello", "nash", "step", "record", "rows", "event", "status", "result", "held", "pace")

ID_MAX_LEN = 64  # ids end up in file names (logs/host-<id>.log) and command lines
_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")


def id_problem(s: object) -> str | None:
    """Why ``s`` is not a valid id, or ``None``: 1 to 64 of ``[A-Za-z0-9_-]``, not starting with '-'."""
    if not isinstance(s, str) or not s:
        return "must be a non-empty string"
    if len(s) > ID_MAX_LEN:
        return f"is {len(s)} characters long (at most {ID_MAX_LEN})"
    if s.startswith("-"):
        return "must not start with '-' (it would read as a command-line option)"
    if not _ID.fullmatch(s):
        return "may hold only letters, digits, '_' and '-'"
    return None


def validate_id(s: str, what: str = "id") -> str:
    """Return ``s`` if it is a single key-safe chunk (see :func:`id_problem`), else raise ``ValueError``."""
    why = id_problem(s)
    if why is not None:
        raise ValueError(f"{what} {s!r} {why} (1 to {ID_MAX_LEN} letters, digits, '_' or '-', not starting with '-')")
    return s


def new_run_id() -> str:
    """A short, unique, key-safe run id: UTC time plus 24 random bits, e.g. ``20261213-153012-a1b2c3``."""
    return f"{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"


class RunKeys:
    """Formats and parses the keys of one run."""

    __slots__ = ("_prefix", "run_id")

    def __init__(self, run_id: str) -> None:
        self.run_id = validate_id(run_id, "run id")
        self._prefix = f"{ROOT}/{run_id}/"

    def __repr__(self) -> str:
        return f"RunKeys({self.run_id!r})"

    def agent(self, agent_id: str, topic: str) -> str:
        return f"{self._prefix}agent/{validate_id(agent_id, 'agent id')}/{_topic(topic)}"

    def agents(self, topic: str) -> str:
        """Wildcard over every agent's ``topic``."""
        return f"{self._prefix}agent/*/{_topic(topic)}"

    def host(self, host_id: str, topic: str = "step") -> str:
        """A process's batched messages (its host id is its first agent's id)."""
        return f"{self._prefix}host/{validate_id(host_id, 'host id')}/{_topic(topic)}"

    def hosts(self, topic: str) -> str:
        """Wildcard over every process's batched ``topic``."""
        return f"{self._prefix}host/*/{_topic(topic)}"

    def alive(self, agent_id: str) -> str:
        return f"{self._prefix}alive/{validate_id(agent_id, 'agent id')}"

    def alive_all(self) -> str:
        return f"{self._prefix}alive/*"

    def control(self, name: str) -> str:
        return f"{self._prefix}control/{validate_id(name, 'control name')}"

    def namespace(self) -> str:
        """Everything of this run (for recorders and debugging)."""
        return f"{self._prefix}**"

    def parse(self, key: str) -> tuple[str, str | None, str | None]:
        """``(kind, agent_id, topic)`` of a concrete key of this run.

        ``("agent", id, topic)``, ``("host", id, topic)``, ``("alive", id, None)`` or
        ``("control", None, name)``;
        anything else (another run, a wildcard, an unknown shape) raises ``ValueError``.
        """
        if not key.startswith(self._prefix):
            raise ValueError(f"key {key!r} is not in run {self.run_id!r}")
        parts = key[len(self._prefix) :].split("/")
        try:
            if parts[0] in ("agent", "host") and len(parts) == 3 and parts[2] in TOPICS:
                return parts[0], validate_id(parts[1]), parts[2]
            if parts[0] == "alive" and len(parts) == 2:
                return "alive", validate_id(parts[1]), None
            if parts[0] == "control" and len(parts) == 2:
                return "control", None, validate_id(parts[1])
        except ValueError:
            pass
        raise ValueError(f"key {key!r} does not match the HANES key schema")


def _topic(topic: str) -> str:
    if topic not in TOPICS:
        raise ValueError(f"unknown topic {topic!r}; expected one of {', '.join(TOPICS)}")
    return topic
