"""``hanes record``: subscribe to a run's whole namespace and stream it into a Rerun file.

Agent processes publish one telemetry message per step (``host/<id>/record``: every
hosted agent's x, u, e, V) besides their step messages; the recorder buffers rows per
agent and writes them every ``FLUSH_PERIOD_S`` with ``send_columns`` (one call per
entity), so the file grows during the run and a killed recorder loses at most the last
period.  Jumps (``agent/<id>/event``) go to ``/events``, the graph to ``/comm``.

Nothing lost: every message carries its publisher's sequence number; the recorder
keeps a ledger per publisher (received, missing = gaps in the sequence) and writes it
to ``FILE.ledger.json`` and into the recording (``/recorder``).

Telemetry, jump events and results are published with Zenoh's advanced publisher (a
cache sized for the whole run) and read with advanced subscribers (history of late
publishers), so a recorder that starts late or is restarted after a crash still gets
every sample; ``recovered`` counts those that came from a cache.
"""

from __future__ import annotations

import asyncio
import json
import signal
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import zenoh
import zenoh.ext

from hanes_agents.recording.blueprint import default_blueprint
from hanes_agents.recording.writer import (
    RunRecording,
    format_event,
    format_jump,
    format_mode,
)
from hanes_agents.runtime import RunSchema
from hanes_agents.scenario import Scenario
from hanes_agents.simulate import number_jumps
from hanes_bus import codec
from hanes_bus.auth import load_credentials
from hanes_bus.bridge import AsyncInbox
from hanes_bus.faults import LinkFates, link_state
from hanes_bus.keys import RECORDER_ID, RunKeys
from hanes_bus.liveliness import declare_alive
from hanes_bus.session import client_config, open_session

FLUSH_PERIOD_S = 0.5
MODE_COLOURS = ((150, 150, 150), (220, 40, 40))  # graph nodes: normal, emergency


@dataclass
class _Rows:
    """Telemetry rows of one agent not yet written."""

    steps: list[int] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    e: list[np.ndarray] = field(default_factory=list)
    V: list[float] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)
    wall: list[float] = field(default_factory=list)


def link_path(sc: Scenario, src: int, dst: int) -> str:
    """Entity of the directed link src -> dst: ``/links/<src id>-><dst id>`` (``>`` escaped for Rerun)."""
    return "/links/" + rr.escape_entity_path_part(f"{sc.agents[src].id}->{sc.agents[dst].id}")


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
        zenoh_config: Path | None = None,
        auth_file: Path | None = None,
    ):
        self.sc, self.out, self.connect = sc, Path(out), list(connect)
        self.viewer_url = viewer_url
        self.zenoh_config = zenoh_config
        self.auth_file = auth_file  # credentials for a run's embedded router (hanes_bus.auth)
        self.scenario_text, self.overrides = scenario_text, list(overrides)
        self.messages: dict[str, dict[str, int]] = {}  # per agent, from its result
        self.nash: dict[str, dict[str, Any]] = {}  # per agent: solver, residual, iterations
        self.drop_total: dict[tuple[int, int], int] = {}  # per link: dropped so far
        self.drop_rows: dict[tuple[int, int], list[tuple[int, float, int]]] = {}  # not yet written
        self.keys = RunKeys(run_id)
        self.decoder = codec.Decoder()
        self.schema = RunSchema(sc)
        self.handler_errors = 0  # from the inbox, when the recording is finished
        self.garbage = 0  # samples that were not even a message (from the inbox, at the end)
        self.owner_of: dict[str, str] = {}  # agent -> the process that first recorded it
        self.rows: dict[str, _Rows] = defaultdict(_Rows)
        self.jumps: list[dict[str, Any]] = []
        self.modes: list[dict[str, Any]] = []  # mode switches (emergency mode entered / left)
        self.scheduled: list[dict[str, Any]] = []  # scheduled events (disturbances) as applied
        self.faults: list[dict[str, Any]] = []  # process faults as carried out
        self.jump_steps: list[int] = []
        self.results: set[str] = set()
        self.ledger: dict[str, dict[str, int]] = {}  # publisher -> received, missing, last seq
        self.stop = False
        self.ended = "timeout"  # why the recording ended: results (every agent's), stop, sigterm, timeout
        self.samples = 0
        self.max_backlog = 0
        self.t_start = time.monotonic()
        self.wall_start = time.time()

    def _count(self, publisher: str, seq: int, wall: float) -> bool:
        """Ledger entry for one message; False for a duplicate (already filed)."""
        led = self.ledger.setdefault(
            publisher, {"received": 0, "missing": 0, "last": 0, "recovered": 0, "duplicates": 0}
        )
        if seq <= led["last"]:
            led["duplicates"] += 1
            return False
        led["received"] += 1
        if seq > led["last"] + 1:
            led["missing"] += seq - led["last"] - 1
        led["last"] = seq
        if wall < self.wall_start:  # sent before this recorder existed: history from a cache
            led["recovered"] += 1
        return True

    def _absorb(self, item: tuple[str, bytes]) -> None:
        """File one received sample (a handler error is counted by the inbox)."""
        key, data = item
        try:
            kind, who, topic = self.keys.parse(key)
        except ValueError:
            return
        if kind == "control":
            stop = self.decoder.try_decode(data, self.schema.checker(kind, who, topic))
            self.stop = self.stop or (stop is not None and topic == "stop")
            return
        if kind not in ("agent", "host") or who is None:  # agent and host keys always name one
            return
        msg = self.decoder.try_decode(data, self.schema.checker(kind, who, topic))
        if msg is None:
            return
        if kind == "host" and topic == "record":
            # a process speaks for the agents it claimed first (a restart claims the same again)
            why = RunSchema.owns(list(msg.body["ids"]), who, self.owner_of, first_claim=True)
            if why is not None:
                self.decoder.refuse(msg, why)
                return
        # publishers number their messages per sender id; host batches have their own counter
        if not self._count(f"{kind}/{msg.sender}/{topic}", msg.seq, msg.wall):
            return
        if kind == "host" and topic == "record":
            b = msg.body
            for q, a in enumerate(b["ids"]):
                r = self.rows[a]
                r.steps.append(msg.step)
                r.t.append(msg.t)
                r.x.append(b["x"][q])
                r.u.append(b["u"][q])
                r.e.append(b["e"][q])
                r.V.append(float(b["V"][q]))
                r.mode.append(int(b["mode"][q]) if "mode" in b else 0)
                r.wall.append(msg.wall)
                self.samples += 1
            for src, dst, *sent in b.get("drops", ()):
                n = self.drop_total[(src, dst)] = self.drop_total.get((src, dst), 0) + 1
                s = int(sent[0]) if sent else msg.step  # on the step the message was sent
                self.drop_rows.setdefault((src, dst), []).append((s, s * self.sc.dt, n))
        elif topic == "event" and msg.kind == "jump":
            self.jumps.append(msg.body)
            self.jump_steps.append(int(msg.body["step"]))
        elif topic == "event" and msg.kind == "mode":
            self.modes.append(msg.body)
            self.jump_steps.append(int(msg.body["step"]))  # a mode switch is a jump of the automaton too
        elif topic == "event" and msg.kind == "scheduled":
            self.scheduled.append(msg.body)
        elif topic == "event" and msg.kind == "fault":
            self.faults.append(
                {
                    "what": msg.body["kind"],
                    "agents": msg.body["agents"],
                    "step": msg.step,
                    "t": msg.step * self.sc.dt,
                    "duration": msg.body.get("duration", 0.0),
                }
            )
        elif topic == "result":
            self.results.add(who)
            self.messages[who] = {k: int(msg.body[k]) for k in ("links_sent", "delivered", "dropped", "broadcasts")}
            self.nash[who] = msg.body["nash"]

    def _jump_counter(self, steps: np.ndarray) -> np.ndarray:
        """Hybrid jump counter at each step, from the jumps seen so far."""
        return np.searchsorted(np.sort(np.array(self.jump_steps, dtype=np.int64)), steps, side="right").astype(np.int64)

    def _flush(self, rec: RunRecording) -> None:
        for a, r in self.rows.items():
            if not r.steps:
                continue
            steps = np.array(r.steps, dtype=np.int64)
            t = np.array(r.t)
            j = self._jump_counter(steps)
            wall = np.array(r.wall)
            base = f"/agents/{a}"
            rec.scalars(f"{base}/x", steps, t, j, np.array(r.x), wall_time_s=wall)
            width = self.sc.agents[self.sc.index(a)].m_own  # an agent's padded inputs are zero: not shown
            rec.scalars(f"{base}/u", steps, t, j, np.array(r.u)[:, :width], wall_time_s=wall)
            rec.scalars(f"{base}/e", steps, t, j, np.array(r.e), wall_time_s=wall)
            rec.scalars(f"{base}/V", steps, t, j, np.array(r.V)[:, None], wall_time_s=wall)
            rec.scalars(f"{base}/mode", steps, t, j, np.array(r.mode, dtype=float), wall_time_s=wall)
            self.rows[a] = _Rows()
        for (src, dst), rows in self.drop_rows.items():
            if rows:
                steps = np.array([r[0] for r in rows], dtype=np.int64)
                rec.scalars(
                    f"{link_path(self.sc, src, dst)}/dropped",
                    steps,
                    np.array([r[1] for r in rows]),
                    self._jump_counter(steps),
                    np.array([r[2] for r in rows], dtype=float),
                )
        self.drop_rows = {}
        rec.flush()

    def _events(self, rec: RunRecording) -> None:
        """/events: jumps and mode switches (numbered together: the hybrid j), scheduled events, faults."""
        order = {a.id: i for i, a in enumerate(self.sc.agents)}
        jumps, modes = number_jumps(self.jumps, self.modes, order)
        rows = [(jp["step"], 1, jp["j"], "INFO", format_jump(jp)) for jp in jumps]
        rows += [(sw["step"], 0, sw["j"], "WARN", format_mode(sw)) for sw in modes]
        rows += [
            (int(ev["step"]), 2, None, "INFO", format_event("scheduled", {"what": ev.get("kind", "event"), **ev}))
            for ev in self.scheduled
        ]
        rows += [(f["step"], 0, None, "ERROR", format_event("fault", f)) for f in self.faults]
        ids = [a.id for a in self.sc.agents]
        for o in self.sc.faults.outages:  # link outages and partitions, as planned (the fault model is pure)
            links = sorted(f"{ids[a]}->{ids[b]}" for a, b in o.links)
            for step, what, level in (
                (o.start, "outage starts", "ERROR"),
                (min(o.end, self.sc.steps - 1), "outage ends", "INFO"),
            ):
                rows.append(
                    (
                        step,
                        0,
                        None,
                        level,
                        format_event(
                            "fault",
                            {"what": what, "name": o.name, "step": step, "t": step * self.sc.dt, "links": links},
                        ),
                    )
                )
        if not rows:
            return
        rows.sort(key=lambda r: (r[0], r[1]))
        steps = np.array([r[0] for r in rows], dtype=np.int64)
        rec.text_events(
            "/events",
            steps,
            steps * self.sc.dt,
            self._jump_counter(steps),
            [r[4] for r in rows],
            level=[r[3] for r in rows],
        )

    def _links_over_time(self, rec: RunRecording) -> None:
        """Each link's state per step -- the fault model's plan (up, lossy, down), and down while its
        receiver counts the sender as lost -- as /links/<l>/state and the /comm graph over time."""
        sc, K = self.sc, self.sc.steps
        ids = [a.id for a in sc.agents]
        W = np.asarray(sc.graph.adjacency) > 0
        links = [(int(j), int(i)) for i, j in zip(*np.nonzero(W), strict=True) if i != j]
        plan = {(src, dst): link_state(LinkFates(sc.seed, sc.faults, src, dst), np.arange(K)) for src, dst in links}
        state = {lk: st.copy() for lk, st in plan.items()}
        modes = sorted(self.modes, key=lambda sw: sw["step"])
        for sw in modes:  # receivers' view: a lost sender's link is down until it rejoins
            dst, k = sc.index(sw["agent"]), sw["step"]
            for a in sw.get("neighbours_lost", []):
                if (sc.index(a), dst) in state:
                    state[(sc.index(a), dst)][k:] = np.maximum(state[(sc.index(a), dst)][k:], 2)
            for a in sw.get("rejoined", []):
                if (sc.index(a), dst) in state:
                    state[(sc.index(a), dst)][k:] = plan[(sc.index(a), dst)][k:]
        change = np.zeros(K, dtype=bool)
        change[0] = True
        for (src, dst), st in state.items():
            c = np.flatnonzero(np.diff(st) != 0) + 1
            change[c] = True
            keep = np.unique(np.concatenate([[0], c, [K - 1]]))
            rec.scalars(
                f"{link_path(sc, src, dst)}/state", keep, keep * sc.dt, self._jump_counter(keep), st[keep].astype(float)
            )
        # the graph view: links not down, agents coloured by mode (grey normal, red emergency)
        mode = np.zeros((K, sc.N), dtype=np.int8)
        for sw in modes:
            mode[sw["step"] :, sc.index(sw["agent"])] = 1 if sw["mode_after"] == "emergency" else 0
        change[1:] |= (np.diff(mode, axis=0) != 0).any(axis=1)
        at = np.flatnonzero(change)
        colours = [[MODE_COLOURS[m] for m in mode[k]] for k in at]
        edges = [[(ids[a], ids[b]) for (a, b), st in state.items() if st[k] < 2] for k in at]
        rec.graph_over_time("/comm", at, at * sc.dt, self._jump_counter(at), ids, colours, edges)

    def _finish(self, rec: RunRecording) -> None:
        self._flush(rec)
        self._events(rec)
        self._links_over_time(rec)
        ledger = {
            p: {k: v[k] for k in ("received", "missing", "recovered", "duplicates")}
            for p, v in sorted(self.ledger.items())
        }
        summary = {
            "received": sum(v["received"] for v in ledger.values()),
            "missing": sum(v["missing"] for v in ledger.values()),
            "recovered": sum(v["recovered"] for v in ledger.values()),
            "samples": self.samples,
            "results": len(self.results),  # agents whose final result was recorded
            "ended": self.ended,
            "publishers": ledger,
            "max_backlog": self.max_backlog,
            "wall_s": time.monotonic() - self.t_start,
            "codec": {**self.decoder.counts, "garbage": self.garbage},
            "rejected": {"by_source": dict(self.decoder.invalid), "last": self.decoder.last_invalid},
            "handler_errors": self.handler_errors,
        }
        last = (np.array([self.sc.steps - 1]), np.array([self.sc.t_final]), np.array([len(self.jumps)]))
        rec.text_events("/recorder", *last, [json.dumps(summary)])
        rec.text_events("/messages", *last, [json.dumps(self.messages, sort_keys=True)])
        for a, nash in sorted(self.nash.items()):
            rec.text_events(
                f"/nash/{a}", np.array([0]), np.array([0.0]), np.array([0]), [json.dumps(nash, sort_keys=True)]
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
        W = np.asarray(self.sc.graph.adjacency) > 0
        links = [link_path(self.sc, int(j), int(i)) for i, j in zip(*np.nonzero(W), strict=True) if i != j]
        rec = RunRecording(self.out, agent_ids=ids, viewer_url=self.viewer_url, blueprint=default_blueprint(ids, links))
        try:
            W = np.asarray(self.sc.graph.adjacency) > 0
            for i, j in zip(*np.nonzero(W), strict=True):  # each link's configured delay (steps) and loss, at step 0
                f = self.sc.faults.link(int(j), int(i))
                zero = (np.array([0]), np.array([0.0]), np.array([0]))
                rec.scalars(f"{link_path(self.sc, int(j), int(i))}/delay", *zero, np.array([float(f.delay)]))
                rec.scalars(f"{link_path(self.sc, int(j), int(i))}/loss", *zero, np.array([float(f.loss)]))
            # the scenario as run, so `hanes report` can recompute the metrics from this file alone
            run = {
                "file": self.sc.path,
                "overrides": self.overrides,
                "text": self.scenario_text,
                "run_id": self.keys.run_id,
            }
            rec.text_events("/run/scenario", np.array([0]), np.array([0.0]), np.array([0]), [json.dumps(run)])
            # Telemetry, events and results through advanced subscribers: they fetch what the
            # publishers' caches hold (everything, for a late or restarted recorder) and then
            # follow live; control through a plain one.
            k = self.keys
            hist = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=max(self.sc.steps, 10_000))
            subs: list[zenoh.ext.AdvancedSubscriber[None] | zenoh.Subscriber[None]] = [
                zenoh.ext.declare_advanced_subscriber(
                    session, key, inbox.handler, history=hist, subscriber_detection=True
                )
                for key in (f"hanes/{k.run_id}/host/*/record", k.agents("event"), k.agents("result"))
            ]
            subs.append(session.declare_subscriber(f"hanes/{k.run_id}/control/*", inbox.handler))
            token = declare_alive(session, self.keys, RECORDER_ID)  # the launcher starts agents after this
            deadline = time.monotonic() + timeout
            last_flush = time.monotonic()
            grace_until = None
            while time.monotonic() < deadline:
                await inbox.wait(0.1)
                self.max_backlog = max(self.max_backlog, inbox.qsize())  # messages waiting to be filed
                inbox.drain(self._absorb)
                now = time.monotonic()
                if now - last_flush > FLUSH_PERIOD_S:
                    self._flush(rec)
                    last_flush = now
                if len(self.results) == len(ids):
                    self.ended = "results"
                    break  # every agent's result follows its last telemetry on the same link
                if terminated.is_set():
                    self.ended = "sigterm"
                    break
                if self.stop:
                    grace_until = grace_until or now + 1.0
                    if now > grace_until:
                        self.ended = "stop"
                        break
            inbox.drain(self._absorb)
            self.handler_errors = inbox.handler_errors
            self.garbage = inbox.refused
            self._finish(rec)
            token.undeclare()
            for sub in subs:
                sub.undeclare()
        finally:
            rec.close()
            session.close()
        return {"samples": self.samples, "jumps": len(self.jumps)}
