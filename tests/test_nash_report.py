"""`hanes nash`: one solver's failing figure never hides another's result."""

from __future__ import annotations

from hanes_agents.nash import NotConverged, report
from hanes_agents.scenario import load_scenario


def test_a_gap_that_cannot_be_computed_leaves_every_other_figure(monkeypatch, capsys):
    """local_nash's Nash gaps fail as a best response that does not converge fails: the
    comparison still has every solver with its figures, local_nash's own included, and says
    which figure is missing and why; `hanes nash` prints the table and exits 0."""
    real = report.nash_gaps

    def gaps(scenario, st, z0):
        if st.solver == "local_nash":
            raise NotConverged("best response: no convergence in 500 Newton steps", iterations=500, last_update=1.0)
        return real(scenario, st, z0)

    monkeypatch.setattr(report, "nash_gaps", gaps)
    result = report.compare(load_scenario("scenarios/leader_follower.toml"))
    entries = result["solvers"]
    assert len(entries) >= 5 and all(e["ok"] for e in entries.values()), entries
    ln = entries["local_nash"]
    assert "no convergence in 500 Newton steps" in ln["gap_errors"]["gaps"] and ln["gaps"] is None
    assert ln["local_gaps"] and ln["network"]["stable"]  # its other figures are there
    assert all(e["gaps"] for name, e in entries.items() if name != "local_nash")
    # every solver's loop has its verdict (every-step broadcasts, no faults: a proof, named)
    assert {e["stability"]["verdict"] for e in entries.values()} == {"proven"}
    assert "the sampled loop's spectral radius" in ln["stability"]["condition"]
    table = report.format_table(result)
    assert "local_nash: gaps not computed: NotConverged: best response: no convergence" in table
    from hanes_agents.cli import main

    assert main(["nash", "scenarios/leader_follower.toml"]) == 0
    out = capsys.readouterr().out
    assert "local_nash: gaps not computed" in out and "network loop" in out and "proven" in out
