"""The input rules of flexopt.validate: each refuses what it should, naming the field and the value,
and passes what it should (normalised: floats, ints)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexopt import validate
from flexopt.errors import InvalidInputError
from flexopt.io.problem import TableReader
from flexopt.limits import Limits


def _refused(call, field, *words):
    with pytest.raises(InvalidInputError) as info:
        call()
    assert info.value.field == field and isinstance(info.value, ValueError)
    text = str(info.value)
    assert text.startswith(f"{field}: must "), text
    for w in words:
        assert w in text, (w, text)
    return text


@pytest.mark.parametrize("value,rule,words", [
    (math.nan, {}, ("a finite number", "got nan")),
    (math.inf, {}, ("got inf",)),
    (-math.inf, {"positive": True}, ("> 0", "got -inf")),
    (True, {}, ("got boolean True",)),
    ("2.7", {}, ("got string '2.7'",)),
    (None, {}, ("got NoneType None",)),
    ([1.0], {}, ("got array [1.0]",)),
    (0.0, {"positive": True}, ("> 0", "got 0.0")),
    (-1, {"positive": True}, ("> 0", "got -1.0")),
    (-1e-300, {"nonnegative": True}, (">= 0",)),
    (0.0, {"nonzero": True}, ("nonzero", "got 0.0")),
    (1999.0, {"minimum": 2000.0}, (">= 2000", "got 1999.0")),
    (0.5000001, {"nonnegative": True, "maximum": 0.5}, ("in [0, 0.5]",)),
    (0.0, {"positive": True, "maximum": 0.99}, ("in (0, 0.99]",)),
    (1.0, {"nonnegative": True, "below": 1}, ("in [0, 1)", "got 1.0")),
    (2.0, {"below": 2.0}, ("< 2",)),
    (1e-10, {"minimum": 1e-9, "maximum": 0.1}, ("in [1e-09, 0.1]",)),
])
def test_number_refuses(value, rule, words):
    _refused(lambda: validate.number("inversion.tf", value, **rule), "inversion.tf", *words)


@pytest.mark.parametrize("value,rule,expected", [
    (2, {"positive": True}, 2.0),
    (np.float32(0.5), {"positive": True}, 0.5),
    (np.int64(3), {}, 3.0),
    (0.0, {"nonnegative": True}, 0.0),
    (-7.5, {}, -7.5),
    (0.5, {"nonnegative": True, "maximum": 0.5}, 0.5),  # maximum is inclusive
    (2000.0, {"minimum": 2000.0}, 2000.0),  # minimum is inclusive
    (0.999, {"nonnegative": True, "below": 1}, 0.999),
    (-2.0, {"nonzero": True}, -2.0),
])
def test_number_accepts(value, rule, expected):
    out = validate.number("x", value, **rule)
    assert type(out) is float and out == expected


@pytest.mark.parametrize("value,rule,words", [
    (4.0, {}, ("an integer", "got float 4.0")),
    (True, {"minimum": 0}, ("got boolean True",)),
    ("4", {}, ("got string '4'",)),
    (-1, {"minimum": 0}, (">= 0", "got -1")),
    (2, {"minimum": 4, "maximum": 20000}, ("in [4, 20000]", "got 2")),
    (20001, {"minimum": 4, "maximum": 20000}, ("in [4, 20000]",)),
    (0, {"nonzero": True}, ("a nonzero integer", "got 0")),
])
def test_integer_refuses(value, rule, words):
    _refused(lambda: validate.integer("direct.samples", value, **rule), "direct.samples", *words)


def test_integer_accepts_and_normalises():
    assert validate.integer("n", 4, minimum=4, maximum=4) == 4
    out = validate.integer("n", np.int64(-1), nonzero=True)
    assert type(out) is int and out == -1


def test_boolean_string_instance():
    assert validate.boolean("f", False) is False
    _refused(lambda: validate.boolean("f", 1), "f", "true or false", "got integer 1")
    assert validate.string("kind", "zv", {"zv": 1, "zvd": 2}) == "zv"  # a dict's keys are the choices
    _refused(lambda: validate.string("kind", "zz", ("zv", "zvd")), "kind", "one of 'zv', 'zvd'", "got 'zz'")
    _refused(lambda: validate.string("kind", 3), "kind", "a string", "got integer 3")
    lim = Limits()
    assert validate.instance("limits", lim, Limits) is lim
    _refused(lambda: validate.instance("limits", {"torque": 1.0}, Limits), "limits", "a Limits", "got dict")


@pytest.mark.parametrize("value,ndim,words", [
    ([[1.0, math.nan]], 2, ("finite",)),
    ([[1.0, math.inf]], 2, ("finite",)),
    ([1.0, 2.0], 2, ("2-D", "shape (2,)")),
    ([[[1.0]]], (1, 2), ("1-D or 2-D", "shape (1, 1, 1)")),
    ([], 1, ("not be empty",)),
    (["a"], 1, ("numeric array",)),
    ([[1.0], [2.0, 3.0]], 2, ("numeric array",)),
])
def test_array_refuses(value, ndim, words):
    _refused(lambda: validate.array("exosystem.S", value, ndim), "exosystem.S", *words)


def test_array_accepts_a_float_copy():
    src = [[1, 2], [3, 4]]
    out = validate.array("S", src, 2)
    assert out.dtype == float and out.shape == (2, 2) and out[1, 0] == 3.0
    assert validate.array("Q", [1.0, 2.0], (1, 2)).shape == (2,)


def test_reader_and_spec_say_the_same():
    """One rule, one message: a problem file's key and a spec's field are refused in the same words."""
    from_file = _refused(lambda: TableReader({"torque": -1.0}, "limits").number("torque", positive=True),
                         "limits.torque")
    from_spec = _refused(lambda: Limits(torque=-1.0), "limits.torque")
    assert from_file == from_spec == "limits.torque: must be a finite number > 0, got -1.0"


def test_reader_numbers_apply_the_rule_per_entry():
    assert TableReader({"ei": [0.9, 1]}, "robust").numbers("ei", positive=True) == [0.9, 1.0]
    _refused(lambda: TableReader({"ei": [0.9, 0.0]}, "robust").numbers("ei", positive=True), "robust.ei[1]", "> 0")
