"""The telemetry a process sends ``hanes record``: a float64 block of rows per step.

A record holds the steps ``first .. first + S - 1`` of its process, a row per step and
hosted agent (in the order of its ``ids``), an array (S, q, width)::

    x (n) | u (m) | e (n) | V | mode | bc | wall | held (D n) | held_step (D) | P_hat (n n, critic only)

``held`` is what the agent holds of each in-neighbour slot (``Plant.nbr``, D slots; a
padded slot holds the agent itself and is not read), ``held_step`` the step at which that
value was sent (-1: nothing heard yet, the initial state), ``wall`` the time the step was
done (seconds since the epoch).  ``mode`` and ``bc`` (whether
the agent broadcast its state this step) are small integers, exact in float64.

Why one block of several steps, and not a message per step with a field per series: each
message costs the recorder a decode and a schema check, and each numpy array in it a NaN
check (some 80 us per message in all, measured with 16 agents a message); and each
message costs its process a Zenoh put.  A process sends its rows every 20 ms
(``host.TELEMETRY_PERIOD_S``), and whenever its rows go to the launcher.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hanes_agents.agent import Plant, build_plant
from hanes_agents.scenario import Scenario


@dataclass(frozen=True)
class RecordLayout:
    """The columns of one agent's row in a telemetry record."""

    n: int
    m: int
    slots: int  # in-neighbour slots D
    critic: bool

    @classmethod
    def of(cls, sc: Scenario, plant: Plant | None = None) -> RecordLayout:
        plant = build_plant(sc) if plant is None else plant
        return cls(sc.n, sc.m, int(plant.nbr.shape[1]), sc.game.gain_source == "critic")

    @property
    def spans(self) -> dict[str, tuple[int, int]]:
        """Each field's columns ``[start, stop)``."""
        n, m, D = self.n, self.m, self.slots
        widths = {"x": n, "u": m, "e": n, "V": 1, "mode": 1, "bc": 1, "wall": 1, "held": D * n, "held_step": D}
        if self.critic:
            widths["P_hat"] = n * n
        out, at = {}, 0
        for name, w in widths.items():
            out[name] = (at, at + w)
            at += w
        return out

    @property
    def width(self) -> int:
        return max(b for _, b in self.spans.values())

    @property
    def finite(self) -> tuple[int, int]:
        """Columns that must be finite (x and u; e and V may be infinite when a run diverges)."""
        return 0, self.n + self.m

    def pack(
        self,
        x: np.ndarray,
        u: np.ndarray,
        e: np.ndarray,
        V: np.ndarray,
        mode: np.ndarray,
        bc: np.ndarray,
        wall: np.ndarray,
        held: np.ndarray,
        held_step: np.ndarray,
        P_hat: np.ndarray | None = None,
    ) -> np.ndarray:
        """One record's block (q, width) from q agents' rows."""
        q = len(x)
        parts = [x, u, e, V[:, None], mode[:, None], bc[:, None], wall[:, None], held.reshape(q, -1), held_step]
        if self.critic:
            assert P_hat is not None  # a critic run records its estimates
            parts.append(P_hat.reshape(q, -1))
        return np.concatenate([np.asarray(p, dtype=np.float64).reshape(q, -1) for p in parts], axis=1)

    def unpack(self, block: np.ndarray) -> dict[str, np.ndarray]:
        """Views of ``block`` (..., q, width): x (..., q, n), u, e, V (..., q), mode, bc, wall,
        held (..., q, D, n), held_step (..., q, D), P_hat (..., q, n, n)."""
        lead = block.shape[:-1]
        out = {}
        for name, (a, b) in self.spans.items():
            v = block[..., a:b]
            if name in ("V", "mode", "bc", "wall"):
                v = v[..., 0]
            elif name == "held":
                v = v.reshape(*lead, self.slots, self.n)
            elif name == "P_hat":
                v = v.reshape(*lead, self.n, self.n)
            out[name] = v
        return out
