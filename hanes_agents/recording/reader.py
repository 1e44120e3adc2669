"""Read HANES .rrd files back — the single place that touches Rerun's reader API.

rerun-sdk 0.41: ``rr.dataframe`` is gone; ``rerun.chunk.RrdReader(path)`` lists
stores (``recordings()`` / ``blueprints()``, each a StoreEntry with kind,
application_id, recording_id) and streams chunks (``stream()``), each chunk
convertible to a pyarrow RecordBatch (``to_record_batch()``) whose fields carry
``rerun:kind`` (control/index/data), ``rerun:index_name`` and
``rerun:component`` metadata. ``RrdReader.store()`` (lazy, manifest-based)
only works when the file has a footer, which is how we detect the footer.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

__all__ = ["Recording", "read_rrd", "repair_rrd"]

_SCALARS = "Scalars:scalars"
_TEXT = "TextLog:text"
_NODES = "GraphNodes:node_ids"
_EDGES = "GraphEdges:edges"


def _meta(field: pa.Field, key: str) -> str | None:
    md = field.metadata or {}
    v = md.get(key.encode())
    return v.decode() if v is not None else None


def _index_to_numpy(arr: pa.Array) -> np.ndarray:
    """Sequence -> int64; duration/timestamp -> float64 seconds."""
    if pa.types.is_duration(arr.type) or pa.types.is_timestamp(arr.type):
        unit = arr.type.unit
        scale = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}[unit]
        return arr.cast(pa.int64()).to_numpy(zero_copy_only=False).astype(np.float64) * scale
    return arr.to_numpy(zero_copy_only=False).astype(np.int64)


class _Part:
    """One temporal (or static) chunk of an entity, decoded to columns."""

    __slots__ = ("components", "indexes")

    def __init__(self, batch: pa.RecordBatch) -> None:
        self.indexes: dict[str, pa.Array] = {}
        self.components: dict[str, pa.Array] = {}
        for field, col in zip(batch.schema, batch.columns, strict=True):
            kind = _meta(field, "rerun:kind")
            if kind == "index":
                self.indexes[_meta(field, "rerun:index_name") or field.name] = col
            elif kind == "data":
                self.components[_meta(field, "rerun:component") or field.name] = col


class Recording:
    """Decoded content of the first recording store of an .rrd file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.repaired = False  # True when read_rrd(repair=True) had to repair the file
        with warnings.catch_warnings():
            # A footer-less (killed-writer) file triggers a RerunWarning; we report
            # it through `has_footer` instead.
            warnings.simplefilter("ignore")
            reader = RrdReader(self.path)
            recs = reader.recordings()
            if not recs:
                raise ValueError(f"{self.path}: no recording store in file")
            self._store = recs[0]
            self._blueprints = reader.blueprints()
            try:
                reader.store(store=self._store)
                self.has_footer = True
            except Exception:  # 0.41: RuntimeError("Legacy RRD without footer: ...")
                self.has_footer = False
            self._parts: dict[str, list[_Part]] = defaultdict(list)
            for chunk in reader.stream(store=self._store):
                if chunk.is_empty:
                    continue
                self._parts[chunk.entity_path].append(_Part(chunk.to_record_batch()))

    # ------------------------------------------------------------- metadata
    @property
    def application_id(self) -> str:
        return self._store.application_id

    @property
    def recording_id(self) -> str:
        return self._store.recording_id

    def has_blueprint(self) -> bool:
        """True if the file holds a blueprint store (kind "blueprint") for this app."""
        return any(b.application_id == self.application_id for b in self._blueprints)

    def blueprint_views(self) -> list[str]:
        """Names of the views in this app's stored blueprint (sorted; empty if there is none)."""
        names: set[str] = set()
        reader = RrdReader(str(self.path))
        for store in reader.blueprints():
            if store.application_id != self.application_id:
                continue
            for chunk in reader.stream(store=store):
                batch = chunk.to_record_batch()
                for field, col in zip(batch.schema, batch.columns, strict=True):
                    if field.name == "ViewBlueprint:display_name":
                        for v in col.to_pylist():
                            names.update(str(x) for x in (v if isinstance(v, list) else [v]) if x is not None)
        return sorted(names)

    def entities(self) -> list[str]:
        """Entity paths with data, excluding Rerun-internal ones (``/__properties``)."""
        return sorted(p for p in self._parts if not p.startswith("/__"))

    # ----------------------------------------------------------------- data
    def _temporal(self, entity_path: str, component: str) -> tuple[dict[str, np.ndarray], list[pa.Array], np.ndarray]:
        parts = [p for p in self._parts.get(entity_path, []) if component in p.components and "step" in p.indexes]
        if not parts:
            raise KeyError(f"{entity_path!r} has no {component} on the 'step' timeline in {self.path}")
        steps = np.concatenate([_index_to_numpy(p.indexes["step"]) for p in parts])
        order = np.argsort(steps, kind="stable")
        names = set.intersection(*(set(p.indexes) for p in parts))
        idx = {n: np.concatenate([_index_to_numpy(p.indexes[n]) for p in parts])[order] for n in names}
        return idx, [p.components[component] for p in parts], order

    def scalars(self, entity_path: str) -> tuple[np.ndarray, np.ndarray]:
        """(steps int64 (K,), values float64 (K, d)) sorted by step."""
        idx, cols, order = self._temporal(entity_path, _SCALARS)
        blocks = []
        for col in cols:
            lengths = col.value_lengths().to_numpy(zero_copy_only=False)
            if len(lengths) and not np.all(lengths == lengths[0]):
                raise ValueError(f"{entity_path}: ragged scalar rows")
            d = int(lengths[0]) if len(lengths) else 0
            flat = col.flatten().to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
            blocks.append(flat.reshape(len(col), d))
        if len({b.shape[1] for b in blocks}) > 1:
            raise ValueError(f"{entity_path}: column count changes between chunks")
        return idx["step"], np.concatenate(blocks)[order]

    def index(self, entity_path: str, timeline: str = "sim_time", component: str = _SCALARS) -> np.ndarray:
        """A timeline's values for an entity, aligned with :meth:`scalars` (sorted by step).

        ``sim_time``/``wall_time`` come back as float64 seconds, sequences as int64.
        """
        idx, _, _ = self._temporal(entity_path, component)
        if timeline not in idx:
            raise KeyError(f"{entity_path!r} has no timeline {timeline!r} (has {sorted(idx)})")
        return idx[timeline]

    def texts(self, entity_path: str) -> list[tuple[int, str]]:
        """[(step, text)] sorted by step (stable within a step)."""
        idx, cols, order = self._temporal(entity_path, _TEXT)
        flat: list[str] = []
        for col in cols:
            for row in col.to_pylist():
                flat.append("\n".join(row or []))
        return [(int(s), flat[i]) for s, i in zip(idx["step"], order, strict=True)]

    def events(self, entity_path: str) -> list[dict]:
        """The event rows of an entity, sorted by step (stable): ``step``, ``text``, ``level``,
        ``kind`` and ``data`` (the event's fields, decoded from their JSON component)."""
        import json

        parts = [p for p in self._parts.get(entity_path, []) if _TEXT in p.components and "step" in p.indexes]
        if not parts:
            raise KeyError(f"{entity_path!r} has no events in {self.path}")
        out = []
        for p in parts:
            steps = _index_to_numpy(p.indexes["step"])
            cols = {
                c: p.components[c].to_pylist() if c in p.components else [None] * len(steps)
                for c in (_TEXT, "TextLog:level", "kind", "data")
            }
            for q, s in enumerate(steps):
                first = [(v[0] if isinstance(v, list) and v else v) for v in (cols[c][q] for c in cols)]
                text, level, kind, data = first
                out.append(
                    {
                        "step": int(s),
                        "text": text,
                        "level": level,
                        "kind": kind,
                        "data": json.loads(data) if data else {},
                    }
                )
        out.sort(key=lambda r: r["step"])
        return out

    def event_entities(self) -> list[str]:
        """Every entity that holds event rows (``.../events``, ``/faults``)."""
        return [
            p for p in self.entities() if any(_TEXT in q.components and "kind" in q.components for q in self._parts[p])
        ]

    def static(self, entity_path: str, component: str) -> object:
        """The last static value of a component (e.g. an ``AnyValues`` field beside a document)."""
        for p in reversed(self._parts.get(entity_path, [])):
            if not p.indexes and component in p.components:
                v = p.components[component].to_pylist()[-1]
                return v[0] if isinstance(v, list) and len(v) == 1 else v
        raise KeyError(f"{entity_path!r} has no static {component} in {self.path}")

    def properties(self) -> dict:
        """The recording's properties: ``name`` (the recording name) and the ``hanes`` fields."""
        out: dict = {}
        for path, parts in self._parts.items():
            if not path.startswith("/__properties"):
                continue
            for p in parts:
                for comp, col in p.components.items():
                    v = col.to_pylist()[-1]
                    v = v[0] if isinstance(v, list) and len(v) == 1 else v
                    if comp == "RecordingInfo:name":
                        out["name"] = v
                    elif path == "/__properties/hanes":
                        out[comp] = v
        return out

    def graph(self, entity_path: str, step: int | None = None) -> tuple[list[str], list[tuple[str, str]]]:
        """(node ids, edges) of a graph entity: its static graph, or -- when it changes over
        time -- the graph in force at ``step`` (default: the first one written)."""
        nodes: list[str] = []
        edges: list[tuple[str, str]] = []
        rows: dict[str, list[tuple[int, list]]] = {_NODES: [], _EDGES: []}
        for p in self._parts.get(entity_path, []):
            for comp in (_NODES, _EDGES):
                if comp not in p.components:
                    continue
                values = p.components[comp].to_pylist()
                if not p.indexes:
                    if comp == _NODES:
                        nodes = list(values[-1] or [])
                    else:
                        edges = [(e["first"], e["second"]) for e in (values[-1] or [])]
                elif "step" in p.indexes:
                    rows[comp] += list(zip(_index_to_numpy(p.indexes["step"]).tolist(), values, strict=True))
        for comp, found in rows.items():
            if not found or (comp == _NODES and nodes) or (comp == _EDGES and edges):
                continue
            found.sort(key=lambda r: r[0])
            at = [v for s_, v in found if step is None or s_ <= step]
            value = (at[0] if step is None else at[-1]) if at else []
            if comp == _NODES:
                nodes = list(value or [])
            else:
                edges = [(e["first"], e["second"]) for e in (value or [])]
        return nodes, edges

    def __repr__(self) -> str:
        return (
            f"Recording({str(self.path)!r}, application_id={self.application_id!r}, "
            f"recording_id={self.recording_id!r}, entities={len(self.entities())}, footer={self.has_footer})"
        )


RRD_MAGIC = b"RRF2"  # the first bytes of every .rrd file rerun-sdk 0.41 writes


class NotARecording(ValueError):
    """The path is not a Rerun recording (missing, not a regular file, empty, or other bytes),
    or not one HANES can read a run from."""


def check_rrd_file(path: str | Path) -> Path:
    """``path`` if it names a regular file that starts like an .rrd, else :class:`NotARecording`.

    Checked before anything reads or rewrites the file, so that a directory or a FIFO
    does not hang the reader and ``--repair`` never overwrites what is not a recording.
    """
    p = Path(path)
    if not p.exists():
        raise NotARecording(f"{p}: no such file")
    if not p.is_file():
        raise NotARecording(f"{p}: not a regular file")
    with p.open("rb") as fh:
        head = fh.read(len(RRD_MAGIC))
    if not head:
        raise NotARecording(f"{p}: empty file, not a recording")
    if head != RRD_MAGIC:
        raise NotARecording(f"{p}: not a Rerun recording (it does not start with {RRD_MAGIC!r})")
    return p


def read_rrd(path: str | Path, *, repair: bool = False) -> Recording:
    """Read an .rrd file into a :class:`Recording` (fully decoded in memory).

    Footer-less files (writer killed between messages) are read as-is
    (``Recording.has_footer`` is then False). A file cut inside a message makes
    Rerun's reader raise; with ``repair=True`` it is then rewritten by
    :func:`repair_rrd` into a temporary file, which is read and deleted.
    A path that is no recording at all raises :class:`NotARecording`.
    """
    check_rrd_file(path)
    try:
        return Recording(path)
    except Exception:
        if not repair:
            raise
    with tempfile.TemporaryDirectory(prefix="hanes-rrd-repair-") as tmp:
        fixed = repair_rrd(path, Path(tmp) / Path(path).name)
        rec = Recording(fixed)
    rec.path = Path(path)
    rec.repaired = True
    return rec


def rerun_cli() -> list[str]:
    """Command prefix for the ``rerun`` CLI binary shipped in the rerun-sdk wheel.

    The binary is called directly: in 0.41 ``python -m rerun_cli`` drops the exit
    status (its ``__main__`` calls ``main()`` without ``sys.exit``), so failures
    would look like success. Honours ``RERUN_CLI_PATH`` like the wheel's wrapper.
    """
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return [override]
    import rerun_cli as _pkg

    exe = Path(_pkg.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-c", "import sys, rerun_cli.__main__ as m; sys.exit(m.main())"]


def repair_rrd(src: str | Path, dst: str | Path, *, timeout: float = 120.0) -> Path:
    """Rewrite a (possibly truncated, footer-less) .rrd into ``dst`` with a footer.

    Runs ``rerun rrd merge --continue-on-error SRC -o DST``; a partial last
    message of a killed writer is skipped.  ``src`` must be a recording (:func:`check_rrd_file`).
    """
    check_rrd_file(src)
    dst = Path(dst)
    cmd = [*rerun_cli(), "rrd", "merge", "--continue-on-error", str(src), "-o", str(dst)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=os.environ.copy())
    if res.returncode != 0 or not dst.exists():
        raise RuntimeError(f"{' '.join(cmd)} failed ({res.returncode}): {res.stderr[-2000:]}")
    return dst
