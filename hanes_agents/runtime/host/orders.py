"""What the launcher told this process (start, stop, halt), and whether it and the recorder are there."""

from __future__ import annotations

from dataclasses import dataclass

from hanes_bus.codec import Message


@dataclass
class LauncherOrders:
    stop_requested: bool = False
    start_at: float | None = None  # real time: the run's common start (epoch seconds)
    halt_at: int | None = None  # complete this step, then stop (another process stopped there)
    launcher_gone: bool = False  # its token is gone (killed, or the router is away)
    launcher_seen: bool = False  # a launcher's token was seen: someone collects the result
    recorder_seen: bool = False  # the recorder's token was seen: its subscriptions are up

    def absorb(self, topic: str | None, msg: Message) -> bool:
        """File a control message; True when a waiting barrier should look again (a halt)."""
        if topic == "stop":
            self.stop_requested = True
        elif topic == "start":
            self.start_at = float(msg.body["t0"])
        elif topic == "halt":
            self.halt_at = int(msg.body["step"])
            return True
        return False
