"""What a process fault keeps: the recorder, the router or an agent killed by SIGKILL mid-run.

Each case is a real ``hanes run`` of a scenario on 127.0.0.1, killed at a fraction of its
steps (as its progress line shows them), and then read back:

* **recorder** killed at 10 %, 50 % and 90 %: the samples per agent in ``run.rrd`` (``hanes
  report --json``) against the steps the run has, and the ledger's missing / recovered;
* **router** (``hanes router``, the run through ``--connect``) killed for good at 50 %: the
  rows in ``trajectory.npz`` against the steps each agent completed (its spool's ``done_to``);
* **agent** 3 killed at 50 %: its rows kept against the steps it completed, and its samples
  in the recording.

    python bench/process_faults.py [--scenario scenarios/leader_follower.toml] [--t-final 30]

Prints one line per case; exit 0 whatever the figures (it measures, it does not judge).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-m", "hanes_agents.cli"]


def _shown(text: str) -> int:
    return max((int(k) for k in re.findall(r"hanes run: step (\d+)/", text)), default=-1)


def _pid(pattern: str) -> int | None:
    out = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout.split()
    return int(out[0]) if out else None


def _free_port() -> int:
    from hanes_bus.session import free_port

    return free_port()


def _run(args: argparse.Namespace, out: Path, victim: str, at: float, extra: list[str]) -> dict:
    """One run, ``victim`` ("recorder", "router", "agent") SIGKILLed once the progress shows ``at`` of the steps."""
    router = None
    cmd = [*CLI, "run", args.scenario, "--out", str(out), "--set", f"t_final={args.t_final}", *extra]
    if victim == "router":
        ep = f"tcp/127.0.0.1:{_free_port()}"
        router = subprocess.Popen(
            [*CLI, "router", "--listen", ep], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        time.sleep(1.0)
        cmd += ["--connect", ep, "--router-grace", "3"]
    err = out.parent / f"{out.name}.stderr"
    with open(err, "w") as fh:
        run = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=fh)
    steps = round(args.t_final / args.dt) + 1
    target = int(at * steps)
    shown = -1
    try:
        while run.poll() is None and (shown := _shown(err.read_text())) < target:
            time.sleep(0.05)
        t_kill = time.time()
        if victim == "recorder":
            pid = _pid(f"cli record .*{out / 'run.rrd'}")
        elif victim == "agent":
            pid = _pid(f"cli host .* --agents 3 .*--spool {out / 'spool'}")
        else:
            pid = router.pid if router is not None else None
        if pid is not None and run.poll() is None:
            os.kill(pid, signal.SIGKILL)
        run.wait(timeout=300)
    finally:
        for p in (run, router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    m = json.loads((out / "metrics.json").read_text())
    rep = subprocess.run([*CLI, "report", "--json", str(out / "run.rrd")], capture_output=True, text=True)
    r = json.loads(rep.stdout) if rep.returncode == 0 else None
    return {"rc": run.returncode, "shown": shown, "steps": steps, "t_kill": t_kill, "metrics": m, "report": r}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="scenarios/leader_follower.toml")
    ap.add_argument("--t-final", type=float, default=30.0)
    ap.add_argument("--dt", type=float, default=0.01, help="the scenario's dt (for the step count)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="hanes-faults-") as tmp:
        root = Path(tmp)
        for at in (0.1, 0.5, 0.9):
            res = _run(args, root / f"rec{int(at * 100)}", "recorder", at, [])
            m, r = res["metrics"], res["report"]
            led = m.get("recorder") or {}
            samples = r["samples"] if r else {}
            worst = min(samples.values(), default=0) / res["steps"]
            print(
                f"recorder killed at step {res['shown']}/{res['steps']}: exit {res['rc']}; run.rrd holds "
                f"{worst:.2%} of the steps for the agent with fewest ({samples}); ledger missing "
                f"{led.get('missing')}, recovered {led.get('recovered')}; deaths "
                f"{[(d['status'], d['restarted']) for d in m.get('recorder_deaths', [])]}",
                flush=True,
            )
        res = _run(args, root / "router", "router", 0.5, ["--no-record"])
        m = res["metrics"]
        done = {s["host"]: s["done_to"] for s in m["spools"]["merged"] if s["life"] == 0}
        print(
            f"router killed for good at step {res['shown']}/{res['steps']}: exit {res['rc']}; trajectory.npz "
            f"complete to step {m['complete_to_step']}; each agent's last step kept {m['agent_steps']} "
            f"against completed (spools) {done}",
            flush=True,
        )
        res = _run(args, root / "agent", "agent", 0.5, [])
        m, r = res["metrics"], res["report"]
        done = {s["host"]: s["done_to"] for s in m["spools"]["merged"] if s["life"] == 0}
        print(
            f"agent 3 killed at step {res['shown']}/{res['steps']}: exit {res['rc']}; its last step kept "
            f"{m['agent_steps'].get('3')} against completed {done.get('3')} (from its spool: "
            f"{sum(s['added'].get('3', 0) for s in m['spools']['merged'])} steps the bus had not delivered); "
            f"its samples in run.rrd {r['samples'].get('3') if r else None}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
