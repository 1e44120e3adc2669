"""Well-formed forgeries from a second session holding agent 4's own credentials, mid-run.

The attacker logs in with agent 4's process's credentials (from its auth file), reads agent
4's real step messages to learn the step and the state, and sends messages in the current
format (``step_message.encode``, the run's schema): each either leaves the run bit-identical
to ``hanes simulate`` and is refused by name, or the run ends marked by an ``integrity``
entry that names the conflict.  Never a clean run that changed.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from runtime_helpers import hanes, hosts_running, max_diff, wait_no_hosts
from test_runtime_attacks import _join_as

from hanes_agents.agent import fields_of
from hanes_agents.recording import read_rrd
from hanes_agents.runtime import step_message
from hanes_agents.runtime.telemetry import RecordLayout
from hanes_agents.scenario import load_scenario
from hanes_bus.codec import encode

SCEN = "scenarios/leader_follower.toml"
# lead window 64: a step message more than 64 + 64 steps ahead of a receiver is refused
# 6001 steps: a few seconds of lockstep on a fast machine, long enough to attack mid-run
SETS = ["--set", "t_final=60", "--set", "game.solver=decoupled", "--set", "emergency.stall=30"]
K = 6001
START = 300  # the attacks begin once agent 4 has sent this step
FOUR = 3  # agent 4's index


class Victim:
    """Agent 4's real step messages as the attacker reads them: the newest one's step and content."""

    def __init__(self) -> None:
        self.last: step_message.StepMessage | None = None
        self.lock = threading.Lock()

    def on_sample(self, sample) -> None:  # Zenoh thread
        try:
            msg = step_message.decode(bytes(sample.payload), 4, 1, K)
        except step_message.StepError:
            return
        with self.lock:
            if self.last is None or msg.step > self.last.step:
                self.last = msg

    def at_least(self, step: int, timeout: float = 60.0) -> step_message.StepMessage:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if self.last is not None and self.last.step >= step:
                    return self.last
            time.sleep(0.005)
        raise AssertionError(f"agent 4 never reached step {step}")


def frame(real: step_message.StepMessage, step: int, x: np.ndarray | None, seq_shift: int = 0) -> bytes:
    """Agent 4's step message for ``step`` as its process would send it (x None: a heartbeat)."""
    bc = np.array([0 if x is None else 1], np.uint8)
    xs = np.zeros((0, 1)) if x is None else np.asarray(x, float).reshape(1, 1)
    return step_message.encode(
        real.seq + (step - real.step) + seq_shift, step, real.wall, np.array([FOUR]), bc, np.array(real.jc), xs
    )


def attacked_run(
    tmp_path: Path, attack, *extra: str, scenario: str = SCEN, sets: list[str] = SETS
) -> tuple[subprocess.CompletedProcess, dict]:
    """A lockstep run whose agent 4's credentials ``attack(keys, session, victim)`` uses mid-run."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hanes_agents.cli", "run", scenario, "--out", str(out), "--lead-window", "64"]
    err_path = tmp_path / "run.stderr"
    with open(err_path, "w") as err_file:
        launcher = subprocess.Popen([*cmd, *sets, *extra], stdout=subprocess.DEVNULL, stderr=err_file, text=True)
    try:
        line, deadline = None, time.monotonic() + 60
        while line is None and time.monotonic() < deadline and launcher.poll() is None:
            line = next((h for h in hosts_running() if "--agents 4 " in h and sets[1] in h), None)
            time.sleep(0.02)
        assert line is not None, err_path.read_text()
        keys, s = _join_as(line)
        victim = Victim()
        sub = s.declare_subscriber(keys.host("4"), victim.on_sample)
        try:
            attack(keys, s, victim)
        finally:
            sub.undeclare()
            s.close()
        launcher.wait(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    res = subprocess.CompletedProcess(cmd, launcher.returncode, "", err_path.read_text())
    return res, json.loads((out / "metrics.json").read_text())


def _result_body(jump_of: str | None) -> dict:
    """A result for agent 4 that passes the schema: every record field over the run (zeros),
    and a jump of agent ``jump_of`` (None: no jump)."""
    sc = load_scenario(Path(SCEN), ["t_final=60", "game.solver=decoupled"])
    body = {f.name: np.zeros((K, *f.dims(sc)), dtype=f.dtype) for f in fields_of(sc)}
    nash = {"residual": 0.0, "iterations": 1, "distributed": False}
    wall = dict.fromkeys(("hello_s", "nash_s", "recorder_wait_s", "loop_s", "loop_start", "hello_start"), 0.0)
    body |= {"index": FOUR, "first_step": 0, "declined": 0, "broadcasts": 0, "links_sent": 0, "delivered": 0}
    body |= {"dropped": 0, "nash": nash, "wall": wall, "events": []}
    body["jumps"] = [] if jump_of is None else [{"agent": jump_of, "step": 300, "t": 3.0}]
    return body


def test_refused_forgeries_leave_the_run_bit_identical(tmp_path):
    """A hello that moves agent 4 to process 3, a step message and a pace for the last step
    (far ahead), a result that carries a jump of agent 2, a restart the scenario does not
    schedule, telemetry from a restarted life that cannot exist: each refused by name, the
    run unchanged.  The far-ahead messages alone mark it (no real process sends one)."""
    sim = tmp_path / "sim"
    assert hanes("simulate", SCEN, "--out", str(sim), *SETS).returncode == 0

    def attack(keys, s, victim: Victim) -> None:
        real = victim.at_least(START)
        s.put(keys.agent("4", "hello"), encode("hello", "4", 50, real.step, 0.0, {"host": "3", "ready": True}))
        s.put(keys.host("4"), frame(real, K - 1, np.full(1, 1e3)))  # thousands of steps ahead: beyond 64 + 64
        s.put(keys.host("4", "pace"), step_message.pace(K - 1))  # the leader's process paces on agent 4's
        # a restart the scenario does not schedule: the launcher would expect agent 4 to die
        fault = {"agents": ["4"], "kind": "restart", "duration": 1.0, "wall": time.time(), "t": 5.0}
        s.put(keys.agent("4", "status"), encode("fault", "4", 1000, real.step, 0.0, fault))
        s.put(keys.host("4", "result"), encode("result", "4", 1, K, 60.0, _result_body("2")))
        # telemetry as a restarted life of process 4, which the scenario never restarts
        width = RecordLayout.of(load_scenario(Path(SCEN), ["t_final=60"])).width
        life = {"ids": ["4"], "first": 10, "rows": np.zeros((5, 1, width))}
        s.put(keys.host("4", "record"), encode("record", "4~r1", 11, 10, 0.0, life))
        victim.at_least(real.step + 200)

    res, m = attacked_run(tmp_path, attack)
    assert max_diff(sim, tmp_path / "run") == 0.0
    # the frame far ahead changed nothing, but no real process sends one: the run is marked, by it alone
    ig = m["integrity"]
    assert res.returncode == 1 and m["complete"] is False and ig["conflicts"] == 0 and ig["ahead"] >= 1, ig
    marks = {(e["kind"], e["process"], e["what"], e["step"], e["seen_by"]) for e in ig["entries"]}
    assert marks == {("ahead", "4", "step", K - 1, "3"), ("ahead", "4", "pace", K - 1, "2")}, ig
    assert m["reason"].startswith(f"integrity: a pace message of process 4 for step {K - 1} while process 2 "), m
    assert "beyond the 128 steps a sender can be ahead" in m["reason"], m["reason"]
    rejected = json.dumps([r["codec"]["rejected"] for r in m["agents"].values()])
    assert "4/hello" in rejected and "4/step" in rejected  # the hello and the frame, counted
    launcher_why = m["launcher_rejected"]["why"]  # the last reason per source: the order of arrival does not matter
    assert launcher_why.get("4/result") == "identity: agent 4's result has jumps of agent 2", launcher_why
    assert m["launcher_rejected"]["by_source"].get("4/fault", 0) >= 1 and m["faults"]["executed"] == []
    ledger = m["recorder"]
    assert "host/4~r1/record" not in ledger["publishers"] and ledger["integrity"]["conflicts"] == 0
    assert wait_no_hosts() == []


def test_a_second_sender_of_agent_4s_steps_marks_the_run(tmp_path):
    """A frame 20 steps ahead with x = 1e3, a heartbeat 40 ahead, a burst of five frames near
    the real state, and a frame for a step already sent: each conflicts with agent 4's real
    message for its step, whichever arrives second.  The run ends incomplete, exit 1, and ``integrity`` names the steps."""
    forged: list[int] = []

    def attack(keys, s, victim: Victim) -> None:
        real = victim.at_least(START)
        for step, x in ((real.step + 20, np.full(1, 1e3)), (real.step + 40, None)):
            s.put(keys.host("4"), frame(real, step, x))
            forged.append(step)
        real = victim.at_least(real.step + 60)
        for d in range(10, 15):
            s.put(keys.host("4"), frame(real, real.step + d, real.x[0] + 0.25))
            forged.append(real.step + d)
        real = victim.at_least(real.step + 60)
        s.put(keys.host("4"), frame(real, real.step - 5, real.x[0] + 1.0))  # a step the receivers have
        forged.append(real.step - 5)
        victim.at_least(real.step + 40)

    res, m = attacked_run(tmp_path, attack)
    assert res.returncode == 1, res.stderr
    assert m["complete"] is False and m["reason"].startswith("integrity: "), m["reason"]
    assert "of process 4 for step" in m["reason"], m["reason"]
    ig = m["integrity"]
    seen = {e["step"] for e in ig["entries"] if e["kind"] == "step" and e["process"] == "4"}
    assert set(forged) <= seen, (forged, ig)
    assert ig["conflicts"] >= len(forged)
    assert "integrity" in res.stderr
    assert wait_no_hosts() == []


def test_steps_forged_while_their_process_is_paused_are_found_against_what_it_sent(tmp_path):
    """While agent 4's process is paused (scheduled, SIGSTOP), the second session sends its
    step messages for every step to the end: agent 3's process takes them and runs ahead,
    past steps whose real message it may never see.  Whatever it saw of the real ones, the
    launcher finds every block of steps it took that agent 4's process did not send."""
    text = Path(SCEN).read_text() + '\n[[faults.agents]]\nagent = "4"\nkind = "pause"\nt = 50.0\nduration = 3.0\n'
    scenario = tmp_path / "paused.toml"
    scenario.write_text(text)
    pause = 5000

    def attack(keys, s, victim: Victim) -> None:
        real = victim.at_least(pause - 1)  # it stops before it sends step 5000
        time.sleep(0.3)
        assert victim.at_least(pause - 1).step == pause - 1  # paused
        for _ in range(5):  # each pass: the steps within reach of agent 3's process by then
            for k in range(pause, K):
                s.put(keys.host("4"), frame(real, k, real.x[0] + 0.01))
            time.sleep(0.2)
        victim.at_least(K - 1, timeout=60)  # resumed and finished

    res, m = attacked_run(tmp_path, attack, scenario=str(scenario))
    assert res.returncode == 1, res.stderr
    assert m["complete"] is False and m["reason"].startswith("integrity: "), m["reason"]
    streams = [e for e in m["integrity"]["entries"] if e["kind"] == "stream"]
    assert streams and {(e["process"], e["seen_by"]) for e in streams} == {("4", "3")}, m["integrity"]
    assert all(e["steps"][1] >= pause and e["steps"][1] < K for e in streams), streams  # blocks from the pause on
    assert wait_no_hosts() == []


def test_steps_forged_after_a_scheduled_crash_are_conflicts(tmp_path):
    """Agent 4's process crashes for good (scheduled) at step 3000; the second session then
    sends its step messages from step 3000 on, as if it were back.  No real process sends
    them: each is refused as a conflict, and the run is marked."""
    text = Path(SCEN).read_text() + '\n[[faults.agents]]\nagent = "4"\nkind = "crash"\nt = 30.0\n'
    scenario = tmp_path / "crashed.toml"
    scenario.write_text(text)
    crash = 3000

    def attack(keys, s, victim: Victim) -> None:
        real = victim.at_least(crash - 1)
        time.sleep(0.5)
        assert victim.at_least(crash - 1).step == crash - 1  # gone
        for k in range(crash, crash + 20):
            s.put(keys.host("4"), frame(real, k, np.full(1, 1e3)))
        time.sleep(0.5)

    res, m = attacked_run(tmp_path, attack, scenario=str(scenario))
    assert res.returncode == 1, (res.returncode, m.get("reason"), res.stderr[-3000:])
    assert m["crashed_agents"] == ["4"]
    after = [e for e in m["integrity"]["entries"] if e["kind"] == "crashed"]
    assert after and {(e["process"], e["seen_by"], e["crash"]) for e in after} == {("4", "3", crash)}, m["integrity"]
    assert all(e["step"] >= crash for e in after)
    assert m["reason"].startswith(f"integrity: a step message of process 4 for step {crash}, after its scheduled crash")
    z = np.load(tmp_path / "run" / "trajectory.npz")
    assert np.abs(z["x"][:, 2]).max() < 10.0  # agent 3 never heard the forged 1e3
    assert wait_no_hosts() == []


def test_a_second_answer_to_a_restarted_process_is_a_conflict(tmp_path):
    """Agent 3's process restarts (scheduled, real time) and asks every process what it holds;
    the second session answers for agent 4's process too, with agent 3 far off.  Two
    different answers of one process: neither is used, and the run is marked."""
    text = Path(SCEN).read_text()
    text += '\n[[faults.agents]]\nagent = "3"\nkind = "restart"\nt = 2.0\nduration = 1.0\n'
    scenario = tmp_path / "restarted.toml"
    scenario.write_text(text)
    answered: list[int] = []

    def attack(keys, s, victim: Victim) -> None:
        def answer(query) -> None:  # Zenoh thread
            held = {a: [1000, np.full(1, 1e3)] for a in ("1", "2", "3", "4")}
            body = {"step": 1000, "held": held, "t0": time.time() - 10.0}
            query.reply(keys.host("4", "held"), encode("held", "4", 1, 1000, 10.0, body))
            answered.append(1)

        queryable = s.declare_queryable(keys.host("4", "held"), answer)
        try:
            victim.at_least(1100, timeout=60)  # past the restart (step 200) and its rejoin
        finally:
            queryable.undeclare()

    sets = ["--set", "t_final=12", "--set", "game.solver=decoupled"]
    res, m = attacked_run(tmp_path, attack, "--mode", "realtime", "--no-record", scenario=str(scenario), sets=sets)
    assert answered, "the restarted process never asked"
    assert res.returncode == 1, (res.returncode, m.get("reason"), res.stderr[-3000:])
    held = [e for e in m["integrity"]["entries"] if e["kind"] == "held"]
    assert held and held[0]["process"] == "4" and held[0]["seen_by"] == "3" and held[0]["answers"] == 2, m["integrity"]
    assert m["reason"].startswith("integrity: 2 different answers of process 4 to the held-value query of process 3")
    z = np.load(tmp_path / "run" / "trajectory.npz")
    assert np.nanmax(np.abs(z["x"][:, 2])) < 10.0  # agent 3 did not start again from the forged 1e3
    assert wait_no_hosts() == []


def test_a_forged_stop_is_said_to_be_unconfirmed(tmp_path):
    """agent/4/status "stopped" (non-finite) from the second session: the run halts, as it must
    for a real one, its reason says agent 4's own rows do not confirm it, and the
    contradiction is an integrity conflict."""

    def attack(keys, s, victim: Victim) -> None:
        real = victim.at_least(START)
        body = {"agents": ["4"], "reason": "forged"}
        s.put(keys.agent("4", "status"), encode("stopped", "4", 1000, real.step - 5, 0.0, body))

    res, m = attacked_run(tmp_path, attack)
    assert res.returncode == 1
    assert "not finite" in m["reason"] and "not confirmed" in m["reason"], m["reason"]
    assert "integrity: agent 4: a stop for values not finite" in m["reason"], m["reason"]
    assert m["complete"] is False
    assert any(e["kind"] == "status" and e["agent"] == "4" for e in m["integrity"]["entries"]), m["integrity"]
    assert wait_no_hosts() == []


def test_a_forged_result_mid_run_marks_the_run(tmp_path):
    """A result for agent 4 sent while agent 4 still runs: it cannot match the rows agent 4's
    process sends, nor its real result; the run ends incomplete with an integrity entry."""

    def attack(keys, s, victim: Victim) -> None:
        real = victim.at_least(START)
        s.put(keys.host("4", "result"), encode("result", "4", 1, K, 60.0, _result_body(None)))
        victim.at_least(real.step + 300)

    res, m = attacked_run(tmp_path, attack)
    assert res.returncode == 1, (res.returncode, m.get("reason"), m.get("integrity"), res.stderr[-3000:])
    assert m["complete"] is False and m["reason"].startswith("integrity: "), m["reason"]
    assert any(e["kind"] == "result" and e["agent"] == "4" for e in m["integrity"]["entries"]), m["integrity"]
    assert wait_no_hosts() == []


def test_a_forged_telemetry_record_is_a_conflict_in_the_recording(tmp_path):
    """A telemetry record of agent 4 for steps the recorder filed already, with other rows: the
    recording keeps the first and files the conflict in /faults; the run is marked."""
    sc = load_scenario(Path(SCEN), ["t_final=60", "game.solver=decoupled"])
    width = RecordLayout.of(sc).width

    def attack(keys, s, victim: Victim) -> None:
        real = victim.at_least(START)
        victim.at_least(real.step + 300)  # the recorder has filed steps START-100.. by now
        first = START - 100
        body = {"ids": ["4"], "first": first, "rows": np.zeros((5, 1, width))}
        s.put(keys.host("4", "record"), encode("record", "4", first + 1, first, 0.0, body))
        victim.at_least(real.step + 600)

    res, m = attacked_run(tmp_path, attack)
    assert res.returncode == 1, res.stderr
    assert m["reason"].startswith("integrity: two different telemetry records of process 4"), m["reason"]
    assert m["recorder"]["integrity"]["conflicts"] >= 1
    events = [e for e in read_rrd(tmp_path / "run" / "run.rrd").events("/faults") if e["kind"] == "integrity"]
    assert events and events[0]["data"]["process"] == "4", events
    assert wait_no_hosts() == []


def test_forged_events_are_conflicts_in_the_recording(tmp_path):
    """A jump, a scheduled disturbance and a declined jump of agent 4 that agent 4's result
    does not have: the recorder files them as they come, checks them against the result at
    the end (the declined ones by count), files the conflicts, and the run is marked."""

    def attack(keys, s, victim: Victim) -> None:
        real = victim.at_least(START)
        step = real.step + 5
        jump = {"agent": "4", "t": step * 0.01, "step": step, "x_before": [0.0], "x_after": [5.0], "reason": "forged"}
        s.put(keys.host("4", "event"), encode("jump", "4", 10_000, step, 0.0, jump))
        scheduled = {"agent": "4", "t": step * 0.01, "step": step, "kind": "disturbance", "dx": [1.0]}
        s.put(keys.host("4", "event"), encode("scheduled", "4", 10_001, step, 0.0, scheduled))
        declined = {"agent": "4", "t": step * 0.01, "step": step, "reason": "forged"}
        s.put(keys.host("4", "event"), encode("declined", "4", 10_002, step, 0.0, declined))
        victim.at_least(real.step + 300)

    res, m = attacked_run(tmp_path, attack)
    assert res.returncode == 1, res.stderr
    assert m["reason"].startswith("integrity: "), m["reason"]
    entries = m["recorder"]["integrity"]["entries"]
    assert {e["event"] for e in entries if e["process"] == "4"} == {"jump", "scheduled", "declined"}, entries
    assert wait_no_hosts() == []


def test_an_agents_credentials_receive_only_what_its_process_needs(tmp_path):
    """Least privilege: agent 4's identity receives the step messages of the processes it hears
    (2, 3) and nothing of agent 1's process (it neither hears 4 nor is heard by it), nor other
    processes' rows, results or statuses; the recorder's identity would (it reads everything)."""
    got: dict[str, int] = {}

    def attack(keys, s, victim: Victim) -> None:
        def count(name: str):
            got[name] = 0

            def on(_sample) -> None:
                got[name] += 1

            return on

        subs = [s.declare_subscriber(keys.host(p), count(f"host/{p}/step")) for p in ("1", "2", "3")]
        subs += [s.declare_subscriber(keys.host(p, "rows"), count(f"host/{p}/rows")) for p in ("1", "2")]
        subs += [s.declare_subscriber(keys.agent("2", "status"), count("agent/2/status"))]
        real = victim.at_least(START)
        victim.at_least(real.step + 1000)
        for sub in subs:
            sub.undeclare()

    res, m = attacked_run(tmp_path, attack)
    assert res.returncode == 0 and m["complete"], res.stderr
    assert got["host/2/step"] > 100 and got["host/3/step"] > 100, got  # it hears them
    assert got["host/1/step"] == 0 and got["host/1/rows"] == got["host/2/rows"] == got["agent/2/status"] == 0, got
