"""A stability certificate for the static rule, checked every step (periodic event-triggered control).

The static rule fires agent i at step k when ``|eps_i| > sigma |e_i| + floor``, with
``eps_i = xi_i - xi_hat_i`` and ``e_i = s_i xi_i - sum_j w_ij xi_hat_j`` both made of the
values held *before* this step's broadcasts.  As in Heemels, Donkers & Teel (IEEE TAC 58(4),
2013), the loop is then a piecewise-linear system in ``z = [xi; xi_hat]``: for each firing
pattern S (a subset of the agents)

    z+ = J_S z,   J_S = [[F + G E_S, G (I - E_S)], [Psi E_S, Psi (I - E_S)]]

(``F, G, Psi``: one step of :mod:`.held_loop`; ``E_S`` selects the agents in S), and pattern
S happens only where ``q_i(z) = |eps_i|^2 - sigma^2 |e_i|^2 > 0`` for i in S and
``|eps_i| <= sigma |e_i| + floor`` for i not in S.  The certificate is ``P > 0`` and
multipliers ``tau_{S,i} >= 0`` with, for every S,

    J_S' P J_S - P + sum_{i in S} tau q_i(sigma) - sum_{i not in S} tau q_i(sigma_c)  <=  -I

(S-procedure; ``sigma_c = sigma sqrt(1 + c)`` absorbs the floor: ``|eps| <= sigma|e| + f``
gives ``q(sigma_c) <= (1 + 1/c) f^2``; c = :data:`FLOOR_SLACK`).  The matrix inequalities are
solved with CVXPY (SCS), and every solution is checked again with numpy's eigenvalues: a
certificate is a claim only when that check passes, with ``m < 0`` the largest eigenvalue
found.  Then ``V = z'Pz`` obeys ``V(z+) - V(z) <= m |z|^2 + kappa floor^2`` on every step
(``kappa = (1 + 1/c) max_S sum_i tau_{S,i}``): the loop is practically stable, every
trajectory enters and stays in a ball whose radius is proportional to ``floor``
(exponentially stable with ``floor = 0``).  The scenario's reference must obey
``x_0' = A x_0`` for ``xi`` to be autonomous, as in :mod:`.held_loop`.

``sigma*`` is the largest sigma at which a certificate is found, by bisection (the set of
sigmas with a certificate is not known to be an interval, so the scenario's own sigma is
always checked directly).  With the certificate, the floor also gives a guaranteed minimum
inter-event time: after a broadcast ``eps_i`` grows from 0 by at most ``nu_i`` per step
(``nu_i`` bounds agent i's innovation ``xi_i+ - Psi_i xi_i`` on the sublevel set of V the run
stays in), so it cannot pass ``floor`` sooner than ``l`` steps, the least l with
``sum_{j<l} |Psi_i^j| nu_i > floor``.

On this machine the search takes about 5 s for four scalar agents and minutes for six
agents of two states (one solve each at the scenario's sigma: 0.3-1 s and 5-30 s).

Not covered: the time-regularised rule (``miet``: forced silences add a counter to the
state), the dynamic rule, zero-sum games, delays and losses, and the hybrid jumps.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass

import numpy as np

from hanes_agents.nash.game import GraphicalGame, game_of
from hanes_agents.nash.held_loop import held_gains, one_step
from hanes_agents.nash.strategy import Strategy
from hanes_agents.scenario import Scenario

__all__ = [
    "PETC_MAX_AGENTS",
    "PETC_MAX_DIM",
    "StaticCertificate",
    "TriggeredLoop",
    "scenario_certificate",
    "static_certificate",
]

PETC_MAX_AGENTS = 6  # 2^N firing patterns, one matrix inequality each
PETC_MAX_DIM = 24  # 2 N n: the size of each inequality
FLOOR_SLACK = 0.1  # c: sigma_c = sigma sqrt(1 + c) (5 % on sigma); the floor's term grows as 1 + 1/c
VERIFY_TOL = -1e-6  # a solution counts when every inequality's largest eigenvalue is below this
SIGMA_CAP = 100.0  # the bisection's upper end: "sigma* >= 100" beyond it
BISECT_REL = 0.05  # sigma* to 5 %
SCS_ITERS = 5000  # an answer it has not reached by then is no certificate (each is checked anyway)


@dataclass(frozen=True)
class TriggeredLoop:
    """The static rule's loop in ``z = [xi; xi_hat]`` (pure data, see the module docstring)."""

    F: np.ndarray  # (d, d)
    G: np.ndarray  # (d, d)
    Psi: np.ndarray  # (d, d)
    C: np.ndarray  # (d, d): e = C xi + D xi_hat
    D: np.ndarray
    N: int
    n: int

    @classmethod
    def of(cls, game: GraphicalGame, strategy: Strategy, dt: float, predict: bool) -> TriggeredLoop:
        F, G, Psi = one_step(game, *held_gains(game, strategy), dt)
        if not predict:
            Psi = np.eye(F.shape[0])
        I_n = np.eye(game.n)
        return cls(F, G, Psi, np.kron(np.diag(game.s), I_n), -np.kron(game.W, I_n), game.N, game.n)

    def modes(self) -> list[tuple[tuple[int, ...], np.ndarray]]:
        """Every firing pattern S (a 0/1 tuple) with its ``J_S``."""
        d = self.F.shape[0]
        I = np.eye(d)
        out = []
        for S in itertools.product((0, 1), repeat=self.N):
            E = np.kron(np.diag(S), np.eye(self.n))
            out.append((S, np.block([[self.F + self.G @ E, self.G @ (I - E)], [self.Psi @ E, self.Psi @ (I - E)]])))
        return out

    def q(self, i: int, sigma: float) -> np.ndarray:
        """``q_i(z) = |eps_i|^2 - sigma^2 |e_i|^2`` as a (2d, 2d) matrix."""
        d, n = self.F.shape[0], self.n
        sel = np.zeros((n, d))
        sel[:, i * n : (i + 1) * n] = np.eye(n)
        eps = np.hstack([sel, -sel])
        err = np.hstack([self.C[i * n : (i + 1) * n], self.D[i * n : (i + 1) * n]])
        return eps.T @ eps - sigma**2 * (err.T @ err)

    def innovation(self, J: np.ndarray, i: int) -> np.ndarray:
        """The map ``z -> xi_i+ - Psi_i xi_i`` under pattern J, (n, 2d)."""
        d, n = self.F.shape[0], self.n
        rows = slice(i * n, (i + 1) * n)
        out = J[rows].copy()
        out[:, :d] -= self.Psi[rows, :]
        return out


@dataclass(frozen=True)
class StaticCertificate:
    """What :func:`static_certificate` found for the static rule at ``sigma``."""

    sigma: float
    proven: bool  # a certificate at sigma, checked by numpy
    margin: float | None  # the largest eigenvalue of the worst inequality (< 0 when proven)
    sigma_star: float | None  # the largest sigma with a certificate (None: not searched)
    miet_steps: int | None  # guaranteed steps between one agent's broadcasts (None: not proven)
    P: np.ndarray | None = None  # V = z'Pz
    kappa: float | None = None  # V(z+) - V(z) <= margin |z|^2 + kappa floor^2 on every step

    def as_dict(self) -> dict[str, object]:
        return {
            "sigma": self.sigma,
            "proven": self.proven,
            "margin": self.margin,
            "sigma_star": self.sigma_star,
            "miet_steps": self.miet_steps,
            "kappa": self.kappa,
        }


def _solve(loop: TriggeredLoop, sigma: float) -> tuple[np.ndarray, float, list[np.ndarray]] | None:
    """``(P, margin, tau per pattern)`` of a checked certificate at ``sigma``, or None."""
    import cvxpy as cp  # 0.8 s to import: only when a certificate is wanted

    modes = loop.modes()
    dz = 2 * loop.F.shape[0]
    q_fire = [loop.q(i, sigma) for i in range(loop.N)]
    q_hold = [loop.q(i, sigma * math.sqrt(1 + FLOOR_SLACK)) for i in range(loop.N)]
    P = cp.Variable((dz, dz), symmetric=True)
    taus = [cp.Variable(loop.N, nonneg=True) for _ in modes]
    cons = [P >> np.eye(dz)]
    for (S, J), tau in zip(modes, taus, strict=True):
        M = J.T @ P @ J - P + sum(tau[i] * (q_fire[i] if S[i] else -q_hold[i]) for i in range(loop.N))
        cons.append((M + M.T) / 2 << -np.eye(dz))
    try:
        with warnings.catch_warnings():  # "may be inaccurate": the check below decides
            warnings.simplefilter("ignore")
            cp.Problem(cp.Minimize(0), cons).solve(solver=cp.SCS, max_iters=SCS_ITERS, eps_abs=1e-6, eps_rel=1e-6)
    except cp.error.SolverError:
        return None
    if P.value is None or any(t.value is None for t in taus):
        return None
    # the solver's answer is a candidate; the certificate is what numpy confirms
    Pv = (P.value + P.value.T) / 2
    if np.linalg.eigvalsh(Pv).min() <= 0:
        return None
    tv = [np.maximum(np.asarray(t.value, dtype=float), 0.0) for t in taus]
    margin = -np.inf
    for (S, J), t in zip(modes, tv, strict=True):
        M = J.T @ Pv @ J - Pv + sum(t[i] * (q_fire[i] if S[i] else -q_hold[i]) for i in range(loop.N))
        margin = max(margin, float(np.linalg.eigvalsh((M + M.T) / 2).max()))
    return (Pv, margin, tv) if margin < VERIFY_TOL else None


def _kappa(taus: list[np.ndarray]) -> float:
    """The floor's term: ``|eps_i| <= sigma |e_i| + f`` gives ``q_i(sigma_c) <= (1 + 1/c) f^2``."""
    return (1 + 1 / FLOOR_SLACK) * max(float(t.sum()) for t in taus)


def _miet_steps(
    loop: TriggeredLoop, P: np.ndarray, margin: float, taus: list[np.ndarray], floor: float, z0: np.ndarray
) -> int:
    """Guaranteed steps between two broadcasts of one agent, from ``z0`` (module docstring)."""
    if floor <= 0:
        return 1
    modes = loop.modes()
    # V falls by >= |m| |z|^2 - kappa f^2 each step (m: the checked margin): it can rise only
    # where |z|^2 <= kappa f^2 / |m|, and from there to at most lam_max(P) kappa f^2 / |m| + kappa f^2
    kf2 = _kappa(taus) * floor**2
    v_max = max(float(z0 @ P @ z0), np.linalg.eigvalsh(P).max() * kf2 / -margin + kf2)
    w, U = np.linalg.eigh(P)
    P_inv_half = U @ np.diag(w**-0.5) @ U.T
    best = math.inf
    for i in range(loop.N):
        nu = math.sqrt(v_max) * max(float(np.linalg.norm(loop.innovation(J, i) @ P_inv_half, 2)) for _, J in modes)
        if nu == 0:
            continue
        rows = slice(i * loop.n, (i + 1) * loop.n)
        Psi_i, power, grown, l = loop.Psi[rows, rows], np.eye(loop.n), 0.0, 0
        while grown <= floor and l < 10**6:
            grown += float(np.linalg.norm(power, 2)) * nu
            power = Psi_i @ power
            l += 1
        best = min(best, l)
    return max(1, int(best)) if math.isfinite(best) else 1


def _sigma_star(loop: TriggeredLoop, sigma: float, at_sigma: bool) -> float:
    """The largest sigma with a certificate, to :data:`BISECT_REL` (0: none from 1e-3 up;
    :data:`SIGMA_CAP`: every sigma up to it); ``at_sigma``: whether ``sigma`` has one."""
    lo, hi = (sigma, SIGMA_CAP) if at_sigma else (1e-3, sigma)
    if at_sigma and _solve(loop, SIGMA_CAP) is not None:
        return SIGMA_CAP
    if not at_sigma and (sigma <= lo or _solve(loop, lo) is None):
        return 0.0
    while hi / lo > 1 + BISECT_REL:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if _solve(loop, mid) is not None else (lo, mid)
    return lo


def static_certificate(
    loop: TriggeredLoop, sigma: float, floor: float, z0: np.ndarray, search: bool = False
) -> StaticCertificate:
    """The certificate at ``sigma`` (and, with ``search``, sigma* by bisection on a log scale)."""
    found = _solve(loop, sigma)
    star = _sigma_star(loop, sigma, found is not None) if search else None
    if found is None:
        return StaticCertificate(sigma, False, None, star, None)
    P, margin, taus = found
    miet = _miet_steps(loop, P, margin, taus, floor, z0)
    return StaticCertificate(sigma, True, margin, star, miet, P, _kappa(taus))


def scenario_certificate(sc: Scenario, strategy: Strategy, search: bool = False) -> StaticCertificate | str:
    """The static rule's certificate for the scenario's loop, or why none is computed (a
    sentence: the rule, a ``miet``, the game, or the size puts it out of reach)."""
    tr = sc.trigger
    if tr.rule != "static":
        return "an agent may stay silent longer and hold older values (the certificate is for the static rule only)"
    if tr.miet_steps(sc.dt) > 1:
        return f"trigger.miet = {tr.miet:g} s forces silences the every-step certificate does not cover"
    if sc.game.type != "graphical":
        return "the certificate covers graphical games (a zero-sum game's agents hold other values)"
    d = 2 * sc.N * sc.n
    if sc.N > PETC_MAX_AGENTS or d > PETC_MAX_DIM:
        return (
            f"not computed for {sc.N} agents of {sc.n} states: one matrix inequality of size 2 N n = {d} "
            f"per firing pattern (2^N = {2**sc.N}); up to {PETC_MAX_AGENTS} agents and size {PETC_MAX_DIM}"
        )
    game = game_of(sc)
    assert isinstance(game, GraphicalGame)
    loop = TriggeredLoop.of(game, strategy, sc.dt, tr.predict == "model")
    x_ref = np.asarray(sc.reference.value_at(0.0)[0], dtype=float)
    xi0 = np.concatenate([np.asarray(a.x0, dtype=float) - x_ref for a in sc.agents])
    # every agent starts holding everybody's initial state: eps = 0
    return static_certificate(loop, tr.sigma, tr.floor, np.concatenate([xi0, xi0]), search=search)
