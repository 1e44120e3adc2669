"""Message codec: msgpack with numpy arrays as an extension type.

A message is the msgpack array ``[version, kind, sender, seq, step, t, wall, body]``;
``body`` is a map that may hold numpy arrays at any depth.  An array travels as
``ExtType(ARRAY_EXT, msgpack([dtype, shape, raw little-endian bytes]))`` and comes back
with the same dtype and shape, bit for bit.

A receiver rejects, with a reason, bytes that do not decode to that shape
(``"malformed"``), another schema version (``"version"``) and any NaN anywhere
(``"nan"``): a NaN state would silently poison every neighbour's control law.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

SCHEMA_VERSION = 1
ARRAY_EXT = 1
REASONS = ("malformed", "version", "nan", "invalid")

_HEADER_LEN = 8

# Building a msgpack.Packer costs ~15 us, far more than packing a state message, so
# each thread keeps its own (a Packer is not thread-safe; encode may run anywhere).
_local = threading.local()


def _packers() -> tuple[msgpack.Packer, msgpack.Packer]:
    try:
        return _local.packers
    except AttributeError:
        _local.packers = (msgpack.Packer(default=_default), msgpack.Packer())
        return _local.packers


class CodecError(ValueError):
    """A message that must be dropped; ``reason`` is one of ``REASONS``."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Message:
    version: int
    kind: str
    sender: str
    seq: int
    step: int
    t: float
    wall: float
    body: dict


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "OV":
            raise TypeError(f"cannot encode a numpy array of dtype {obj.dtype} (object/structured)")
        le = obj.dtype.newbyteorder("<")
        # tobytes() writes C order whatever the layout (ascontiguousarray would turn 0-d into 1-d).
        raw = obj.astype(le, copy=False).tobytes()
        return msgpack.ExtType(ARRAY_EXT, _packers()[1].pack((le.str, obj.shape, raw)))
    if isinstance(obj, np.generic):
        # numpy scalars (np.int64, np.bool_, ...) travel as plain msgpack scalars.
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != ARRAY_EXT:
        raise ValueError(f"unknown extension type {code}")
    dtype, shape, raw = msgpack.unpackb(data)
    dt = np.dtype(dtype)
    if dt.kind in "OV":
        raise ValueError(f"refusing array dtype {dtype!r}")
    # Copy: frombuffer would give a read-only view of the message bytes.
    return np.frombuffer(raw, dtype=dt).reshape(shape).copy()


def plausible(data: bytes) -> bool:
    """Whether ``data`` can be a message at all (a msgpack array of the envelope's 8 fields).

    One byte, checked on Zenoh's thread before a sample is queued: garbage never waits in
    line with the real messages, so a flood of it cannot delay a heartbeat.
    """
    return data[:1] == b"\x98"


def encode(kind: str, sender: str, seq: int, step: int, t: float, body: dict, wall: float | None = None) -> bytes:
    """Pack one message; ``wall`` defaults to ``time.time()``."""
    if not isinstance(body, dict):
        raise TypeError(f"body must be a dict, got {type(body).__name__}")
    wall = time.time() if wall is None else wall
    return _packers()[0].pack((SCHEMA_VERSION, kind, sender, int(seq), int(step), float(t), float(wall), body))


def decode(data: bytes) -> Message:
    """Unpack and check one message; raises ``CodecError`` for anything to drop."""
    try:
        obj = msgpack.unpackb(data, ext_hook=_ext_hook, strict_map_key=False)
    except Exception as e:  # msgpack raises many types (ExtraData, FormatError, ValueError, TypeError, ...)
        raise CodecError("malformed", f"{type(e).__name__}: {e}") from None
    if not isinstance(obj, list) or not obj:
        raise CodecError("malformed", "not a message array")
    version = obj[0]
    if type(version) is not int:
        raise CodecError("malformed", "version is not an integer")
    if version != SCHEMA_VERSION:
        raise CodecError("version", f"schema version {version}, expected {SCHEMA_VERSION}")
    if len(obj) != _HEADER_LEN:
        raise CodecError("malformed", f"{len(obj)} fields, expected {_HEADER_LEN}")
    _, kind, sender, seq, step, t, wall, body = obj
    if not (
        type(kind) is str
        and type(sender) is str
        and type(seq) is int
        and type(step) is int
        and type(t) is float
        and type(wall) is float
        and type(body) is dict
    ):
        raise CodecError("malformed", "header field of the wrong type")
    if math.isnan(t) or math.isnan(wall) or _has_nan(body):
        raise CodecError("nan", f"NaN in {kind!r} message from {sender!r}")
    return Message(version, kind, sender, seq, step, t, wall, body)


_LEAVES = (str, int, bool, bytes, type(None))


def _has_nan(obj: Any) -> bool:
    # Called on every message body: skip the common leaves (ids, flags, counters) by type
    # before anything else, and let the lists of them go without a generator per item.
    t = type(obj)
    if t is float:
        return math.isnan(obj)
    if t in _LEAVES:
        return False
    if t is dict:
        for v in obj.values():  # keys are strings or ints in our messages; a NaN key would be an odd sender
            if type(v) not in _LEAVES and _has_nan(v):
                return True
        return any(type(k) is float and math.isnan(k) for k in obj)
    if t is list:
        # A plain loop, not ``any(...)``: a generator costs a frame switch per float item.
        for v in obj:
            if type(v) not in _LEAVES and _has_nan(v):
                break
        else:
            return False
        return True
    if t is np.ndarray:
        return obj.dtype.kind in "fc" and bool(np.isnan(obj).any())
    return False


class Decoder:
    """Decodes without raising: rejected messages are counted by reason in ``counts``.

    ``try_decode(data, check)`` also runs the receiver's ``check`` on a decoded message
    (its schema and identity rules); a message it refuses counts as ``"invalid"``, and
    per sender and kind in ``invalid``, with the last reason in ``last_invalid`` and the last one
    per sender and kind in ``why``.
    """

    MAX_SOURCES = 256  # distinct (sender, kind) pairs counted; the rest are lumped together

    def __init__(self) -> None:
        self.counts: dict[str, int] = dict.fromkeys(REASONS, 0)
        self.ok = 0
        self.invalid: dict[str, int] = {}
        self.last_invalid = ""
        self.why: dict[str, str] = {}

    def try_decode(self, data: bytes, check: Callable[[Message], str | None] | None = None) -> Message | None:
        try:
            msg = decode(data)
        except CodecError as e:
            self.counts[e.reason] += 1
            return None
        if check is not None:
            why = check(msg)
            if why is not None:
                self.refuse(msg, why)
                return None
        self.ok += 1
        return msg

    def refuse(self, msg: Message, why: str) -> None:
        """Count ``msg`` as refused (``invalid``), also when a receiver refuses it after decoding."""
        self.refuse_from(msg.sender, msg.kind, why)

    def refuse_from(self, sender: str, kind: str, why: str, reason: str = "invalid") -> None:
        """Count a refused message of ``sender`` and ``kind`` (one this codec did not decode,
        e.g. a binary step message) under ``reason``, with its source and why."""
        self.counts[reason] += 1
        # a sender is untrusted text here: bounded in length and in the number of entries kept
        src = f"{sender[:64]}/{kind[:32]}"
        if src not in self.invalid and len(self.invalid) >= self.MAX_SOURCES:
            src = "(others)"
        self.invalid[src] = self.invalid.get(src, 0) + 1
        self.why[src] = why[:300]  # the last reason per source (as bounded as ``invalid``)
        self.last_invalid = f"{src}: {why}"[:300]
