"""What each ``hanes`` subcommand does, once its arguments have been parsed and checked."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from contextlib import nullcontext
from pathlib import Path

from hanes_agents.cli.argtypes import EXIT_USAGE, fail

EXIT_NO_SOLUTION = 3
DEFAULT_SPOOL = Path("hanes-spool")  # hanes host's spool directory (RUN beneath it), in its working directory
ROLES_SHOWN = 12  # agents named in `hanes validate`'s one line; the rest are counted by role


def _load(args: argparse.Namespace):
    from hanes_agents.scenario import load_scenario

    overrides = list(args.overrides)
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    return load_scenario(args.scenario, overrides)


def _zenoh_config_problem(path: Path | None) -> str | None:
    """Why the Zenoh config file at ``path`` cannot be used, or ``None`` (no file, or a per-process template)."""
    if path is None or "{cn}" in str(path) or "{run}" in str(path):
        return None
    from hanes_bus.session import ConfigError, config_from_file

    try:
        config_from_file(path)
    except ConfigError as err:
        return " ".join(str(err).split())
    return None


def _replacing(cmd: str, out: Path, gone: list[str]) -> None:
    if gone:
        print(f"hanes {cmd}: replacing an earlier run's {', '.join(sorted(set(gone)))} in {out}", file=sys.stderr)


def _summary(what: str, m: dict) -> str:
    """One line of a run's headline figures from its metrics."""
    t_conv = "never" if m["t_conv"] is None else f"{m['t_conv']:.2f} s"
    msgs = m["messages"]
    line = (
        f"{what}: {m['steps']} steps in {m['loop_s']:.3f} s ({m['steps_per_s']:.0f} steps/s); "
        f"t_conv {t_conv}, |e_final| {m['e_final']:.3g}, {m['jump_count']} jumps, "
        f"messages sent {msgs['sent']} delivered {msgs['delivered']} dropped {msgs['dropped']}"
    )
    stability = (m.get("nash") or {}).get("stability")
    if stability:  # what the network check proves for this loop: metrics.json -> nash.stability
        line += f"\nnetwork loop {stability['verdict']}: {stability['condition']}"
    return line + "".join(f"\ndegraded: {why}" for why in m.get("degraded", []))


def _network(sc):
    """The network check with the period scan, and the strategy it checked (None: critic gains)."""
    from hanes_agents.nash import scenario_network, solve

    if sc.game.gain_source != "solver":
        return None, None
    strategy = solve(sc, eigenvalues=False)
    return scenario_network(sc, scan=True, strategy=strategy), strategy


def _unstable(cmd: str, sc, allow: bool, strategy=None) -> int | None:
    """Exit 2 (with the eigenvalue and the agents) when the network loop is unstable, unless
    allowed.  ``strategy``: the profile the run will use, when it is solved already."""
    from hanes_agents.nash import network_problem, scenario_network

    ns = scenario_network(sc, strategy=strategy)
    if ns is not None and ns.unknown is not None:
        print(f"hanes {cmd}: warning: network loop stability unknown: {ns.unknown}", file=sys.stderr)
    why = network_problem(sc, ns=ns) if ns is not None else None
    if why is None:
        return None
    if allow:
        print(f"hanes {cmd}: warning: {why}; running it anyway (--allow-unstable)", file=sys.stderr)
        return None
    return fail("hanes", f"{sc.path}: {why} (--allow-unstable runs it anyway)")


def cmd_validate(args: argparse.Namespace) -> int:
    from hanes_agents.cli.stages import Stages

    stages = Stages("hanes validate")
    try:
        return _validate(args, stages)
    finally:
        stages.close()


def _validate(args: argparse.Namespace, stages) -> int:
    from hanes_agents.nash import critic_verdict, network_problem, scenario_verdict

    with stages.stage(f"loading {args.scenario}"):
        sc = _load(args)
    shown = sc.agents[:ROLES_SHOWN]  # one line: a few thousand agents would make it a page
    roles = ", ".join(f"{a.id}:{a.role}" for a in shown)
    if len(sc.agents) > len(shown):
        counts = {r: sum(a.role == r for a in sc.agents) for r in dict.fromkeys(a.role for a in sc.agents)}
        tally = ", ".join(f"{n} {r}{'s' * (n != 1)}" for r, n in counts.items())
        roles += f", ... ({len(sc.agents) - len(shown)} more; in all {tally})"
    with stages.stage(f"solving the game and checking the network loop of {sc.N} agents"):
        ns, strategy = _network(sc)
    if ns is not None and (why := network_problem(sc, ns=ns)) is not None:
        return fail("hanes", f"{sc.path}: {why}")
    if ns is None:
        verdict = critic_verdict()
    else:
        searching = sc.trigger.rule == "static" and ns.unknown is None  # the only slow part: say so
        with (
            stages.stage("searching sigma*, the static rule's largest certified sigma") if searching else nullcontext()
        ):
            verdict = scenario_verdict(sc, ns, strategy, search=True)
        cert = verdict.figures.get("certificate")
        if cert is not None and not cert["proven"]:
            print(
                f"hanes validate: warning: trigger.sigma = {sc.trigger.sigma:g} is above sigma* = "
                f"{cert['sigma_star'] or 0.0:.3g}, the largest sigma with a stability certificate: "
                "nothing is proven for this loop",
                file=sys.stderr,
            )
    loop = f"network loop {verdict.verdict}: {verdict.condition}"
    if ns is not None and sc.trigger.rule != "periodic" and verdict.verdict != "unknown":
        # what synchronous broadcasting would allow; rho(T_h) is not monotone in h, and an
        # event-triggered agent may wait longer than its miet: this bounds nothing for the rule
        if ns.hold_limit is None:
            loop += "; broadcast periods not scanned (more than 64 states)"
        elif ns.hold_limit >= ns.hold_scan:
            loop += f"; synchronous broadcasts every h steps are stable for each h <= {ns.hold_scan} scanned"
        else:
            loop += (
                f"; synchronous broadcasts every h steps are stable for each h <= {ns.hold_limit} "
                f"({ns.hold_limit * sc.dt:g} s), not at h = {ns.hold_limit + 1}"
            )
    widths = sorted({a.m_own for a in sc.agents})
    m_txt = f"m={sc.m}" if len(widths) == 1 else f"m_i={'..'.join(map(str, (widths[0], widths[-1])))}"
    if args.json:
        out = {"scenario": sc.path, "ok": True, "N": sc.N, "steps": sc.steps, "seed": sc.seed}
        out["stability"] = verdict.as_dict()
        if ns is not None:
            out["stability"]["figures"]["hold_limit"] = ns.hold_limit
        print(json.dumps(out, indent=2))
        return 0
    print(
        f"{sc.path}: ok — {sc.N} agents (n={sc.n}, {m_txt}) [{roles}], game {sc.game.type}/{sc.game.solver}, "
        f"{sc.steps} steps of {sc.dt} s, seed {sc.seed}; {loop}"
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
    from hanes_agents.results import clear_outputs, run_reference, solve_timed

    sc = _load(args)
    solved = solve_timed(sc)  # once: for the network check and for the run
    if (rc := _unstable("simulate", sc, args.allow_unstable, solved[0])) is not None:
        return rc
    _replacing("simulate", args.out, clear_outputs(args.out))
    m = run_reference(sc, args.out, plot=args.plot, solved=solved)
    if not m["complete"]:
        print(f"hanes simulate: stopped: {m['reason']}", file=sys.stderr)
        print(
            f"wrote {args.out / 'trajectory.npz'}, {args.out / 'metrics.json'} (complete to step {m['complete_to_step']})"
        )
        return 1
    print(_summary(sc.name, m))
    print(
        f"wrote {args.out / 'trajectory.npz'}, {args.out / 'metrics.json'}"
        + (f", {args.out / 'overview.png'}" if args.plot else "")
    )
    return 0


def cmd_host(args: argparse.Namespace) -> int:
    import asyncio

    from hanes_agents.runtime import Host, Options, PeerLost, RouterUnreachable, tie_to_parent
    from hanes_agents.scenario import listing

    tie_to_parent()
    sc = _load(args)
    ids = [a for a in args.agents.split(",") if a]
    known = [x.id for x in sc.agents]
    if not ids:
        return fail("hanes", f"{sc.path}: --agents names no agent (ids: {listing(known)})")
    for a in ids:
        if a not in known:
            return fail("hanes", f"{sc.path}: --agents: no agent with id {a!r} (ids: {listing(known)})")
    if len(set(ids)) != len(ids):
        return fail("hanes", f"--agents names an agent twice: {args.agents!r}")
    if (why := _zenoh_config_problem(args.zenoh_config)) is not None:
        return fail("hanes", why)
    opts = Options(
        connect=args.connect,
        run_id=args.run,
        lease_ms=args.lease_ms,
        on_peer_loss=args.on_peer_loss,
        mode=args.mode,
        time_scale=args.time_scale,
        lead_window=args.lead_window,
        rt_priority=args.rt_priority,
        telemetry=args.telemetry,
        rejoin=args.rejoin,
        zenoh_config=args.zenoh_config,
        launcher_grace=args.launcher_grace,
        auth_file=args.auth_file,
        spool=None if args.no_spool else (args.spool or DEFAULT_SPOOL / args.run),
        spool_tidy=(DEFAULT_SPOOL / args.run, DEFAULT_SPOOL) if args.spool is None and not args.no_spool else (),
    )
    try:
        if os.environ.get("HANES_PROFILE_DIR"):  # developer aid: one cProfile dump per process
            import cProfile
            import time

            # CPU time of the loop's thread: on a busy machine wall time lands on whatever ran
            # when the process was descheduled
            out = Path(os.environ["HANES_PROFILE_DIR"]) / f"host-{ids[0]}.prof"
            prof = cProfile.Profile(time.thread_time)
            prof.runctx("asyncio.run(Host(sc, ids, opts).run())", globals(), locals())
            prof.dump_stats(str(out))
        else:
            stopped = asyncio.run(Host(sc, ids, opts).run())
            if stopped is not None:
                print(f"hanes host {','.join(ids)}: stopped: {stopped}", file=sys.stderr)
                return 1
    except RouterUnreachable as err:  # the endpoint given: the input's, not the run's
        print(f"hanes host {','.join(ids)}: {err}", file=sys.stderr)
        return EXIT_USAGE
    except (PeerLost, TimeoutError) as err:
        print(f"hanes host {','.join(ids)}: {err}", file=sys.stderr)
        return 1
    except OSError as err:  # its spool file: a full disk, a directory it may not write
        print(f"hanes host {','.join(ids)}: {err.filename or ''}: {err.strerror or err}", file=sys.stderr)
        return 2
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from hanes_agents.runtime import Prestarted

    sc = _load(args)
    # first: the fork server and the warm recorder import while this process validates.
    # (Started before the scenario's load instead, they came up no sooner: on two cores the
    # three processes' imports only share the CPU differently; measured, docs/runtime.md.)
    pre = Prestarted(hosts=args.spawn != "none", recorder=not args.no_record)
    try:
        return _run_with(args, sc, pre)
    finally:
        pre.close()


def _run_with(args: argparse.Namespace, sc, pre) -> int:
    from hanes_agents.nash import solve
    from hanes_agents.runtime import Launcher, RunFailed, RunOptions
    from hanes_agents.scenario import listing

    strategy = solve(sc, eigenvalues=False)  # once: for the network check and the run's summary
    central = not strategy.local and sc.game.type == "graphical" and sc.game.gain_source == "solver"
    if central and args.agents_per_process < sc.N:
        return fail(
            "hanes",
            f"{sc.path}: game.solver = {sc.game.solver!r} reads other agents' current errors, which the step "
            "messages do not carry: it is a reference for hanes simulate and hanes nash "
            f"(or host every agent in one process: --agents-per-process {sc.N})",
        )
    if (rc := _unstable("run", sc, args.allow_unstable, strategy)) is not None:
        return rc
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
        lead_window=args.lead_window,
        on_agent_loss=args.on_agent_loss,
        rt_priority=args.rt_priority,
        record=None if args.no_record else (args.record or args.out / "run.rrd"),
        serve=args.serve,
        linger=args.linger,
        connect=args.router_connect or [],
        run_id=args.run_id,
        spawn=args.spawn,
        zenoh_config=args.zenoh_config,
        router_grace=args.router_grace,
        recorder_restarts=args.recorder_restarts,
    )
    ids = [a.id for a in sc.agents]
    if args.spawn not in ("all", "none"):
        wanted = [a for a in args.spawn.split(",") if a]
        unknown = [a for a in wanted if a not in ids]
        if not wanted:
            return fail("hanes", f"--spawn names no agent (all, none, or ids of {listing(ids)})")
        if unknown:
            return fail("hanes", f"{sc.path}: --spawn: no agent with id {unknown[0]!r} (ids: {listing(ids)})")
    if (why := _zenoh_config_problem(args.zenoh_config)) is not None:
        return fail("hanes", why)
    if args.spawn != "all" and not args.router_connect:
        print(
            "hanes: error: run: --spawn needs --connect (agents started elsewhere must reach the router)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if args.serve and args.no_record:
        print("hanes: error: run: --serve needs the recorder (drop --no-record)", file=sys.stderr)
        return EXIT_USAGE
    from hanes_agents.results import clear_outputs

    if opts.spawn != "none" or not opts.connect:
        _replacing("run", args.out, clear_outputs(args.out, opts.record))
    launcher = Launcher(sc, opts, strategy, pre)
    try:
        m = launcher.run()
    except RunFailed as err:  # before the run could start: no router at --connect, no such Zenoh config
        print(f"hanes run: {err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        return _run_verdict(args, sc, opts, m)
    finally:
        if opts.serve:
            launcher.linger()  # the results are written and said; the viewer may stay up


def _run_verdict(args: argparse.Namespace, sc, opts, m: dict) -> int:
    """What ``hanes run`` says about a run that ran: exit 0, or EXIT_RUN_FAILED with what was kept."""
    from hanes_agents.runtime import EXIT_RUN_FAILED

    if not m["complete"]:
        last = m["complete_to_step"]
        kept = f"steps 0..{last} of every agent" if last >= 0 else "no step of every agent"
        print(f"hanes run: incomplete: {m['reason']}; partial results ({kept}) in {args.out}", file=sys.stderr)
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
        from hanes_agents.recording import NotARecording, check_rrd_file, read_rrd, repair_rrd

        src = args.repair
        try:
            check_rrd_file(src)  # never rewrite what is not a recording
        except NotARecording as err:
            return fail("hanes", str(err))
        tmp = src.with_name(src.name + ".repairing")
        try:
            repair_rrd(src, tmp)
        except RuntimeError as err:
            tmp.unlink(missing_ok=True)
            return fail("hanes", f"{src}: could not repair: {str(err).splitlines()[-1] if str(err) else err}")
        tmp.replace(src)  # only now, and atomically, is the original replaced
        rec = read_rrd(src)
        print(
            f"hanes record: repaired {src} ({len(rec.entities())} entities, footer {'present' if rec.has_footer else 'missing'})",
            file=sys.stderr,
        )
        return 0
    if args.scenario is None or args.out is None or args.run is None:
        print("hanes: error: record: SCENARIO, --out and --run are required (or --repair FILE.rrd)", file=sys.stderr)
        return EXIT_USAGE
    from hanes_agents.runtime import tie_to_parent

    tie_to_parent()  # started by `hanes run`: SIGTERM (and a footer) when the launcher dies
    sc = _load(args)
    if (why := _zenoh_config_problem(args.zenoh_config)) is not None:
        return fail("hanes", why)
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
            mode=args.mode,
            zenoh_config=args.zenoh_config,
            auth_file=args.auth_file,
        )
        out = asyncio.run(recorder.run(timeout=args.timeout))
        print(f"hanes record: {out['samples']} samples, {out['jumps']} jumps -> {args.out}", file=sys.stderr)
        if viewer is not None and args.linger != 0:
            import signal

            def stop(*_: object) -> None:
                raise KeyboardInterrupt  # SIGTERM (the launcher's Ctrl-C): stop the viewer, then exit

            signal.signal(signal.SIGTERM, stop)
            Path(str(args.out) + ".serving").write_text((viewer.web_url or viewer.grpc_url) + "\n")  # the file is done
            print(
                f"hanes record: still serving {viewer.web_url or viewer.grpc_url}; Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            viewer.proc.wait(timeout=None if args.linger < 0 else args.linger)
    except (subprocess.TimeoutExpired, KeyboardInterrupt):
        pass
    finally:
        if viewer is not None:
            viewer.stop()
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from hanes_agents.recording import NotARecording, ViewerError, check_rrd_file, screenshot, viewer_command

    try:
        check_rrd_file(args.recording)
    except NotARecording as err:
        return fail("hanes", str(err))
    if args.screenshot is not None:
        try:
            out = screenshot(args.recording, args.screenshot, args.size)
        except ViewerError as err:
            return fail("hanes", f"view: {err}")
        print(f"wrote {out}")
        return 0
    cmd = viewer_command(args.recording, web=args.web)
    if not args.web:
        cmd += ["--window-size", f"{args.size[0]}x{args.size[1]}"]
    try:
        return subprocess.run(cmd).returncode
    except KeyboardInterrupt:
        return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from hanes_agents.runtime import CollectError, collect
    from hanes_agents.scenario import ScenarioError

    try:
        c = collect(args.run_dir, list(args.spools))
    except (CollectError, ScenarioError) as err:
        return fail("hanes", str(err))
    except OSError as err:
        return fail("hanes", f"{err.filename or args.run_dir}: {err.strerror or err}")
    for why in c.refused:
        print(f"hanes collect: left out {why}", file=sys.stderr)
    added = sum(n for s in c.merged if s["host"] != "launcher" for n in s["added"].values())
    print(
        f"hanes collect: {len(c.merged)} spool files, {added} agent steps added; complete to step {c.after} "
        f"(was {c.before}) of {c.metrics['steps']}; wrote {args.run_dir / 'trajectory.npz'}, {args.run_dir / 'metrics.json'}"
    )
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from hanes_agents.runtime import run_router

    if (why := _zenoh_config_problem(args.config)) is not None:
        return fail("hanes", why)
    return run_router(args.listen, args.connect, args.config, args.lease_ms, args.ready_file)


def cmd_report(args: argparse.Namespace) -> int:
    from hanes_agents.recording import NotARecording, check_rrd_file, compare, format_comparison, format_report, report
    from hanes_agents.results import jsonable

    try:
        for path in args.recordings:
            check_rrd_file(path)
        if len(args.recordings) > 1:
            c = compare(list(args.recordings), plot=args.plot)
            print(json.dumps(c, indent=2, default=jsonable) if args.json else format_comparison(c))
            return 0
        r = report(args.recordings[0], plot=args.plot)
    except NotARecording as err:
        return fail("hanes", str(err))
    except RuntimeError as err:  # rerun's reader on a damaged file
        which = ", ".join(map(str, args.recordings))
        return fail("hanes", f"{which}: cannot read the recording: {err}")
    print(json.dumps(r, indent=2, default=jsonable) if args.json else format_report(r))
    return 0
