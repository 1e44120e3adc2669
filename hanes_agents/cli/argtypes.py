"""Checking argument types for ``hanes``, and a parser whose every error is one line.

Each type turns the option's text into its value or raises ``argparse.ArgumentTypeError``
with the reason; argparse then names the option, and :class:`Parser` prints the whole
message on one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

from hanes_bus.keys import ID_MAX_LEN, validate_id

EXIT_USAGE = 2
LEASE_MIN_MS = 100  # below this a loaded machine drops sessions that are alive
RT_PRIORITY_MAX = 99  # SCHED_FIFO's range on Linux is 1..99
_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_ENDPOINT = re.compile(r"(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>.+)")


class Parser(argparse.ArgumentParser):
    """argparse, but an error is ``hanes CMD: error: ... (see hanes CMD --help)`` on one line."""

    def error(self, message: str) -> NoReturn:
        one_line = " ".join(message.split())
        self.exit(EXIT_USAGE, f"{self.prog}: error: {one_line} (see {self.prog} --help)\n")


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0 (a time scale, a timeout)."""
    v = _number(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def nonneg_float(text: str) -> float:
    """A finite number >= 0 (a grace period)."""
    v = _number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def linger(text: str) -> float:
    """Seconds >= 0, or -1 for "until Ctrl-C"."""
    v = _number(text)
    if v < 0 and v != -1:
        raise argparse.ArgumentTypeError(f"must be >= 0, or -1 for until Ctrl-C; got {text}")
    return v


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None


def int_at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        v = _integer(text)
        if v < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {text}")
        return v

    parse.__name__ = f"int >= {low}"
    return parse


positive_int = int_at_least(1)
nonneg_int = int_at_least(0)


def seed_list(text: str) -> list[int]:
    """Distinct seeds >= 0, comma-separated: ``3,7``."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got '{text}'") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct integers >= 0, got '{text}'")
    return seeds


def lease_ms(text: str) -> int:
    v = _integer(text)
    if v < LEASE_MIN_MS:
        raise argparse.ArgumentTypeError(f"must be >= {LEASE_MIN_MS} ms, got {text}")
    return v


def rt_priority(text: str) -> int:
    v = _integer(text)
    if not (v == 0 or 1 <= v <= RT_PRIORITY_MAX):
        raise argparse.ArgumentTypeError(f"must be 0 (normal) or 1..{RT_PRIORITY_MAX} (SCHED_FIFO), got {text}")
    return v


def run_id(text: str) -> str:
    try:
        return validate_id(text, "run id")
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def endpoint(text: str, *, listen: bool = False) -> str:
    """A Zenoh locator ``proto/address``; for port protocols ``host:port`` with a valid port."""
    m = _ENDPOINT.fullmatch(text)
    if m is None or any(c.isspace() for c in text):
        raise argparse.ArgumentTypeError(f"not a Zenoh endpoint (e.g. tcp/127.0.0.1:7447): {text!r}")
    if m["proto"] in _PORT_PROTOCOLS:
        host, sep, port = m["addr"].split("#", 1)[0].rpartition(":")
        if not sep or not host or not port.isdigit():
            raise argparse.ArgumentTypeError(f"{text!r}: expected {m['proto']}/HOST:PORT")
        lo = 0 if listen else 1
        if not lo <= int(port) <= 65535:
            raise argparse.ArgumentTypeError(f"{text!r}: port must be {lo}..65535")
    return text


def listen_endpoint(text: str) -> str:
    return endpoint(text, listen=True)


def existing_file(text: str) -> Path:
    """A path that names an existing regular file (not a directory, FIFO or device)."""
    p = Path(text)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"{text}: not a regular file")
    return p


def zenoh_config(text: str) -> Path:
    """An existing config file, or a per-process template with ``{cn}`` / ``{run}`` (checked per child)."""
    if "{cn}" in text or "{run}" in text:
        return Path(text)
    return existing_file(text)


def not_a_directory(text: str) -> Path:
    """An output file path: may not exist yet, but must not be a directory."""
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a directory, expected a file name")
    return p


def file_in_existing_dir(text: str) -> Path:
    """An output file path (``not_a_directory``) in a directory that exists: a file given on
    its own, beside the output directory, is not silently given new directories too."""
    p = not_a_directory(text)
    if not p.parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: directory {p.parent} does not exist")
    return p


def output_dir(text: str) -> Path:
    """An output directory: may not exist yet, but must not be a file."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a directory")
    return p


def fail(prog: str, message: str) -> int:
    """A user mistake found after parsing: one line on stderr, exit status 2."""
    print(f"{prog}: error: {' '.join(message.split())}", file=sys.stderr)
    return EXIT_USAGE


__all__ = [
    "EXIT_USAGE",
    "ID_MAX_LEN",
    "Parser",
    "endpoint",
    "existing_file",
    "fail",
    "file_in_existing_dir",
    "int_at_least",
    "lease_ms",
    "linger",
    "listen_endpoint",
    "nonneg_float",
    "nonneg_int",
    "not_a_directory",
    "output_dir",
    "positive_float",
    "positive_int",
    "rt_priority",
    "run_id",
    "seed_list",
    "zenoh_config",
]


def window_size(text: str) -> tuple[int, int]:
    """``WxH`` in pixels, each 200..8000."""
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = None
    if not sep or size is None or not all(200 <= v <= 8000 for v in size):
        raise argparse.ArgumentTypeError(f"expected WxH in pixels (200..8000 each), e.g. 1600x1000; got {text!r}")
    return size
