"""``hanes`` command line (``python -m hanes_agents.cli`` or the ``hanes`` script).

User mistakes (a bad scenario file or override) print one line and exit with status 2;
a game without a stabilising solution exits with status 3.  Anything else is a bug and
keeps its traceback.

``parser`` (options and help), ``argtypes`` (checking option types, one-line errors),
``commands`` (what each subcommand does).  May import: every room.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

from hanes_agents.cli.commands import EXIT_NO_SOLUTION, EXIT_USAGE
from hanes_agents.cli.parser import build_parser

__all__ = ["EXIT_NO_SOLUTION", "EXIT_USAGE", "build_parser", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    from hanes_agents.nash import SolverError
    from hanes_agents.scenario import ScenarioError

    args = build_parser().parse_args(argv)
    if getattr(args, "connect", "absent") is None:
        args.connect = ["tcp/127.0.0.1:7447"]
    try:
        return args.func(args)
    except ScenarioError as err:
        print(f"hanes: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except SolverError as err:
        print(f"hanes: no solution: {err}", file=sys.stderr)
        return EXIT_NO_SOLUTION
    except KeyboardInterrupt:
        print("hanes: interrupted", file=sys.stderr)
        return 130
    except OSError as err:
        if isinstance(err, BrokenPipeError):  # stdout closed early (e.g. `| head`): not an error of ours
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 -- replaces stdout until exit, so it must stay open
            return 0
        # a full disk, a read-only or missing directory: the environment's, not a bug
        where = f"{err.filename}: " if err.filename else ""
        print(f"hanes: error: {where}{err.strerror or err}", file=sys.stderr)
        return EXIT_USAGE
