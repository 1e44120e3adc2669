"""The Rerun side (rerun-sdk 0.41): the recorder process, .rrd writer and reader, the
blueprint, the viewer, and ``hanes report`` (metrics recomputed from a recording).

May import: everything up to :mod:`hanes_agents.runtime`, and :mod:`hanes_bus`.
"""

from hanes_agents.recording.blueprint import default_blueprint
from hanes_agents.recording.compare import compare, format_comparison
from hanes_agents.recording.layout import link_path
from hanes_agents.recording.reader import NotARecording, Recording, check_rrd_file, read_rrd, repair_rrd, rerun_cli
from hanes_agents.recording.recorder import Recorder
from hanes_agents.recording.report import format_report, report
from hanes_agents.recording.viewer import (
    ViewerError,
    screenshot,
    software_renderer_problem,
    start_viewer,
    viewer_command,
)
from hanes_agents.recording.writer import RunRecording, write_trajectory

__all__ = [
    "NotARecording",
    "Recorder",
    "Recording",
    "RunRecording",
    "ViewerError",
    "check_rrd_file",
    "compare",
    "default_blueprint",
    "format_comparison",
    "format_report",
    "link_path",
    "read_rrd",
    "repair_rrd",
    "report",
    "rerun_cli",
    "screenshot",
    "software_renderer_problem",
    "start_viewer",
    "viewer_command",
    "write_trajectory",
]
