"""``np.einsum`` without its Python wrapper, for the arrays of a step.

With ``optimize=False`` (its default) ``np.einsum`` hands its arguments to the C function
``c_einsum`` unchanged, so calling that directly computes the same bits; the wrapper and
its dispatcher cost ~2.4 µs a call here (5.2 against 2.8 µs, ``timeit``, one agent of
order 1), and a step makes a handful of calls per phase.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

einsum: Callable[..., Any]
try:
    from numpy._core.multiarray import c_einsum as einsum  # numpy >= 2
except ImportError:  # pragma: no cover - another numpy layout: the public function
    einsum = np.einsum
