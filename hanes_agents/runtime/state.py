"""The shared state of the runtime's composed classes, declared once for the type checker.

:class:`~hanes_agents.runtime.host.Host` is composed of mixins (network layer, step
loops, rejoin, distributed Nash) and :class:`~hanes_agents.runtime.launcher.Launcher`
mixes in its children's handling; every mixin uses attributes and methods that only the
final class defines.  Every mixin derives from its family's state class, which declares
them: the attributes are only annotated (no values: the final classes' ``__init__`` and
``run`` set them), the methods are stubs.  Being the base of every mixin, the state class
comes after all of them in the composed class's MRO, so a stub never shadows the real
method.
"""

from __future__ import annotations

import asyncio
import subprocess
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from hanes_agents.agent import Group
from hanes_agents.scenario import Scenario
from hanes_bus import codec
from hanes_bus.bridge import AsyncInbox
from hanes_bus.faults import AgentFault
from hanes_bus.fifo import FifoInbox
from hanes_bus.keys import RunKeys
from hanes_bus.link import LinkLayer

if TYPE_CHECKING:  # these modules import this one (through their mixins): annotations only
    from hanes_agents.runtime.children import _Child
    from hanes_agents.runtime.host import Options, _Peer
    from hanes_agents.runtime.launcher import RunOptions
    from hanes_agents.runtime.messages import RunSchema
    from hanes_agents.runtime.prestart import ForkServer, WarmProcess

# What a step message carries for one broadcasting agent: its state, and its jump count then
# (so that a receiver can tell a value from after a jump); None for a heartbeat.
StateCopy = tuple[np.ndarray, int] | None


class HostState:
    """What :class:`~hanes_agents.runtime.host.Host`'s mixins share: its attributes, and the
    methods one part defines and another calls."""

    sc: Scenario
    opts: Options
    keys: RunKeys
    ids: list[str]  # the hosted agents, in index order
    idx: list[int]
    hosted: set[int]
    host_id: str
    in_nb: dict[int, list[int]]
    listeners: dict[int, list[int]]  # sender j -> the hosted agents that use its messages
    id_index: dict[str, int]
    row_of: dict[int, int]  # agent index -> its row in the group
    remote_ids: dict[str, int]
    remote_links: dict[str, list[tuple[int, int]]]  # remote sender -> its (j, i) links to our agents
    peers: dict[str, _Peer]
    since: dict[str, int | None]
    dmin: dict[str, int]
    dead: set[str]
    gone: set[str]
    gone_log: list[dict[str, Any]]
    faults_at: dict[int, AgentFault]
    link: LinkLayer
    decoder: codec.Decoder
    schema: RunSchema
    drops: list[list[int]]
    delays: list[list[float]]
    late: int
    period: float
    k_now: int
    first_step: int
    start_at: float | None
    frozen: bool
    grp: Group | None
    stats: dict[str, Any]
    # set when the run starts (Host.run)
    session: zenoh.Session
    inbox: AsyncInbox
    fifo: FifoInbox  # the step messages' channels
    host_subs: dict[str, zenoh.Subscriber[None]]

    def _coast(self, grp: Group, k: int) -> None:
        """A step the process missed (paused, or catching up): the plant flows with the last
        control, and the step's scheduled disturbances still hit it (and are announced)."""
        n_ev = len(grp.events)
        grp.coast(k)
        for ev in grp.events[n_ev:]:
            self._send(ev["agent"], "event", "scheduled", k, ev)

    # -- defined by Host --------------------------------------------------------------------

    def _send(self, agent: str, topic: str, kind: str, step: int, body: dict[str, Any]) -> None:
        raise NotImplementedError

    def _send_batch(self, step: int, bc: np.ndarray, x: np.ndarray, jc: np.ndarray) -> None:
        raise NotImplementedError

    def _step_done(self, grp: Group, k: int) -> None:
        raise NotImplementedError

    def _checkpoint(self, grp: Group, final: bool = False) -> None:
        raise NotImplementedError

    def _status(self, grp: Group, k: int) -> None:
        raise NotImplementedError

    def _drain(self) -> None:
        raise NotImplementedError

    async def _wait(
        self,
        ready: Callable[[], bool],
        what: str,
        timeout: float,
        missing: Callable[[], int] | None = None,
        blocking: Callable[[], Iterable[str]] | None = None,
        channel: Callable[[], str | None] | None = None,
    ) -> None:
        raise NotImplementedError

    # -- defined by NetworkLayer ------------------------------------------------------------

    def _fault(self, k: int) -> None:
        raise NotImplementedError

    def dmin_of(self, a: str) -> int:
        raise NotImplementedError

    def _network(self, grp: Group, k: int) -> None:
        raise NotImplementedError

    def _file(
        self,
        j: int,
        s: int,
        x: StateCopy,
        arrivals: dict[int | None, list],
        k: int,
        wall: float | None = None,
    ) -> None:
        raise NotImplementedError

    @staticmethod
    def _land(grp: Group, items: list, k: int) -> None:
        raise NotImplementedError

    def _mark_gone(self, agents: Sequence[str], why: str, k: int) -> None:
        raise NotImplementedError

    async def _catch_up(self, grp: Group, k: int) -> int:
        raise NotImplementedError


class LauncherState:
    """What :class:`~hanes_agents.runtime.launcher.Launcher` shares with its
    :class:`~hanes_agents.runtime.children.Children` mixin."""

    sc: Scenario
    opts: RunOptions
    run_id: str
    loop: asyncio.AbstractEventLoop
    endpoint: str | None
    endpoints: list[str]
    auth_dir: Path | None  # the embedded router's credentials for the children (None: external router)
    children: list[_Child]
    forks: ForkServer | None  # the agent processes are forked from it (None: exec'd)
    warm_recorder: WarmProcess | None  # the first recorder is this process (None: exec'd)
    recorder: subprocess.Popen[bytes] | None
    recorder_up: bool
    recorder_lives: list[dict[str, Any]]
    progress_step: int
    results: dict[str, dict[str, Any]]
    faulty: set[str]
    executed: list[dict[str, Any]]
    expected: dict[str, str]
    lost: list[str]
    gone: set[str]
    losses: list[str]
