"""What ``hanes host`` is told on its command line."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

# steps (--lead-window): a lockstep process publishes step k once its remote listeners have
# published k - W; the launcher's options and the command line default to it too
LEAD_WINDOW = 1024


@dataclass
class Options:
    connect: Sequence[str]
    run_id: str
    startup_timeout: float = 30.0
    step_timeout: float = 10.0  # silence from a needed neighbour that counts as lost
    stop_timeout: float = 3600.0  # after the result: wait for stop, or for the launcher's token to vanish
    on_peer_loss: str = "stop"  # stop | continue (hold its last value, treat its messages as lost)
    lease_ms: int | None = None
    mode: str = "lockstep"  # lockstep | realtime
    time_scale: float = 1.0  # realtime: wall seconds per simulated second
    lead_window: int = LEAD_WINDOW  # lockstep: steps an agent may run ahead of its slowest remote listener
    rt_priority: int = 0  # realtime: SCHED_FIFO priority for this process (0 = leave as is)
    telemetry: bool = False  # publish every step's record for a recorder
    rejoin: int = 0  # > 0: this is the n-th restart of these agents, joining a run under way
    zenoh_config: Path | None = None  # base Zenoh config file (TLS, access control)
    launcher_grace: float = 15.0  # after the result: how long the launcher's token may be gone (router away)
    auth_file: Path | None = None  # credentials for a run's embedded router (hanes_bus.auth)
    spool: Path | None = None  # the directory of this process's spool file (None: no spool; runtime.spool)
    spool_tidy: tuple[Path, ...] = ()  # directories removed with the spool once empty (the default hanes-spool/RUN)
