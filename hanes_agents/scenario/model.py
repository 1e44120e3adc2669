"""Validated scenario: immutable dataclasses produced by :mod:`hanes_agents.scenario.loader`.

Everything downstream (solvers, simulator, agent processes) reads these objects, never
the raw TOML.  Arrays are float64 numpy arrays; agent references are indices into
``Scenario.agents`` (the file order).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from hanes_bus.faults import FaultModel

ROLES = ("leader", "follower", "pursuer", "evader")
GAME_TYPES = ("graphical", "zero_sum")
SOLVERS = ("decoupled", "coupled", "exact", "saddle", "fixed", "cooperative", "local_nash", "neighbour_nash")
GAIN_SOURCES = ("solver", "critic")
REFERENCE_KINDS = ("constant", "sinusoid", "damped_cosine", "generator")
PRIORITIES = ("jump", "flow")
DECISIONS = ("worst", "mean", "always", "choose")
TIMINGS = ("sample", "crossing")
TRIGGER_RULES = ("periodic", "static", "dynamic")
PREDICTIONS = ("hold", "model")
EVENT_KINDS = ("jump", "disturbance")
CONSTRAINT_LEVELS = ("agent", "pair", "global")
CONSTRAINT_KINDS = ("threshold", "max_gap", "value_budget")
CONSTRAINT_SETS = ("jump", "flow")


@dataclass(frozen=True)
class Agent:
    """One agent: dynamics ``x' = A x + B u``, costs, role and initial state."""

    id: str
    role: str
    A: np.ndarray  # (n, n)
    B: np.ndarray  # (n, m)
    x0: np.ndarray  # (n,)
    Q: np.ndarray  # (n, n) symmetric PSD: weight on the agent's local error
    R: np.ndarray  # (m, m) symmetric, nonsingular; negative definite for maximisers
    R_others: Mapping[int, np.ndarray] = field(default_factory=dict)  # R_ij keyed by agent index j
    jump_weight: float = 0.0  # P_i in the paper's jump cost P_i ||e_i(t_k^+)||^2
    # m_i, the inputs the agent was given; B, R and R_others are padded to the scenario's m
    # (zero columns of B, an identity block of R), so inputs m_i.. are exactly zero.
    inputs: int | None = None

    @property
    def sign(self) -> int:
        """+1 for a minimiser, -1 for a maximiser (evaders in the zero-sum game)."""
        return -1 if self.role == "evader" else 1

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """The scenario's input width (B's columns); the agent's own inputs are :attr:`m_own`."""
        return self.B.shape[1]

    @property
    def m_own(self) -> int:
        """m_i: the inputs the scenario gave this agent (the first m_i of its m)."""
        return self.m if self.inputs is None else self.inputs


@dataclass(frozen=True)
class Graph:
    """Communication graph. ``adjacency[i, j] = a_ij > 0`` when agent i receives from agent j.

    ``pinning[i] = g_i`` is the weight with which agent i sees the reference (the
    virtual node 0).  Leaders are pinned (default 1); their own in-edges are kept in
    ``adjacency`` as given but do not enter their error (paper eq. 5).
    """

    adjacency: np.ndarray  # (N, N), zero diagonal, non-negative
    pinning: np.ndarray  # (N,), non-negative


@dataclass(frozen=True)
class Reference:
    """Leader reference ``x_0(t) = r(t) * vector`` with ``r`` from a named family, or a node
    with the agents' dynamics.

    constant:       r = value
    sinusoid:       r = offset + amplitude * sin(omega t + phase)
    damped_cosine:  r = offset + amplitude * exp(-decay t) * cos(omega t + phase)
    generator:      x_0' = A x_0 from x_0(0) = ``x0``, A the agents' common drift: the command
                    generator of the cooperative-control literature, x_0(t) = expm(A t) x0
                    (exactly the reference the graphical game's error dynamics assume)
    """

    kind: str = "constant"
    value: float = 0.0
    amplitude: float = 0.0
    omega: float = 0.0
    phase: float = 0.0
    decay: float = 0.0
    offset: float = 0.0
    vector: np.ndarray = field(default_factory=lambda: np.ones(1))  # (n,)
    feedforward: bool = True  # leaders add u_ff with B u_ff = x0' - A x0 (least squares)
    A: np.ndarray | None = None  # generator: the drift (n, n)
    x0: np.ndarray | None = None  # generator: x_0(0) (n,)

    def r(self, t: float) -> tuple[float, float]:
        """Scalar profile and its time derivative at ``t`` (not for a generator: it is a vector)."""
        if self.kind == "generator":
            raise ValueError("a generator reference has no scalar profile; use value_at")
        if self.kind == "constant":
            return self.value, 0.0
        if self.kind == "sinusoid":
            w = self.omega * t + self.phase
            return self.offset + self.amplitude * math.sin(w), self.amplitude * self.omega * math.cos(w)
        w = self.omega * t + self.phase
        env = self.amplitude * math.exp(-self.decay * t)
        return self.offset + env * math.cos(w), -env * (self.decay * math.cos(w) + self.omega * math.sin(w))

    def value_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(x_0(t), x_0'(t))`` as (n,) vectors."""
        if self.kind == "generator":
            assert self.A is not None and self.x0 is not None  # the loader sets both
            last = self.__dict__.get("_last")
            if last is not None and last[0] == t:  # a step asks for its time several times
                return last[1].copy(), last[2].copy()
            x = expm(self.A * t) @ self.x0
            object.__setattr__(self, "_last", (t, x, self.A @ x))
            return x.copy(), self.A @ x
        r, dr = self.r(t)
        return r * self.vector, dr * self.vector


@dataclass(frozen=True)
class CoupledSolver:
    """Settings of the coupled fixed point (solver 2)."""

    relaxation: float = 0.5
    tol: float = 1e-12
    max_iter: int = 500


@dataclass(frozen=True)
class FixedGains:
    """Hand-set gains (solver ``fixed``): ``u_i = -k e_i`` with the paper's K_consensus / K_tracking."""

    consensus_gain: float = 0.8  # followers
    tracking_gain: float = 1.2  # leaders


@dataclass(frozen=True)
class CooperativeSolver:
    """Solver ``cooperative``: the coupling gain c (None: the smallest gain that the theorem
    guarantees, ``1 / (2 min Re lambda(M))``)."""

    c: float | None = None


@dataclass(frozen=True)
class Critic:
    """Online value-function estimation (the 'adaptive' part of HANES).

    ``rates[i]`` is the learning rate Gamma_i, ``discount`` the discount factor beta
    per second (1 = undiscounted), ``initial`` the initial critic P_hat_i = initial * I
    (the paper's gamma_base), ``epsilon`` the floor of P_hat's eigenvalues (it is projected
    onto P_hat >= epsilon I after every step).
    """

    rates: np.ndarray  # (N,)
    discount: float = 1.0
    initial: float = 0.5
    epsilon: float = 1e-3


@dataclass(frozen=True)
class Game:
    type: str = "graphical"
    solver: str = "decoupled"
    gain_source: str = "solver"
    # e(0)'s covariance in local_nash's and neighbour_nash's expected costs: "error" (I in error
    # coordinates) or "state" (what x0 - 1 x_ref ~ N(0, I) induces)
    covariance: str = "error"
    Q_team: np.ndarray | None = None  # (N n, N n) shared cost of the zero-sum team game
    coupled: CoupledSolver = field(default_factory=CoupledSolver)
    fixed: FixedGains = field(default_factory=FixedGains)
    cooperative: CooperativeSolver = field(default_factory=CooperativeSolver)
    critic: Critic | None = None


@dataclass(frozen=True)
class Constraint:
    """One constraint of the hierarchical flow/jump set design.

    level ``agent``  kind ``threshold``:   |x_i[c] - mu| <= band         (params: mu, band)
    level ``pair``   kind ``max_gap``:     |x_i[c] - x_j[c]| <= bound    for each neighbour j
    level ``global`` kind ``value_budget``: V_i(e_i) <= share * budget   (local share of sum_i V_i <= budget)

    ``set = "jump"``: the region where the condition holds belongs to the jump set D.
    ``set = "flow"``: the region where it holds is (part of) the flow set C; outside it,
    flowing is not allowed and a jump is forced.
    """

    level: str
    kind: str
    set: str
    params: Mapping[str, float]
    roles: tuple[str, ...] = ROLES


@dataclass(frozen=True)
class Hybrid:
    """Per-agent flow set C and jump set D, the jump map and the jump decision."""

    enabled: bool = True
    component: int = 0  # state component the threshold, the jump map and max_gap act on
    post_jump: tuple[float, float] = (0.3, 0.5)  # [sigma, sigma_bar]: the jump map draws x[c]^+ here
    dwell: float = 0.1  # minimum time between two jumps of one agent (Zeno guard)
    priority: str = "jump"  # in C and D at once: 'jump' lets the decision jump, 'flow' keeps flowing
    # eq. (17): jump if it pays in the worst case / on average over the draw, always, or
    # "choose": always jump in D, landing at the arg-inf of the post-jump cost (eq. 17 as written)
    decision: str = "worst"
    constraints: tuple[Constraint, ...] = ()
    # when a threshold jump set acts: "crossing" (the paper's), at the instant inside the step where
    # the flow reaches mu; "sample", at the first step whose sample lies in the band |x - mu| <= band
    timing: str = "crossing"


@dataclass(frozen=True)
class Trigger:
    """Event-triggered broadcasting (update-and-hold).

    periodic: broadcast every ``period`` steps.
    static:   broadcast when |x_i - x_hat_i| > sigma |e_i| + floor.
    dynamic:  internal eta with eta' = -lam eta + sigma |e_i|^2 - |x_i - x_hat_i|^2, eta(0) = eta0;
              broadcast when eta + theta (sigma |e_i|^2 - |x_i - x_hat_i|^2) < 0 and |x_i - x_hat_i| > floor.
    """

    rule: str = "periodic"
    period: int = 1
    sigma: float = 0.05
    floor: float = 1e-3
    lam: float = 1.0
    theta: float = 1.0
    eta0: float = 0.01
    miet: float = 0.0  # minimum inter-event time, s (time regularisation; 0: every step may broadcast)
    # what a receiver holds of a silent neighbour: "hold" its last value, or "model" the
    # value propagated by the neighbour's own drift, x_hat' = A_j x_hat (the sender runs the same
    # model of itself, so its measurement error is the gap to what the others predict)
    predict: str = "hold"

    def miet_steps(self, dt: float) -> int:
        """The minimum inter-event time in steps (at least 1: one broadcast per step at most)."""
        return max(1, math.ceil(self.miet / dt - 1e-9))


@dataclass(frozen=True)
class Event:
    """A scheduled event at time ``t`` (applied at step round(t / dt))."""

    t: float
    kind: str  # jump | disturbance
    agent: int  # agent index
    force: bool = True  # jump events: bypass the jump set and the decision (dwell still applies)
    dx: np.ndarray | None = None  # disturbance: added to the state


LEADER_POLICIES = ("hold", "extrapolate")


@dataclass(frozen=True)
class Emergency:
    """The network layer of triggering: lost neighbours and the emergency mode (docs/formulation.md §7).

    A neighbour is lost when its liveliness token vanishes (crash), when the lockstep barrier
    has waited ``stall`` wall seconds for it (pause), or when nothing from it -- state or
    heartbeat -- has passed the link for ``silence`` simulated seconds (outage, partition).
    """

    enabled: bool = True
    silence: float = 0.5  # s of simulated time
    # s of wall time (lockstep barrier); 1 s gave false losses on a loaded 2-core CI machine
    stall: float = 5.0
    leader: str = "hold"  # a lost leader's last value: hold | extrapolate


@dataclass(frozen=True)
class Scenario:
    name: str
    path: str  # file it was read from (for messages)
    dt: float
    t_final: float
    seed: int
    agents: tuple[Agent, ...]
    graph: Graph
    reference: Reference
    game: Game
    hybrid: Hybrid
    trigger: Trigger
    events: tuple[Event, ...]
    faults: FaultModel
    emergency: Emergency = field(default_factory=Emergency)
    tolerance: float = 0.05
    description: str = ""

    @property
    def N(self) -> int:
        return len(self.agents)

    @property
    def n(self) -> int:
        return self.agents[0].n

    @property
    def m(self) -> int:
        return self.agents[0].m

    @property
    def steps(self) -> int:
        """Number of samples K (t = 0, dt, ..., t_final)."""
        return round(self.t_final / self.dt) + 1

    def index(self, agent_id: str) -> int:
        for i, a in enumerate(self.agents):
            if a.id == agent_id:
                return i
        raise KeyError(agent_id)

    @property
    def leaders(self) -> np.ndarray:
        return np.array([a.role == "leader" for a in self.agents])

    def in_neighbours(self, i: int) -> list[int]:
        """Agents whose messages agent ``i`` uses (leaders use none: they track the reference)."""
        if self.game.type == "graphical" and self.agents[i].role == "leader":
            return []
        return [int(j) for j in np.flatnonzero(self.graph.adjacency[i])]
