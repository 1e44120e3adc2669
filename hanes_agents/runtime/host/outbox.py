"""What an agent process sends about its steps: telemetry records, row batches, progress.

Every completed step is in the process's spool file at once (:mod:`hanes_agents.runtime.spool`).
Rows also go to the launcher in batches (``host/<id>/rows``, about once a second, and before
anything ends the process early), so a run that fails keeps its data
(:mod:`hanes_agents.runtime.checkpoints`).  Telemetry rows go to the recorder every
``TELEMETRY_PERIOD_S`` (one record per process, not per step: :mod:`.telemetry`).
"""

from __future__ import annotations

import time

import numpy as np

from hanes_agents.agent import Group
from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.clock import StepClock
from hanes_agents.runtime.host.errors import Halted, NonFinite
from hanes_agents.runtime.host.fates import MessageFates
from hanes_agents.runtime.host.orders import LauncherOrders
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.spool import SpoolWriter
from hanes_agents.runtime.telemetry import RecordLayout
from hanes_agents.scenario import Scenario
from hanes_bus import codec

CHECKPOINT_S = 1.0  # how often the completed rows go to the launcher
TELEMETRY_PERIOD_S = 0.02  # how often the telemetry rows go to the recorder (a live viewer redraws at ~30 Hz)


class Outbox:
    """The rows not yet sent, to the launcher and to the recorder."""

    def __init__(
        self,
        sc: Scenario,
        topo: Topology,
        bus: HostBus,
        fates: MessageFates,
        orders: LauncherOrders,
        clock: StepClock,
        telemetry: bool,
        spool: SpoolWriter | None = None,
    ):
        self.sc, self.topo, self.bus, self.fates, self.orders, self.clock = sc, topo, bus, fates, orders, clock
        self.telemetry = telemetry
        self.spool = spool  # the record's file: marked complete to each step as it is done
        self.layout = RecordLayout.of(sc, topo.plant)  # of its telemetry records
        self.tel_rows: list[np.ndarray] = []  # telemetry rows not yet sent (steps tel_first ..)
        self.tel_first = 0
        self.tel_sent_at = time.monotonic()
        self.rows_from = 0  # the first completed row not yet sent to the launcher
        self.rows_sent_at = time.monotonic()
        self.rows_final = False  # the last batch was sent (the process is stopping)
        self.rows_seq = 0

    def start_at(self, k0: int) -> None:
        """The first step this process computes."""
        self.rows_from, self.clock.done_to = k0, k0 - 1
        if self.spool is not None:
            self.spool.begin(k0)

    def step_done(self, grp: Group, k: int) -> None:
        """Step k is computed (or coasted): check it is finite, record it, maybe send a batch of rows."""
        if bad := grp.nonfinite(k):
            raise NonFinite([self.topo.ids[q] for q in bad], k, self.sc.dt)
        self.clock.done_to = k
        if self.spool is not None:
            self.spool.done(k)
        if self.telemetry:
            self.record(grp, k)
        halt = self.orders.halt_at
        if halt is not None and k >= halt:
            raise Halted(f"halted by the launcher after step {k} (another agent stopped the run at step {halt})")
        if time.monotonic() - self.rows_sent_at > CHECKPOINT_S:
            self.checkpoint(grp)

    def record(self, grp: Group, k: int) -> None:
        """Step k's row of every hosted agent, for ``hanes record``: kept, and sent with the
        rows before it every ``TELEMETRY_PERIOD_S``."""
        if self.tel_rows and k != self.tel_first + len(self.tel_rows):  # not the next step: a record holds a run
            self.send_telemetry()
        if not self.tel_rows:
            self.tel_first = k
        held, held_step = grp.held_slots()  # what step k's errors were made of
        self.tel_rows.append(self.layout.pack_step(grp.rec, k, np.full(grp.G, time.time()), held, held_step))
        if k >= self.sc.steps - 1 or time.monotonic() - self.tel_sent_at >= TELEMETRY_PERIOD_S:
            self.send_telemetry()

    def send_telemetry(self) -> None:
        """The telemetry rows kept so far, in one record (steps first .. first + S - 1), with the
        messages dropped and delayed since the last one."""
        self.tel_sent_at = time.monotonic()
        if not self.tel_rows:
            return
        assert self.bus.record_pub is not None  # declared whenever telemetry is on
        first, S = self.tel_first, len(self.tel_rows)
        drops, delays = self.fates.take_reports()
        body = {"ids": self.topo.ids, "first": first, "rows": np.stack(self.tel_rows), "drops": drops, "delays": delays}
        # a record numbers the steps it holds: sequence number first + 1 for step first, so that
        # a restart's gap shows as missing steps and a resent step as a duplicate
        data = codec.encode("record", self.topo.host_id, first + 1, first + S - 1, (first + S - 1) * self.sc.dt, body)
        self.bus.record_pub.put(data)
        self.tel_rows = []

    def checkpoint(self, grp: Group, final: bool = False) -> None:
        """Send the rows completed since the last batch (``final``: the process is stopping)."""
        if self.telemetry:
            self.send_telemetry()  # whenever the rows go out, the telemetry goes with them
        s0, s1 = self.rows_from, self.clock.done_to + 1
        self.rows_sent_at = time.monotonic()
        if s1 <= s0 and not final:
            return
        s1 = max(s1, s0)
        body = {"ids": self.topo.ids, "first": min(s0, self.sc.steps - 1), "final": final, **grp.rec.rows(s0, s1)}
        self.rows_seq += 1
        self.rows_final = final
        data = codec.encode("rows", self.topo.host_id, self.rows_seq, max(0, s1 - 1), (s1 - 1) * self.sc.dt, body)
        self.bus.rows_pub.put(data)
        self.rows_from = s1

    def status(self, grp: Group, k: int) -> None:
        """Progress for the launcher: this host's step and message counts so far."""
        body = {"agents": self.topo.ids, "sent": grp.links_sent, "dropped": self.fates.link.dropped}
        self.bus.send(self.topo.ids[0], "status", "progress", k, body)
