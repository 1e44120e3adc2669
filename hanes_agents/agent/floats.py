"""The arithmetic of a small agent's step in Python floats, and the check that it is numpy's.

A group of one agent of order n <= 2 with m <= 2 inputs computes its control in plain floats
(:meth:`hanes_agents.agent.group.Group.control`): a numpy call on such tiny arrays costs
~1–3 µs, a float operation ~30 ns.  Every contraction of the step is then a sum of at most
two products, and an einsum adds its products to 0.0 in order: ``dot`` does the same.  That
is this machine's numpy, not a promise of numpy's (a build may fuse a multiply and an add),
so :func:`einsum_is_dot` checks it on random data, once per shape, and the group keeps the
numpy path where it does not hold.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from hanes_agents.agent.einsum import einsum

LARGEST = 2  # states and inputs: every sum of the step has at most this many terms


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    """sum_i a_i b_i as an einsum over one index adds it: from 0.0, in order."""
    acc = 0.0
    for p, q in zip(a, b, strict=True):
        acc = acc + p * q
    return acc


def matvec(M: Sequence[Sequence[float]], v: Sequence[float]) -> list[float]:
    return [dot(row, v) for row in M]


@functools.cache
def einsum_is_dot(n: int, m: int, trials: int = 256) -> bool:
    """Whether the step's contractions for one agent of order n with m inputs give, on this
    machine, the bits of :func:`dot` (seeded random data, signed zeros included)."""
    if n > LARGEST or m > LARGEST:
        return False
    rng = np.random.default_rng(20261220)
    for _ in range(trials):
        A, K, x, u = (
            rng.standard_normal((1, n, n)),
            rng.standard_normal((1, m, n)),
            rng.standard_normal((1, n)),
            rng.standard_normal((1, m)),
        )
        G = rng.standard_normal((1, n, m))
        x[0, rng.integers(n)] = -0.0  # a signed zero among them
        pairs = (
            (einsum("inm,im->in", A, x)[0], matvec(A[0].tolist(), x[0].tolist())),
            (einsum("imn,in->im", K, x)[0], matvec(K[0].tolist(), x[0].tolist())),
            (einsum("inm,im->in", G, u)[0], matvec(G[0].tolist(), u[0].tolist())),
            (einsum("ia,ia->i", x, x), [dot(x[0].tolist(), x[0].tolist())]),
            (einsum("inm,m->in", A, x[0])[0], matvec(A[0].tolist(), x[0].tolist())),
        )
        if any(np.asarray(got).tobytes() != np.asarray(want).tobytes() for got, want in pairs):
            return False
    return True
