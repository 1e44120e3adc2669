"""The one exception the scenario loader raises, and the helpers that format its paths."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class ScenarioError(Exception):
    """A scenario file could not be read or failed validation.

    ``field`` is a dotted path in the file's own names (``agents[2] (id "3").Q``,
    ``hybrid.post_jump``), empty when the problem concerns the whole file (unreadable,
    invalid TOML).  ``str(err)`` is one line: ``FILE: FIELD: REASON``.
    """

    def __init__(self, file: str, field: str, reason: str) -> None:
        # Kept as args so the exception pickles (multiprocessing workers re-raise it).
        super().__init__(file, field, reason)
        self.file = file
        self.field = field
        self.reason = " ".join(reason.split())  # one line, whatever the source message was

    def __str__(self) -> str:
        if self.field:
            return f"{self.file}: {self.field}: {self.reason}"
        return f"{self.file}: {self.reason}"

    def with_note(self, note: str) -> ScenarioError:
        """Same error with ``note`` appended to the reason."""
        return ScenarioError(self.file, self.field, f"{self.reason} {note}")


def join(path: str, key: str | int) -> str:
    """Path of ``key`` inside ``path``: ints index arrays (``a[0]``), strings name keys (``a.b``)."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def agent_path(index: int, agent_id: object) -> str:
    """Path of one ``[[agents]]`` entry; the id is included because it is what users grep for."""
    return f'agents[{index}] (id "{agent_id}")'


def suggest(value: str, options: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``options``, or ``""``."""
    close = difflib.get_close_matches(value, list(options), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def unknown_key(key: str, allowed: Iterable[str]) -> str:
    """Reason text for a key that is not allowed, with a close-match suggestion."""
    allowed = sorted(allowed)
    return f"unknown key '{key}'{suggest(key, allowed)}; allowed: {', '.join(allowed) or '(none)'}"


def listing(names: list[str], limit: int = 12) -> str:
    """``'a', 'b', ...``: at most ``limit`` names, then how many more (a message stays one line
    for a network of thousands)."""
    shown = ", ".join(f"'{x}'" for x in names[:limit])
    return shown + (f", ... ({len(names) - limit} more)" if len(names) > limit else "")
