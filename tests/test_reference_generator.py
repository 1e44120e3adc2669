"""Reference kind ``generator``: a leader node x_0' = A x_0 from x_0(0) (the command generator).

Closed form for an oscillator, the followers of a chain tracking it in the simulator, and
one-line errors for the ways the table can be wrong.
"""

from __future__ import annotations

import numpy as np
import pytest

from hanes_agents.nash import solve
from hanes_agents.scenario import ScenarioError, load_scenario_text
from hanes_agents.simulate import simulate

OSC = """
dt = 0.01
t_final = {t_final}

[game]
solver = "local_nash"

[defaults]
A = [[0.0, 1.0], [-1.0, 0.0]]
B = [[0.0], [1.0]]

[[agents]]
id = "1"
role = "leader"
x0 = [0.0, 0.0]

[[agents]]
id = "2"
x0 = [0.5, -0.5]

[[agents]]
id = "3"
x0 = [-0.5, 0.5]

[graph]
adjacency = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]

[reference]
{reference}

[hybrid]
enabled = false
"""
GEN = 'kind = "generator"\nx0 = [1.0, 0.0]'


def test_the_generator_is_the_oscillators_closed_form():
    sc = load_scenario_text(OSC.format(t_final=1.0, reference=GEN), "osc.toml")
    for t in (0.0, 0.37, 2.0, 11.5):
        x, dx = sc.reference.value_at(t)
        assert x == pytest.approx([np.cos(t), -np.sin(t)], abs=1e-12)
        assert dx == pytest.approx([-np.sin(t), -np.cos(t)], abs=1e-12)  # x_0' = A x_0


def test_followers_track_the_generated_trajectory():
    sc = load_scenario_text(OSC.format(t_final=15.0, reference=GEN), "osc.toml")
    res = simulate(sc, solve(sc))
    x_ref = np.array([sc.reference.value_at(t)[0] for t in res.t])
    gap = np.abs(res.x - x_ref[:, None, :]).max(axis=(1, 2))
    assert gap[0] > 0.9 and gap[-1] < 1e-2  # from far off to on the unit circle with it
    assert np.abs(x_ref[-1]).max() > 0.5  # and the reference still moves: not a regulation to 0


@pytest.mark.parametrize(
    ("reference", "field", "why"),
    [
        ('kind = "generator"', "reference.x0", "required"),
        (GEN + "\nvector = [1.0, 0.0]", "reference.vector", "no vector"),
        (GEN + "\namplitude = 1.0", "reference.amplitude", "not a parameter of kind 'generator'"),
        ('kind = "constant"\nvalue = 1.0\nx0 = [1.0, 0.0]', "reference.x0", "only a generator"),
    ],
)
def test_a_wrong_generator_table_is_one_clear_error(reference, field, why):
    with pytest.raises(ScenarioError) as err:
        load_scenario_text(OSC.format(t_final=1.0, reference=reference), "osc.toml")
    assert field in str(err.value) and why in str(err.value)
