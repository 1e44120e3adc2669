"""``hanes record``: subscribe to a run's whole namespace and stream it into a Rerun file.

Agent processes publish their telemetry (``host/<id>/record``: every hosted agent's x, u,
e, V, mode, broadcasts and held values, :mod:`hanes_agents.runtime.telemetry`) every
20 ms, a row per step; the recorder keeps the rows per process and writes them every
``FLUSH_PERIOD_S`` (one Arrow batch per process for all its series), so the file grows
during the run and a killed recorder loses at most the last period.  Events
(``host/<id>/event``, naming their agent) go to ``/agents/<id>/events`` and ``/faults``,
the graph to ``/comm``.

Nothing lost: every message carries its publisher's sequence number (a telemetry record
numbers its steps: step k is number k + 1); the recorder keeps a ledger per publisher
(received messages, missing = gaps in the sequence: steps, for telemetry) and writes it
to ``FILE.ledger.json`` and into the recording (``/recorder``).

Telemetry, jump events and results are published with Zenoh's advanced publisher (a
cache sized for the whole run) and read with advanced subscribers (history of late
publishers), so a recorder that starts late or is restarted after a crash still gets
every sample; ``recovered`` counts those that came from a cache.
"""

from __future__ import annotations

import asyncio
import functools
import json
import signal
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh
import zenoh.ext

from hanes_agents.recording import documents
from hanes_agents.recording import layout as L
from hanes_agents.recording.blueprint import default_blueprint
from hanes_agents.recording.live import LiveRun
from hanes_agents.recording.router_sight import RouterSight
from hanes_agents.recording.writer import RunRecording
from hanes_agents.runtime import RunSchema
from hanes_agents.scenario import Scenario
from hanes_bus import codec
from hanes_bus.auth import load_credentials
from hanes_bus.bridge import AsyncInbox
from hanes_bus.keys import RECORDER_ID, RunKeys
from hanes_bus.liveliness import declare_alive
from hanes_bus.session import client_config, open_session

if TYPE_CHECKING:  # the recorder imports the solvers only once the run is over
    from hanes_agents.nash import Strategy

FLUSH_PERIOD_S = 0.5
OUTAGE_WAIT_S = 10.0  # s the recorder waits, with every result in, for the launcher's word on an outage it saw end
ROUTE_CACHE = 4096  # keys whose parse and check are kept


def _event_key(ev: dict[str, Any]) -> tuple:
    """An event as its result and its message both give it: agent, step and instant."""
    return (str(ev["agent"]), int(ev["step"]), float(ev.get("t", 0.0)))


def _solved_once(sc: Scenario) -> Callable[[], Strategy]:
    """The scenario's profile, solved the first time it is asked for."""
    from hanes_agents.nash import solve

    return functools.cache(lambda: solve(sc, eigenvalues=False))


def _stability(sc: Scenario, strategy: Callable[[], Strategy]) -> dict[str, Any]:
    """The verdict of the scenario's loop, for the Nash document: computed here, once the run is
    over (the same check as ``metrics.json → nash.stability``); a failure is ``unknown``."""
    from hanes_agents.nash import SolverError
    from hanes_agents.results import stability_summary

    try:
        return stability_summary(sc, strategy())
    except (SolverError, ValueError, ArithmeticError) as exc:
        return {"verdict": "unknown", "condition": f"the check failed: {type(exc).__name__}: {exc}", "figures": {}}


def _failed_loops(sc: Scenario, modes: list[dict[str, Any]], strategy: Callable[[], Strategy]) -> list[dict[str, Any]]:
    """The network loops after the run's emergency reconfigurations that are unstable or cut
    off from the reference (``metrics.json → emergency_loops``), from the mode switches recorded."""
    if not modes:
        return []
    from hanes_agents.agent import failing, reconfigured_loops
    from hanes_agents.nash import SolverError

    try:
        loops = reconfigured_loops(sc, strategy, sorted(modes, key=lambda m: m["step"]))
    except (SolverError, ValueError, ArithmeticError, KeyError):
        return []
    return [lp for lp in loops if failing(lp)]


class Recorder:
    def __init__(
        self,
        sc: Scenario,
        run_id: str,
        out: Path,
        connect: Sequence[str],
        scenario_text: str = "",
        overrides: Sequence[str] = (),
        viewer_url: str | None = None,
        mode: str = "unknown",
        zenoh_config: Path | None = None,
        auth_file: Path | None = None,
    ):
        self.sc, self.out, self.connect = sc, Path(out), list(connect)
        self.mode = mode  # the run's stepping mode, for the recording's properties
        self.viewer_url = viewer_url
        self.zenoh_config = zenoh_config
        self.auth_file = auth_file  # credentials for a run's embedded router (hanes_bus.auth)
        self.scenario_text, self.overrides = scenario_text, list(overrides)
        self.messages: dict[str, dict[str, int]] = {}  # per agent, from its result
        self.nash: dict[str, dict[str, Any]] = {}  # per agent: solver, residual, iterations
        self.keys = RunKeys(run_id)
        self.decoder = codec.Decoder()
        self.schema = RunSchema(sc)
        self.handler_errors = 0  # from the inbox, when the recording is finished
        self.garbage = 0  # samples that were not even a message (from the inbox, at the end)
        self.owner_of: dict[str, str] = {}  # agent -> the process that first recorded it
        self._claims: set[tuple[str, tuple[str, ...]]] = set()  # (process, its agents) that passed owns()
        self._routes: dict[str, Any] = {}  # key -> _route()'s answer
        self.live: LiveRun | None = None  # the recording being written (from run())
        self.results: set[str] = set()
        self.row_digests: dict[str, dict[int, int]] = {}  # publisher -> step -> its record's row, hashed
        self.conflicts: list[dict[str, Any]] = []  # records that differ from the one filed for their step
        # agent -> what its result says: its first step, and its jumps, mode switches and
        # scheduled events (keys), and how many jumps it declined
        self.claimed: dict[str, dict[str, Any]] = {}
        self.outages_told: set[float] = set()  # the launcher's outages filed (by their start's wall time)
        self.ledger: dict[str, dict[str, int]] = {}  # publisher -> received, missing, last seq
        self.stop = False
        self.ended = "timeout"  # why the recording ended: results (every agent's), stop, sigterm, timeout
        self.max_backlog = 0
        self.busy = {"filing_s": 0.0, "flushing_s": 0.0}  # decoding and filing messages; writing the file
        self.t_start = time.monotonic()
        self.wall_start = time.time()

    def _count(self, publisher: str, seq: int, wall: float, span: int = 1) -> int:
        """Ledger entry for one message, which numbers ``span`` sequence numbers from ``seq`` (a
        telemetry record: one per step it holds); returns how many of them, from the first,
        were filed already (``span``: a duplicate, dropped)."""
        led = self.ledger.setdefault(
            publisher, {"received": 0, "missing": 0, "last": 0, "recovered": 0, "duplicates": 0}
        )
        if seq + span - 1 <= led["last"]:
            led["duplicates"] += 1
            return span
        old = max(0, led["last"] - seq + 1)  # a restarted process resends steps it had sent
        led["received"] += 1
        if seq > led["last"] + 1:
            led["missing"] += seq - led["last"] - 1
        led["last"] = seq + span - 1
        if wall < self.wall_start:  # sent before this recorder existed: history from a cache
            led["recovered"] += 1
        return old

    def _rows_once(self, publisher: str, process: str, first: int, rows: np.ndarray, old: int, wall: float) -> None:
        """A record's rows ``first ..``, of which the first ``old`` steps this publisher's records
        filed already: those must be the same rows (a copy from its cache, a restarted process
        resending), different ones are a second sender's (:meth:`_conflict`; the file keeps the
        first); the rest are remembered for the records to come."""
        digests = self.row_digests.setdefault(publisher, {})
        for i in range(len(rows)):
            step, digest = first + i, hash(rows[i].tobytes())
            if i >= old:
                digests[step] = digest
            elif step in digests and digests[step] != digest:
                self._conflict({"process": process, "step": step, "publisher": publisher}, "record conflict", wall)

    def _conflict(self, entry: dict[str, Any], what: str, wall: float | None) -> None:
        """A message another sender's: counted in the ledger, the first 20 filed in ``/faults``."""
        if len(self.conflicts) < 20 and self.live is not None:
            self.live.event("integrity", {**entry, "what": what}, wall)
        self.conflicts.append(entry)

    def _route(self, key: str) -> tuple[str, str | None, str | None, Callable[[codec.Message], str | None]] | None:
        """A key's (kind, owner, topic, schema check), or None for a key outside the run's
        schema.  Cached: a run has a few keys per agent, and this runs for every message
        (a flood of distinct foreign keys is not cached beyond ``ROUTE_CACHE``)."""
        route = self._routes.get(key)
        if route is None and key not in self._routes:
            try:
                kind, who, topic = self.keys.parse(key)
                route = (kind, who, topic, self.schema.checker(kind, who, topic))
            except ValueError:
                route = None
            if len(self._routes) < ROUTE_CACHE:
                self._routes[key] = route
        return route

    def _absorb(self, item: tuple[str, bytes]) -> None:
        """File one received sample (a handler error is counted by the inbox)."""
        key, data = item
        route = self._route(key)
        if route is None:
            return
        kind, who, topic, check = route
        if kind == "control":
            ctl = self.decoder.try_decode(data, check)
            self.stop = self.stop or (ctl is not None and topic == "stop")
            # as the launcher saw it; live and from its cache, hence once per outage
            if (
                ctl is not None
                and topic == "outage"
                and self.live is not None
                and ctl.body["wall"] not in self.outages_told
            ):
                self.outages_told.add(ctl.body["wall"])
                self.live.event("router", {"what": "router outage", "seen_by": "launcher", **ctl.body}, ctl.wall)
            return
        if kind not in ("agent", "host") or who is None:  # agent and host keys always name one
            return
        msg = self.decoder.try_decode(data, check)
        if msg is None:
            return
        if kind == "host":
            # a process speaks for the agents it claimed first (a restart claims the same again);
            # a claim that held once holds for good (the first claim is final)
            claim = (who, tuple(self.schema.named(topic, msg.body)))
            if topic == "result" and (why := RunSchema.foreign_entries(claim[1][0], msg.body)) is not None:
                self.decoder.refuse(msg, why)
                return
            if claim not in self._claims:
                why = RunSchema.owns(list(claim[1]), who, self.owner_of, first_claim=True)
                if why is not None:
                    self.decoder.refuse(msg, why)
                    return
                self._claims.add(claim)
        # publishers number their messages per sender id; a host's records number their steps
        live = self.live
        assert live is not None  # messages are absorbed only while run() records
        publisher = f"{kind}/{msg.sender}/{topic}"
        if kind == "host" and topic == "record":
            b = msg.body
            first, S = int(b["first"]), int(b["rows"].shape[0])
            if msg.seq != first + 1:
                self.decoder.refuse(msg, f"sequence number {msg.seq}: a record of step {first} is {first + 1}")
                return
            old = self._count(publisher, msg.seq, msg.wall, span=S)
            rows = b["rows"]
            self._rows_once(publisher, who, first, rows, old, msg.wall)
            if old == S:
                return
            live.telemetry(list(b["ids"]), first + old, rows[old:])
            for src, dst, *sent in b.get("drops", ()):
                live.drop(src, dst, int(sent[0]) if sent else msg.step)  # on the step the message was sent
            for src, dst, sent, delay in b.get("delays", ()):
                live.delay(int(src), int(dst), int(sent), float(delay))
            return
        if self._count(publisher, msg.seq, msg.wall) == 1:  # its one number was filed already: a duplicate
            return
        if topic == "event" and msg.kind in ("jump", "mode", "scheduled", "declined", "log"):
            live.event(msg.kind, msg.body, msg.wall)
        elif topic == "event" and msg.kind == "fault":
            body = {
                "what": msg.body["kind"],
                "agents": msg.body["agents"],
                "step": msg.step,
                "t": msg.step * self.sc.dt,
                "duration": msg.body.get("duration", 0.0),
            }
            live.event("fault", body, msg.wall)
        elif topic == "result":
            agent = self.sc.agents[msg.body["index"]].id
            if agent in self.results:
                return  # the first stands (the launcher marks the run if another differed)
            self.results.add(agent)
            self.messages[agent] = {
                k: int(msg.body.get(k, 0))
                for k in ("links_sent", "delivered", "dropped", "broadcasts", "duplicated", "stale")
            }
            self.nash[agent] = msg.body["nash"]
            # what its process says happened, to check the events filed for it against (_extra_events)
            self.claimed[agent] = {
                "first": int(msg.body["first_step"]),
                "jump": {_event_key(j) for j in msg.body["jumps"]},
                "mode": {_event_key(sw) for sw in msg.body.get("mode_switches", ())},
                "scheduled": {_event_key(ev) for ev in msg.body["events"]},
                "declined": int(msg.body["declined"]),
            }

    def _extra_events(self, live: LiveRun) -> None:
        """Jump, mode and scheduled events filed for an agent that its result does not have,
        and more declined jumps than it says: another sender's (an agent's result is the
        launcher's to trust: it checks it against the rows).  Each is a conflict, in
        ``/faults`` and the ledger; an event the recording lacks is not (a recorder may have
        missed it).  Log lines are not checked: no result lists them."""
        declined: dict[str, set[tuple]] = {}
        for kind, filed in (
            ("jump", live.jumps),
            ("mode", live.modes),
            ("scheduled", live.scheduled),
            ("declined", live.declined),
        ):
            for ev in filed:
                claim = self.claimed.get(str(ev["agent"]))
                if claim is None or (claim["first"] > 0 and int(ev["step"]) <= claim["first"]):
                    continue  # no result to check against, or of a life before its restart
                if kind == "declined":  # the result counts them: distinct ones (a copy is not a second)
                    declined.setdefault(str(ev["agent"]), set()).add(_event_key(ev))
                elif _event_key(ev) not in claim[kind]:
                    entry = {"process": str(ev["agent"]), "step": int(ev["step"]), "event": kind}
                    self._conflict(entry, f"a {kind} event its result does not have", None)
        for agent, keys in sorted(declined.items()):
            if len(keys) > self.claimed[agent]["declined"]:
                entry = {"process": agent, "step": max(k[1] for k in keys), "event": "declined"}
                self._conflict(
                    entry, f"{len(keys)} declined jumps, its result says {self.claimed[agent]['declined']}", None
                )

    def _finish(self, live: LiveRun) -> None:
        strategy = _solved_once(self.sc)  # the loops' check and the verdict share one solve
        self._extra_events(live)
        for lp in _failed_loops(self.sc, live.modes, strategy):  # before the last flush: it writes the events
            live.event("loop", lp, None)
        live.flush(final=True)
        ledger = {
            p: {k: v[k] for k in ("received", "missing", "recovered", "duplicates")}
            for p, v in sorted(self.ledger.items())
        }
        summary = {
            "received": sum(v["received"] for v in ledger.values()),
            "missing": sum(v["missing"] for v in ledger.values()),
            "recovered": sum(v["recovered"] for v in ledger.values()),
            "samples": live.samples,
            "flushes": live.flushes,
            "results": len(self.results),  # agents whose final result was recorded
            # records that differed from the one filed for their step: another sender's
            "integrity": {"conflicts": len(self.conflicts), "entries": self.conflicts[:20]},
            "ended": self.ended,
            "publishers": ledger,
            "max_backlog": self.max_backlog,
            "wall_s": time.monotonic() - self.t_start,
            "busy": {k: round(v, 3) for k, v in self.busy.items()},  # this thread's time filing and flushing
            "codec": {**self.decoder.counts, "garbage": self.garbage},
            "rejected": {"by_source": dict(self.decoder.invalid), "last": self.decoder.last_invalid},
            "handler_errors": self.handler_errors,
        }
        live.rec.document("/run/recorder", documents.recorder_markdown(summary), data=json.dumps(summary))
        live.rec.document(
            "/run/messages", documents.messages_markdown(self.messages), data=json.dumps(self.messages, sort_keys=True)
        )
        stability = _stability(self.sc, strategy)
        live.rec.document(
            "/run/nash", documents.nash_markdown(self.nash, stability), data=json.dumps(self.nash, sort_keys=True)
        )
        live.rec.document(
            "/run/stability",
            f"# Stability\n\n{stability['verdict']}: {stability['condition']}\n",
            data=json.dumps(stability, default=str),
        )
        Path(str(self.out) + ".ledger.json").write_text(json.dumps(summary, indent=2) + "\n")

    async def run(self, timeout: float = 3600.0) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        inbox = AsyncInbox(loop, accept=codec.plausible)  # garbage is counted, never queued
        # SIGTERM (the launcher ending the run, or dying): finish the file with what arrived
        terminated = asyncio.Event()

        def on_sigterm() -> None:
            terminated.set()
            inbox.wake()

        loop.add_signal_handler(signal.SIGTERM, on_sigterm)
        auth = load_credentials(self.auth_file) if self.auth_file is not None else None
        session = open_session(client_config(self.connect, file=self.zenoh_config, auth=auth))
        ids = [a.id for a in self.sc.agents]
        self.out.parent.mkdir(parents=True, exist_ok=True)
        rec = RunRecording(
            self.out,
            L.application_id(self.sc),
            recording_id=self.keys.run_id,  # a restarted recorder's file is the same recording
            name=f"{self.sc.name} {self.out.parent.name or self.keys.run_id}",
            properties=L.run_properties(self.sc, self.scenario_text, mode=self.mode, run_id=self.keys.run_id),
            viewer_url=self.viewer_url,
            blueprint=default_blueprint(self.sc),
        )
        self.live = live = LiveRun(self.sc, rec)
        try:
            # the scenario as run, so `hanes report` can recompute the metrics from this file alone
            live.start(
                {
                    "file": self.sc.path,
                    "overrides": self.overrides,
                    "text": self.scenario_text,
                    "run_id": self.keys.run_id,
                }
            )
            # Telemetry, events and results through advanced subscribers: they fetch what the
            # publishers' caches hold (everything, for a late or restarted recorder) and then
            # follow live; control through a plain one.
            k = self.keys
            hist = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=max(self.sc.steps, 10_000))
            subs: list[zenoh.ext.AdvancedSubscriber[None] | zenoh.Subscriber[None]] = [
                zenoh.ext.declare_advanced_subscriber(
                    session, key, inbox.handler, history=hist, subscriber_detection=True
                )
                for key in (k.hosts("record"), k.hosts("event"), k.hosts("result"))
            ]
            subs.append(session.declare_subscriber(f"hanes/{k.run_id}/control/*", inbox.handler))
            # the launcher's outages again from its cache: it tells one as soon as the router is
            # back, maybe before this session is (it reconnects at its own pace)
            subs.append(
                zenoh.ext.declare_advanced_subscriber(
                    session,
                    k.control("outage"),
                    inbox.handler,
                    history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                    subscriber_detection=True,
                )
            )
            token = declare_alive(session, self.keys, RECORDER_ID)  # the launcher starts agents after this
            deadline = time.monotonic() + timeout
            last_flush = time.monotonic()
            quiet_since = time.monotonic()
            sight = RouterSight(session)
            results_at = 0.0  # when the last result came
            while time.monotonic() < deadline:
                await inbox.wait(0.1)
                sight.look(live.safe_step())
                self.max_backlog = max(self.max_backlog, inbox.qsize())  # messages waiting to be filed
                t = time.monotonic()
                if inbox.drain(self._absorb, budget_s=FLUSH_PERIOD_S):  # a backlog must not starve the flushes
                    quiet_since = time.monotonic()
                now = time.monotonic()
                self.busy["filing_s"] += now - t
                if now - last_flush > FLUSH_PERIOD_S:
                    live.flush()
                    last_flush = time.monotonic()
                    self.busy["flushing_s"] += last_flush - now
                if len(self.results) == len(ids):
                    # every agent's result follows its last telemetry on the same link; an outage
                    # this recorder saw end is worth a wait for the launcher's view of it
                    told = len(self.outages_told) >= sight.seen(live.safe_step())
                    results_at = results_at or now
                    if told or self.stop or now - results_at > OUTAGE_WAIT_S:
                        self.ended = "results"
                        break
                if terminated.is_set():
                    self.ended = "sigterm"
                    break
                # stopped: once what is still on its way has arrived (nothing for 1 s), or every step is in
                if self.stop and (now - quiet_since > 1.0 or live.safe_step() >= self.sc.steps - 1):
                    self.ended = "stop"
                    break
            inbox.drain(self._absorb)
            if (lost := sight.at_end(live.safe_step())) is not None:  # for good: nobody else can say it
                live.event("router", lost, time.time())
            self.handler_errors = inbox.handler_errors
            self.garbage = inbox.refused
            self._finish(live)
            token.undeclare()
            for sub in subs:
                sub.undeclare()
        finally:
            rec.close()
            session.close()
        return {"samples": live.samples, "jumps": len(live.jumps)}
