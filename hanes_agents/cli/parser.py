"""The ``hanes`` argument parser: subcommands, options, help texts.

Every option is parsed by a checking type from :mod:`hanes_agents.cli.argtypes`, and every
parse error is one line on stderr with exit status 2 (:class:`Parser`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hanes_agents import sweep
from hanes_agents.cli import argtypes, commands
from hanes_agents.cli.argtypes import Parser
from hanes_agents.runtime import LEAD_WINDOW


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


def _bus_args(p: argparse.ArgumentParser, run_required: bool) -> None:
    p.add_argument(
        "--run",
        type=argtypes.run_id,
        required=run_required,
        default="default",
        metavar="RUN",
        help="run id: the key namespace hanes/RUN/** (default: 'default')",
    )
    p.add_argument(
        "--connect",
        action="append",
        type=argtypes.endpoint,
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to (default tcp/127.0.0.1:7447; repeatable)",
    )
    p.add_argument(
        "--lease-ms",
        type=argtypes.lease_ms,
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
        type=argtypes.nonneg_int,
        default=0,
        metavar="N",
        help="the N-th restart of these agents: join the run under way (started by `hanes run` for a scheduled restart)",
    )
    _zenoh_config_arg(p)
    _auth_file_arg(p)
    p.add_argument(
        "--launcher-grace",
        type=argtypes.nonneg_float,
        default=15.0,
        metavar="S",
        help="after the result: wait S s for a launcher whose token vanished (the router may be restarting); default 15",
    )
    _mode_args(p)


def _auth_file_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--auth-file",
        type=argtypes.existing_file,
        default=None,
        metavar="FILE",
        help="credentials of a run's embedded router (hanes run writes them, mode 0600, and passes this to its processes)",
    )


def _linger_arg(p: argparse.ArgumentParser, viewers: str) -> None:
    p.add_argument(
        "--linger",
        type=argtypes.linger,
        default=-1,
        metavar="S",
        help=f"with {viewers}: keep serving S seconds after the run (default: until Ctrl-C; 0: stop with the run)",
    )


def _zenoh_config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--zenoh-config",
        type=argtypes.zenoh_config,
        default=None,
        metavar="FILE.json5",
        help="base Zenoh config (TLS, access control; see deploy/); --connect replaces its endpoints. "
        "For hanes run, {cn} and {run} in the path give each process its own: 'certs/{cn}.json5' "
        "-> agent-<id>, host-<first id>, recorder, launcher",
    )


def _unstable_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--allow-unstable",
        action="store_true",
        help="run even when the network's closed loop (every agent's strategy at once, continuous and sampled at dt) "
        "is unstable; without it that is an error (exit 2) naming the eigenvalue and the agents",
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
        type=argtypes.positive_float,
        default=1.0,
        metavar="X",
        help="realtime: wall seconds per simulated second (default 1)",
    )
    p.add_argument(
        "--lead-window",
        type=argtypes.positive_int,
        default=LEAD_WINDOW,
        metavar="W",
        help=f"lockstep: an agent runs at most W steps ahead of the slowest agent that listens to it (default {LEAD_WINDOW}); "
        "a larger W lets a leader that waits for nobody run further ahead, the steps in between wait in the listeners' queues",
    )
    p.add_argument(
        "--rt-priority",
        type=argtypes.rt_priority,
        default=0,
        metavar="P",
        help="realtime: run agent processes with SCHED_FIFO priority P (1-99; needs root or CAP_SYS_NICE; default 0 = normal)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="hanes",
        description="HANES: multi-agent hybrid control with local Nash strategies and event-triggered jumps.",
        epilog="Start with: hanes simulate scenarios/leader_follower.toml --out runs/lf --plot",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "validate",
        help="check a scenario file and print a one-line summary",
        description="Check a scenario and its network loop.  The loop's verdict is one of: proven (a "
        "sufficient condition holds, named), necessary only (every check passed, but the loop that runs is not "
        "the one checked: an event-triggered rule, faults), unstable (refused, exit 2), unknown (not decided).",
    )
    _scenario_args(p)
    p.add_argument(
        "--json", action="store_true", help="print the verdict as JSON: stability {verdict, condition, figures}"
    )
    p.set_defaults(func=commands.cmd_validate)

    p = sub.add_parser(
        "nash", help="solve the game with every applicable solver and compare gains, residuals and Nash gaps"
    )
    _scenario_args(p)
    p.add_argument("--json", action="store_true", help="print machine-readable JSON instead of a table")
    p.set_defaults(func=commands.cmd_nash)

    p = sub.add_parser(
        "simulate",
        help="run the single-process reference simulator",
        description="Run the whole experiment in one process and write DIR/trajectory.npz and DIR/metrics.json.",
    )
    _scenario_args(p)
    p.add_argument(
        "--out", type=argtypes.output_dir, required=True, metavar="DIR", help="output directory (created if missing)"
    )
    p.add_argument("--plot", action="store_true", help="also write DIR/overview.png (states, controls, errors, values)")
    _unstable_arg(p)
    p.set_defaults(func=commands.cmd_simulate)

    p = sub.add_parser(
        "run",
        help="run the experiment as separate agent processes over Zenoh (embedded router on loopback)",
        description="Start a Zenoh router on a free 127.0.0.1 port, one process per agent (or per host group), "
        "follow their progress, and write DIR/trajectory.npz and DIR/metrics.json like `hanes simulate`.",
    )
    _scenario_args(p)
    p.add_argument(
        "--out",
        type=argtypes.output_dir,
        required=True,
        metavar="DIR",
        help="output directory (created if missing; agent logs in DIR/logs)",
    )
    _mode_args(p)
    _unstable_arg(p)
    p.add_argument(
        "--agents-per-process",
        type=argtypes.positive_int,
        default=1,
        metavar="K",
        help="host K agents per process (default 1)",
    )
    p.add_argument(
        "--timeout",
        type=argtypes.positive_float,
        default=None,
        metavar="S",
        help="give up after S seconds (default 60 s + steps x agents / 500)",
    )
    p.add_argument(
        "--lease-ms",
        type=argtypes.lease_ms,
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
        type=argtypes.file_in_existing_dir,
        default=None,
        metavar="FILE.rrd",
        help="where `hanes record` writes the Rerun recording, in a directory that exists (default DIR/run.rrd)",
    )
    p.add_argument(
        "--recorder-restarts",
        type=argtypes.nonneg_int,
        default=3,
        metavar="N",
        help="a recorder that dies mid-run is started again, up to N times (default 3); the new one "
        "fetches what it missed from the agents' caches",
    )
    p.add_argument(
        "--serve",
        action="store_true",
        help="serve the Rerun web viewer on 127.0.0.1 during the run and print its address",
    )
    _linger_arg(p, "--serve")
    p.add_argument(
        "--connect",
        dest="router_connect",
        action="append",
        type=argtypes.endpoint,
        default=None,
        metavar="ENDPOINT",
        help="use the Zenoh router(s) at ENDPOINT instead of starting one (repeatable); the agents connect there too",
    )
    p.add_argument(
        "--run",
        type=argtypes.run_id,
        dest="run_id",
        default=None,
        metavar="RUN",
        help="run id (default: a new one); agents started elsewhere join with `hanes host --run RUN`",
    )
    p.add_argument(
        "--router-grace",
        type=argtypes.nonneg_float,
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
    p.add_argument("--no-record", action="store_true", help="do not record (no recorder process, no telemetry)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=commands.cmd_run)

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
    p.add_argument("--out", type=argtypes.not_a_directory, metavar="FILE.rrd", help="recording to write")
    p.add_argument("--run", type=argtypes.run_id, metavar="RUN", help="run id to record")
    p.add_argument(
        "--repair",
        type=argtypes.existing_file,
        metavar="FILE.rrd",
        help="instead: repair a recording whose writer was killed (rewritten in place, with a footer)",
    )
    p.add_argument(
        "--connect",
        action="append",
        type=argtypes.endpoint,
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint (default tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--timeout",
        type=argtypes.positive_float,
        default=3600.0,
        metavar="S",
        help="stop after S seconds at the latest",
    )
    p.add_argument(
        "--mode",
        choices=("lockstep", "realtime", "unknown"),
        default="unknown",
        help="the run's stepping mode, for the recording's properties (hanes run passes it)",
    )
    _zenoh_config_arg(p)
    _auth_file_arg(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--viewer", action="store_true", help="also stream into a local Rerun viewer (needs a display)")
    g.add_argument(
        "--serve", action="store_true", help="also serve the Rerun web viewer on 127.0.0.1 and print its address"
    )
    _linger_arg(p, "--viewer/--serve")
    p.set_defaults(func=commands.cmd_record)

    p = sub.add_parser(
        "report", help="recompute a run's metrics from its .rrd recording (several: a table side by side)"
    )
    p.add_argument("recordings", type=Path, nargs="+", metavar="FILE.rrd")
    p.add_argument("--json", action="store_true", help="print JSON (the same keys as metrics.json)")
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="also draw states, controls, errors and values from the recording (several: overlaid)",
    )
    p.set_defaults(func=commands.cmd_report)

    p = sub.add_parser(
        "view",
        help="open a recording in the Rerun viewer, every port on 127.0.0.1 (or save what it shows as a PNG)",
    )
    p.add_argument("recording", type=Path, metavar="FILE.rrd")
    p.add_argument("--web", action="store_true", help="the web viewer instead of the native one (prints its address)")
    p.add_argument(
        "--screenshot",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="no window: render the default view on a private Xvfb with Mesa's software Vulkan "
        "(needs xvfb and mesa-vulkan-drivers) and save it",
    )
    p.add_argument(
        "--size", type=argtypes.window_size, default=(1600, 1000), metavar="WxH", help="window size (default 1600x1000)"
    )
    p.set_defaults(func=commands.cmd_view)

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
        spool = p.add_mutually_exclusive_group()
        spool.add_argument(
            "--spool",
            type=Path,
            default=None,
            metavar="DIR",
            help="keep every completed step's rows in DIR/<first id>.spool as they are computed, so they "
            "survive a lost router or a killed process; removed once the launcher has every result, else "
            "added to the run with `hanes collect RUN_DIR FILE` (default: hanes-spool/RUN in the working directory)",
        )
        spool.add_argument("--no-spool", action="store_true", help="keep the rows in memory only")
        p.set_defaults(func=commands.cmd_host)

    p = sub.add_parser(
        "collect",
        help="add the spooled rows of agent processes to a run that did not complete (router lost, hosts elsewhere)",
        description="A run that did not complete keeps RUN_DIR/spool: what the run was, the rows and results its "
        "launcher had, and the spools of the processes it started.  Processes started with `hanes host` on other "
        "machines keep theirs (--spool, default hanes-spool/RUN).  Copy those files here and collect them: "
        "trajectory.npz and metrics.json are written again with every step each agent completed "
        "(metrics.json: complete_to_step, agent_steps, collected).",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="the run's --out directory")
    p.add_argument(
        "spools", type=Path, nargs="*", metavar="SPOOL", help="spool files, or directories of them (*.spool)"
    )
    p.set_defaults(func=commands.cmd_collect)

    p = sub.add_parser(
        "router",
        help="run a Zenoh router (for runs across machines)",
        description="Run a Zenoh router in this process until Ctrl-C or SIGTERM.  Agents, recorders and launchers "
        "on any machine connect to it with --connect.  Example: hanes router --listen tcp/0.0.0.0:7447",
    )
    p.add_argument(
        "--listen",
        action="append",
        type=argtypes.listen_endpoint,
        default=[],
        metavar="ENDPOINT",
        help="where to listen, e.g. tcp/10.0.0.1:7447 or tls/10.0.0.1:7447 (repeatable; default: the config file's)",
    )
    p.add_argument(
        "--connect",
        action="append",
        type=argtypes.endpoint,
        default=[],
        metavar="ENDPOINT",
        help="other routers to connect to (repeatable)",
    )
    p.add_argument(
        "--config",
        type=argtypes.existing_file,
        default=None,
        metavar="FILE.json5",
        help="Zenoh router config (TLS, access control; see deploy/)",
    )
    p.add_argument(
        "--lease-ms",
        type=argtypes.lease_ms,
        default=None,
        help="Zenoh lease (default: the config's, else Zenoh's 10000)",
    )
    p.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=commands.cmd_router)

    _sweep_parser(sub)
    return parser


def _sweep_parser(subparsers) -> argparse.ArgumentParser:
    """``hanes sweep``: its texts and the command itself live in :mod:`hanes_agents.sweep`."""
    aliases = "\n".join(f"  {k:<8} -> {v}" for k, v in sweep.ALIASES.items())
    p = subparsers.add_parser(
        "sweep",
        help="run a scenario over a grid of overrides x seeds (fault-injection campaign); results.csv, summary.png",
        description=sweep.DESCRIPTION % {"aliases": aliases},
        epilog=sweep.EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", type=Path, help="scenario file (TOML), e.g. scenarios/leader_follower.toml")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="NAME=V1,V2,...",
        help="a grid parameter and its values (repeatable; the first is the plots' x axis, the second their lines)",
    )
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument(
        "--seeds",
        type=argtypes.positive_int,
        default=None,
        metavar="K",
        help="run seeds 0..K-1 at every grid point (default: the scenario's own seed)",
    )
    seeds.add_argument(
        "--seed-list",
        type=argtypes.seed_list,
        default=None,
        metavar="S,S,...",
        help="run exactly these seeds, e.g. 3,7",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario field in every run, like `hanes run --set` (repeatable)",
    )
    p.add_argument(
        "--engine",
        choices=("run", "simulate"),
        default="run",
        help="run (default): `hanes run` lockstep, one process per agent, as a subprocess per run; simulate: the in-process reference simulator in a worker pool (much faster, same results)",
    )
    p.add_argument(
        "-j",
        "--jobs",
        type=argtypes.positive_int,
        default=None,
        metavar="WORKERS",
        help="runs at a time (default: half the CPU cores for run, since each run is several processes; all cores for simulate)",
    )
    p.add_argument(
        "--out", type=argtypes.output_dir, required=True, metavar="DIR", help="sweep directory (created if missing)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace a different sweep's manifest in DIR (runs with unchanged parameters are still reused)",
    )
    p.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS",
        help="run every run as a task of a Dask scheduler: local[:N] starts N single-threaded workers on this "
        "machine (default N: -j), tcp://HOST:PORT or tls://HOST:PORT reaches `dask scheduler` (workers: "
        "`dask worker ADDRESS --nthreads 1` with HANES installed); needs pip install -e '.[cluster]'",
    )
    p.add_argument(
        "--cluster-certs",
        type=Path,
        default=None,
        metavar="DIR",
        help="with --cluster tls://...: the deploy CA's ca.pem and this client's dask-client.pem/.key "
        "(deploy/make-certs.sh DIR --dask)",
    )
    p.add_argument(
        "--keep",
        choices=("all", "metrics"),
        default="all",
        help="with --cluster: the files each run sends back (metrics: metrics.json only, no trajectory)",
    )
    p.add_argument(
        "--agents-per-process",
        type=argtypes.positive_int,
        default=1,
        metavar="K",
        help="engine run: host K agents per process (default 1)",
    )
    p.add_argument(
        "--timeout",
        type=argtypes.positive_float,
        default=None,
        metavar="S",
        help="engine run: each run's `hanes run --timeout` (default: hanes run's)",
    )
    _unstable_arg(p)
    p.set_defaults(func=sweep.cmd_sweep)
    return p
