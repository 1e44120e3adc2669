"""RunSchema: the runtime's messages as the agents send them pass; forged or broken ones do not."""

from __future__ import annotations

from pathlib import Path

from hanes_agents.runtime import RunSchema
from hanes_agents.scenario import load_scenario
from hanes_bus.codec import decode, encode


def _msg(kind, sender, step, body, seq=1):
    return decode(encode(kind, sender, seq, step, step * 0.01, body))


def test_what_the_agents_send_passes_and_forgeries_do_not(tmp_path):
    sc = load_scenario("scenarios/leader_follower.toml")
    s = RunSchema(sc)
    hello = {"host": "3", "heard": ["1"], "ready": True}
    assert s.check("agent", "3", "hello", _msg("hello", "3", 0, hello)) is None
    # a restarted life exists only for a restart the scenario schedules
    assert "schedules 0 restarts" in s.check("agent", "3", "hello", _msg("hello", "3~r1", 0, hello))
    text = Path("scenarios/leader_follower.toml").read_text()
    path = tmp_path / "lf.toml"
    path.write_text(text + '\n[[faults.agents]]\nagent = "3"\nkind = "restart"\nt = 2.0\nduration = 1.0\n')
    restarts = RunSchema(load_scenario(path))
    assert restarts.check("agent", "3", "hello", _msg("hello", "3~r1", 0, hello)) is None
    assert "not life '2'" in restarts.check("agent", "3", "hello", _msg("hello", "3~r2", 0, hello))
    assert "not life 'x'" in restarts.check("agent", "3", "hello", _msg("hello", "3~rx", 0, hello))
    assert "identity" in s.check(
        "agent", "3", "hello", _msg("hello", "4", 0, {"host": "3", "heard": [], "ready": True})
    )
    assert "identity" in s.check("control", "stop", "stop", _msg("stop", "2", 0, {}))
    assert s.check("control", "stop", "stop", _msg("stop", "launcher", 0, {})) is None
    assert s.check("control", "start", "start", _msg("start", "launcher", 0, {})) == "no field 't0'"
    assert "no 'bogus' message" in s.check("agent", "1", "status", _msg("bogus", "1", 0, {}))


def test_a_process_speaks_only_for_its_own_agents():
    owners = {"1": "1", "2": "2"}
    assert RunSchema.owns(["2"], "2", owners) is None
    assert "identity" in RunSchema.owns(["2"], "4", owners)
    assert "identity" in RunSchema.owns(["3"], "4", owners)  # unknown: refused
    assert RunSchema.owns(["3"], "4", owners, first_claim=True) is None and owners["3"] == "4"
    assert "identity" in RunSchema.owns(["3"], "1", owners, first_claim=True)
