"""A process's scheduled faults, carried out on itself: announce, then SIGKILL or SIGSTOP.

The launcher sends SIGCONT after a pause and starts a restart's new process.
"""

from __future__ import annotations

import os
import signal
import time

from hanes_agents.agent import Group
from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.clock import StepClock
from hanes_agents.runtime.host.outbox import Outbox
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.scenario import Scenario


class SelfFaults:
    def __init__(self, sc: Scenario, topo: Topology, bus: HostBus, outbox: Outbox, clock: StepClock):
        self.topo, self.bus, self.outbox, self.clock = topo, bus, outbox, clock
        # the hosted agents' process faults, by step
        self.at = {round(f.t / sc.dt): f for f in sc.faults.agent_faults if f.agent in topo.hosted}

    def carry_out(self, grp: Group, k: int) -> None:
        """A scheduled fault at step k: announce it, then stop or kill this process."""
        f = self.at.pop(k, None)
        if f is None:
            return
        self.outbox.checkpoint(grp)  # the launcher keeps our rows up to here, whatever follows
        ids = self.topo.ids
        body = {"agents": ids, "kind": f.kind, "t": f.t, "duration": f.duration, "wall": time.time()}
        self.bus.send(ids[0], "status", "fault", k, body)  # for the launcher, which resumes or restarts us
        self.bus.send(ids[0], "event", "fault", k, body)  # for the recording (cached)
        time.sleep(0.05)  # let Zenoh's thread send it
        os.kill(os.getpid(), signal.SIGSTOP if f.kind == "pause" else signal.SIGKILL)
        self.clock.frozen = True  # SIGCONT: we are back
