"""What ``hanes run`` is told, and how a run that cannot finish says so."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hanes_agents.runtime.host.options import LEAD_WINDOW

EXIT_RUN_FAILED = 1


class RunFailed(RuntimeError):
    """The run cannot finish: the message says why (an agent process died, a timeout, ...)."""


@dataclass
class RunOptions:
    scenario_path: Path
    overrides: Sequence[str]
    out_dir: Path
    mode: str = "lockstep"
    agents_per_process: int = 1
    timeout: float | None = None  # whole run; default grows with the number of steps
    lease_ms: int = 10_000
    progress: bool = True
    time_scale: float = 1.0
    lead_window: int = LEAD_WINDOW  # lockstep: steps an agent may run ahead of its slowest remote listener
    rt_priority: int = 0
    record: Path | None = None  # start `hanes record` writing this .rrd before the agents
    on_agent_loss: str = "stop"  # stop: end the run; continue: the others hold its last value and go on
    serve: bool = False  # the recorder also serves the web viewer on 127.0.0.1
    linger: float = -1.0  # with serve: seconds to keep serving after the run (-1: until Ctrl-C)
    connect: Sequence[str] = ()  # external Zenoh router(s); empty: start one in this process
    run_id: str | None = None  # default: a new one
    spawn: str = "all"  # all | none | comma-separated ids: the agents this launcher starts
    zenoh_config: Path | None = None  # base Zenoh config for every session (TLS, access control)
    router_grace: float = 15.0  # external router: how long it may be gone before the run fails
    recorder_restarts: int = 3  # a recorder that dies mid-run is started again, this many times at most
