"""The fault model's pure decisions against closed forms and their own definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hanes_bus.faults import (
    FaultModel,
    GilbertElliott,
    LinkFates,
    LinkFault,
    Outage,
    dropped,
    link_state,
    lockstep_steps,
)
from hanes_bus.link import LinkLayer
from hanes_bus.seeded import uniform

STEPS = np.arange(200_000)


def _runs(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a boolean sequence."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


@pytest.mark.parametrize("p, r", [(0.02, 0.25), (0.1, 0.5), (0.01, 0.05)])
def test_gilbert_loss_rate_and_mean_burst_match_closed_form(p, r):
    ge = GilbertElliott(p=p, r=r)  # Gilbert: every message lost in the bad state, none in the good
    fm = FaultModel(default=LinkFault(burst=ge))
    lost = LinkFates(7, fm, 0, 1).fates(STEPS).lost
    n = STEPS.size
    # a two-state chain: the variance of the mean grows by (1 + lambda) / (1 - lambda), lambda = 1 - p - r
    lam = 1 - p - r
    sd = math.sqrt(ge.loss_rate * (1 - ge.loss_rate) / n * (1 + lam) / (1 - lam))
    assert abs(lost.mean() - p / (p + r)) < 5 * sd
    bursts = _runs(lost)
    # geometric burst lengths with mean 1/r, standard deviation sqrt(1 - r)/r
    assert abs(bursts.mean() - 1 / r) < 5 * math.sqrt(1 - r) / r / math.sqrt(bursts.size)
    assert ge.mean_burst == pytest.approx(1 / r)


def test_gilbert_elliott_general_loss_rate():
    ge = GilbertElliott(p=0.05, r=0.2, loss_bad=0.7, loss_good=0.02)
    lost = LinkFates(3, FaultModel(default=LinkFault(burst=ge)), 2, 5).fates(STEPS).lost
    want = 0.8 * 0.02 + 0.2 * 0.7
    assert ge.loss_rate == pytest.approx(want)
    assert abs(lost.mean() - want) < 0.01


def test_fates_are_pure_in_any_order_and_block():
    fm = FaultModel(default=LinkFault(delay=3, jitter=2, loss=0.2, duplicate=0.1, reorder=0.1, burst=None))
    a = LinkFates(5, fm, 1, 2).fates(np.arange(1000))
    rev = LinkFates(5, fm, 1, 2).fates(np.arange(1000)[::-1])
    assert np.array_equal(a.lost, rev.lost[::-1]) and np.array_equal(a.delay, rev.delay[::-1])
    ge = FaultModel(default=LinkFault(burst=GilbertElliott(0.05, 0.3)))
    whole = LinkFates(5, ge, 1, 2).fates(np.arange(5000)).lost
    parts = LinkFates(5, ge, 1, 2)
    late_first = np.concatenate([parts.fates(np.arange(2500, 5000)).lost, parts.fates(np.arange(2500)).lost])
    assert np.array_equal(whole, np.concatenate([late_first[2500:], late_first[:2500]]))
    # Bernoulli loss is the same decision as before the model grew (old seeds keep their drops)
    b = FaultModel(default=LinkFault(loss=0.3))
    assert np.array_equal(LinkFates(9, b, 0, 3).fates(STEPS[:5000]).lost, dropped(9, 0, 3, STEPS[:5000], 0.3))


@pytest.mark.parametrize("dist", ["uniform", "normal"])
def test_jitter_distribution(dist):
    f = LinkFates(1, FaultModel(default=LinkFault(delay=10, jitter=3, jitter_dist=dist)), 0, 1).fates(STEPS)
    d = f.delay
    if dist == "uniform":
        assert d.min() >= 7 and d.max() <= 13
        assert abs(d.mean() - 10) < 0.02 and abs(d.std() - 3 / math.sqrt(3)) < 0.02
    else:
        assert abs(d.mean() - 10) < 0.03 and abs(d.std() - 3) < 0.03
    assert LinkFault(delay=10, jitter=3, jitter_dist=dist).min_delay_steps() == (7 if dist == "uniform" else 0)
    assert lockstep_steps(d).min() >= LinkFault(delay=10, jitter=3, jitter_dist=dist).min_delay_steps()


def test_duplicates_and_reordering():
    fm = FaultModel(default=LinkFault(delay=1, duplicate=0.25, reorder=0.1, reorder_gap=3))
    f = LinkFates(2, fm, 0, 1).fates(STEPS[:50_000])
    dup = ~np.isnan(f.copy_delay)
    assert abs(dup.mean() - 0.25) < 0.01
    held = f.delay > 1
    assert abs(held.mean() - 0.1) < 0.01 and set(np.unique(f.delay)) == {1.0, 4.0}
    arrival = f.steps + lockstep_steps(f.delay)
    assert (np.diff(arrival) < 0).any()  # some messages are overtaken
    layer = LinkLayer(2, fm)
    for s in range(2000):
        layer.decide(0, 1, s)
    st = layer.stats()["0->1"]
    assert st["duplicated"] == int(dup[:2000].sum())


def test_outages_and_link_states():
    fm = FaultModel(default=LinkFault(loss=0.1), outages=(Outage(100, 200, frozenset({(0, 1)})),))
    lf = LinkFates(4, fm, 0, 1)
    f = lf.fates(np.arange(300))
    assert f.lost[100:200].all() and f.down[100:200].all() and not f.down[:100].any()
    st = link_state(lf, np.arange(300))
    assert (st[100:200] == 2).all() and (st[:100] == 1).all()
    other = LinkFates(4, fm, 1, 0)  # the reverse link is not in the outage
    assert not other.fates(np.arange(300)).down.any()
    perfect = LinkFates(4, FaultModel(), 0, 1)
    assert (link_state(perfect, np.arange(10)) == 0).all()
    burst = LinkFates(4, FaultModel(default=LinkFault(burst=GilbertElliott(0.1, 0.3))), 0, 1)
    s = link_state(burst, np.arange(5000))
    assert set(np.unique(s)) == {0, 2}  # good state: up; bad state (loss 1): down


def test_parameters_are_validated():
    with pytest.raises(ValueError):
        LinkFault(loss=0.1, burst=GilbertElliott(0.1, 0.5))
    with pytest.raises(ValueError):
        LinkFault(jitter_dist="cauchy")
    with pytest.raises(ValueError):
        GilbertElliott(p=0.1, r=0.0)
    with pytest.raises(ValueError):
        LinkFault(duplicate=2.0)


def test_uniform_is_a_pure_function_of_its_keys():
    u = uniform(3, 1, np.arange(1000), 2, 5)
    assert np.array_equal(u, uniform(3, 1, np.arange(1000), 2, 5))
    assert all(uniform(3, 1, k, 2, 5) == u[k] for k in (0, 17, 999))  # order and batching do not matter
    assert u.min() >= 0.0 and u.max() < 1.0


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


def test_links_counted_many_at_once_give_the_counts_of_one_at_a_time():
    fm = FaultModel()  # perfect links
    one, many = LinkLayer(2, fm, horizon=10), LinkLayer(2, fm, horizon=10)
    src, dst = np.array([0, 0, 2]), np.array([1, 2, 1])
    handle = many.many(src, dst)
    rng = np.random.default_rng(5)
    for step in range(12):  # the last two beyond the horizon: in flight
        sent = rng.random(3) < 0.6
        many.count_many(handle, sent, step)
        for j, i in zip(src[sent], dst[sent], strict=True):
            one.count_trivial(int(j), int(i), step)
        if step == 5:  # read midway: the counts so far are folded in, and counting goes on from there
            assert many.totals() == one.totals()
    assert many.stats() == one.stats() and many.totals() == one.totals()
    assert one.totals()["in_flight"] > 0 and many.dropped == 0
