"""The run's message schema, and who may say what: every message is checked before a handler sees it.

:class:`RunSchema` knows the scenario (ids, n, m, steps) and checks, for a message
received on a key:

* **identity**: the sender named in the envelope is the one the key belongs to (an
  agent on ``agent/<id>/...``, the process ``<host>`` on ``host/<host>/...``; either
  possibly a restarted life ``<id>~r<k>``, for k up to the restarts the scenario schedules).  Which agents a process may speak for (the
  agents a record, an event or a result names) is known from the handshake (each
  agent's hello names its process) and checked by the receiver (:meth:`RunSchema.owns`);
* **the step**: within the run (0 .. steps), so one forged far-future step cannot make
  every real message look old;
* **the body**: the fields each handler reads, with their types, array shapes and
  ranges, finite (a NaN or an infinity never reaches the control law).

A message that fails is dropped and counted per reason by the decoder; nothing that
arrives on the bus raises out of a handler.  docs/bus.md lists the schema.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hanes_agents.agent import Field, fields_of
from hanes_agents.runtime.stream_digest import BLOCK
from hanes_agents.runtime.telemetry import RecordLayout
from hanes_agents.scenario import Scenario
from hanes_bus.codec import Message
from hanes_bus.keys import LAUNCHER_ID
from hanes_bus.schema import Check, array, boolean, fields, ids_of, integer, list_of, number, one_of, text

AGENT_LIFE = "~r"  # a restarted process's agents send as "<id>~r<k>"


def _dicts(max_len: int) -> Check:
    return list_of(lambda v: None if type(v) is dict else "not a map", max_len)


def _block_sums(K: int) -> Check:
    """Digest sums per block of steps (stream_digest.BlockSums.to_array): rows of 4 uint64,
    no more rows than the run has blocks, each naming one of them."""
    shape = array((None, 4), "u", finite=False)
    blocks = -(-K // BLOCK)

    def check(v: object) -> str | None:
        if (why := shape(v)) is not None:
            return why
        assert isinstance(v, np.ndarray)
        if len(v) > blocks or (len(v) and int(v[:, 0].max()) >= blocks):
            return f"more than the run's {blocks} blocks"
        return None

    return check


def _per_sender(senders: set[str], item: Check) -> Check:
    """A map from sender process (a first agent's id) to ``item``."""

    def check(v: object) -> str | None:
        if type(v) is not dict or len(v) > len(senders):
            return "not a map of senders"
        for sender, value in v.items():
            if sender not in senders:
                return f"unknown sender {sender!r}"
            if (why := item(value)) is not None:
                return f"{sender}: {why}"
        return None

    return check


def _field_array(f: Field, shape: tuple[int | None, ...]) -> Check:
    """A record field's array of ``shape``: its dtype kind, finite if the field must be (e may be
    NaN while a needed neighbour is unknown, V infinite when a run diverges)."""
    return array(shape, f.kind, finite=f.finite)


class RunSchema:
    """The checks for one run's messages (built once from the scenario)."""

    def __init__(self, sc: Scenario, max_rounds: int | None = None):
        N, n, K = sc.N, sc.n, sc.steps
        self.ids = [a.id for a in sc.agents]
        self.steps = K
        # a restarted life "<id>~r<k>" exists only for a restart the scenario schedules
        self.lives = sum(1 for f in sc.faults.agent_faults if f.kind == "restart")
        # a publisher numbers its messages from 1; none sends more than a few per step
        self.max_seq = 16 * K + 100_000
        aid = one_of(set(self.ids), "agent id")
        ids = ids_of(set(self.ids), N)
        count = integer(0)
        rounds = max_rounds if max_rounds is not None else max(1, sc.game.coupled.max_iter)
        record = fields_of(sc)
        series = {f.name: _field_array(f, (K, *f.dims(sc))) for f in record}  # per step of the run
        self._bodies: dict[tuple[str, str, str], Check] = {
            ("control", "start", "start"): fields({"t0": number()}),
            ("control", "stop", "stop"): fields({}, optional={"complete": boolean}),
            ("control", "halt", "halt"): fields({"step": integer(0, K)}),
            # the launcher's view of a router outage, once the router is back (for the recording)
            ("control", "outage", "outage"): fields(
                {
                    "down_s": number(),
                    "wall": number(),
                    "step": integer(0, K),
                    "to_step": integer(0, K),
                    "returned": boolean,
                }
            ),
            # "heard": in the hello of a process's first agent only (for the whole process)
            ("agent", "hello", "hello"): fields({"host": aid, "ready": boolean}, optional={"heard": ids}),
            ("agent", "status", "ready"): fields({"agents": ids}),
            ("agent", "status", "stopped"): fields({"agents": ids, "reason": text(1000)}),
            ("agent", "status", "progress"): fields({"agents": ids, "sent": count, "dropped": count}),
            ("agent", "status", "fault"): fields(
                {"agents": ids, "kind": one_of({"crash", "pause", "restart"}, "fault"), "duration": number(0)},
                {"wall": number(), "t": number(0)},
            ),
            ("host", "event", "fault"): fields(
                {"agents": ids, "kind": one_of({"crash", "pause", "restart"}, "fault")}, {"duration": number(0)}
            ),
            ("host", "event", "jump"): fields({"step": integer(0, K), "agent": aid}),
            ("host", "event", "mode"): fields({"step": integer(0, K), "agent": aid}),
            ("host", "event", "declined"): fields({"step": integer(0, K), "agent": aid}),
            ("host", "event", "log"): fields(
                {
                    "step": integer(0, K),
                    "agent": aid,
                    "level": one_of({"INFO", "WARN", "ERROR"}, "level"),
                    "text": text(1000),
                }
            ),
            ("host", "event", "scheduled"): fields({"agent": aid}),
            ("host", "result", "result"): fields(
                {
                    "index": integer(0, N - 1),
                    "first_step": integer(0, K),
                    **series,
                    "jumps": _dicts(K * N + 1),
                    "events": _dicts(K * N + 1),
                    "declined": count,
                    "broadcasts": count,
                    "links_sent": count,
                    "delivered": count,
                    "dropped": count,
                    "nash": fields({"residual": number(0), "iterations": count, "distributed": boolean}),
                    "wall": fields(
                        {
                            "hello_s": number(0),
                            "nash_s": number(0),
                            "recorder_wait_s": number(0),
                            "loop_s": number(0),
                            "loop_start": number(0),
                            "hello_start": number(0),
                        }
                    ),
                },
                {
                    "mode_switches": _dicts(K * N + 1),
                    "integrity": fields(
                        {},
                        {
                            "conflicts": count,
                            "ahead": count,
                            "duplicates": count,
                            "conflict_list": _dicts(100),
                            "ahead_list": _dicts(100),
                            "sent": array((K,), "u", finite=False),
                            "received": _per_sender(set(self.ids), _block_sums(K)),
                        },
                    ),
                },
            ),
            ("host", "record", "record"): self._record_body(ids, RecordLayout.of(sc), K),
            ("host", "rows", "rows"): self._rows_body(ids, sc, record, K),
            ("host", "nash", "nash"): self._nash_body(ids, n, rounds),
            ("host", "held", "held"): fields(
                {"step": integer(0, K), "held": self._held(set(self.ids), n)},
                {"t0": lambda v: None if v is None else number()(v)},
            ),
        }

    @staticmethod
    def _held(ids: set[str], n: int) -> Check:
        """``{id: [step, state]}``: what a process holds of each agent (step -1: nothing yet)."""
        state = array((n,))
        step = integer(-1)

        def check(v: object) -> str | None:
            if type(v) is not dict or not set(v) <= ids:
                return "not a map of agent ids"
            for item in v.values():
                if type(item) is not list or len(item) != 2:
                    return "not [step, state]"
                if (why := step(item[0]) or state(item[1])) is not None:
                    return why
            return None

        return check

    @staticmethod
    def _record_body(ids: Check, layout: RecordLayout, K: int) -> Check:
        """A telemetry record: rows (S, q, width) of steps ``first ..`` for the q agents in
        ``ids`` (:mod:`.telemetry`), and the process's dropped and delayed messages since its last."""
        shape = fields(
            {"ids": ids, "first": integer(0, K - 1), "rows": array((None, None, layout.width), finite=False)},
            {
                "drops": list_of(list_of(integer(0), 3), 100_000),
                "delays": list_of(list_of(number(0), 4, exact=4), 100_000),  # [src, dst, sent, delay]
            },
        )
        finite = layout.finite
        what = " or ".join(f.name for f in layout.fields if f.finite)

        def check(body: object) -> str | None:
            if (why := shape(body)) is not None:
                return why
            assert isinstance(body, dict)
            rows = body["rows"]
            if rows.shape[1] != len(body["ids"]) or rows.shape[0] < 1:
                return "a row per agent in ids, at one step or more"
            if body["first"] + rows.shape[0] > K:
                return f"steps {body['first']}..{body['first'] + rows.shape[0] - 1} beyond the run's {K}"
            if not all(np.isfinite(rows[..., a:b]).all() for a, b in finite):
                return f"rows: non-finite {what}"
            return None

        return check

    @staticmethod
    def _nash_body(ids: Check, n: int, rounds: int) -> Check:
        """One round of the distributed coupled iteration for a process's agents ``ids``: their
        Riccati solutions (q, n, n) and the largest update among them."""
        shape = fields({"round": integer(1, rounds), "ids": ids, "P": array((None, n, n)), "delta": number(0)})

        def check(body: object) -> str | None:
            if (why := shape(body)) is not None:
                return why
            assert isinstance(body, dict)
            if body["P"].shape[0] != len(body["ids"]):
                return f"{body['P'].shape[0]} solutions P for {len(body['ids'])} agents"
            return None

        return check

    @staticmethod
    def _rows_body(ids: Check, sc: Scenario, record: tuple[Field, ...], K: int) -> Check:
        """A batch of rows ``first ..`` (r rows) for the q agents in ``ids``: every record field,
        arrays (r, q, *shape)."""
        shape = fields(
            {
                "ids": ids,
                "first": integer(0, K - 1),
                "final": boolean,
                **{f.name: _field_array(f, (None, None, *f.dims(sc))) for f in record},
            }
        )
        names = [f.name for f in record]

        def check(body: object) -> str | None:
            if (why := shape(body)) is not None:
                return why
            assert isinstance(body, dict)
            r, q = body[names[0]].shape[:2]
            if any(body[name].shape[:2] != (r, q) for name in names) or q != len(body["ids"]):
                return "rows differ in length, or not a column per agent in ids"
            if body["first"] + r > K:
                return f"rows {body['first']}..{body['first'] + r - 1} beyond the run's {K} steps"
            return None

        return check

    def check(self, kind: str, owner: str | None, topic: str | None, msg: Message) -> str | None:
        """Why ``msg``, received on a key of ``kind``/``owner``/``topic``, must be dropped; ``None`` if fine."""
        if kind == "control" and msg.sender != LAUNCHER_ID:
            return f"identity: {msg.sender!r} is not the launcher"
        if kind == "agent" and msg.sender.split(AGENT_LIFE, 1)[0] != owner:
            return f"identity: {msg.sender!r} on agent {owner!r}'s key"
        if kind == "host" and msg.sender.split(AGENT_LIFE, 1)[0] != owner:
            return f"identity: {msg.sender!r} on process {owner!r}'s key"
        if kind in ("agent", "host") and AGENT_LIFE in msg.sender and (why := self._life(msg.sender)) is not None:
            return why
        if not 0 <= msg.step <= self.steps:
            return f"step {msg.step} outside the run (0..{self.steps})"
        if not 0 < msg.seq <= self.max_seq:
            return f"sequence number {msg.seq} outside 1..{self.max_seq}"
        body = self._bodies.get((kind, topic or "", msg.kind))
        if body is None:
            return f"no {msg.kind!r} message on {kind}/{topic}"
        return body(msg.body)

    def _life(self, sender: str) -> str | None:
        """Why a restarted life's sender id cannot be (None: it can): the k-th restart of a
        process exists only when the scenario schedules k restarts (``--rejoin k``)."""
        life = sender.split(AGENT_LIFE, 1)[1]
        if not life.isdigit() or not 1 <= int(life) <= self.lives:
            return f"identity: {sender!r}: the scenario schedules {self.lives} restarts, not life {life!r}"
        return None

    def checker(self, kind: str, owner: str | None, topic: str | None) -> Callable[[Message], str | None]:
        return lambda msg: self.check(kind, owner, topic, msg)

    def named(self, topic: str | None, body: dict) -> list[str]:
        """The agents a message that passed :meth:`check` speaks for: a record's or a batch of
        rows' ``ids``, a result's agent (its ``index``), a status's or an event's ``agents``
        (or its one ``agent``)."""
        if topic in ("record", "rows"):
            return list(body["ids"])
        if topic == "result":
            return [self.ids[body["index"]]]
        return list(body["agents"]) if "agents" in body else [body["agent"]]

    @staticmethod
    def foreign_entries(agent: str, body: dict) -> str | None:
        """Why a result of ``agent`` must be refused for naming another agent in its jumps,
        events or mode switches (None: it names none)."""
        for what in ("jumps", "events", "mode_switches"):
            for entry in body.get(what, ()):
                other = entry.get("agent", agent)
                if other != agent:
                    return f"identity: agent {agent}'s result has {what} of agent {other}"
        return None

    @staticmethod
    def owns(claimed: list[str], host: str, owner_of: dict[str, str], *, first_claim: bool = False) -> str | None:
        """Why process ``host`` may not speak for every agent in ``claimed``; ``None`` if it may.

        ``owner_of`` maps agents to their process, from the hellos.  An agent not in it is
        refused, unless ``first_claim`` (a recorder or a restarted process, which missed the
        hellos): then the first process to speak for it is its owner from then on.
        """
        for a in claimed:
            owner = owner_of.get(a)
            if owner is None and first_claim:
                owner = owner_of[a] = host
            if owner != host:
                return f"identity: process {host!r} speaks for agent {a!r} of process {owner!r}"
        return None
