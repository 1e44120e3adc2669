"""Stability of the network's closed loop: every agent's strategy at once, not each agent's own loop.

A local strategy can make every agent's own loop ``A - s_i B_i K_i`` Hurwitz while the network
diverges: agent i's error also moves with its neighbours' controls.  This module checks the
stacked loop that the agents actually run.

Continuous time (the game's model; :func:`~hanes_agents.nash.game.closed_loop`)::

    graphical, local gains   e' = (I_N kron A - (M kron I_n) blkdiag(B_i K_i)) e
    graphical, global gains  e' = (I_N kron A - sum_j Bb_j K_j) e
    zero-sum                 z' = (A - sum_i B_i K_i) z

stable iff every eigenvalue has Re < 0.

Sampled (what ``hanes simulate`` and lockstep ``hanes run`` execute when every agent uses its
current error each step: zero-order hold over ``dt``, ``(Phi, Gamma_i) = zoh(A, B_i, dt)``)::

    e[k+1] = (I_N kron Phi - (M kron I_n) blkdiag(Gamma_i K_i)) e[k]

stable iff the spectral radius is < 1.  Event-triggered broadcasts, delays and losses change
the loop that runs; this is the loop without them.

Up to :data:`DENSE_MAX_DIM` states the spectrum is computed densely (LAPACK); beyond, the
local-gain loop is a sparse matrix with the graph's pattern.  Ordered by the graph's strongly
connected components (a DAG between them), it is block triangular, so its spectrum is the
union of the components' diagonal blocks' spectra: exact, and each block dense up to
:data:`DENSE_MAX_DIM` states (a chain of 5000 agents is 5000 blocks of one; ARPACK on the
whole loop, whose eigenvalue there is a Jordan block of size 5000, did not converge in
minutes).  Only a component larger than that goes to ARPACK
(``scipy.sparse.linalg.eigs``) for its rightmost (continuous) or largest-modulus (sampled)
eigenvalues.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from hanes_agents.nash.game import GraphicalGame, TeamGame, closed_loop
from hanes_agents.nash.held_loop import held_loop_radius, longest_stable_period
from hanes_agents.nash.strategy import Strategy
from hanes_agents.scenario import Scenario

__all__ = [
    "DENSE_MAX_DIM",
    "STABILITY_TOL",
    "Inconclusive",
    "NetworkStability",
    "network_problem",
    "network_stability",
    "scenario_network",
]

DENSE_MAX_DIM = 512  # N n up to which the spectrum is dense (O(d^3) eig); ARPACK beyond
DENSE_FALLBACK_DIM = 3000  # a component ARPACK does not converge on is solved densely up to this (seconds)
ARPACK_ITER_PER_DIM = 50  # ARPACK's iterations: this many per state of the component
STABILITY_TOL = 1e-9  # Re(lambda) >= -tol (or rho >= 1 - tol) counts as not stable: no margin claimed
HOLD_SCAN_MAX = 500  # periods scanned for the longest stable one (validate's figure)
CARRIER_SHARE = 0.1  # an agent carries a mode when its block of the eigenvector is >= 10 % of the largest


@dataclass(frozen=True)
class NetworkStability:
    """The network loop's worst eigenvalues and who carries them.

    ``rightmost``: the continuous loop's eigenvalue with the largest real part; ``rho``: the
    sampled loop's spectral radius (None when no ``dt`` was given); ``carriers``: agent
    indices whose block of the failing (else the rightmost) mode's eigenvector is at least
    ``CARRIER_SHARE`` of the largest, largest first; ``method``: "dense" or "components" (beyond the dense limit).
    """

    rightmost: complex
    rho: float | None
    dt: float | None
    carriers: tuple[int, ...]
    method: str
    # held broadcasts (:mod:`.held_loop`): the loop over ``hold`` steps when every agent broadcasts
    # only every ``hold`` steps (trigger.period, or trigger.miet for the event-triggered rules)
    hold: int = 1
    hold_why: str = ""  # which setting gives ``hold``
    rho_hold: float | None = None  # rho(T_hold); None when hold = 1 (it is ``rho``) or not computed
    hold_limit: int | None = None  # the longest period up to which every period is stable (None: not scanned)
    hold_scan: int = 0  # the periods scanned (1 .. hold_scan)
    unknown: str | None = None  # why the check could not decide (then it proves nothing; nothing is refused)

    @property
    def continuous_stable(self) -> bool:
        return self.rightmost.real < -STABILITY_TOL

    @property
    def sampled_stable(self) -> bool:
        return self.rho is None or self.rho < 1.0 - STABILITY_TOL

    @property
    def hold_stable(self) -> bool:
        return self.rho_hold is None or self.rho_hold < 1.0 - STABILITY_TOL

    @property
    def stable(self) -> bool:
        return self.unknown is None and self.continuous_stable and self.sampled_stable and self.hold_stable

    def problem(self, ids: list[str]) -> str | None:
        """Why the network loop is not stable (one sentence naming eigenvalue and agents), or None
        (stable, or :attr:`unknown`: nothing shown unstable)."""
        if self.unknown is not None:
            return None
        who = ", ".join(ids[i] for i in self.carriers)
        lam = self.rightmost
        if not self.continuous_stable:
            return (
                f"the network's closed loop is unstable: eigenvalue {lam.real:+.4g}{lam.imag:+.4g}j "
                f"(Re >= 0), carried by agents {who}"
            )
        if not self.sampled_stable:
            return (
                f"the network's loop sampled at dt = {self.dt:g} is unstable: spectral radius {self.rho:.6g} >= 1 "
                f"(the continuous loop is stable, max Re {lam.real:+.4g}), carried by agents {who}; try a smaller dt"
            )
        if not self.hold_stable:
            return (
                f"broadcasting only every {self.hold} steps ({self.hold_why}) makes the network loop unstable: "
                f"spectral radius {self.rho_hold:.6g} >= 1 over one period of update-and-hold"
            )
        return None

    def as_dict(self) -> dict:
        return {
            "stable": self.stable,
            "unknown": self.unknown,
            "max_re": float(self.rightmost.real),
            "rightmost": [float(self.rightmost.real), float(self.rightmost.imag)],
            "rho_sampled": self.rho,
            "dt": self.dt,
            "carriers": list(self.carriers),
            "method": self.method,
            "hold": self.hold,
            "rho_hold": self.rho_hold,
            "hold_limit": self.hold_limit,
        }


def _blocks(game: GraphicalGame | TeamGame) -> tuple[int, int]:
    """(number of agents, states per agent block of the stacked vector)."""
    if isinstance(game, TeamGame):
        return game.N, game.d // game.N
    return game.N, game.n


def _carriers(v: np.ndarray, N: int, n: int) -> tuple[int, ...]:
    w = np.linalg.norm(np.asarray(v).reshape(N, n), axis=1)
    order = np.argsort(-w, kind="stable")
    return tuple(int(i) for i in order if w[i] >= CARRIER_SHARE * w[order[0]])


def _sparse_loops(game: GraphicalGame, strategy: Strategy, dt: float | None):
    """Sparse continuous and sampled loop matrices of a local-gain graphical profile."""
    N, n, m = game.N, game.n, game.m
    K = np.asarray(strategy.K, dtype=float).reshape(N, m, n)
    Mn = sp.kron(sp.csr_matrix(game.M), sp.identity(n), format="csr")  # (M kron I_n)
    I_N = sp.identity(N, format="csr")
    cont = (sp.kron(I_N, game.A) - Mn @ sp.block_diag(list(game.B @ K), format="csr")).tocsr()
    samp = None
    if dt is not None:
        Phi, Gam = game.zoh(dt)
        samp = (sp.kron(I_N, Phi) - Mn @ sp.block_diag(list(Gam @ K), format="csr")).tocsr()
    return cont, samp


def _components(M: np.ndarray, n: int) -> list[np.ndarray]:
    """The rows of the stacked loop (n per agent) of each strongly connected component of the
    graph (``M``'s pattern): the loop is block triangular over them."""
    count, label = csgraph.connected_components(sp.csr_matrix(M != 0), directed=True, connection="strong")
    order = np.argsort(label, kind="stable")
    starts = np.searchsorted(label[order], np.arange(count + 1))
    return [(order[a:b][:, None] * n + np.arange(n)).ravel() for a, b in itertools.pairwise(starts)]


def _by_components(A: sp.csr_matrix, components: list[np.ndarray], which: str) -> tuple[complex, np.ndarray]:
    """The extreme eigenvalue of the stacked loop ``A`` (``LR``: rightmost, ``LM``: largest
    modulus) and an eigenvector of it on the agents of the component it comes from (zero
    elsewhere: the mode originates there), from the components' diagonal blocks
    (:func:`_components`).  Ties go to the first component.

    The components of one agent (every agent of a chain or a tree) are done all at once: their
    n x n blocks read from ``A``'s entries in one pass and solved as one batch, not sliced out
    one by one (thousands of sparse slices took seconds).
    """
    n = min(len(rows) for rows in components)
    single = [q for q, rows in enumerate(components) if len(rows) == n]
    found: list[tuple[int, complex, np.ndarray]] = []  # (component, eigenvalue, its rows' eigenvector)
    if single:
        first = np.array([components[q][0] for q in single], dtype=np.int64)
        slot = np.full(A.shape[0], -1, dtype=np.int64)  # each row's singleton, or -1
        slot[(first[:, None] + np.arange(n)).ravel()] = np.repeat(np.arange(len(single)), n)
        coo = A.tocoo()
        r, c = slot[coo.row], slot[coo.col]
        inside = (r >= 0) & (r == c)
        blocks = np.zeros((len(single), n, n), dtype=A.dtype)
        np.add.at(
            blocks,
            (r[inside], coo.row[inside] - first[r[inside]], coo.col[inside] - first[r[inside]]),
            coo.data[inside],
        )
        ev, V = np.linalg.eig(blocks)
        key = ev.real if which == "LR" else np.abs(ev)
        best = np.argmax(key, axis=1)
        s_ = int(np.argmax(key[np.arange(len(single)), best]))  # the first of the best
        found.append((single[s_], complex(ev[s_, best[s_]]), V[s_][:, best[s_]]))
    for q, rows in enumerate(components):
        if len(rows) == n:
            continue
        block = A[rows][:, rows]
        if len(rows) <= DENSE_MAX_DIM:
            ev_, V_ = np.linalg.eig(block.toarray())
            i = int(np.argmax(ev_.real if which == "LR" else np.abs(ev_)))
            found.append((q, complex(ev_[i]), V_[:, i]))
        else:
            lam, vec = _arpack(block.tocsr(), which)
            found.append((q, lam, vec))
    found.sort(key=lambda f: f[0])
    keys = [f[1].real if which == "LR" else abs(f[1]) for f in found]
    q, lam, vec = found[int(np.argmax(keys))]
    full = np.zeros(A.shape[0], dtype=complex)
    full[components[q]] = vec
    return lam, full


class Inconclusive(RuntimeError):
    """The extreme eigenvalue of a component could not be found (ARPACK did not converge, and
    the component is too large for a dense solve): the check proves nothing either way."""


def _arpack(A, which: str) -> tuple[complex, np.ndarray]:
    """The extreme eigenvalue (``LR``: rightmost, ``LM``: largest modulus) and its eigenvector.

    The eigenvalues ARPACK did converge on when it stops early need not include the extreme
    one, so they are not used: up to :data:`DENSE_FALLBACK_DIM` states the block is solved
    densely instead; beyond, :class:`Inconclusive`.
    """
    d = A.shape[0]
    k = min(6, d - 2)
    try:
        vals, vecs = spla.eigs(
            A, k=k, which=which, tol=1e-10, maxiter=max(1, ARPACK_ITER_PER_DIM * d), ncv=min(d - 1, max(4 * k, 40))
        )
    except spla.ArpackNoConvergence as exc:
        if d > DENSE_FALLBACK_DIM:
            raise Inconclusive(
                f"ARPACK did not converge on a {d}-state component of the loop (above {DENSE_FALLBACK_DIM} "
                "states for a dense solve)"
            ) from exc
        vals, vecs = np.linalg.eig(A.toarray())
    i = int(np.argmax(vals.real if which == "LR" else np.abs(vals)))
    return complex(vals[i]), vecs[:, i]


def network_stability(game: GraphicalGame | TeamGame, strategy: Strategy, dt: float | None = None) -> NetworkStability:
    """The stacked closed loop of ``strategy`` on ``game``: its rightmost eigenvalue, the
    spectral radius of its ZOH sampling at ``dt`` (if given), and the agents carrying the
    failing mode.  Dense up to :data:`DENSE_MAX_DIM` states, ARPACK beyond (local gains)."""
    N, n = _blocks(game)
    d = N * n
    sparse = d > DENSE_MAX_DIM and isinstance(game, GraphicalGame) and strategy.local
    rho: float | None = None
    w: np.ndarray | None = None
    if sparse:
        assert isinstance(game, GraphicalGame)
        cont, samp = _sparse_loops(game, strategy, dt)
        components = _components(game.M, n)  # both loops have the graph's pattern
        try:
            lam, v = _by_components(cont, components, "LR")
            if samp is not None:
                mu, w = _by_components(samp, components, "LM")
                rho = float(abs(mu))
        except Inconclusive as exc:
            nan = complex(np.nan, np.nan)
            return NetworkStability(rightmost=nan, rho=None, dt=dt, carriers=(), method="components", unknown=str(exc))
        method = "components"
    else:
        ev, V = np.linalg.eig(closed_loop(game, strategy.K, strategy.local))
        i = int(np.argmax(ev.real))
        lam, v = complex(ev[i]), V[:, i]
        if dt is not None:
            evs, W = np.linalg.eig(closed_loop(game, strategy.K, strategy.local, dt))
            j = int(np.argmax(np.abs(evs)))
            rho, w = float(abs(evs[j])), W[:, j]
        method = "dense"
    # the mode that fails: the continuous one first, else the sampled one; both stable: the slowest
    sampled_fails = lam.real < -STABILITY_TOL and rho is not None and rho >= 1.0 - STABILITY_TOL
    carriers = _carriers(w if sampled_fails and w is not None else v, N, n)
    return NetworkStability(rightmost=lam, rho=rho, dt=dt, carriers=carriers, method=method)


def scenario_network(
    scenario: Scenario, scan: bool = False, strategy: Strategy | None = None
) -> NetworkStability | None:
    """The network loop of the scenario's strategy profile at its ``dt``, and held over the
    broadcast period (``trigger.period``, or ``trigger.miet`` for the event-triggered rules);
    ``scan``: also the longest stable broadcast period (what ``hanes validate`` prints).  None
    with critic gains (they are learnt online: no fixed profile runs, so there is nothing to check).
    ``strategy``: the scenario's profile when the caller has solved it already (else solved here)."""
    if scenario.game.gain_source != "solver":
        return None
    from hanes_agents.nash.game import game_of
    from hanes_agents.nash.solvers import solve

    game = game_of(scenario)
    if strategy is None:
        strategy = solve(scenario, eigenvalues=False)
    ns = network_stability(game, strategy, scenario.dt)
    if ns.unknown is not None:
        return ns
    tr = scenario.trigger
    if tr.rule == "periodic":
        hold, why = tr.period, f"trigger.period = {tr.period}"
    else:
        hold, why = tr.miet_steps(scenario.dt), f"trigger.miet = {tr.miet:g} s"
    if hold > scenario.steps:  # no second broadcast within the run: it holds for the whole run
        hold, why = scenario.steps, f"{why}, beyond the run's {scenario.steps} steps"
    predict = tr.predict == "model"  # the held values move along the senders' drift: another loop
    rho_hold = held_loop_radius(game, strategy, scenario.dt, hold, predict) if hold > 1 else None
    limit, scanned = None, 0
    if scan and tr.rule != "periodic":  # what a longer minimum inter-event time would still allow
        scanned = min(scenario.steps, HOLD_SCAN_MAX)
        got = longest_stable_period(game, strategy, scenario.dt, scanned, predict)
        limit = None if got is None else got[0]
    return replace(ns, hold=hold, hold_why=why, rho_hold=rho_hold, hold_limit=limit, hold_scan=scanned)


def network_problem(
    scenario: Scenario, strategy: Strategy | None = None, ns: NetworkStability | None = None
) -> str | None:
    """Why the scenario's strategy profile cannot be run as it stands (its network loop is
    unstable, continuous or sampled at ``dt``, or held), or None (stable, undecided, or critic
    gains).  ``ns``: the scenario's check (:func:`scenario_network`) when the caller has it."""
    if ns is None:
        ns = scenario_network(scenario, strategy=strategy)
    if ns is None:
        return None
    why = ns.problem([a.id for a in scenario.agents])
    return None if why is None else f"game.solver = {scenario.game.solver!r}: {why}"
