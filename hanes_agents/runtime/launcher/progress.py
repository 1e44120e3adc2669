"""The launcher's one status line on stderr."""

from __future__ import annotations

import sys
import time


class ProgressLine:
    """Rewritten in place on a terminal; otherwise (a log file) a line every 10 %, and at
    least every ``PERIOD_S`` of wall time on a long run."""

    PERIOD_S = 5.0

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled
        self.tty = sys.stderr.isatty()
        self.last_decile = -1
        self.t0 = self.last_line = time.monotonic()

    def show(self, step: int, slowest: str | None, results: int, n_agents: int, sent: int, dropped: int) -> None:
        """``step``: where the slowest unfinished agent ``slowest`` is (the run is as far as it)."""
        if not self.enabled:
            return
        frac = step / max(1, self.total - 1)
        who = f", slowest agent {slowest}" if slowest is not None and results < n_agents else ""
        line = (
            f"hanes run: step {step + 1}/{self.total} ({100 * frac:3.0f} %{who}), messages {sent} sent, {dropped} dropped, "
            f"results {results}/{n_agents}, {time.monotonic() - self.t0:5.1f} s"
        )
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif int(frac * 10) > self.last_decile or time.monotonic() - self.last_line >= self.PERIOD_S:
            self.last_decile = max(self.last_decile, int(frac * 10))
            self.last_line = time.monotonic()
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled and self.tty:
            print(file=sys.stderr)
