"""The installed dependencies meet the lower bounds pyproject.toml declares, and the calls that set
those bounds work (a bound lowered again, or an old environment, fails here rather than in a solve)."""

from __future__ import annotations

import re
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _declared():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return [re.fullmatch(r"([A-Za-z0-9_.-]+)>=([0-9.]+)", d.replace(" ", "")).groups() for d in deps]


def _tuple(v: str):
    return tuple(int(p) for p in re.findall(r"\d+", v)[:3])


@pytest.mark.parametrize("name,lower", _declared(), ids=lambda x: str(x))
def test_installed_versions_meet_the_declared_bounds(name, lower):
    try:
        got = version(name)
    except PackageNotFoundError:
        pytest.fail(f"{name} is declared but not installed")
    assert _tuple(got) >= _tuple(lower), (name, got, lower)


def test_every_solver_flexopt_names_is_declared():
    names = {n.lower() for n, _ in _declared()}
    assert {"highspy", "clarabel", "osqp", "daqp", "casadi", "cvxpy", "mpmath"} <= names


def test_the_calls_that_set_the_bounds():
    import cvxpy as cp
    import daqp
    import mpmath

    assert mpmath.polyval([1, 2, 3], 2, asc=True) == 17  # mpmath >= 1.4
    assert {"HIGHS", "CLARABEL", "OSQP"} <= set(cp.installed_solvers())  # cvxpy >= 1.6 + highspy
    assert hasattr(daqp, "Model")  # daqp >= 0.9 (0.11: every setting flexopt accepts)
