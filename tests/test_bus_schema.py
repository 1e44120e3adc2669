"""The body validators: each accepts what it names and gives a reason for anything else."""

from __future__ import annotations

import numpy as np

from hanes_bus.schema import array, boolean, fields, integer, list_of, number, one_of


def test_scalars():
    assert integer(0, 5)(3) is None and integer(0, 5)(6) and integer()(True) and integer()(1.0)
    assert number()(1.5) is None and number()(2) is None
    assert number()(float("inf")) and number()(float("nan")) and number()("1") and number(0)(-1.0)
    assert boolean(False) is None and boolean(0)
    assert one_of({"a"})("a") is None and one_of({"a"})("b") and one_of({"a"})([1]) is not None  # unhashable


def test_containers():
    ids = list_of(one_of({"1", "2"}), 3)
    assert ids(["1", "2"]) is None and ids(["1", "9"]) and ids(("1",)) and ids(["1"] * 4)
    assert list_of(boolean, 3, exact=2)([True]) is not None


def test_arrays():
    a = array((None, 2))
    assert a(np.zeros((3, 2))) is None
    assert a(np.zeros((3, 3))) and a(np.zeros(2)) and a([[0.0, 0.0]]) and a(np.array([["x", "y"]]))
    assert a(np.array([[np.inf, 0.0]])) and array((1,), finite=False)(np.array([np.nan])) is None
    assert array((2,), "b")(np.array([True, False])) is None and array((2,), "b")(np.zeros(2))


def test_fields():
    f = fields({"t0": number()}, {"extra": boolean})
    assert f({"t0": 1.0}) is None and f({"t0": 1.0, "extra": True}) is None and f({"t0": 1.0, "other": 1}) is None
    assert f({}) == "no field 't0'" and f({"t0": "x"}).startswith("t0:") and f([]) and f({"t0": 1.0, "extra": 2})
