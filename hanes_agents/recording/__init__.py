"""Recorder: HANES runs to/from Rerun .rrd files (rerun-sdk 0.41)."""

from .blueprint import default_blueprint
from .rrd_reader import Recording, read_rrd, repair_rrd
from .rrd_writer import RunRecording, format_jump, write_trajectory

__all__ = [
    "Recording",
    "RunRecording",
    "default_blueprint",
    "format_jump",
    "read_rrd",
    "repair_rrd",
    "write_trajectory",
]
