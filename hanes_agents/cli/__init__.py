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


def _solver_error(err: BaseException) -> bool:
    """Whether ``err`` is a game without a stabilising solution.  Asked of the module only once
    it is loaded (one that raised it is): importing the solvers costs half a second (scipy),
    which `hanes run` spends after it has started its helpers, and `hanes --help` never."""
    checks = sys.modules.get("hanes_agents.nash.riccati.checks")
    return checks is not None and isinstance(err, checks.SolverError)


def _scenario_error(err: BaseException) -> bool:
    """Whether ``err`` is a user's mistake in a scenario (asked as :func:`_solver_error` is:
    the scenario package imports scipy too)."""
    errors = sys.modules.get("hanes_agents.scenario.errors")
    return errors is not None and isinstance(err, errors.ScenarioError)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "connect", "absent") is None:
        args.connect = ["tcp/127.0.0.1:7447"]
    try:
        return args.func(args)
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
    except Exception as err:
        if _scenario_error(err):
            print(f"hanes: error: {err}", file=sys.stderr)
            return EXIT_USAGE
        if _solver_error(err):
            print(f"hanes: no solution: {err}", file=sys.stderr)
            return EXIT_NO_SOLUTION
        raise
