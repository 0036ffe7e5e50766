"""The input rules of flexopt, stated once: finite numbers, ranges, integer counts, choices, arrays.

The TOML reader (:class:`flexopt.io.problem.TableReader`) and the specs' ``__post_init__`` both
call these functions, so a problem file and a Python call are refused with the same words. Each
raises :class:`~flexopt.errors.InvalidInputError` naming the field, saying what is expected and
showing the value it got, e.g. ``inversion.tf: must be a finite number > 0, got -1.0``. Booleans
are never numbers (``True`` is an ``int`` in Python, a typo in a problem file); NumPy scalars are
numbers.

Examples
--------
>>> number("limits.torque", 0.2, positive=True)
0.2
>>> integer("direct.samples", 2, minimum=4, maximum=20000)
Traceback (most recent call last):
...
flexopt.errors.InvalidInputError: direct.samples: must be an integer in [4, 20000], got 2
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from flexopt.errors import InvalidInputError

__all__ = ["describe", "number", "integer", "boolean", "string", "array", "instance"]

#: names of the types a TOML document holds, for messages
_TYPE_NAMES = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array", dict: "table"}


def describe(value) -> str:
    """``value``'s type (in the TOML vocabulary: string, integer, array, table, ...) and its repr."""
    return f"{_TYPE_NAMES.get(type(value), type(value).__name__)} {value!r}"


def _range(lo, lo_open: bool, hi, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f" in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {lo:g}"
    return "" if hi is None else f" {'<' if hi_open else '<='} {hi:g}"


def number(field: str, value, *, positive: bool = False, nonnegative: bool = False, nonzero: bool = False,
           minimum: float | None = None, maximum: float | None = None, below: float | None = None) -> float:
    """A finite real number (integers accepted, booleans not), as a float.

    Parameters
    ----------
    field : str
        Dotted name used in the message (``"inversion.tf"``).
    value
        What was given.
    positive, nonnegative, minimum
        Lower bound, one of: ``> 0``, ``>= 0``, ``>= minimum``.
    maximum, below
        Upper bound, one of: ``<= maximum``, ``< below``.
    nonzero : bool
        Refuse 0.
    """
    lo = 0.0 if positive or nonnegative else minimum
    hi = below if below is not None else maximum
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    v = float(value) if ok else math.nan
    if ok and math.isfinite(v) and not (nonzero and v == 0) and (lo is None or v > lo or (v == lo and not positive)) \
            and (hi is None or v < hi or (v == hi and below is None)):
        return v
    what = f"a finite{' nonzero' if nonzero else ''} number{_range(lo, positive, hi, below is not None)}"
    raise InvalidInputError(field, f"must be {what}, got {v!r}" if ok else f"must be {what}, got {describe(value)}")


def integer(field: str, value, *, minimum: int | None = None, maximum: int | None = None,
            nonzero: bool = False) -> int:
    """An integer in ``[minimum, maximum]`` (floats with an integral value are refused, to catch typos)."""
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if ok and not (nonzero and value == 0) and (minimum is None or value >= minimum) \
            and (maximum is None or value <= maximum):
        return int(value)
    what = f"a{' nonzero' if nonzero else 'n'} integer{_range(minimum, False, maximum, False)}"
    raise InvalidInputError(field, f"must be {what}, got {int(value)!r}" if ok else f"must be {what}, "
                                                                                    f"got {describe(value)}")


def boolean(field: str, value) -> bool:
    """``True`` or ``False`` (not 0/1, not a string)."""
    if not isinstance(value, bool):
        raise InvalidInputError(field, f"must be true or false, got {describe(value)}")
    return value


def string(field: str, value, choices=None) -> str:
    """A string; one of ``choices`` (any iterable of strings, e.g. a dict's keys) when given."""
    if choices is not None and value not in tuple(choices):
        raise InvalidInputError(field, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
    if not isinstance(value, str):
        raise InvalidInputError(field, f"must be a string, got {describe(value)}")
    return value


def array(field: str, value, ndim) -> np.ndarray:
    """A non-empty float array of finite entries with ``ndim`` dimensions (an int, or a tuple of allowed ones)."""
    dims = (ndim,) if isinstance(ndim, int) else tuple(ndim)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(field, f"must be a numeric array, got {value!r}") from None
    if arr.ndim not in dims:
        raise InvalidInputError(field, f"must be a {' or '.join(f'{d}-D' for d in dims)} array, got shape {arr.shape}")
    if arr.size == 0:
        raise InvalidInputError(field, "must not be empty")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(field, f"must have finite entries, got {value!r}")
    return arr


def instance(field: str, value, cls: type):
    """``value`` itself when it is a ``cls`` (a spec's typed part, e.g. ``Limits``)."""
    if not isinstance(value, cls):
        raise InvalidInputError(field, f"must be a {cls.__name__}, got {type(value).__name__}")
    return value
