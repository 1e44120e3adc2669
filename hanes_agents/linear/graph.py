"""Communication graph algebra: degrees, the local error matrix and reachability.

Agent i's local error is (paper eqs. 3, 5, 6)

    e_i = sum_j a_ij (x_i - x_j) + g_i (x_i - x_0)

where x_0 is the reference (a virtual node 0) and g_i the pinning gain.  Leaders track
the reference only, so their in-edges are dropped.  Stacked, e = (M kron I_n)(x - 1 kron x_0)
with M = L~ + G, L~ the Laplacian of the graph without leaders' in-edges.
"""

from __future__ import annotations

from collections import deque

import numpy as np


def effective_adjacency(adjacency: np.ndarray, leaders: np.ndarray) -> np.ndarray:
    """Adjacency actually used for errors: leaders' rows (in-edges) zeroed."""
    W = np.array(adjacency, dtype=float, copy=True)
    W[np.asarray(leaders, dtype=bool), :] = 0.0
    return W


def local_error_matrix(adjacency: np.ndarray, pinning: np.ndarray, leaders: np.ndarray) -> np.ndarray:
    """``M = L~ + G``: e = (M kron I)(x - 1 kron x_0); ``M[i, i] = d_i + g_i`` is agent i's control gain factor."""
    W = effective_adjacency(adjacency, leaders)
    return np.diag(W.sum(axis=1) + np.asarray(pinning, dtype=float)) - W


def unreachable_from_reference(adjacency: np.ndarray, pinning: np.ndarray, leaders: np.ndarray) -> list[int]:
    """Agents not reachable from the reference node along the edges that enter errors.

    Empty list <=> the augmented graph has a spanning tree rooted at the reference
    (paper Theorem 1 (i)); then M is nonsingular.
    """
    W = effective_adjacency(adjacency, leaders)
    N = W.shape[0]
    seen = np.asarray(pinning, dtype=float) > 0
    queue = deque(np.flatnonzero(seen).tolist())
    while queue:
        j = queue.popleft()
        for i in np.flatnonzero(W[:, j] > 0):  # j -> i when agent i hears agent j
            if not seen[i]:
                seen[i] = True
                queue.append(int(i))
    return [i for i in range(N) if not seen[i]]


def random_spanning_graph(N: int, seed: int = 0, extra: float = 0.5) -> np.ndarray:
    """A seeded random digraph (N x N adjacency, unit weights) in which agent 0 reaches every
    agent: each agent i >= 1 hears one of agents 0..i-1 (a random spanning tree rooted at 0)
    and, with probability ``extra``, one more agent (never itself).  For benches and tests."""
    rng = np.random.default_rng(seed)
    W = np.zeros((N, N))
    for i in range(1, N):
        W[i, rng.integers(0, i)] = 1.0
        if rng.random() < extra:
            j = int(rng.integers(0, N - 1))
            W[i, j + (j >= i)] = 1.0
    return W
