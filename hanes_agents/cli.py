"""``hanes`` command line: validate, nash, simulate.

User mistakes (a bad scenario file or override) print one line and exit with status 2;
a game without a stabilising solution exits with status 3.  Anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from hanes_agents import sweep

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
    from hanes_agents.scenario import load_scenario

    overrides = list(args.overrides)
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    return load_scenario(args.scenario, overrides)


def _summary(what: str, m: dict) -> str:
    """One line of a run's headline figures from its metrics."""
    t_conv = "never" if m["t_conv"] is None else f"{m['t_conv']:.2f} s"
    msgs = m["messages"]
    return (
        f"{what}: {m['steps']} steps in {m['loop_s']:.3f} s ({m['steps_per_s']:.0f} steps/s); "
        f"t_conv {t_conv}, |e_final| {m['e_final']:.3g}, {m['jump_count']} jumps, "
        f"messages sent {msgs['sent']} delivered {msgs['delivered']} dropped {msgs['dropped']}"
    )


def cmd_validate(args: argparse.Namespace) -> int:
    sc = _load(args)
    roles = ", ".join(f"{a.id}:{a.role}" for a in sc.agents)
    print(
        f"{sc.path}: ok — {sc.N} agents (n={sc.n}, m={sc.m}) [{roles}], game {sc.game.type}/{sc.game.solver}, {sc.steps} steps of {sc.dt} s, seed {sc.seed}"
    )
    return 0


def cmd_nash(args: argparse.Namespace) -> int:
    from hanes_agents.nash import compare, format_table

    sc = _load(args)
    result = compare(sc)
    if args.json:
        from hanes_agents.results import jsonable

        print(json.dumps(result, indent=2, default=jsonable))
    else:
        print(format_table(result))
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from hanes_agents.results import run_reference

    sc = _load(args)
    m = run_reference(sc, args.out, plot=args.plot)
    print(_summary(sc.name, m))
    print(
        f"wrote {args.out / 'trajectory.npz'}, {args.out / 'metrics.json'}"
        + (f", {args.out / 'overview.png'}" if args.plot else "")
    )
    return 0


def cmd_host(args: argparse.Namespace) -> int:
    import asyncio

    from hanes_agents.runtime import Host, Options, PeerLost

    sc = _load(args)
    ids = [a for a in args.agents.split(",") if a]
    for a in ids:
        try:
            sc.index(a)
        except KeyError:
            print(
                f"hanes: error: {sc.path}: --agents: no agent with id {a!r} (ids: {', '.join(x.id for x in sc.agents)})",
                file=sys.stderr,
            )
            return EXIT_USAGE
    opts = Options(
        connect=args.connect,
        run_id=args.run,
        lease_ms=args.lease_ms,
        on_peer_loss=args.on_peer_loss,
        mode=args.mode,
        time_scale=args.time_scale,
        rt_priority=args.rt_priority,
        telemetry=args.telemetry,
        rejoin=args.rejoin,
        zenoh_config=args.zenoh_config,
        launcher_grace=args.launcher_grace,
    )
    try:
        if os.environ.get("HANES_PROFILE_DIR"):  # developer aid: one cProfile dump per process
            import cProfile

            out = Path(os.environ["HANES_PROFILE_DIR"]) / f"host-{ids[0]}.prof"
            cProfile.runctx("asyncio.run(Host(sc, ids, opts).run())", globals(), locals(), str(out))
        else:
            asyncio.run(Host(sc, ids, opts).run())
    except (PeerLost, TimeoutError) as err:
        print(f"hanes host {','.join(ids)}: {err}", file=sys.stderr)
        return 1
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from hanes_agents.runtime import EXIT_RUN_FAILED, Launcher, RunFailed, RunOptions

    sc = _load(args)
    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    opts = RunOptions(
        args.scenario,
        overrides,
        args.out,
        mode=args.mode,
        agents_per_process=args.agents_per_process,
        timeout=args.timeout,
        lease_ms=args.lease_ms,
        progress=not args.quiet,
        time_scale=args.time_scale,
        on_agent_loss=args.on_agent_loss,
        rt_priority=args.rt_priority,
        record=None if args.no_record else (args.record or args.out / "run.rrd"),
        serve=args.serve,
        connect=args.router_connect or [],
        run_id=args.run_id,
        spawn=args.spawn,
        zenoh_config=args.zenoh_config,
        router_grace=args.router_grace,
    )
    ids = [a.id for a in sc.agents]
    if args.spawn not in ("all", "none"):
        unknown = [a for a in args.spawn.split(",") if a not in ids]
        if unknown:
            print(
                f"hanes: error: {sc.path}: --spawn: no agent with id {unknown[0]!r} (ids: {', '.join(ids)})",
                file=sys.stderr,
            )
            return EXIT_USAGE
    if args.spawn != "all" and not args.router_connect:
        print(
            "hanes: error: run: --spawn needs --connect (agents started elsewhere must reach the router)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if args.serve and args.no_record:
        print("hanes: error: run: --serve needs the recorder (drop --no-record)", file=sys.stderr)
        return EXIT_USAGE
    try:
        m = Launcher(sc, opts).run()
    except RunFailed as err:  # before the run could start (e.g. no router at --connect)
        print(f"hanes run: {err}", file=sys.stderr)
        return EXIT_RUN_FAILED
    if not m["complete"]:
        print(f"hanes run: incomplete: {m['reason']}; partial results in {args.out}", file=sys.stderr)
        return EXIT_RUN_FAILED
    print(_summary(f"{sc.name}: {m['processes']} processes", m))
    print(
        f"wrote {args.out / 'trajectory.npz'}, {args.out / 'metrics.json'}"
        + (f", {opts.record}" if opts.record else "")
    )
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    import asyncio

    from hanes_agents.recording import Recorder

    if args.repair:
        from hanes_agents.recording import read_rrd, repair_rrd

        src = args.repair
        if not src.exists():
            print(f"hanes: error: {src}: no such file", file=sys.stderr)
            return EXIT_USAGE
        tmp = src.with_suffix(".repaired.rrd")
        repair_rrd(src, tmp)
        tmp.replace(src)
        rec = read_rrd(src)
        print(
            f"hanes record: repaired {src} ({len(rec.entities())} entities, footer {'present' if rec.has_footer else 'missing'})",
            file=sys.stderr,
        )
        return 0
    if args.scenario is None or args.out is None or args.run is None:
        print("hanes: error: record: SCENARIO, --out and --run are required (or --repair FILE.rrd)", file=sys.stderr)
        return EXIT_USAGE
    sc = _load(args)
    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    viewer = None
    if args.viewer or args.serve:
        from hanes_agents.recording import ViewerError, start_viewer

        try:
            viewer = start_viewer("web" if args.serve else "native", Path(str(args.out) + ".viewer.log"))
        except ViewerError as err:
            print(f"hanes record: {err}", file=sys.stderr)
            return EXIT_USAGE
        where = viewer.web_url or viewer.grpc_url
        Path(str(args.out) + ".viewer-url").write_text(where + "\n")
        print(f"hanes record: viewer at {where}", file=sys.stderr, flush=True)
    try:
        recorder = Recorder(
            sc,
            args.run,
            args.out,
            args.connect,
            scenario_text=args.scenario.read_text(),
            overrides=overrides,
            viewer_url=viewer.grpc_url if viewer else None,
            zenoh_config=args.zenoh_config,
        )
        out = asyncio.run(recorder.run(timeout=args.timeout))
        print(f"hanes record: {out['samples']} samples, {out['jumps']} jumps -> {args.out}", file=sys.stderr)
        if viewer is not None and args.linger != 0:
            print(
                f"hanes record: still serving {viewer.web_url or viewer.grpc_url}; Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            viewer.proc.wait(timeout=None if args.linger < 0 else args.linger)
    except subprocess.TimeoutExpired:
        pass
    finally:
        if viewer is not None:
            viewer.stop()
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from hanes_agents.runtime import run_router

    if args.config is not None and not args.config.exists():
        print(f"hanes: error: {args.config}: no such file", file=sys.stderr)
        return EXIT_USAGE
    return run_router(args.listen, args.connect, args.config, args.lease_ms, args.ready_file)


def cmd_report(args: argparse.Namespace) -> int:
    from hanes_agents.recording import format_report, report

    if not args.recording.exists():
        print(f"hanes: error: {args.recording}: no such file", file=sys.stderr)
        return EXIT_USAGE
    r = report(args.recording, plot=args.plot)
    if args.json:
        from hanes_agents.results import jsonable

        print(json.dumps(r, indent=2, default=jsonable))
    else:
        print(format_report(r))
    return 0


def _bus_args(p: argparse.ArgumentParser, run_required: bool) -> None:
    p.add_argument(
        "--run",
        required=run_required,
        default="default",
        metavar="RUN",
        help="run id: the key namespace hanes/RUN/** (default: 'default')",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to (default tcp/127.0.0.1:7447; repeatable)",
    )
    p.add_argument(
        "--lease-ms",
        type=int,
        default=10000,
        help="Zenoh lease: how long a stopped process is still seen alive (default 10000, Zenoh's own; a pause is detected sooner by emergency.stall/silence)",
    )
    p.add_argument(
        "--on-peer-loss",
        choices=("stop", "continue"),
        default="stop",
        help="when a neighbour disappears: stop this host (default) or hold its last value",
    )
    p.add_argument("--telemetry", action="store_true", help="publish every step's x, u, e, V for `hanes record`")
    p.add_argument(
        "--rejoin",
        type=int,
        default=0,
        metavar="N",
        help="the N-th restart of these agents: join the run under way (started by `hanes run` for a scheduled restart)",
    )
    _zenoh_config_arg(p)
    p.add_argument(
        "--launcher-grace",
        type=float,
        default=15.0,
        metavar="S",
        help="after the result: wait S s for a launcher whose token vanished (the router may be restarting); default 15",
    )
    _mode_args(p)


def _zenoh_config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--zenoh-config",
        type=Path,
        default=None,
        metavar="FILE.json5",
        help="base Zenoh config (TLS, access control; see deploy/); --connect replaces its endpoints. "
        "For hanes run, {cn} and {run} in the path give each process its own: 'certs/{cn}.json5' "
        "-> agent-<id>, host-<first id>, recorder, launcher",
    )


def _mode_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep (default): a distributed barrier, identical to `hanes simulate`; realtime: tick on the wall clock, use the latest values",
    )
    p.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        metavar="X",
        help="realtime: wall seconds per simulated second (default 1)",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="P",
        help="realtime: run agent processes with SCHED_FIFO priority P (1-99; needs root or CAP_SYS_NICE; default 0 = normal)",
    )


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

    p = sub.add_parser(
        "nash", help="solve the game with every applicable solver and compare gains, residuals and Nash gaps"
    )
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

    p = sub.add_parser(
        "run",
        help="run the experiment as separate agent processes over Zenoh (embedded router on loopback)",
        description="Start a Zenoh router on a free 127.0.0.1 port, one process per agent (or per host group), "
        "follow their progress, and write DIR/trajectory.npz and DIR/metrics.json like `hanes simulate`.",
    )
    _scenario_args(p)
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="output directory (created if missing; agent logs in DIR/logs)",
    )
    _mode_args(p)
    p.add_argument(
        "--agents-per-process", type=int, default=1, metavar="K", help="host K agents per process (default 1)"
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="give up after S seconds (default 60 s + steps x agents / 500)",
    )
    p.add_argument(
        "--lease-ms",
        type=int,
        default=10000,
        help="Zenoh lease (default 10000): a stopped process outliving it loses its session; pauses are detected sooner by emergency.stall/silence",
    )
    p.add_argument(
        "--on-agent-loss",
        choices=("stop", "continue"),
        default="stop",
        help="an agent crashes or goes silent: stop the run (default) or let the others hold its last value and finish",
    )
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="FILE.rrd",
        help="where `hanes record` writes the Rerun recording (default DIR/run.rrd)",
    )
    p.add_argument(
        "--serve",
        action="store_true",
        help="serve the Rerun web viewer on 127.0.0.1 while the run lasts and print its address",
    )
    p.add_argument(
        "--connect",
        dest="router_connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="use the Zenoh router(s) at ENDPOINT instead of starting one (repeatable); the agents connect there too",
    )
    p.add_argument(
        "--run",
        dest="run_id",
        default=None,
        metavar="RUN",
        help="run id (default: a new one); agents started elsewhere join with `hanes host --run RUN`",
    )
    p.add_argument(
        "--router-grace",
        type=float,
        default=15.0,
        metavar="S",
        help="with --connect: how long the router may be gone before the run fails (default 15)",
    )
    p.add_argument(
        "--spawn",
        default="all",
        metavar="all|none|ID,ID,...",
        help="which agents this launcher starts (default all); the others are started elsewhere with `hanes host`",
    )
    _zenoh_config_arg(p)
    p.add_argument(
        "--no-record", action="store_true", help="do not record (no recorder process, no per-step telemetry)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser(
        "record",
        help="record a run's whole namespace into a Rerun .rrd file",
        description="Subscribe to hanes/RUN/** and stream states, controls, errors, values and jumps into FILE.rrd "
        "(ledger of received/missing messages in FILE.rrd.ledger.json).  `hanes run --record PATH` starts it for you.",
    )
    p.add_argument("scenario", type=Path, nargs="?", help="scenario file of the run")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="the run's scenario overrides"
    )
    p.add_argument("--seed", type=int, help="the run's seed, if overridden")
    p.add_argument("--out", type=Path, metavar="FILE.rrd", help="recording to write")
    p.add_argument("--run", metavar="RUN", help="run id to record")
    p.add_argument(
        "--repair",
        type=Path,
        metavar="FILE.rrd",
        help="instead: repair a recording whose writer was killed (rewritten in place, with a footer)",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint (default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--timeout", type=float, default=3600.0, metavar="S", help="stop after S seconds at the latest")
    _zenoh_config_arg(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--viewer", action="store_true", help="also stream into a local Rerun viewer (needs a display)")
    g.add_argument(
        "--serve", action="store_true", help="also serve the Rerun web viewer on 127.0.0.1 and print its address"
    )
    p.add_argument(
        "--linger",
        type=float,
        default=-1,
        metavar="S",
        help="with --viewer/--serve: keep serving S seconds after the run (default: until Ctrl-C; 0: stop with the run)",
    )
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("report", help="recompute a run's metrics from its .rrd recording")
    p.add_argument("recording", type=Path, metavar="FILE.rrd")
    p.add_argument("--json", action="store_true", help="print JSON (the same keys as metrics.json)")
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="also draw states, controls, errors and values from the recording",
    )
    p.set_defaults(func=cmd_report)

    for name, helptext in (
        ("agent", "run one agent of a scenario (normally started by `hanes run`)"),
        ("host", "run several agents of a scenario in one process"),
    ):
        p = sub.add_parser(name, help=helptext)
        _scenario_args(p)
        if name == "agent":
            p.add_argument("--id", dest="agents", required=True, metavar="ID", help="the agent's id in the scenario")
        else:
            p.add_argument("--agents", required=True, metavar="ID,ID,...", help="comma-separated agent ids to host")
        _bus_args(p, run_required=False)
        p.set_defaults(func=cmd_host)

    p = sub.add_parser(
        "router",
        help="run a Zenoh router (for runs across machines)",
        description="Run a Zenoh router in this process until Ctrl-C or SIGTERM.  Agents, recorders and launchers "
        "on any machine connect to it with --connect.  Example: hanes router --listen tcp/0.0.0.0:7447",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="where to listen, e.g. tcp/10.0.0.1:7447 or tls/10.0.0.1:7447 (repeatable; default: the config file's)",
    )
    p.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT", help="other routers to connect to (repeatable)"
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE.json5",
        help="Zenoh router config (TLS, access control; see deploy/)",
    )
    p.add_argument("--lease-ms", type=int, default=None, help="Zenoh lease (default: the config's, else Zenoh's 10000)")
    p.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_router)

    sweep.add_parser(sub)
    return parser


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
    except BrokenPipeError:  # stdout closed early (e.g. `| head`): not an error of ours
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 -- replaces stdout until exit, so it must stay open
        return 0


if __name__ == "__main__":
    sys.exit(main())
