"""The parts a step loop works with, handed over in one frozen bundle (each still owns its state)."""

from __future__ import annotations

from dataclasses import dataclass

from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.clock import StepClock
from hanes_agents.runtime.host.fates import MessageFates
from hanes_agents.runtime.host.lanes import Lanes
from hanes_agents.runtime.host.orders import LauncherOrders
from hanes_agents.runtime.host.outbox import Outbox
from hanes_agents.runtime.host.peers import Peers
from hanes_agents.runtime.host.receive import Receiver
from hanes_agents.runtime.host.rejoin import Rejoin
from hanes_agents.runtime.host.self_faults import SelfFaults
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.host.waiter import Waiter


@dataclass(frozen=True)
class LoopParts:
    topo: Topology
    bus: HostBus
    receiver: Receiver
    peers: Peers
    lanes: Lanes
    fates: MessageFates
    outbox: Outbox
    waiter: Waiter
    faults: SelfFaults
    rejoin: Rejoin
    orders: LauncherOrders
    clock: StepClock
