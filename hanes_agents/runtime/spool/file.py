"""The spool file: an agent process's rows on its own disk, as it computes them.

The file *is* the process's record: its :class:`~hanes_agents.agent.StepRecord` arrays are
views of one shared memory map of it, so a step costs no write call, and what a step wrote
is in the kernel's page cache at once.  A process that is killed (SIGKILL included) or
loses its bus leaves every step it completed: ``done_to``, stored after each step's rows,
says how far that is.  Only the machine's crash or power loss can lose what the kernel had
not yet written to the disk.

Layout (little-endian)::

    0   8 bytes  magic  b"HANESSP1"
    8   int64    done_to   the last step completed (-1: none yet)
    16  int64    first     the first step this process computes (a restart's is later than 0)
    24  uint32   L         length of the header
    28  L bytes  header    JSON: run, host, life, ids, steps, fields [[name, dtype, shape], ...],
                           data (offset of the arrays), upto (per agent; only the launcher's)
    data ...     each field's (steps, G, *shape) array, C order, in the header's order
"""

from __future__ import annotations

import json
import mmap
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hanes_agents.agent import StepRecord
from hanes_agents.scenario import Scenario

MAGIC = b"HANESSP1"
DONE_AT, FIRST_AT, LEN_AT, HEADER_AT = 8, 16, 24, 28
ALIGN = 4096
SUFFIX = ".spool"


class SpoolError(ValueError):
    """A spool file that cannot be read: the message names the file and why."""


def spool_name(host: str, life: int = 0) -> str:
    """The file name of a process's spool: ``<host>.spool``, ``<host>~r<k>.spool`` for its k-th restart."""
    return f"{host}{f'~r{life}' if life else ''}{SUFFIX}"


def _layout(sc: Scenario, steps: int, agents: int) -> tuple[list[list[Any]], list[int], int]:
    """The fields as the header lists them, each one's offset from the data start, and the data's size."""
    fields, offsets, size = [], [], 0
    for f, shape in StepRecord.shapes(sc, steps, agents):
        dt = np.dtype(f.dtype)
        fields.append([f.name, dt.str, list(shape)])
        offsets.append(size)
        size += -(-int(np.prod(shape)) * dt.itemsize // 64) * 64  # each array on a 64-byte boundary
    return fields, offsets, size


def _header_bytes(header: dict[str, Any]) -> tuple[bytes, int]:
    """The header as stored, with ``data``: where the data starts, on the page after it."""

    def packed(data: int) -> tuple[bytes, int]:
        raw = json.dumps({**header, "data": data}, separators=(",", ":")).encode()
        return raw, -(-(HEADER_AT + len(raw)) // ALIGN) * ALIGN

    _, data = packed(0)
    return packed(data)  # its own offset may add digits, not a page


class SpoolWriter:
    """An agent process's spool: :attr:`rec` is its record (write steps into it), :meth:`done`
    marks how far it is complete."""

    def __init__(
        self,
        path: Path,
        sc: Scenario,
        run_id: str,
        host: str,
        ids: list[str],
        life: int = 0,
        tidy: tuple[Path, ...] = (),
    ):
        self.path = path
        self.tidy = tidy  # directories to remove with the file once they are empty, innermost first
        fields, offsets, size = _layout(sc, sc.steps, len(ids))
        header = {"run": run_id, "host": host, "life": life, "ids": ids, "steps": sc.steps, "fields": fields}
        raw, data = _header_bytes(header)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            # the whole file reserved now: a disk that fills up mid-run would otherwise kill the
            # process with SIGBUS at a step's write into the mapping; a full one fails here
            os.posix_fallocate(fd, 0, data + size)
            self.mm = mmap.mmap(fd, data + size, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
        except OSError as exc:
            path.unlink(missing_ok=True)
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        finally:
            os.close(fd)  # the mapping keeps the file
        self.mm[:8] = MAGIC
        struct.pack_into("<qqI", self.mm, DONE_AT, -1, 0, len(raw))
        self.mm[HEADER_AT : HEADER_AT + len(raw)] = raw
        arrays = {
            name: np.ndarray(tuple(shape), np.dtype(dt), buffer=self.mm, offset=data + off)
            for (name, dt, shape), off in zip(fields, offsets, strict=True)
        }
        self.rec = StepRecord.of(arrays)

    def begin(self, first: int) -> None:
        """The first step this process computes."""
        struct.pack_into("<q", self.mm, FIRST_AT, first)

    def done(self, k: int) -> None:
        """Steps ``first .. k`` are complete (their rows were written before this)."""
        struct.pack_into("<q", self.mm, DONE_AT, k)

    def remove(self) -> None:
        """The launcher has every row of it: the file goes (the mapping stays until exit)."""
        self.path.unlink(missing_ok=True)
        for d in self.tidy:
            try:
                d.rmdir()
            except OSError:  # not empty (another process's spool is still there), or gone already
                return


@dataclass(frozen=True)
class SpoolRows:
    """What one spool file holds: the rows of agents ``ids`` over steps ``first .. done_to``
    (``upto``: each agent's own last step, in the launcher's file)."""

    path: Path
    run_id: str
    host: str
    life: int  # 0, or the k-th restart of the host's agents
    ids: list[str]
    first: int
    done_to: int
    rows: dict[str, np.ndarray]  # field -> (done_to - first + 1, G, *shape)
    upto: dict[str, int] | None = None

    def last_of(self, agent: str) -> int:
        return self.done_to if self.upto is None else self.upto.get(agent, -1)


def read_spool(path: Path, sc: Scenario) -> SpoolRows:
    """The completed rows of the spool at ``path``, checked against the scenario ``sc``."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEADER_AT)
            if len(head) < HEADER_AT or head[:8] != MAGIC:
                raise SpoolError(f"{path}: not a HANES spool file")
            done_to, first, n = struct.unpack_from("<qqI", head, DONE_AT)
            header = json.loads(fh.read(n))
            fh.seek(int(header["data"]))
            data = fh.read()
    except OSError as exc:
        raise SpoolError(f"{path}: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise SpoolError(f"{path}: its header cannot be read ({exc})") from None
    ids = [str(a) for a in header["ids"]]
    known = {a.id for a in sc.agents}
    if header.get("steps") != sc.steps or not set(ids) <= known:
        raise SpoolError(f"{path}: written for another scenario ({len(ids)} agents, {header.get('steps')} steps)")
    expected, offsets, size = _layout(sc, sc.steps, len(ids))
    if header["fields"] != expected:
        raise SpoolError(f"{path}: its fields are not this scenario's ({header['fields']} against {expected})")
    upto = {str(a): int(v) for a, v in header["upto"].items()} if header.get("upto") is not None else None
    last = max(upto.values(), default=-1) if upto is not None else done_to
    if not -1 <= last < sc.steps or not 0 <= first < sc.steps:
        raise SpoolError(f"{path}: steps {first}..{last} are outside the run's 0..{sc.steps - 1}")
    if len(data) < size:
        raise SpoolError(f"{path}: truncated ({len(data)} of {size} data bytes)")
    rows: dict[str, np.ndarray] = {}
    for (name, dt, shape), off in zip(expected, offsets, strict=True):
        a = np.ndarray(tuple(shape), np.dtype(dt), buffer=data, offset=off)
        rows[name] = a[first : last + 1].copy()
    life = int(header.get("life", 0))
    return SpoolRows(path, str(header["run"]), str(header["host"]), life, ids, first, last, rows, upto)


def write_spool(
    path: Path, sc: Scenario, run_id: str, host: str, rec: StepRecord, ids: list[str], upto: dict[str, int]
) -> None:
    """A whole record of the agents ``ids`` at once (the launcher's own rows of an incomplete run,
    for ``hanes collect``): each agent complete to its ``upto``.  Written to a temporary name
    first, so the file is whole or absent."""
    fields, offsets, size = _layout(sc, sc.steps, len(ids))
    header = {"run": run_id, "host": host, "ids": ids, "steps": sc.steps, "fields": fields, "upto": upto}
    raw, data = _header_bytes(header)
    series = rec.series()
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "wb") as fh:
        fh.write(MAGIC + struct.pack("<qqI", max(upto.values(), default=-1), 0, len(raw)) + raw)
        for (name, _, _), off in zip(fields, offsets, strict=True):
            fh.seek(data + off)
            fh.write(np.ascontiguousarray(series[name]).tobytes())
        fh.truncate(data + size)
    tmp.replace(path)
