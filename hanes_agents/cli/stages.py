"""A line on stderr for a command's stage that takes more than a second (a large scenario's
load or network check), so a long wait says what it waits for; quick stages print nothing."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

AFTER_S = 1.0  # a stage says nothing before this
EVERY_S = 2.0  # and then this often, until it ends


class Stages:
    def __init__(self, prog: str, stream=None):
        self.prog, self.stream = prog, stream if stream is not None else sys.stderr
        self.what: str | None = None
        self.since = 0.0
        self.said = False  # this stage printed a line
        self.next_at = AFTER_S  # seconds into the stage of its next line
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.thread: threading.Thread | None = None

    @contextmanager
    def stage(self, what: str) -> Iterator[None]:
        """Within: the stage ``what``; a line when it passes AFTER_S, then every EVERY_S, and one at its end."""
        with self.lock:
            self.what, self.since, self.said, self.next_at = what, time.monotonic(), False, AFTER_S
        if self.thread is None:
            self.thread = threading.Thread(target=self._watch, name="stages", daemon=True)
            self.thread.start()
        try:
            yield
        finally:
            with self.lock:
                if self.said:
                    self._say(f"{what}: done in {time.monotonic() - self.since:.1f} s")
                self.what = None

    def close(self) -> None:
        self.wake.set()

    def _say(self, text: str) -> None:
        print(f"{self.prog}: {text}", file=self.stream, flush=True)

    def _watch(self) -> None:
        while not self.wake.wait(0.1):
            with self.lock:
                if self.what is None:
                    continue
                took = time.monotonic() - self.since
                if took >= self.next_at:
                    self._say(f"{self.what} ({took:.0f} s so far)")
                    self.said = True
                    self.next_at = took + EVERY_S
