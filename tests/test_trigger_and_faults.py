"""Event-triggered broadcasting rules and the shared seeded fault decisions."""

import numpy as np
import pytest

from hanes_agents.hybrid import advance_eta, fires
from hanes_agents.scenario import Trigger
from hanes_bus.faults import FaultModel, LinkFault, dropped
from hanes_bus.seeded import uniform


def test_periodic_rule():
    tr = Trigger(rule="periodic", period=3)
    x = np.zeros((2, 1))
    assert [bool(fires(tr, k, x, x, x, np.zeros(2))[0]) for k in range(7)] == [True, False, False, True, False, False, True]


def test_static_rule_threshold():
    tr = Trigger(rule="static", sigma=0.5, floor=0.01)
    x = np.array([[1.0], [1.0]])
    x_hat = np.array([[0.8], [0.9]])
    e = np.array([[0.3], [0.3]])  # threshold 0.5 * 0.3 + 0.01 = 0.16
    assert fires(tr, 5, x, x_hat, e, np.zeros(2)).tolist() == [True, False]


def test_dynamic_rule_fires_later_than_static_with_eta():
    tr = Trigger(rule="dynamic", sigma=0.5, floor=0.0, theta=1.0, eta0=0.05)
    x = np.array([[1.0]])
    e = np.array([[0.3]])
    # |eps|^2 = 0.04 > sigma |e|^2 = 0.045? no: 0.04 < 0.045 -> no fire; with eps 0.25: 0.0625 - 0.045 = 0.0175 < eta0
    assert not fires(tr, 0, x, np.array([[0.8]]), e, np.array([0.05]))[0]
    assert not fires(tr, 0, x, np.array([[0.75]]), e, np.array([0.05]))[0]  # eta absorbs the excess
    assert fires(tr, 0, x, np.array([[0.75]]), e, np.array([0.0]))[0]  # static-like once eta is spent
    eta = advance_eta(tr, np.array([0.05]), x, np.array([[0.75]]), e, 0.01)
    assert eta[0] == pytest.approx(0.05 + 0.01 * (-0.05 + 0.045 - 0.0625))
    assert advance_eta(tr, np.array([0.0]), x, np.array([[0.0]]), np.zeros((1, 1)), 0.01)[0] == 0.0  # kept >= 0


def test_uniform_is_a_pure_function_of_its_keys():
    u = uniform(3, 1, np.arange(1000), 2, 5)
    assert np.array_equal(u, uniform(3, 1, np.arange(1000), 2, 5))
    assert all(uniform(3, 1, k, 2, 5) == u[k] for k in (0, 17, 999))  # order and batching do not matter
    assert 0.0 <= u.min() and u.max() < 1.0


def test_bernoulli_loss_rate_within_binomial_tolerance():
    n, p = 200_000, 0.3
    rate = dropped(11, 2, 5, np.arange(n), p).mean()
    assert abs(rate - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert not dropped(11, 2, 5, np.arange(1000), 0.0).any()
    assert dropped(11, 2, 5, np.arange(1000), 1.0).all()


def test_links_are_independent_streams():
    a = dropped(1, 0, 1, np.arange(5000), 0.5)
    b = dropped(1, 1, 0, np.arange(5000), 0.5)
    assert 0.4 < np.mean(a == b) < 0.6  # asymmetric links are not correlated


def test_fault_model_defaults_and_overrides():
    fm = FaultModel(default=LinkFault(delay=2, loss=0.1), overrides={(0, 1): LinkFault(delay=5)})
    assert fm.link(0, 1) == LinkFault(delay=5, loss=0.0)
    assert fm.link(1, 0) == LinkFault(delay=2, loss=0.1)
    assert not fm.is_perfect and FaultModel().is_perfect
    with pytest.raises(ValueError):
        LinkFault(delay=-1)
    with pytest.raises(ValueError):
        LinkFault(loss=1.5)


def test_bus_does_not_import_the_control_side():
    import subprocess
    import sys

    code = "import sys, hanes_bus.faults, hanes_bus.seeded; sys.exit(any(m.startswith('hanes_agents') for m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
