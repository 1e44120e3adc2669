"""Where an agent process stands in the run: read by every part, advanced by the step loop."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class StepClock:
    k: int = 0  # the step being computed
    first: int = 0  # the first step this process computes (a restart's is later than 0)
    done_to: int = -1  # the last step completed
    frozen: bool = False  # the process was stopped (SIGSTOP) or starved: catch up before the next step
