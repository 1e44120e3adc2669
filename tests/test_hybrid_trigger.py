"""Event-triggered broadcasting rules."""

import numpy as np
import pytest

from hanes_agents.hybrid import advance_eta, fires
from hanes_agents.scenario import Trigger


def test_periodic_rule():
    tr = Trigger(rule="periodic", period=3)
    x = np.zeros((2, 1))
    assert [bool(fires(tr, k, x, x, x, np.zeros(2))[0]) for k in range(7)] == [
        True,
        False,
        False,
        True,
        False,
        False,
        True,
    ]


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
