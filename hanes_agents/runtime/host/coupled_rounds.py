"""The Nash phase of an agent process: every process computes the gains of its own agents.

Solvers that need only the scenario run locally in every process (all get the same
gains).  The ``coupled`` solver iterates over the bus instead: each round, every process
updates the Riccati solutions of its own agents from its neighbours' last ones
(:func:`hanes_agents.nash.coupled_sweep`) and publishes them, all in one message on its
host key, until the largest change is below the tolerance.  (One message per agent and
round cost 4 processes of 256 agents a minute at N = 1024: each decoded 768 messages a
round.)
"""

from __future__ import annotations

import time

import numpy as np
import zenoh

from hanes_agents.nash import (
    Coupling,
    Monitor,
    Strategy,
    coupled_residuals,
    coupled_sweep,
    decoupled_riccati,
    graphical_game,
    local_gains,
    solve,
)
from hanes_agents.runtime.host.bus import HostBus
from hanes_agents.runtime.host.peers import Peers
from hanes_agents.runtime.host.topology import Topology
from hanes_agents.runtime.host.waiter import Waiter
from hanes_agents.scenario import Scenario
from hanes_bus import codec


class CoupledRounds:
    def __init__(self, sc: Scenario, topo: Topology, bus: HostBus, peers: Peers, waiter: Waiter):
        self.sc, self.topo, self.bus, self.peers, self.waiter = sc, topo, bus, peers, waiter

    async def solve(self, timeout: float) -> Strategy:
        sc = self.sc
        if sc.game.solver == "coupled" and sc.game.gain_source == "solver":
            return await self._coupled(timeout)
        return solve(sc, eigenvalues=False)

    async def _coupled(self, timeout: float) -> Strategy:
        sc, cfg, topo, of = self.sc, self.sc.game.coupled, self.topo, self.peers.of
        t0 = time.perf_counter()
        game = graphical_game(sc)
        coupling = Coupling(game)
        rows = np.asarray(topo.idx)
        P = decoupled_riccati(game).P  # round 0: every host computes all of it, identically
        P_ric = P.copy()
        needed = sorted({j for i in topo.idx for j in topo.in_nb[i]} - topo.hosted)
        others = topo.others
        nash_pub = self.bus.session.declare_publisher(
            self.bus.keys.host(topo.host_id, "nash"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        monitor = Monitor(
            "coupled iteration (distributed)",
            cfg.tol,
            hint=f"try a smaller game.coupled.relaxation (now {cfg.relaxation:g})",
        )

        async def await_round(r: int) -> None:
            """Until every other process's P of round r is here."""
            await self.waiter.wait(lambda: all(r in of[a].nash for a in others), f"nash round {r}", timeout)

        try:
            for r in range(1, cfg.max_iter + 1):
                P_new, P_ric_rows, delta, _ = coupled_sweep(game, coupling, P, P_ric, rows, cfg.relaxation)
                P_ric[rows] = P_ric_rows
                body = {"round": r, "ids": topo.ids, "P": P_new, "delta": float(delta.max(initial=0.0))}
                nash_pub.put(codec.encode("nash", topo.host_id, r, 0, 0.0, body))
                await await_round(r)
                P[rows] = P_new
                for j in needed:
                    P[j] = of[sc.agents[j].id].nash[r][0]
                worst = max([float(delta.max(initial=0.0))] + [of[a].nash[r][1] for a in others])
                for a in others:  # keep memory flat over hundreds of rounds
                    of[a].nash.pop(r - 1, None)
                if monitor.record(r, worst):
                    break
            else:
                raise monitor.not_converged(cfg.max_iter)
        finally:
            nash_pub.undeclare()
        K = local_gains(game, P)
        res = coupled_residuals(game, P)[rows]
        return Strategy(
            "coupled",
            True,
            K,
            P,
            float(res.max()),
            r,
            np.array([]),
            time.perf_counter() - t0,
            {"distributed": True, "contraction": monitor.contraction},
        )
