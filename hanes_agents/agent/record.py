"""The per-step record of every agent, declared once.

Each field of :class:`StepRecord` is one series that a step writes for each agent: an
array ``(K, G, *shape)`` over the run's K steps and a group's G agents.  Its metadata
(:class:`Field`) says its shape in the scenario's dimensions, its dtype, what a step
without data holds, and whether a message carrying it must be finite.  Every part that
allocates, sends, checks, collects or shows the record (the group, the agent process's
rows, telemetry and result, their message schema, the launcher's checkpoints and
assembly, :class:`~hanes_agents.simulate.SimResult`, the recorder's series) reads the
fields from here, so a new series is declared here and computed in
:meth:`~hanes_agents.agent.Group.control` (and :meth:`~hanes_agents.agent.Group.coast`),
and nowhere else.

Dimensions: ``n`` states and ``m`` inputs.  ``m`` is padded: every agent's value has the
scenario's m inputs, of which its own are the first m_i (``Agent.m_own``) and the rest
zero, so the record is one array over agents; :meth:`Field.own_dims` is an agent's own part.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hanes_agents.scenario import Agent, Scenario


class Sizes(Protocol):
    """What has the record's dimensions: a scenario, a telemetry layout."""

    @property
    def n(self) -> int: ...

    @property
    def m(self) -> int: ...


@dataclass(frozen=True)
class Field:
    """One recorded series: per step and agent, an array of ``shape`` (names of the scenario's
    dimensions, ``n`` states and ``m`` inputs)."""

    name: str
    shape: tuple[str, ...]
    dtype: type
    fill: float | int | bool  # what a step without data holds
    finite: bool = False  # a message carrying it is refused unless every value is finite
    critic: bool = False  # recorded only when the gains come from the critic
    piecewise: bool = False  # constant between samples (a zero-order hold, a mode): drawn as steps
    doc: str = ""

    def dims(self, sc: Sizes) -> tuple[int, ...]:
        """The shape of one agent's value at one step."""
        size = {"n": sc.n, "m": sc.m}
        return tuple(size[d] for d in self.shape)

    def own_dims(self, agent: Agent) -> tuple[int, ...]:
        """The shape of ``agent``'s own part of its value: its first m_i inputs (``m_own``) of
        the padded m, every state."""
        size = {"n": agent.n, "m": agent.m_own}
        return tuple(size[d] for d in self.shape)

    @property
    def kind(self) -> str:
        """numpy dtype kinds a message's array of this field may have (for the schema's checks)."""
        kind = np.dtype(self.dtype).kind
        return "iu" if kind in "iu" else kind  # an integer field takes either signedness


def _meta(shape: tuple[str, ...], dtype: type, fill: float | int | bool, doc: str, **flags: bool) -> dict[str, Any]:
    """A record field's metadata (read into :data:`FIELDS`)."""
    return {"record": (shape, dtype, fill, doc, flags)}


@dataclass
class StepRecord:
    """Every recorded series, ``(K, G, *shape)`` each (``P_hat`` is ``None`` without a critic)."""

    x: np.ndarray = field(metadata=_meta(("n",), np.float64, np.nan, "state after the step's jumps", finite=True))
    u: np.ndarray = field(
        metadata=_meta(("m",), np.float64, np.nan, "control applied over the step", finite=True, piecewise=True)
    )
    e: np.ndarray = field(metadata=_meta(("n",), np.float64, np.nan, "local error from the held neighbour values"))
    V: np.ndarray = field(metadata=_meta((), np.float64, np.nan, "value V_i at the error"))
    mode: np.ndarray = field(
        metadata=_meta((), np.int8, 0, "0 normal, 1 emergency (a needed in-neighbour is lost)", piecewise=True)
    )
    broadcast: np.ndarray = field(metadata=_meta((), np.bool_, False, "whether the agent published its state"))
    P_hat: np.ndarray | None = field(
        metadata=_meta(("n", "n"), np.float64, np.nan, "the critic's estimate of P_i", critic=True)
    )

    @classmethod
    def allocate(cls, sc: Scenario, steps: int, agents: int, *, blank: bool) -> StepRecord:
        """Arrays for ``steps`` steps of ``agents`` agents: each field's ``fill`` (``blank``:
        no data yet), else zeros (a group writes every step it computes)."""
        return cls.of(
            {
                f.name: np.full(shape, f.fill, dtype=f.dtype) if blank else np.zeros(shape, dtype=f.dtype)
                for f, shape in cls.shapes(sc, steps, agents)
            }
        )

    @staticmethod
    def shapes(sc: Scenario, steps: int, agents: int) -> list[tuple[Field, tuple[int, ...]]]:
        """Each field a run of ``sc`` records, with its array's shape over ``steps`` and ``agents``."""
        return [(f, (steps, agents, *f.dims(sc))) for f in fields_of(sc)]

    @classmethod
    def of(cls, arrays: Mapping[str, np.ndarray]) -> StepRecord:
        """A record of these arrays (a field left out is one this run does not record)."""
        return cls(**{f.name: arrays.get(f.name) for f in FIELDS})  # type: ignore[arg-type]  # P_hat alone may be None

    def arrays(self) -> dict[str, Any]:
        """Every field by name, ``None`` for one this run does not record: the keywords of a
        record's constructor (``SimResult(**rec.arrays(), t=...)``)."""
        return {f.name: getattr(self, f.name) for f in FIELDS}

    def series(self) -> dict[str, np.ndarray]:
        """The fields recorded in this run, by name (``P_hat`` only with a critic)."""
        return {name: a for name, a in self.arrays().items() if a is not None}

    def rows(self, s0: int, s1: int) -> dict[str, np.ndarray]:
        """Steps ``s0 .. s1 - 1`` of every agent, ``(s1 - s0, G, *shape)`` views."""
        return {name: a[s0:s1] for name, a in self.series().items()}

    def of_agent(self, q: int) -> dict[str, np.ndarray]:
        """Every step of agent column ``q``, ``(K, *shape)`` copies."""
        return {name: a[:, q].copy() for name, a in self.series().items()}

    def put(self, steps: slice, col: int, values: Mapping[str, np.ndarray], q: int | None = None) -> None:
        """Write ``values`` (a field's array by name; with ``q``, that agent column of each)
        into agent column ``col`` at ``steps``.  A field absent from ``values`` is left alone."""
        for name, a in self.series().items():
            if name in values:
                v = values[name]
                a[steps, col] = v if q is None else v[:, q]

    def blank_from(self, k: int) -> None:
        """Steps ``k ..`` hold no data (the run ended before them)."""
        for f in FIELDS:
            a = getattr(self, f.name)
            if a is not None:
                a[k:] = f.fill


def _declared(f: dataclasses.Field) -> Field:
    shape, dtype, fill, doc, flags = f.metadata["record"]
    return Field(f.name, shape, dtype, fill, doc=doc, **flags)


# the record's fields, in declaration order (a subclass such as SimResult adds fields that are not the record's)
FIELDS: tuple[Field, ...] = tuple(_declared(f) for f in dataclasses.fields(StepRecord))


def fields_of(sc: Scenario) -> tuple[Field, ...]:
    """The fields a run of ``sc`` records (``P_hat`` only with a critic)."""
    return tuple(f for f in FIELDS if not f.critic or sc.game.gain_source == "critic")
