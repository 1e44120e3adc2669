"""``hanes`` command line: validate, nash, simulate.

User mistakes (a bad scenario file or override) print one line and exit with status 2;
a game without a stabilising solution exits with status 3.  Anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

EXIT_USAGE = 2
EXIT_NO_SOLUTION = 3


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", type=Path, help="scenario file (TOML), e.g. scenarios/leader_follower.toml")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario field, e.g. --set hybrid.band=0.02 --set agents.2.x0=[1.5] (VALUE is TOML; repeatable)",
    )
    p.add_argument("--seed", type=int, help="random seed (same as --set seed=N)")


def _load(args: argparse.Namespace):
    from .scenario import load_scenario

    overrides = list(args.overrides)
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    return load_scenario(args.scenario, overrides)


def cmd_validate(args: argparse.Namespace) -> int:
    sc = _load(args)
    roles = ", ".join(f"{a.id}:{a.role}" for a in sc.agents)
    print(f"{sc.path}: ok — {sc.N} agents (n={sc.n}, m={sc.m}) [{roles}], game {sc.game.type}/{sc.game.solver}, {sc.steps} steps of {sc.dt} s, seed {sc.seed}")
    return 0


def cmd_nash(args: argparse.Namespace) -> int:
    from .nash.report import compare, format_table

    sc = _load(args)
    result = compare(sc)
    if args.json:
        from .experiment import _jsonable

        print(json.dumps(result, indent=2, default=_jsonable))
    else:
        print(format_table(result))
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from .experiment import run_reference

    sc = _load(args)
    m = run_reference(sc, args.out, plot=args.plot)
    t_conv = "never" if m["t_conv"] is None else f"{m['t_conv']:.2f} s"
    msgs = m["messages"]
    print(
        f"{sc.name}: {m['steps']} steps in {m['loop_s']:.3f} s ({m['steps_per_s']:.0f} steps/s); "
        f"t_conv {t_conv}, |e_final| {m['e_final']:.3g}, {m['jump_count']} jumps, "
        f"messages sent {msgs['sent']} delivered {msgs['delivered']} dropped {msgs['dropped']}"
    )
    print(f"wrote {args.out / 'trajectory.npz'}, {args.out / 'metrics.json'}" + (f", {args.out / 'overview.png'}" if args.plot else ""))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hanes",
        description="HANES: multi-agent hybrid control with local Nash strategies and event-triggered jumps.",
        epilog="Start with: hanes simulate scenarios/leader_follower.toml --out runs/lf --plot",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("validate", help="check a scenario file and print a one-line summary")
    _scenario_args(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("nash", help="solve the game with every applicable solver and compare gains, residuals and Nash gaps")
    _scenario_args(p)
    p.add_argument("--json", action="store_true", help="print machine-readable JSON instead of a table")
    p.set_defaults(func=cmd_nash)

    p = sub.add_parser(
        "simulate",
        help="run the single-process reference simulator",
        description="Run the whole experiment in one process and write DIR/trajectory.npz and DIR/metrics.json.",
    )
    _scenario_args(p)
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--plot", action="store_true", help="also write DIR/overview.png (states, controls, errors, values)")
    p.set_defaults(func=cmd_simulate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from .riccati import SolverError
    from .scenario import ScenarioError

    args = build_parser().parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
