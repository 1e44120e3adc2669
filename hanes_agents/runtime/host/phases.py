"""The group's phases that tell the recording something: mode switches, jumps, coasted steps.

Shared by the lockstep and real-time loops: each phase runs on the group, and what it
produced goes out as events of the agent it concerns.
"""

from __future__ import annotations

import numpy as np

from hanes_agents.agent import Group
from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.peers import Peers
from hanes_agents.runtime.host.topology import Topology


def before_send(grp: Group, k: int, peers: Peers, topo: Topology, bus: HostBus) -> np.ndarray:
    """Phases 0-2 and their events: who broadcasts at step k.  On a quiet step (nobody gone,
    nothing discrete can happen: ``Group.quiet_phases``) in one call."""
    bc = None if peers.gone else grp.quiet_phases(k)
    if bc is None:  # something discrete may happen before the send (and be told)
        network(grp, k, peers, topo, bus)
        jump(grp, k, bus)
        return grp.broadcast(k)
    declines(grp, bus)  # the last step's crossing may have declined a jump
    return bc


def network(grp: Group, k: int, peers: Peers, topo: Topology, bus: HostBus) -> None:
    """Phase 0: tell the group who is gone, publish its mode switches."""
    grp.set_gone([topo.id_index[a] for a in peers.gone] if peers.gone else ())
    for sw in grp.network(k):
        bus.send(sw["agent"], "event", "mode", k, sw)


def jump(grp: Group, k: int, bus: HostBus) -> None:
    """Phase 1, and its events: the jumps and the scheduled disturbances applied at step k."""
    n_ev = len(grp.events)
    for jp in grp.jump(k):
        bus.send(jp["agent"], "event", "jump", k, jp)
    for ev in grp.events[n_ev:]:
        bus.send(ev["agent"], "event", "scheduled", k, ev)
    declines(grp, bus)


def declines(grp: Group, bus: HostBus) -> None:
    """The jump decisions that chose to flow since the last step (a step's crossing may decline)."""
    for d in grp.take_declines():
        bus.send(d["agent"], "event", "declined", int(d["step"]), d)


def coast(grp: Group, k: int, bus: HostBus) -> None:
    """A step the process missed (paused, or catching up): the plant flows with the last
    control, and the step's scheduled disturbances still hit it (and are announced)."""
    n_ev = len(grp.events)
    grp.coast(k)
    for ev in grp.events[n_ev:]:
        bus.send(ev["agent"], "event", "scheduled", k, ev)
