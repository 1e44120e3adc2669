"""The telemetry a process sends ``hanes record``: a float64 block of rows per step.

A record holds the steps ``first .. first + S - 1`` of its process, a row per step and
hosted agent (in the order of its ``ids``), an array (S, q, width).  Its columns are the
record's fields in use (:func:`hanes_agents.agent.fields_of`, in their declaration order in
:class:`~hanes_agents.agent.StepRecord`), then the columns only telemetry carries
(:data:`TELEMETRY_COLUMNS`); today::

    x (n) | u (m) | e (n) | V | mode | broadcast | P_hat (n n, critic only) | wall | held (D n) | held_step (D)

``held`` is what the agent holds of each in-neighbour slot (``Plant.nbr``, D slots; a
padded slot holds the agent itself and is not read), ``held_step`` the step at which that
value was sent (-1: nothing heard yet, the initial state), ``wall`` the time the step was
done (seconds since the epoch).  ``mode`` and ``broadcast`` (whether the agent broadcast
its state this step) are small integers, exact in float64.

Why one block of several steps, and not a message per step with a field per series: each
message costs the recorder a decode and a schema check, and each numpy array in it a NaN
check (some 80 us per message in all, measured with 16 agents a message); and each
message costs its process a Zenoh put.  A process sends its rows every 20 ms
(``host.TELEMETRY_PERIOD_S``), and whenever its rows go to the launcher.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from hanes_agents.agent import Field, Plant, StepRecord, build_plant, fields_of
from hanes_agents.scenario import Scenario

# the columns after the record's fields: name and per-agent shape (``D``: in-neighbour slots)
TELEMETRY_COLUMNS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("wall", ()),
    ("held", ("D", "n")),
    ("held_step", ("D",)),
)


@dataclass(frozen=True)
class RecordLayout:
    """The columns of one agent's row in a telemetry record."""

    n: int
    m: int
    slots: int  # in-neighbour slots D
    fields: tuple[Field, ...]  # the record's fields in use, in their order
    # per column, its per-agent shape and its span [start, stop) in the row (derived)
    shapes: dict[str, tuple[int, ...]] = field(init=False, repr=False, compare=False)
    spans: dict[str, tuple[int, int]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        size = {"n": self.n, "m": self.m, "D": self.slots}
        shapes = {f.name: f.dims(self) for f in self.fields}
        shapes.update({name: tuple(size[d] for d in dims) for name, dims in TELEMETRY_COLUMNS})
        spans, at = {}, 0
        for name, shape in shapes.items():
            spans[name] = (at, at + math.prod(shape))
            at = spans[name][1]
        object.__setattr__(self, "shapes", shapes)
        object.__setattr__(self, "spans", spans)

    @classmethod
    def of(cls, sc: Scenario, plant: Plant | None = None) -> RecordLayout:
        plant = build_plant(sc) if plant is None else plant
        return cls(sc.n, sc.m, int(plant.nbr.shape[1]), fields_of(sc))

    @property
    def width(self) -> int:
        return max(b for _, b in self.spans.values())

    @property
    def finite(self) -> tuple[tuple[int, int], ...]:
        """The column spans of the fields that must be finite (``Field.finite``: x and u; e and V
        may be infinite when a run diverges), adjacent ones merged into one."""
        out: list[tuple[int, int]] = []
        for f in self.fields:
            if f.finite:
                a, b = self.spans[f.name]
                if out and out[-1][1] == a:
                    a = out.pop()[0]
                out.append((a, b))
        return tuple(out)

    def pack(self, columns: Mapping[str, np.ndarray]) -> np.ndarray:
        """One record's block (q, width) from q agents' values of every column, by name
        (record fields (q, *shape), ``wall`` (q,), ``held`` (q, D, n), ``held_step`` (q, D))."""
        q = len(columns[self.fields[0].name])
        return np.concatenate(
            [np.asarray(columns[name], dtype=np.float64).reshape(q, -1) for name in self.spans], axis=1
        )

    def pack_step(
        self, rec: StepRecord, k: int, wall: np.ndarray, held: np.ndarray, held_step: np.ndarray
    ) -> np.ndarray:
        """Step k of a group's record ``rec``, (q, width), with the telemetry-only columns."""
        columns = {f.name: getattr(rec, f.name)[k] for f in self.fields}
        columns.update(wall=wall, held=held, held_step=held_step)
        return self.pack(columns)

    def unpack(self, block: np.ndarray) -> dict[str, np.ndarray]:
        """Views of ``block`` (..., q, width) by column name: each (..., q, *shape), e.g. x
        (..., q, n), V (..., q), broadcast (..., q), P_hat (..., q, n, n), held (..., q, D, n)."""
        lead = block.shape[:-1]
        return {name: block[..., a:b].reshape(*lead, *self.shapes[name]) for name, (a, b) in self.spans.items()}
