"""What the recorder writes while a run goes on (entities: :mod:`.layout`).

Telemetry rows, events and everything derived from them (the true local errors, the
reference, link states, the graph, guides, outages) are written every flush period up
to the *safe step*: the last step that every agent still running has reported.  Rows
past it wait, so that a jump event that arrives a little after its neighbours'
telemetry still numbers the ``jump`` timeline right.  A live viewer, and a file whose
recorder was killed and repaired, hold everything up to the last flush.

Timelines on every entity: ``step``, ``sim_time``, ``jump`` (state jumps only: mode
switches are no jumps of x) and ``wall_time`` (the earliest telemetry of the step,
interpolated between telemetry for derived rows).
"""

from __future__ import annotations

import bisect
import json
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from hanes_agents.agent import build_plant, reference, true_errors
from hanes_agents.recording import layout as L
from hanes_agents.recording.writer import RunRecording
from hanes_agents.results import agent_label
from hanes_agents.runtime import RecordLayout
from hanes_agents.scenario import Scenario
from hanes_bus.faults import LinkFates, link_state

LEVELS = {
    "jump": "INFO",
    "declined": "DEBUG",
    "mode": "WARN",
    "scheduled": "INFO",
    "fault": "ERROR",
    "log": "INFO",
    "router": "ERROR",
    "loop": "ERROR",
    "integrity": "ERROR",
}


@dataclass
class _Batch:
    """The telemetry records of one process (its agents ``cols``) not yet written, one per step
    (each a block of rows, :mod:`hanes_agents.runtime.telemetry`)."""

    cols: list[int]  # agent indices, in the record's order
    last: int = -1  # its latest step
    filed: int = 0  # how many of its records are in the arrays (x, seen, wall) already
    steps: list[int] = field(default_factory=list)
    walls: list[float] = field(default_factory=list)
    blocks: list[np.ndarray] = field(default_factory=list)


def _vec(v: Any) -> str:
    return ", ".join(f"{float(a):.4g}" for a in np.ravel(v))


def event_text(kind: str, body: Mapping[str, Any]) -> str:
    """The short line an event shows in the viewer's log (its data are components beside it)."""
    if kind == "jump":
        return f"jump ({body.get('reason', '')}): x [{_vec(body['x_before'])}] -> [{_vec(body['x_after'])}]"
    if kind == "declined":
        return f"jump declined ({body.get('reason', '')})"
    if kind == "mode":
        what = f"lost {', '.join(body['lost'])}" if body.get("lost") else f"back {', '.join(body.get('rejoined', []))}"
        return f"mode {body.get('mode_before')} -> {body.get('mode_after')}: {what}"
    if kind == "log":
        return str(body.get("text", ""))
    if kind == "scheduled":
        return f"scheduled {body.get('kind', 'event')}"
    if kind == "router":
        back = "back after" if body.get("returned") else "gone; the recording ends"
        return f"{body['what']} (the {body.get('seen_by', 'launcher')}'s view): {back} {float(body['down_s']):.1f} s"
    if kind == "loop":  # the network loop after an emergency reconfiguration (the recorder's check)
        said: list[str] = [] if body.get("stable") else [f"unstable (max Re {float(body['max_re']):+.4g})"]
        if body.get("cut_off"):
            said.append(f"{', '.join(map(str, body['cut_off']))} cut off from the reference")
        return "reconfigured network loop: " + "; ".join(said)
    if kind == "integrity":  # the recorder's: a record or an event that another sender's
        return f"integrity: process {body['process']}, step {body['step']}: {body['what']}"
    if kind == "fault":
        agents = body.get("agents") or body.get("links") or []
        return f"{body.get('what', 'fault')} {', '.join(map(str, agents))}".rstrip()
    return kind


class LiveRun:
    """The recording of one run, written as its messages arrive."""

    def __init__(self, sc: Scenario, rec: RunRecording):
        self.sc, self.rec = sc, rec
        K, N, n = sc.steps, sc.N, sc.n
        self.ids = [a.id for a in sc.agents]
        self.plant = build_plant(sc)
        self.layout = RecordLayout.of(sc, self.plant)
        # each agent's in-neighbour slots in its records' held values (the rest are padding)
        self.held_slots = [[q for q in range(self.layout.slots) if self.plant.nbr_w[i, q] > 0] for i in range(N)]
        # the record fields drawn as series, and per agent each one's entity and own part (an
        # agent's padded inputs are 0: not shown); the boolean ones are drawn as marks
        self.series_fields = [f for f in self.layout.fields if not L.is_marks(f)]
        self.mark_fields = [f for f in self.layout.fields if L.is_marks(f)]
        self.own_part = [
            [(L.field_path(a.id, f), (slice(None), *(slice(0, d) for d in f.own_dims(a)))) for f in self.series_fields]
            for a in sc.agents
        ]
        self.x = np.full((K, N, n), np.nan)
        self.seen = np.zeros((K, N), dtype=bool)
        self.latest = np.full(N, -1)  # each agent's latest telemetry step
        self.wall = np.full(K, np.nan)  # the earliest telemetry wall time of each step
        self.batches: dict[tuple[str, ...], _Batch] = {}  # per process (its agents' ids)
        self.pending: list[tuple[int, str, str, dict[str, Any], float | None]] = []  # events: step, entity, kind
        self.jumps: list[dict[str, Any]] = []
        self.jump_steps: list[int] = []  # sorted
        self.modes: list[dict[str, Any]] = []
        self.scheduled: list[dict[str, Any]] = []
        self.declined: list[dict[str, Any]] = []
        self.faults: list[dict[str, Any]] = []
        self.gone: set[int] = set()  # agents that crashed: they report no more
        self.drop_total: dict[tuple[int, int], int] = {}
        self.drop_rows: dict[tuple[int, int], list[tuple[int, int]]] = defaultdict(list)
        self.delay_rows: dict[tuple[int, int], list[tuple[int, float]]] = defaultdict(list)
        self.links = L.message_links(sc)
        self.link_row = {lk: q for q, lk in enumerate(self.links)}
        # each link's planned state per step (rows: self.links)
        self.plan = np.array(
            [link_state(LinkFates(sc.seed, sc.faults, *lk), np.arange(K)) for lk in self.links], dtype=np.int8
        ).reshape(len(self.links), K)
        self.written_to = -1  # derived entities are written through this step
        self.samples = 0
        self.flushes = 0

    # ------------------------------------------------------------------ input
    def start(self, run: Mapping[str, Any]) -> None:
        """Static styles, the scenario document, and the guides at step 0."""
        for path, style in L.series_styles(self.sc):
            self.rec.stream.log(path, style, static=True)
        fence = "`" * max(3, 1 + max((len(r) for r in _backtick_runs(run["text"])), default=0))
        md = (
            f"# {self.sc.name}\n\n{self.sc.description or ''}\n\n"
            f"- file: `{run['file']}`\n- overrides: {', '.join(f'`{o}`' for o in run['overrides']) or 'none'}\n"
            f"- run id: `{run['run_id']}`, seed {self.sc.seed}, solver `{self.sc.game.solver}`\n\n"
            f"{fence}toml\n{run['text'].rstrip()}\n{fence}\n"
        )
        self.rec.document(
            "/run/scenario",
            md,
            file=run["file"],
            overrides=json.dumps(run["overrides"]),
            text=run["text"],
            run_id=run["run_id"],
        )
        # the graph: filled nodes at fixed places (their colour is the mode, over time), and
        # beside each a label node of its own, since a labelled node is drawn as an outline only
        pos = L.graph_positions(self.sc)
        self.rec.stream.log(
            L.GRAPH_PATH,
            rr.GraphNodes(
                node_ids=self.ids,
                labels=[agent_label(a) for a in self.sc.agents],
                positions=pos,
                radii=[14.0] * self.sc.N,
                show_labels=False,
            ),
            static=True,
        )
        self.rec.stream.log(
            L.GRAPH_LABELS_PATH,
            rr.GraphNodes(
                node_ids=[f"label {a}" for a in self.ids],
                labels=[agent_label(a) for a in self.sc.agents],
                positions=[(x, y + 34.0) for x, y in pos],
                colors=[(200, 200, 200)] * self.sc.N,
                show_labels=True,
            ),
            static=True,
        )

    def telemetry(self, ids: list[str], first: int, rows: np.ndarray) -> None:
        """A process's record of its agents ``ids``: rows (S, q, width) of steps ``first ..``
        (:mod:`hanes_agents.runtime.telemetry`), kept as they are and written column-wise at
        the next flush."""
        key = tuple(ids)
        batch = self.batches.get(key)
        if batch is None:
            batch = self.batches[key] = _Batch([self.sc.index(a) for a in ids])
        S = rows.shape[0]
        batch.steps.extend(range(first, first + S))
        batch.blocks.extend(rows)  # a view per step
        batch.walls.extend(rows[:, 0, self.layout.spans["wall"][0]].tolist())
        batch.last = max(batch.last, first + S - 1)
        self.samples += S * len(batch.cols)  # the arrays are filled at the flush (per message: list appends only)

    def _file_batches(self) -> None:
        """Records received since the last flush into the state, seen and wall-time arrays."""
        for batch in self.batches.values():
            new = slice(batch.filed, len(batch.steps))
            if new.start == new.stop:
                continue
            steps = np.array(batch.steps[new], dtype=np.int64)
            cols = np.array(batch.cols)
            x0, x1 = self.layout.spans["x"]
            self.x[steps[:, None], cols[None, :]] = np.stack(batch.blocks[new])[..., x0:x1]
            self.seen[steps[:, None], cols[None, :]] = True
            self.latest[cols] = np.maximum(self.latest[cols], steps.max())
            np.fmin.at(self.wall, steps, np.array(batch.walls[new]))  # the earliest: nondecreasing in the step
            batch.filed = len(batch.steps)

    def drop(self, src: int, dst: int, step: int) -> None:
        """A message of ``src`` to ``dst`` (agent indices) sent in ``step`` was lost."""
        lk = (int(src), int(dst))
        n = self.drop_total[lk] = self.drop_total.get(lk, 0) + 1
        self.drop_rows[lk].append((step, n))

    def delay(self, src: int, dst: int, sent: int, delay: float) -> None:
        """A state of ``src`` sent in step ``sent`` reached ``dst`` after ``delay`` steps (a copy each)."""
        self.delay_rows[(src, dst)].append((sent, delay))

    def event(self, kind: str, body: Mapping[str, Any], wall: float | None) -> None:
        """A jump, declined jump, mode switch, scheduled event or process fault."""
        body = dict(body)
        step = int(body["step"])
        if kind == "jump":
            self.jumps.append(body)
            bisect.insort(self.jump_steps, step)
        elif kind == "mode":
            self.modes.append(body)
        elif kind == "scheduled":
            self.scheduled.append(body)
        elif kind == "declined":
            self.declined.append(body)
        elif kind == "fault":
            self.faults.append(body)
            if body.get("what") == "crash":
                self.gone.update(self.sc.index(a) for a in body.get("agents", []))
        entity = (
            L.FAULTS_PATH
            if kind in ("fault", "router", "loop", "integrity")
            else L.agent_path(str(body["agent"]), "events")
        )
        self.pending.append((step, entity, kind, body, wall))

    # ----------------------------------------------------------------- output
    def _j(self, steps: np.ndarray) -> np.ndarray:
        """The ``jump`` timeline: state jumps at or before each step."""
        return np.searchsorted(np.array(self.jump_steps, dtype=np.int64), steps, side="right").astype(np.int64)

    def _walls(self, steps: np.ndarray) -> np.ndarray | None:
        """Wall times for derived rows: interpolated between the steps seen, extrapolated at dt."""
        known = np.flatnonzero(~np.isnan(self.wall))
        if not len(known):
            return None
        s = np.asarray(steps, dtype=float)
        w = np.interp(s, known, self.wall[known])
        w = np.where(s > known[-1], self.wall[known[-1]] + (s - known[-1]) * self.sc.dt, w)
        return np.where(s < known[0], self.wall[known[0]] - (known[0] - s) * self.sc.dt, w)

    def _scalars(self, path: str, steps: np.ndarray, values: np.ndarray, wall: np.ndarray | None = None) -> None:
        steps = np.asarray(steps, dtype=np.int64)
        if len(steps):
            w = self._walls(steps) if wall is None else wall
            self.rec.scalars(path, steps, steps * self.sc.dt, self._j(steps), values, wall_time_s=w)

    def _table(self, steps: np.ndarray, series: dict[str, np.ndarray]) -> None:
        """Several entities' rows at the same steps, in one write."""
        steps = np.asarray(steps, dtype=np.int64)
        if len(steps) and series:
            self.rec.scalar_table(steps, steps * self.sc.dt, self._j(steps), series, wall_time_s=self._walls(steps))

    def safe_step(self) -> int:
        """The last step every agent still running has reported (telemetry and events up to
        it are in: each process sends a step's events before that step's record)."""
        latest = self.latest.copy()
        for batch in self.batches.values():  # also what arrived since the last flush
            latest[batch.cols] = np.maximum(latest[batch.cols], batch.last)
        alive = [i for i in range(self.sc.N) if i not in self.gone]
        return int(min(latest[i] for i in alive)) if alive else int(latest.max())

    def flush(self, final: bool = False) -> None:
        """Write everything up to the safe step (``final``: everything)."""
        self._file_batches()
        upto = self.sc.steps - 1 if final else self.safe_step()
        self.flushes += 1
        self._telemetry_rows(upto, final)
        self._events(upto, final)
        if upto > self.written_to:
            self._derived(self.written_to + 1, upto, final)
            self.written_to = upto
        # start the file's flush, without waiting: Rerun encodes and writes on its own threads
        # while this one goes on filing (close() waits for it all)
        self.rec.flush(timeout_sec=0.0)

    def _telemetry_rows(self, upto: int, final: bool) -> None:
        for batch in self.batches.values():
            if not batch.steps:
                continue
            steps = np.array(batch.steps, dtype=np.int64)
            now = np.ones(len(steps), dtype=bool) if final else steps <= upto
            if not now.any():
                continue
            idx = np.flatnonzero(now)
            order = idx[np.argsort(steps[idx], kind="stable")]
            st, wall = steps[order], np.array(batch.walls)[order]
            self._agent_rows(batch.cols, st, wall, np.stack([batch.blocks[q] for q in order]))
            keep = np.flatnonzero(~now)
            batch.steps = [batch.steps[k] for k in keep]
            batch.walls = [batch.walls[k] for k in keep]
            batch.blocks = [batch.blocks[k] for k in keep]
            batch.filed = len(batch.steps)  # what is kept was filed above
        for lk, rows in self.drop_rows.items():
            if rows:
                self._scalars(
                    L.link_path(self.sc, *lk, "dropped"),
                    np.array([s for s, _ in rows]),
                    np.array([c for _, c in rows], dtype=float),
                )
        self.drop_rows = defaultdict(list)
        for lk, delays in self.delay_rows.items():  # by send step; several copies of one message, several rows
            if delays:
                delays.sort()
                self._scalars(
                    L.link_path(self.sc, *lk, "message_delay"),
                    np.array([s for s, _ in delays]),
                    np.array([d for _, d in delays]),
                )
        self.delay_rows = defaultdict(list)

    def _agent_rows(self, cols: list[int], st: np.ndarray, wall: np.ndarray, blocks: np.ndarray) -> None:
        """One process's records of steps ``st`` (blocks (S, q, width)): every series of its
        agents in one table (a record field's agent part (S, *shape), (S, -1) if it is more than
        one column), and the marks (the broadcasts)."""
        f = self.layout.unpack(blocks)
        S = len(st)
        series: dict[str, np.ndarray] = {}
        for q, i in enumerate(cols):
            a = self.ids[i]
            for fld, (path, own) in zip(self.series_fields, self.own_part[i], strict=True):
                v = f[fld.name][:, q][own]
                series[path] = v.reshape(S, -1) if v.ndim > 1 else v
            slots = self.held_slots[i]
            if slots:  # the held values, and how old each is in steps (send step -1: the initial state)
                series[L.agent_path(a, "held")] = f["held"][:, q, slots].reshape(len(st), -1)
                series[L.agent_path(a, "held_age")] = st[:, None] - f["held_step"][:, q, slots]
        self.rec.scalar_table(st, st * self.sc.dt, self._j(st), series, wall_time_s=wall)
        for fld in self.mark_fields:
            for q, i in enumerate(cols):
                hit = np.flatnonzero(f[fld.name][:, q])  # e.g. the broadcast instants: one mark each, at height i + 1
                if len(hit):
                    self._scalars(L.field_path(self.ids[i], fld), st[hit], np.full(len(hit), float(i + 1)), wall[hit])

    def _events(self, upto: int, final: bool) -> None:
        now = [p for p in self.pending if final or p[0] <= upto]
        self.pending = [p for p in self.pending if not (final or p[0] <= upto)]
        groups: dict[tuple[str, str], list[tuple[int, dict[str, Any], float | None]]] = defaultdict(list)
        for step, entity, kind, body, wall in now:
            groups[(entity, kind)].append((step, body, wall))
        c = self.sc.hybrid.component
        for (entity, kind), rows in sorted(groups.items()):
            rows.sort(key=lambda r: r[0])
            steps = np.array([r[0] for r in rows], dtype=np.int64)
            walls = self._walls(steps)
            if walls is not None:
                walls = np.array([w if w is not None else walls[q] for q, (_, _, w) in enumerate(rows)])
            self.rec.events(
                entity,
                steps,
                np.array([float(b.get("t", s * self.sc.dt)) for s, b, _ in rows]),
                self._j(steps),
                [event_text(kind, b) for _, b, _ in rows],
                [str(b.get("level", LEVELS.get(kind, "INFO"))) for _, b, _ in rows],
                kind=kind,
                data=[json.dumps(b, sort_keys=True, default=_plain) for _, b, _ in rows],
                wall_time_s=walls,
            )
            if kind == "jump":  # the jump marks on the states: x(t, j) and x(t, j + 1)
                marks = np.array([[float(b["x_before"][c]), float(b["x_after"][c])] for _, b, _ in rows])
                by_agent: dict[str, list[int]] = defaultdict(list)
                for q, (_, b, _) in enumerate(rows):
                    by_agent[str(b["agent"])].append(q)
                for a, qs in by_agent.items():
                    self.rec.scalars(
                        L.agent_path(a, "jumps"),
                        steps[qs],
                        np.array([float(rows[q][1]["t"]) for q in qs]),
                        self._j(steps[qs]),
                        marks[qs],
                        wall_time_s=None if walls is None else walls[qs],
                    )

    def _derived(self, a: int, b: int, final: bool) -> None:
        """Steps a..b of everything computed from the scenario and the data so far."""
        sc = self.sc
        steps = np.arange(a, b + 1)
        t = steps * sc.dt
        ref = np.array([reference(sc, tk, sc.n)[0] for tk in t])
        if sc.game.type == "graphical":
            self._scalars(L.REFERENCE_PATH, steps, ref)
        # the true local errors where every running agent's state is known
        alive = [i for i in range(sc.N) if i not in self.gone]
        full = self.seen[a : b + 1][:, alive].all(axis=1)
        if full.any():
            k = steps[full]
            e = true_errors(sc, self.plant, self.x[k], ref[full], exclude=sorted(self.gone))
            errs: dict[str, np.ndarray] = {}
            for i, ag in enumerate(sc.agents):
                if i not in self.gone:
                    errs[L.agent_path(ag.id, "e_true")] = e[:, i]
                    errs[L.agent_path(ag.id, "e_norm")] = np.linalg.norm(e[:, i], axis=1)
            self._table(k, errs)
        # guides and link parameters: constant lines, a row at the start and one at the end (a
        # live view draws them from the start; a row at every flush would cost a call per link)
        ends = np.array([s for s in ((0 if a == 0 else None), (b if final else None)) if s is not None], dtype=np.int64)
        guides: dict[str, np.ndarray] = {L.TOLERANCE_PATH: np.full(len(ends), sc.tolerance)}
        if sc.hybrid.enabled:
            for con in sc.hybrid.constraints:
                if con.kind == "threshold" and con.level == "agent":
                    mu, band = float(con.params["mu"]), float(con.params.get("band", 0.0))
                    guides[L.THRESHOLD_PATH] = np.full(len(ends), mu)
                    guides[L.BAND_PATH] = np.tile([mu - band, mu + band], (len(ends), 1))
                    break
        for lk in self.links:
            f = sc.faults.link(*lk)
            guides[L.link_path(sc, *lk, "delay")] = np.full(len(ends), float(f.delay))
            guides[L.link_path(sc, *lk, "loss")] = np.full(len(ends), float(f.loss))
        self._table(ends, guides)
        lo = max(a - 1, 0)  # a change at step a is seen against step a - 1
        state = self._link_states(lo, b)
        by_rows: dict[bytes, tuple[np.ndarray, dict[str, np.ndarray]]] = {}  # links that change at the same steps
        now, prev = steps - lo, np.maximum(steps - 1, 0) - lo
        for q, lk in enumerate(self.links):
            st = state[q]
            change = steps[(steps == 0) | (st[now] != st[prev])]
            rows = np.union1d(change, [b]) if final else change  # only where it changes, and at the end
            if len(rows):
                group = by_rows.setdefault(rows.tobytes(), (rows, {}))[1]
                group[L.link_path(sc, *lk, "state")] = st[rows - lo].astype(float)
        for rows, group in by_rows.values():
            self._table(rows, group)
        self._graph(steps, lo, state)
        self._outages(a, b)

    def _link_states(self, lo: int, hi: int) -> np.ndarray:
        """Each link's state (rows: ``self.links``) at steps lo..hi: the fault model's plan (up,
        lossy, down), and down while its receiver counts the sender as lost."""
        sc = self.sc
        state = self.plan[:, lo : hi + 1].copy()
        for sw in sorted(self.modes, key=lambda s: s["step"]):
            dst, k = sc.index(sw["agent"]), int(sw["step"])
            if k > hi:
                break
            at = max(k - lo, 0)
            for a in sw.get("neighbours_lost", []):
                if (q := self.link_row.get((sc.index(a), dst))) is not None:
                    state[q, at:] = np.maximum(state[q, at:], 2)
            for a in sw.get("rejoined", []):
                if (q := self.link_row.get((sc.index(a), dst))) is not None:
                    state[q, at:] = self.plan[q, lo + at : hi + 1]
        return state

    def _modes(self, lo: int, hi: int) -> np.ndarray:
        """Every agent's mode (0 normal, 1 emergency) at steps lo..hi, (steps, N)."""
        mode = np.zeros((hi - lo + 1, self.sc.N), dtype=np.int8)
        for sw in sorted(self.modes, key=lambda s: s["step"]):
            if int(sw["step"]) > hi:
                break
            mode[max(int(sw["step"]) - lo, 0) :, self.sc.index(sw["agent"])] = sw["mode_after"] == "emergency"
        return mode

    def _graph(self, steps: np.ndarray, lo: int, state: np.ndarray) -> None:
        """The /comm graph where it changes: nodes by mode (grey normal, red emergency), the
        message links that are not down (``state``: the link states from step ``lo``)."""
        sc = self.sc
        mode = self._modes(lo, int(steps[-1]))
        up = state < 2
        now, prev = steps - lo, np.maximum(steps - 1, 0) - lo
        change = (steps == 0) | (mode[now] != mode[prev]).any(axis=1) | (up[:, now] != up[:, prev]).any(axis=0)
        at = steps[change]
        if not len(at):
            return
        colours = [[L.MODE_COLOURS[m] for m in mode[k - lo]] for k in at]
        edges = [[(self.ids[s], self.ids[d]) for q, (s, d) in enumerate(self.links) if up[q, k - lo]] for k in at]
        self.rec.graph_over_time(
            L.GRAPH_PATH, at, at * sc.dt, self._j(at), self.ids, colours, edges, wall_time_s=self._walls(at)
        )

    def _outages(self, a: int, b: int) -> None:
        """Planned link outages and partitions, as their start and end steps pass."""
        sc = self.sc
        rows = []
        for o in sc.faults.outages:
            links = sorted(f"{self.ids[s]}->{self.ids[d]}" for s, d in o.links)
            for step, what in ((o.start, "outage starts"), (min(o.end, sc.steps - 1), "outage ends")):
                if a <= step <= b:
                    rows.append((step, {"what": what, "name": o.name, "step": step, "t": step * sc.dt, "links": links}))
        if rows:
            rows.sort(key=lambda r: r[0])
            steps = np.array([s for s, _ in rows], dtype=np.int64)
            self.rec.events(
                L.FAULTS_PATH,
                steps,
                steps * sc.dt,
                self._j(steps),
                [event_text("fault", r) for _, r in rows],
                ["ERROR" if r["what"] == "outage starts" else "INFO" for _, r in rows],
                kind="outage",
                data=[json.dumps(r, sort_keys=True) for _, r in rows],
                wall_time_s=self._walls(steps),
            )


def _plain(v: Any) -> Any:
    return v.tolist() if isinstance(v, np.ndarray) else float(v)


def _backtick_runs(text: str) -> list[str]:
    import re

    return re.findall(r"`+", text)
