"""What the launcher told this process (start, stop, halt), and whether it and the recorder are there."""

from __future__ import annotations

from dataclasses import dataclass

from hanes_bus.codec import Message
from hanes_bus.keys import LAUNCHER_ID, RECORDER_ID


@dataclass
class LauncherOrders:
    stop_requested: bool = False
    results_in: bool = False  # the stop said the launcher has every result (a spool may go)
    start_at: float | None = None  # real time: the run's common start (epoch seconds)
    halt_at: int | None = None  # complete this step, then stop (another process stopped there)
    launcher_gone: bool = False  # its token is gone (killed, or the router is away)
    launcher_seen: bool = False  # a launcher's token was seen: someone collects the result
    recorder_seen: bool = False  # the recorder's token was seen: its subscriptions are up

    def absorb(self, topic: str | None, msg: Message) -> bool:
        """File a control message; True when a waiting barrier should look again (a halt)."""
        if topic == "stop":
            self.stop_requested = True
            self.results_in = bool(msg.body.get("complete", False))
        elif topic == "start":
            self.start_at = float(msg.body["t0"])
        elif topic == "halt":
            self.halt_at = int(msg.body["step"])
            return True
        return False

    def presence(self, who: str, alive: bool) -> None:
        """The launcher's or the recorder's liveliness token came or went."""
        if who == RECORDER_ID:
            self.recorder_seen = self.recorder_seen or alive
        elif who == LAUNCHER_ID:
            self.launcher_gone = not alive
            self.launcher_seen = self.launcher_seen or alive

    def adopt_start(self, t0: float) -> None:
        """A restarted process joins a real-time run: the start its peers were given."""
        self.start_at = t0

    def clear_halt(self) -> None:
        """The halt is carried out: from now on only a stop matters."""
        self.halt_at = None
