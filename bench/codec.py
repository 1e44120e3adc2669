"""Codec cost: one message encoded and decoded, per message.

    python bench/codec.py [--messages 20000] [--repeats 5]

Prints the best and median time per encode+decode of a message with an n = 4 state in the
msgpack envelope (:mod:`hanes_bus.codec`, what every message but the step message uses),
the same for msgpack alone on the equivalent plain dict, so the envelope's and the
validation's share is visible as a ratio, and the binary step message
(:mod:`hanes_agents.runtime.step_message`, one agent) that the lockstep loop reads.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import msgpack
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hanes_agents.runtime import step_message
from hanes_bus.codec import decode, encode


def _per_message(fn, n: int, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(n):
            fn(k)
        out.append((time.perf_counter() - t0) / n)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    x = np.arange(4.0)
    hanes = _per_message(
        lambda k: decode(encode("step", "3", k, k, k * 0.01, {"x": x, "fired": True})), args.messages, args.repeats
    )
    plain = _per_message(
        lambda k: msgpack.unpackb(
            msgpack.packb(
                {"v": 1, "k": "step", "s": "3", "q": k, "n": k, "t": k * 0.01, "b": {"x": x.tolist(), "fired": True}}
            )
        ),
        args.messages,
        args.repeats,
    )
    print(f"hanes codec  encode+decode: best {min(hanes) * 1e6:.1f} us, median {statistics.median(hanes) * 1e6:.1f} us")
    print(
        f"plain msgpack (list, no checks): best {min(plain) * 1e6:.1f} us, median {statistics.median(plain) * 1e6:.1f} us"
    )
    print(f"ratio hanes / plain (best): {min(hanes) / min(plain):.2f}")
    one, yes, none = np.array([2]), np.array([True]), np.array([0])
    binary = _per_message(
        lambda k: step_message.decode(step_message.encode(k + 1, k, 0.0, one, yes, none, x[None]), 8, 4, 10**9),
        args.messages,
        args.repeats,
    )
    print(
        f"binary step message encode+decode: best {min(binary) * 1e6:.1f} us, "
        f"median {statistics.median(binary) * 1e6:.1f} us"
    )


if __name__ == "__main__":
    main()
