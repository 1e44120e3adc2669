"""The plant of a run: every agent's discretised dynamics and the graph it acts through.

:class:`Plant` is what stays constant during a run (zero-order-hold matrices, neighbour
slots, the local error matrix M = L~ + G), built once from the scenario by
:func:`build_plant`.  :func:`true_errors` and :func:`reference` give the quantities that a
run is judged by: local errors from the *true* states and the leader's reference x_0(t).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hanes_agents.linear import effective_adjacency, local_error_matrix, zoh
from hanes_agents.scenario import Scenario


@dataclass(frozen=True)
class Plant:
    """Everything constant during a run, for all N agents, derived once from the scenario."""

    Phi: np.ndarray  # (N, n, n)
    Gam: np.ndarray  # (N, n, m)
    s: np.ndarray  # (N,) d_i + g_i (graphical) or 1
    g: np.ndarray  # (N,) pinning
    nbr: np.ndarray  # (N, D) neighbour index per slot (self where padded)
    nbr_w: np.ndarray  # (N, D) weight per slot (0 where padded)
    uses: np.ndarray  # (N, N) bool: agent i uses agent j's messages
    Bpinv: np.ndarray  # (N, m, n)
    M: np.ndarray | None  # (N, N) local error matrix (graphical)

    def in_links(self, i: int) -> np.ndarray:
        """Senders agent i listens to."""
        return np.flatnonzero(self.uses[i])

    def out_degree(self) -> np.ndarray:
        """(N,) number of agents that use each agent's messages."""
        return self.uses.sum(axis=0)


def build_plant(sc: Scenario) -> Plant:
    N = sc.N
    Phi, Gam, Bpinv = [], [], []
    done: dict[tuple[bytes, bytes], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # agents often share (A, B)
    for a in sc.agents:
        key = (np.ascontiguousarray(a.A).tobytes(), np.ascontiguousarray(a.B).tobytes())
        if key not in done:
            done[key] = (*zoh(a.A, a.B, sc.dt), np.linalg.pinv(a.B))
        F, G, Bp = done[key]
        Phi.append(F)
        Gam.append(G)
        Bpinv.append(Bp)
    if sc.game.type == "graphical":
        M = local_error_matrix(sc.graph.adjacency, sc.graph.pinning, sc.leaders)
        W = effective_adjacency(sc.graph.adjacency, sc.leaders)
        s, g = np.diag(M).copy(), np.asarray(sc.graph.pinning, dtype=float)
    else:
        M, W = None, np.asarray(sc.graph.adjacency, dtype=float)
        s, g = np.ones(N), np.zeros(N)
    uses = W > 0
    deg = max(1, int(uses.sum(axis=1).max()))
    nbr = np.tile(np.arange(N)[:, None], (1, deg))
    nbr_w = np.zeros((N, deg))
    for i in range(N):
        js = np.flatnonzero(uses[i])
        nbr[i, : len(js)] = js
        nbr_w[i, : len(js)] = W[i, js]
    return Plant(np.array(Phi), np.array(Gam), s, g, nbr, nbr_w, uses, np.array(Bpinv), M)


def true_errors(sc: Scenario, plant: Plant, x: np.ndarray, ref: np.ndarray, exclude: Sequence[int] = ()) -> np.ndarray:
    """Local errors from the true states, (K, N, n): (M kron I)(x - 1 kron x_0), or x (zero-sum).

    ``exclude``: agents that crashed; the others' errors are taken over the graph without
    them (what the survivors' emergency mode regulates), theirs are NaN.
    """
    if plant.M is None:
        out = x.copy()
    elif not len(exclude):
        # 0 * NaN would spread a missing agent's gap to agents that do not hear it
        return _unknown_where_used(plant.M, x, _apply(plant.M, np.nan_to_num(x - ref[:, None, :])))
    else:
        adj = np.array(sc.graph.adjacency, dtype=float)
        adj[:, list(exclude)] = 0.0
        adj[list(exclude), :] = 0.0
        M = local_error_matrix(adj, sc.graph.pinning, sc.leaders)
        out = _unknown_where_used(M, x, _apply(M, np.nan_to_num(x - ref[:, None, :])))
    out[:, list(exclude)] = np.nan
    return out


SPARSE_FROM = 256  # agents: from here a sparse graph's product is taken as a sparse matrix's


def _apply(M: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(M kron I_n) applied to each step's stacked d (K, N, n): one matrix product per step
    (an einsum here is unblocked, some 20x slower at N = 64); for a large sparse graph one
    sparse product over all steps (N = 1024, 101 steps: 0.12 s dense)."""
    N = M.shape[0]
    if N >= SPARSE_FROM and np.count_nonzero(M) < 0.05 * N * N:
        from scipy.sparse import csr_matrix  # only here: scipy.sparse costs an import

        K, _, n = d.shape
        out = csr_matrix(M) @ d.transpose(1, 0, 2).reshape(N, K * n)
        return np.ascontiguousarray(out.reshape(N, K, n).transpose(1, 0, 2))
    return np.matmul(M, d)


def _unknown_where_used(M: np.ndarray, x: np.ndarray, e: np.ndarray) -> np.ndarray:
    """NaN in e_i exactly where an agent that i's error uses has no state (it was down)."""
    down = np.isnan(x).any(axis=2)  # (K, N)
    if down.any():
        e[(down.astype(float) @ (M != 0).T.astype(float)) > 0] = np.nan
    return e


def reference(sc: Scenario, t: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(x_0(t), x_0'(t)); the zero-sum game regulates to the origin."""
    if sc.game.type != "graphical":
        return np.zeros(n), np.zeros(n)
    return sc.reference.value_at(t)
