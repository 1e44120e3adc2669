"""Session-wide test set-up.

Every process a test starts inherits ``HANES_TEST_SESSION``, so the leftover-process
checks (``runtime_helpers.hosts_running``) count this session's processes only, and an
experiment running beside the suite on the same machine does not fail it.

A suite started in the background of a non-interactive shell has SIGINT ignored, and an
ignored signal is inherited across exec: the launchers that the Ctrl-C tests interrupt
would never see it.  So SIGINT is given back its default here.
"""

import json
import os
import signal
import time

import pytest

os.environ.setdefault("HANES_TEST_SESSION", f"{os.getpid()}-{time.time_ns()}")
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

PARTITION = "scenarios/leader_follower_partition.toml"
PARTITION_SETS = ["emergency.stall=30", "game.solver=coupled"]  # tests/test_runtime_faults.py's figures are coupled's


@pytest.fixture(scope="session")
def partition_run(tmp_path_factory):
    """The partition experiment, simulated and run for real (processes, router, recorder) once
    for the session: the fault tests and the recording review read the same files.

    Stall 30 s: equality is the point, and a loaded machine must not turn a slow barrier into a loss.
    """
    from runtime_helpers import hanes, wait_no_hosts

    root = tmp_path_factory.mktemp("partition")
    sets = [a for o in PARTITION_SETS for a in ("--set", o)]
    sim = hanes("simulate", PARTITION, "--out", str(root / "sim"), *sets)
    assert sim.returncode == 0, sim.stderr
    run = hanes("run", PARTITION, "--out", str(root / "run"), "--quiet", *sets)
    assert run.returncode == 0, run.stderr
    assert wait_no_hosts() == []
    metrics = {k: json.loads((root / k / "metrics.json").read_text()) for k in ("sim", "run")}
    return root, metrics["sim"], metrics["run"]
