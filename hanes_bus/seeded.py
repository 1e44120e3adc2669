"""Counter-based seeded randomness.

Every random decision in HANES (a dropped message, a delay, a post-jump draw) is a
pure function of ``(seed, stream, *keys)``.  Nothing depends on the order in which
decisions are asked for, so a single-process simulator and a set of independent
agent processes that ask for the same decisions in different orders get the same
answers.  The mixer is SplitMix64 (Steele, Lea & Flood, 2014), applied per key.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(z: np.ndarray) -> np.ndarray:
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def hash64(seed: int, stream: int, *keys: int | np.ndarray) -> np.ndarray:
    """64-bit hash of ``(seed, stream, *keys)``; keys broadcast like numpy arrays."""
    with np.errstate(over="ignore"):
        h = _mix(np.asarray(seed, dtype=np.int64).astype(np.uint64))
        h = _mix(h ^ np.uint64(stream))
        for k in keys:
            h = _mix(h ^ np.asarray(k, dtype=np.int64).astype(np.uint64))
    return h


def uniform(seed: int, stream: int, *keys: int | np.ndarray) -> np.ndarray | float:
    """Uniform draw in [0, 1) keyed by ``(seed, stream, *keys)`` (53-bit resolution)."""
    u = (hash64(seed, stream, *keys) >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
    return float(u) if u.ndim == 0 else u
