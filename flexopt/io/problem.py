"""Strict reading of TOML problem files.

Every key is checked: unknown keys, wrong types and non-finite numbers raise
:class:`~flexopt.errors.InvalidInputError` naming the dotted key (``inversion.tf``).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from flexopt import validate
from flexopt.arm.model import FlexibleArm
from flexopt.arm.params import preset
from flexopt.errors import InvalidInputError

__all__ = ["load_problem", "TableReader", "MISSING", "read_arm", "read_arm_model", "ARM_KEYS"]


class _Missing:
    def __repr__(self):
        return "MISSING"


MISSING = _Missing()


def load_problem(path) -> dict:
    """Read a TOML problem file; a missing or malformed file raises ``InvalidInputError``."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError("problem file", f"{str(path)!r} does not exist or is not a file")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError("problem file", f"{str(path)!r} is not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise InvalidInputError("problem file", f"{str(path)!r} is not UTF-8 text: {exc}") from None


class TableReader:
    """Reads the keys of one TOML table, checking each, then refuses leftovers.

    Parameters
    ----------
    data : dict
        The table.
    name : str
        Its dotted name (``"inversion"``, ``"path.lqr"``), used in messages.

    Examples
    --------
    >>> t = TableReader({"tf": 2.7}, "inversion")
    >>> t.number("tf", positive=True)
    2.7
    >>> t.finish()
    """

    def __init__(self, data: Any, name: str):
        if not isinstance(data, dict):
            raise InvalidInputError(name, f"must be a table, got {validate.describe(data)}")
        self._data = data
        self._name = name
        self._seen: set[str] = set()

    @property
    def name(self) -> str:
        return self._name

    def key(self, key: str) -> str:
        return f"{self._name}.{key}" if self._name else key

    def has(self, key: str) -> bool:
        return key in self._data

    def get_raw(self, key: str, default=None):
        """The value as given (not marking the key read), to choose how to read it."""
        return self._data.get(key, default)

    def _raw(self, key, default):
        self._seen.add(key)
        if key not in self._data:
            if default is MISSING:
                raise InvalidInputError(self.key(key), "is required but missing")
            return default, True
        return self._data[key], False

    def number(self, key: str, default=MISSING, **rule):
        """A finite real number (integers accepted, booleans not); ``rule``: the bounds of
        :func:`flexopt.validate.number` (``positive``, ``nonnegative``, ``minimum``, ``maximum``, ...)."""
        v, is_default = self._raw(key, default)
        return v if is_default else validate.number(self.key(key), v, **rule)

    def integer(self, key: str, default=MISSING, *, minimum: int | None = None, maximum: int | None = None):
        """An integer (floats with integral value are refused, to catch typos)."""
        v, is_default = self._raw(key, default)
        return v if is_default else validate.integer(self.key(key), v, minimum=minimum, maximum=maximum)

    def string(self, key: str, default=MISSING, *, choices=None):
        v, is_default = self._raw(key, default)
        return v if is_default else validate.string(self.key(key), v, choices)

    def boolean(self, key: str, default=MISSING):
        v, is_default = self._raw(key, default)
        return v if is_default else validate.boolean(self.key(key), v)

    def numbers(self, key: str, default=MISSING, *, min_length: int = 1, **rule):
        """A list of finite real numbers, as a list of floats (``rule`` as in :meth:`number`, per entry)."""
        v, is_default = self._raw(key, default)
        if is_default:
            return v
        if not isinstance(v, list):
            raise InvalidInputError(self.key(key), f"must be an array of numbers, got {validate.describe(v)}")
        if len(v) < min_length:
            raise InvalidInputError(self.key(key), f"needs at least {min_length} entries, got {len(v)}")
        return [validate.number(f"{self.key(key)}[{i}]", item, **rule) for i, item in enumerate(v)]

    def strings(self, key: str, default=MISSING, *, choices=None):
        """A non-empty list of strings (each from ``choices`` when given)."""
        v, is_default = self._raw(key, default)
        if is_default:
            return v
        if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
            raise InvalidInputError(self.key(key), f"must be a non-empty array of strings, got {v!r}")
        if choices is not None and any(x not in choices for x in v):
            raise InvalidInputError(self.key(key), f"entries must be from {list(choices)}, got {v!r}")
        return list(v)

    def matrix(self, key: str, default=MISSING):
        """A rectangular array of arrays of finite numbers, as a list of lists of floats."""
        v, is_default = self._raw(key, default)
        if is_default:
            return v
        if not isinstance(v, list) or not v or not all(isinstance(row, list) for row in v):
            raise InvalidInputError(self.key(key), f"must be an array of arrays of numbers, got {v!r}")
        rows = [TableReader({key: row}, self._name).numbers(key) for row in v]
        if len({len(r) for r in rows}) != 1:
            raise InvalidInputError(self.key(key), f"rows must have equal length, got {[len(r) for r in rows]}")
        return rows

    def table(self, key: str, default=MISSING) -> "TableReader | None":
        v, is_default = self._raw(key, default)
        if is_default:
            return v
        return TableReader(v, self.key(key))

    def finish(self) -> None:
        """Raise for any key that was not read (typos, unsupported options)."""
        unknown = [k for k in self._data if k not in self._seen]
        if unknown:
            allowed = ", ".join(sorted(self._seen)) or "(none)"
            raise InvalidInputError(self.key(unknown[0]), f"unknown key; allowed here: {allowed}")


def read_header(doc: dict, tables: tuple[str, ...]) -> tuple["TableReader", object]:
    """Open a problem document: refuse unknown top-level keys, read ``title``, ``description`` and
    ``[arm]``. ``tables`` are the other top-level tables this problem kind accepts.

    Returns the root reader (for the remaining tables) and the arm model
    (:func:`read_arm_model`, a :class:`~flexopt.arm.FlexibleArm`).
    """
    allowed = ("title", "description", "arm", *tables)
    for key in doc:
        if key not in allowed:
            raise InvalidInputError(key, f"unknown table or key; allowed: {', '.join(allowed)}")
    root = TableReader(doc, "")
    root.string("title", None)
    root.string("description", None)
    return root, read_arm_model(root.table("arm", None))


def read_arm(table: "TableReader | None"):
    """Arm parameters from an ``[arm]`` table (its physical keys; see :func:`read_arm_model`)."""
    return read_arm_model(table).params


#: Keys of an ``[arm]`` table: the preset, the physical overrides (SI), the mismatch factors and the
#: discretisation of :class:`~flexopt.arm.FlexibleArm`.
ARM_KEYS = ("preset", "hub_inertia", "hub_radius", "link_length", "rho_a", "ei", "tip_mass",
            "ei_factor", "rho_a_factor", "hub_inertia_factor", "elements", "modes", "damping_ratio",
            "residual_modes", "residual_elements")


def read_arm_model(table: "TableReader | None", base: FlexibleArm | None = None):
    """The arm model of an ``[arm]`` table: a :class:`~flexopt.arm.FlexibleArm`.

    Keys (:data:`ARM_KEYS`): ``preset`` (default ``"ist"``), overrides ``hub_inertia``,
    ``hub_radius``, ``link_length``, ``rho_a``, ``ei``, ``tip_mass`` (SI units), multiplicative
    factors ``ei_factor``, ``rho_a_factor``, ``hub_inertia_factor`` for mismatch studies, and the
    model's discretisation: ``elements`` (beam elements, default 1), ``modes`` (elastic modes kept,
    default all ``2 elements``), ``damping_ratio`` (modal damping of every elastic mode, appended
    ones included: a number, or an array with one per mode; default 0), ``residual_modes`` (the
    next modes of a ``residual_elements``-element beam appended, statically corrected, as an
    evaluation plant; default 0) and ``residual_elements`` (default 16).

    With ``base`` (the design arm, for ``[evaluate.arm]``), the table changes that arm: its
    parameters and discretisation are the defaults, unless ``preset`` starts from a preset.
    """
    if table is None:
        return FlexibleArm(preset("ist")) if base is None else base
    if base is None or table.has("preset"):
        base = FlexibleArm(preset(table.string("preset", "ist")))
    # the defaults: the base arm's discretisation ("modes" None where it keeps them all)
    disc = {**base.discretisation, "modes": None if base.modes == 2 * base.elements else base.modes}
    changes = {}
    for name in ("hub_inertia", "hub_radius", "link_length", "rho_a", "ei", "tip_mass"):
        v = table.number(name, None)
        if v is not None:
            changes[name] = v
    factors = {}
    for name in ("ei", "rho_a", "hub_inertia"):
        f = table.number(f"{name}_factor", None, positive=True)
        if f is not None:
            factors[name] = f
    elements = table.integer("elements", disc["elements"], minimum=1)
    # a changed element count resets the kept modes to all of them
    modes = table.integer("modes", disc["modes"] if elements == disc["elements"] else None, minimum=1)
    given = table.has("damping_ratio")
    damping = table.numbers("damping_ratio", None) if isinstance(table.get_raw("damping_ratio"), list) \
        else table.number("damping_ratio", disc["damping_ratio"])
    residual = {"residual_modes": table.integer("residual_modes", disc["residual_modes"], minimum=0),
                "residual_elements": table.integer("residual_elements", disc["residual_elements"], minimum=1)}
    if not given and np.ndim(damping) == 1:  # the design arm's per-mode ratios: only where the modes match
        n_modes = (2 * elements if modes is None else modes) + residual["residual_modes"]
        if len(damping) != n_modes:
            raise InvalidInputError(table.key("damping_ratio"), f"the design arm's damping has {len(damping)} "
                                    f"per-mode ratios and this arm {n_modes} modes: give damping_ratio here")
    table.finish()
    try:
        params = base.params.replace(**changes) if changes else base.params
        params = params.scaled(**factors) if factors else params
        return FlexibleArm(params, elements=elements, modes=modes, damping_ratio=damping, **residual)
    except InvalidInputError as exc:
        raise InvalidInputError(table.key(exc.field), exc.message) from None
