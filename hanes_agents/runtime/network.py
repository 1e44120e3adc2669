"""The network layer of an agent process: message fates, lost neighbours, process faults.

Mixed into :class:`hanes_agents.runtime.host.Host`.  Decides each received message's fate with
the shared fault model, lands the copies due at a step, keeps the set of neighbours that
are gone (liveliness, a stalled barrier) for :meth:`Group.network`, carries out this
process's scheduled faults on itself, and catches up after it was stopped.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Sequence

import numpy as np

from hanes_agents.agent import Group
from hanes_agents.runtime.state import HostState, StateCopy
from hanes_bus.liveliness import alive_now

RECONNECT_S = 15.0  # after SIGCONT: how long to wait for the session to carry messages again
REJOIN_SLACK = 50  # steps: a gone sender this close behind is waited for again
FROZEN_S = 1.5  # a gap this long between two looks at the inbox (which wakes every 0.5 s): we were stopped


class PeerLost(RuntimeError):
    """A neighbour this host waits for disappeared (liveliness) or went silent."""


class NetworkLayer(HostState):
    def _fault(self, k: int) -> None:
        """A scheduled process fault at step k: announce it, then SIGKILL or SIGSTOP ourselves.

        The launcher sends SIGCONT after a pause and starts a restart's new process.
        """
        f = self.faults_at.pop(k, None)
        if f is None:
            return
        if self.grp is not None:
            self._checkpoint(self.grp)  # the launcher keeps our rows up to here, whatever follows
        body = {"agents": self.ids, "kind": f.kind, "t": f.t, "duration": f.duration, "wall": time.time()}
        self._send(self.ids[0], "status", "fault", k, body)  # for the launcher, which resumes or restarts us
        self._send(self.ids[0], "event", "fault", k, body)  # for the recording (cached)
        time.sleep(0.05)  # let Zenoh's thread send it
        os.kill(os.getpid(), signal.SIGSTOP if f.kind == "pause" else signal.SIGKILL)
        self.frozen = True  # SIGCONT: we are back

    def dmin_of(self, a: str) -> int:
        """The fewest whole steps any copy takes on remote sender a's links to our agents."""
        return min(self.link.min_delay(j, i) for j, i in self.remote_links[a])

    def _network(self, grp: Group, k: int) -> None:
        """Phase 0: tell the group who is gone, publish its mode switches."""
        grp.gone[:] = False
        for a in self.gone:
            grp.gone[self.id_index[a]] = True
        for sw in grp.network(k):
            self._send(sw["agent"], "event", "mode", k, sw)

    def _file(
        self,
        j: int,
        s: int,
        x: StateCopy,
        arrivals: dict[int | None, list],
        k: int,
        wall: float | None = None,
    ) -> None:
        """Decide the fate of agent j's message sent at step s on each of its links to our agents
        (j remote, or hosted here: its hosted listeners get it through memory, same fates).
        ``x``: see :data:`~hanes_agents.runtime.state.StateCopy`."""
        link = self.link
        for i in self.listeners[j]:
            if wall is None and link.is_trivial(j, i):  # lockstep on a perfect link: here, at once
                if x is not None:
                    link.count_trivial(j, i, s)
                    self.delays.append([j, i, s, 0.0])
                if s < k:
                    self.late += 1
                arrivals[s if s > k else k].append((self.row_of[i], j, s, x))
                continue
            d = link.decide(j, i, s, count=x is not None)
            if d.dropped:
                if x is not None:
                    self.drops.append([j, i, s])  # reported with this step's telemetry, keyed by send step
                continue
            if x is not None:  # for the recording: how long each state took on this link
                self.delays.extend([j, i, s, float(dl)] for dl in d.delays)
            for when, delay in zip(d.arrivals, d.delays, strict=True):  # one arrival and one delay per copy
                if wall is None:  # lockstep: at a step (a copy that is already late lands now)
                    if when < k:
                        self.late += 1
                    arrivals[max(when, k)].append((self.row_of[i], j, s, x))
                else:  # real time: released delay * period after it was sent
                    arrivals.setdefault(None, []).append((wall + delay * self.period, self.row_of[i], j, s, x))

    @staticmethod
    def _land(grp: Group, items: list, k: int) -> None:
        """Copies arriving at step k: every one is heard, the states are delivered."""
        if not items:
            return
        head = np.array([it[:3] for it in items], dtype=np.int64)  # (row, sender, send step) per copy
        rows, srcs = head[:, 0], head[:, 1]
        grp.hear(rows, srcs, k)
        st = [q for q, it in enumerate(items) if it[3] is not None]
        if st:
            if len(st) < len(items):
                head = head[st]
            grp.deliver(
                head[:, 0],
                head[:, 1],
                head[:, 2],
                np.array([items[q][3][0] for q in st]),  # the state
                np.array([items[q][3][1] for q in st], dtype=np.int64),  # the sender's jump count with it
                k,
            )

    def _mark_gone(self, agents: Sequence[str], why: str, k: int) -> None:
        for a in agents:
            if a not in self.gone:
                self.gone.add(a)
                self.since[a] = None
                self.gone_log.append({"agent": a, "step": k, "why": why, "wall": time.time()})

    def _resubscribe(self) -> None:
        """Declare the step and stop subscriptions again after this process was stopped.

        Measured: after a SIGSTOP longer than the lease, the session reconnects and its
        publishers and tokens work again, but the subscriptions to the other processes'
        step keys received nothing more; fresh declarations do.
        """
        self.fifo.resubscribe()
        if "_stop" not in self.host_subs:
            self.host_subs["_stop"] = self.session.declare_subscriber(self.keys.control("stop"), self.inbox.handler)

    async def _catch_up(self, grp: Group, k: int) -> int:
        """Lockstep, after this process was stopped: the others went on without us.

        The plant does not stop with its controller: coast (last control held, nothing
        sent) up to the step the in-neighbours are at now, then rejoin from there.
        """
        self.frozen = False
        self._resubscribe()
        # After a stop longer than the lease the router has dropped our session: Zenoh
        # reconnects by itself, which takes a moment; wait for fresh steps from a neighbour.
        t_resume = time.monotonic()
        deadline = t_resume + RECONNECT_S
        refreshed = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() - refreshed > 0.5:
                # our own lease ran out while we were stopped, so our session may have reported
                # everyone's token as gone; ask who is alive now
                alive = alive_now(self.session, self.keys, timeout=0.5)
                self.dead = {a for a in self.remote_ids if a not in alive}
                refreshed = time.monotonic()
            self._drain()
            ahead = [p.max_step for a, p in self.peers.items() if a in self.remote_links and a not in self.dead]
            # every live in-neighbour's messages reach us up to where we stand (they may be
            # waiting for us) or beyond: the backlog is in
            if ahead and min(ahead) >= k - 1 and time.monotonic() - t_resume > 0.3:
                break
            await self.inbox.wait(0.1)
        ahead = [p.max_step for a, p in self.peers.items() if a in self.remote_links and a not in self.dead]
        target = min(max(min(ahead) + 1, k) if ahead else k, self.sc.steps)
        for s_ in range(k, target):
            self._coast(grp, s_)
            self._step_done(grp, s_)
        for a, peer in self.peers.items():
            if a in self.remote_links:
                peer.buffer = [(s_, x) for s_, x in peer.buffer if s_ >= target - self.dmin.get(a, 0)]
                if a not in self.dead:
                    self.gone.discard(a)
                    self.since[a] = target - self.dmin.get(a, 0)
        grp.heard_at[:] = target
        self.gone_log.append(
            {
                "agent": ",".join(self.ids),
                "step": target,
                "why": f"resumed: coasted steps {k}..{target - 1}",
                "reconnect_s": time.monotonic() - t_resume,
            }
        )
        return target
