"""Who a process hosts and who hears whom around it: fixed for the run, computed once."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hanes_agents.agent import build_plant
from hanes_agents.scenario import Scenario


class Topology:
    """The hosted agents (index order) and their links to the others."""

    def __init__(self, sc: Scenario, ids: Sequence[str]):
        self.idx = sorted(sc.index(a) for a in ids)
        self.idx_arr = np.array(self.idx, dtype=np.int32)
        self.ids = [sc.agents[i].id for i in self.idx]
        self.hosted = set(self.idx)
        self.host_id = self.ids[0]  # names this process's keys (step messages, rows, records)
        self.plant = build_plant(sc)
        uses = self.plant.uses
        self.in_nb = {i: [int(j) for j in self.plant.in_links(i)] for i in self.idx}
        self.out_nb = {i: [int(j) for j in np.flatnonzero(uses[:, i])] for i in self.idx}
        remote = {j for i in self.idx for j in self.in_nb[i] + self.out_nb[i]} - self.hosted
        self.remote_ids = {sc.agents[j].id: j for j in sorted(remote)}  # neighbours in other processes
        self.remote_in = {sc.agents[j].id for i in self.idx for j in self.in_nb[i]} - set(self.ids)
        # the remote agents that listen to ours (a lockstep process keeps at most its lead window ahead of them)
        self.remote_out = {sc.agents[j].id for i in self.idx for j in self.out_nb[i]} - set(self.ids)
        self.others = [sc.agents[j].id for j in range(sc.N) if j not in self.hosted]
        self.names = [a.id for a in sc.agents]  # every agent's id, in index order
        self.id_index = {a: i for i, a in enumerate(self.names)}
        self.row_of = {i: q for q, i in enumerate(self.idx)}  # agent index -> its row in the group
        self.listeners = {j: [i for i in self.idx if j in self.in_nb[i]] for j in range(sc.N)}
        # remote sender -> its (j, i) links to our agents
        self.remote_links: dict[str, list[tuple[int, int]]] = {}
        for i in self.idx:
            for j in self.in_nb[i]:
                if j not in self.hosted:
                    self.remote_links.setdefault(sc.agents[j].id, []).append((j, i))
        # hosted senders with hosted listeners: their messages go through memory
        self.local_senders = [q for q, j in enumerate(self.idx) if self.listeners[j]]
