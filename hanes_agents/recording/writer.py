"""Write HANES runs to Rerun .rrd files (rerun-sdk 0.41), column-wise.

Every temporal write is column-wise (``rr.send_columns``, or one Arrow record batch for
many scalar entities; never per-sample ``rr.log``) on three timelines:

* ``step``     – sequence, the primary index (pre- and post-jump samples share
  ``sim_time`` but never ``step``),
* ``sim_time`` – duration, simulation time in seconds,
* ``jump``     – sequence, the hybrid jump counter j,

plus an optional ``wall_time`` timestamp timeline (seconds since the Unix epoch)
when wall-clock times are given.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

__all__ = ["RunRecording", "write_trajectory"]


# The descriptor of Scalars' one component, as send_columns would write it.
_SCALARS = next(iter(rr.Scalars.columns(scalars=[0.0]))).component_descriptor()


def _scalar_meta(path: str) -> dict[str, str]:
    """Arrow field metadata that makes a column ``path``'s Scalars (as send_columns would)."""
    return {
        "rerun:entity_path": path,
        "rerun:archetype": str(_SCALARS.archetype),
        "rerun:component": _SCALARS.component,
        "rerun:component_type": str(_SCALARS.component_type),
    }


def _as_1d(name: str, a: Any, dtype: Any) -> np.ndarray:
    arr = np.asarray(a, dtype=dtype)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    return arr


class RunRecording:
    """A non-global RecordingStream streaming to one .rrd file on disk.

    Use as a context manager or call :meth:`close` to finalise the file (the
    RRD footer/manifest is written on close).
    """

    def __init__(
        self,
        path: str | Path,
        application_id: str = "hanes",
        recording_id: str | None = None,
        *,
        blueprint: rrb.Blueprint | None = None,
        write_footer: bool = True,
        viewer_url: str | None = None,
        name: str | None = None,
        properties: Mapping[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.application_id = application_id
        self._rec = rr.RecordingStream(
            application_id,
            recording_id=recording_id,
            make_default=False,
            make_thread_default=False,
        )
        self.recording_id = self._rec.get_recording_id()
        # The sinks must be set before any data is logged; the blueprint goes into the
        # same file as a separate store of kind "blueprint".  ``viewer_url``: also tee the
        # stream into a running viewer (hanes_agents.recording.viewer).
        if viewer_url is None:
            self._rec.save(self.path, default_blueprint=blueprint, write_footer=write_footer)
        else:
            self._rec.set_sinks(
                rr.FileSink(self.path, write_footer=write_footer), rr.GrpcSink(viewer_url), default_blueprint=blueprint
            )
        self._closed = False
        self._schemas: dict[tuple[tuple[str, ...], tuple[str, ...]], pa.Schema] = {}  # of scalar_table's batches
        if name is not None:  # the viewer's recording list shows it instead of the id
            self._rec.send_recording_name(name)
        if properties:
            self._rec.send_property("hanes", rr.AnyValues(**dict(properties)))

    # ------------------------------------------------------------------ utils
    @property
    def stream(self) -> rr.RecordingStream:
        return self._rec

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"RunRecording({self.path}) is closed")

    @staticmethod
    def _indexes(steps: Any, sim_time_s: Any, jump: Any, wall_time_s: Any | None) -> tuple[list[rr.TimeColumn], int]:
        st = _as_1d("steps", steps, np.int64)
        k = st.shape[0]
        ts = _as_1d("sim_time_s", sim_time_s, np.float64)
        jp = _as_1d("jump", jump, np.int64)
        if ts.shape[0] != k or jp.shape[0] != k:
            raise ValueError(f"index lengths differ: steps={k} sim_time={ts.shape[0]} jump={jp.shape[0]}")
        cols = [
            rr.TimeColumn("step", sequence=st),
            rr.TimeColumn("sim_time", duration=ts),
            rr.TimeColumn("jump", sequence=jp),
        ]
        if wall_time_s is not None:
            wt = _as_1d("wall_time_s", wall_time_s, np.float64)
            if wt.shape[0] != k:
                raise ValueError(f"wall_time_s has length {wt.shape[0]}, expected {k}")
            cols.append(rr.TimeColumn("wall_time", timestamp=wt))
        return cols, k

    # ----------------------------------------------------------------- writes
    def scalars(
        self,
        entity_path: str,
        steps: np.ndarray,
        sim_time_s: np.ndarray,
        jump: np.ndarray,
        values: np.ndarray,
        *,
        wall_time_s: np.ndarray | None = None,
        names: Sequence[str] | None = None,
    ) -> None:
        """One chunk: values (K,) or (K, d) -> d series on ``entity_path``.

        ``names`` (optional, length d) is logged once, statically, as SeriesLines names.
        """
        if names is not None:
            d = 1 if np.ndim(values) == 1 else np.shape(values)[1]
            if len(names) != d:
                raise ValueError(f"{len(names)} names for {d} columns")
            self._check_open()
            self._rec.log(entity_path, rr.SeriesLines(names=list(names)), static=True)
        self.scalar_table(steps, sim_time_s, jump, {entity_path: values}, wall_time_s=wall_time_s)

    def scalar_table(
        self,
        steps: np.ndarray,
        sim_time_s: np.ndarray,
        jump: np.ndarray,
        series: Mapping[str, np.ndarray],
        *,
        wall_time_s: np.ndarray | None = None,
    ) -> None:
        """Many scalar entities on one index: ``series`` maps an entity path to its values,
        (K,) or (K, d).  One Arrow record batch for all of them (Rerun cuts it into a chunk
        per entity), so a flush of a few hundred series costs a few calls, not a few hundred
        ``send_columns`` (whose Python wrappers cost more than the data here)."""
        self._check_open()
        indexes, k = self._indexes(steps, sim_time_s, jump, wall_time_s)
        if k == 0 or not series:
            return
        index_arrays = [t.as_arrow_array() for t in indexes]
        arrays = list(index_arrays)
        offsets: dict[int, pa.Array] = {}
        for path, values in series.items():
            vals = np.asarray(values, dtype=np.float64)
            if vals.ndim == 1:
                vals = vals[:, None]
            if vals.ndim != 2 or vals.shape[0] != k:
                raise ValueError(f"{path}: values must be (K,) or (K, d) with K={k}, got {np.shape(values)}")
            d = vals.shape[1]
            if d not in offsets:
                offsets[d] = pa.array(np.arange(0, k * d + 1, d, dtype=np.int32))
            arrays.append(pa.ListArray.from_arrays(offsets[d], pa.array(np.ascontiguousarray(vals).ravel())))
        key = (tuple(t.timeline_name() for t in indexes), tuple(series))
        schema = self._schemas.get(key)
        if schema is None:  # a flush writes the same entities each time: their schema is built once
            fields = [pa.field(t.timeline_name(), a.type) for t, a in zip(indexes, index_arrays, strict=True)]
            fields += [
                pa.field(f"{path}:{_SCALARS.component}", pa.list_(pa.float64()), metadata=_scalar_meta(path))
                for path in series
            ]
            schema = self._schemas[key] = pa.schema(fields)
        rr.send_record_batch(pa.RecordBatch.from_arrays(arrays, schema=schema), recording=self._rec, index=list(key[0]))

    def events(
        self,
        entity_path: str,
        steps: np.ndarray,
        sim_time_s: np.ndarray,
        jump: np.ndarray,
        texts: Sequence[str],
        levels: Sequence[str],
        *,
        kind: str,
        data: Sequence[str],
        wall_time_s: np.ndarray | None = None,
    ) -> None:
        """Log rows: a short text and a level to read, and beside them as components the
        event's ``kind`` and its full ``data`` (JSON) to query."""
        self._check_open()
        indexes, k = self._indexes(steps, sim_time_s, jump, wall_time_s)
        if not (len(texts) == len(levels) == len(data) == k):
            raise ValueError(f"{len(texts)} texts, {len(levels)} levels, {len(data)} data for {k} rows")
        if k == 0:
            return
        rr.send_columns(
            entity_path,
            indexes=indexes,
            columns=[
                *rr.TextLog.columns(text=[str(s) for s in texts], level=[str(v) for v in levels]),
                *rr.AnyValues.columns(kind=[kind] * k, data=[str(d) for d in data]),
            ],
            recording=self._rec,
        )

    def document(self, entity_path: str, markdown: str, **data: str) -> None:
        """A static Markdown document, with ``data`` (strings) as components beside it."""
        self._check_open()
        self._rec.log(
            entity_path,
            rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN),
            *([rr.AnyValues(**data)] if data else []),  # type: ignore[arg-type]  # AnyValues takes any value
            static=True,
        )

    def static_graph(
        self,
        entity_path: str,
        node_ids: Sequence[str],
        edges: Sequence[tuple[str, str]],
        *,
        labels: Sequence[str] | None = None,
        directed: bool = True,
    ) -> None:
        """Static GraphNodes + GraphEdges (edge (a, b) drawn a -> b when directed)."""
        self._check_open()
        nodes = [str(n) for n in node_ids]
        self._rec.log(
            entity_path,
            rr.GraphNodes(node_ids=nodes, labels=list(labels) if labels is not None else nodes),
            rr.GraphEdges(
                edges=[(str(a), str(b)) for a, b in edges],
                graph_type="directed" if directed else "undirected",
            ),
            static=True,
        )

    def graph_over_time(
        self,
        entity_path: str,
        steps: np.ndarray,
        sim_time_s: np.ndarray,
        jump: np.ndarray,
        node_ids: Sequence[str],
        node_colors: Sequence[Sequence[tuple[int, int, int]]],
        edges: Sequence[Sequence[tuple[str, str]]],
        *,
        wall_time_s: np.ndarray | None = None,
    ) -> None:
        """GraphNodes (colours per row) and directed GraphEdges (edge set per row), one row per step."""
        self._check_open()
        indexes, k = self._indexes(steps, sim_time_s, jump, wall_time_s)
        if len(node_colors) != k or len(edges) != k:
            raise ValueError(f"{len(node_colors)} colour rows and {len(edges)} edge rows for {k} steps")
        if k == 0:
            return
        nodes = [str(n) for n in node_ids]
        rr.send_columns(
            entity_path,
            indexes=indexes,
            columns=rr.GraphNodes.columns(node_ids=nodes * k, colors=[c for row in node_colors for c in row]).partition(
                [len(nodes)] * k
            ),
            recording=self._rec,
        )
        flat = [(str(a), str(b)) for row in edges for a, b in row]
        rr.send_columns(
            entity_path,
            indexes=indexes,
            columns=[
                *rr.GraphEdges.columns(edges=flat).partition([len(row) for row in edges]),
                *rr.GraphEdges.columns(graph_type=["directed"] * k),
            ],
            recording=self._rec,
        )

    def flush(self, timeout_sec: float = 60.0) -> None:
        """Block until everything sent so far is encoded into the file (at most ``timeout_sec``;
        0: start the flush and return)."""
        self._check_open()
        self._rec.flush(timeout_sec=timeout_sec)

    def close(self) -> None:
        """Flush and finalise the file (writes the RRD footer). Idempotent."""
        if self._closed:
            return
        self._rec.flush()
        self._rec.disconnect()
        self._closed = True

    def __enter__(self) -> RunRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------ trajectory
def _floats(v: Any) -> list[float]:
    return [float(a) for a in np.asarray(v, dtype=np.float64).ravel()]


def _jump_data(jump: Mapping[str, Any]) -> dict[str, Any]:
    """A jump's fields as JSON-able data; floats round-trip exactly through JSON."""
    return {
        "agent": str(jump["agent"]),
        "t": float(jump["t"]),
        "step": int(jump["step"]),
        "j": int(jump["j"]),
        "reason": str(jump.get("reason", "")),
        "x_before": _floats(jump["x_before"]),
        "x_after": _floats(jump["x_after"]),
    }


def write_trajectory(
    path: str | Path,
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray | None,
    e: np.ndarray | None,
    V: np.ndarray | None,
    j: np.ndarray | None,
    jumps: Sequence[Mapping[str, Any]] | None,
    agent_ids: Sequence[str],
    adjacency: np.ndarray | None = None,
    *,
    application_id: str = "hanes",
    recording_id: str | None = None,
    wall_time_s: np.ndarray | None = None,
) -> Path:
    """Write a whole run: /agents/<id>/{x,u,e,V}, /events, /comm. Returns the path.

    Shapes: t (K,), x (K,N,n), u (K,N,m), e (K,N,n), V (K,N), j (K,).
    Steps are 0..K-1. Each entity is one send_columns call.
    """
    t = _as_1d("t", t, np.float64)
    k = t.shape[0]
    ids = [str(a) for a in agent_ids]
    n_agents = len(ids)
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[:2] != (k, n_agents):
        raise ValueError(f"x must be (K={k}, N={n_agents}, n), got {x.shape}")
    jj = np.zeros(k, dtype=np.int64) if j is None else _as_1d("j", j, np.int64)
    if jj.shape[0] != k:
        raise ValueError(f"j has length {jj.shape[0]}, expected {k}")
    steps = np.arange(k, dtype=np.int64)

    series: list[tuple[str, np.ndarray, str]] = [("x", x, "x")]
    if u is not None:
        series.append(("u", np.asarray(u, dtype=np.float64), "u"))
    if e is not None:
        series.append(("e", np.asarray(e, dtype=np.float64), "e"))
    if V is not None:
        series.append(("V", np.asarray(V, dtype=np.float64).reshape(k, n_agents, -1), "V"))

    with RunRecording(path, application_id, recording_id) as rec:
        for leaf, arr, sym in series:
            if arr.ndim != 3 or arr.shape[:2] != (k, n_agents):
                raise ValueError(f"{leaf} must be (K={k}, N={n_agents}, ...), got {arr.shape}")
            d = arr.shape[2]
            names = [sym] if d == 1 else [f"{sym}[{c}]" for c in range(d)]
            for i, aid in enumerate(ids):
                rec.scalars(
                    f"/agents/{aid}/{leaf}",
                    steps,
                    t,
                    jj,
                    arr[:, i, :],
                    wall_time_s=wall_time_s,
                    names=[f"{aid}:{nm}" for nm in names],
                )

        for aid in ids:  # each agent's jumps under its /agents/<id>/events
            jl = sorted((d for d in jumps or [] if str(d["agent"]) == aid), key=lambda d: int(d["step"]))
            if jl:
                jsteps = np.array([int(d["step"]) for d in jl], dtype=np.int64)
                rec.events(
                    f"/agents/{aid}/events",
                    jsteps,
                    np.array([float(d["t"]) for d in jl]),
                    np.array([int(d["j"]) for d in jl], dtype=np.int64),
                    [f"jump ({d.get('reason', '')})" for d in jl],
                    ["INFO"] * len(jl),
                    kind="jump",
                    data=[json.dumps(_jump_data(d)) for d in jl],
                    wall_time_s=None if wall_time_s is None else np.asarray(wall_time_s, np.float64)[jsteps],
                )

        edges: list[tuple[str, str]] = []
        if adjacency is not None:
            adj = np.asarray(adjacency)
            if adj.shape != (n_agents, n_agents):
                raise ValueError(f"adjacency must be ({n_agents}, {n_agents}), got {adj.shape}")
            # adjacency[i, j] > 0 means agent i receives from j: edge j -> i.
            edges = [(ids[jx], ids[ix]) for ix, jx in zip(*np.nonzero(adj > 0), strict=True) if ix != jx]
        rec.static_graph("/comm", ids, edges)
    return Path(path)
