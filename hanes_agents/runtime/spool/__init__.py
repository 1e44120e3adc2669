"""Rows that outlive the bus: each agent process's spool file, the launcher's merge of them,
and ``hanes collect`` for spools of processes on other machines.

An agent process's record is a memory map of its spool file (:mod:`.file`): a step's rows
are on the process's own disk once computed, whatever happens to the process or the bus
next.  The launcher merges the spools of the processes it started with what the bus
delivered (:mod:`.merge`); a run that did not complete keeps its ``spool/`` directory
(:mod:`.run_dir`), to which ``hanes collect`` adds the spools of hosts elsewhere (:mod:`.collect`).
"""

from hanes_agents.runtime.spool.file import SpoolError, SpoolRows, SpoolWriter, read_spool, spool_name
from hanes_agents.runtime.spool.merge import merge, read_spools, spool_files
from hanes_agents.runtime.spool.run_dir import (
    LauncherView,
    load_view,
    read_run_record,
    save_view,
    spool_dir,
    write_run_record,
)

__all__ = [
    "LauncherView",
    "SpoolError",
    "SpoolRows",
    "SpoolWriter",
    "load_view",
    "merge",
    "read_run_record",
    "read_spool",
    "read_spools",
    "save_view",
    "spool_dir",
    "spool_files",
    "spool_name",
    "write_run_record",
]
