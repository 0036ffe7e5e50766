"""Determinism: the same problem file gives the same ``summary.json``, wall-clock timings excluded."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flexopt.cli import main

from _problem_texts import PATH_SHORT

ROOT = Path(__file__).resolve().parents[1]


#: the summary keys that measure wall-clock or CPU time of the run (they differ between two runs);
#: every other key, ``peak_time_s``, ``time_over_limit_s`` or ``path_end_time_s`` included, is a result
WALL_CLOCK_KEYS = frozenset({
    "solve_time_s", "solver_time_s", "design_time_s", "design_wall_time_s", "simulation_wall_time_s",
    "wall_time_s", "cpu_time_s", "build_time_s", "reference_build_time_s", "step_time_median_s",
    "step_time_max_s", "qp_time_median_s", "linearise_time_median_s", "reference_step_time_median_s",
})


def _strip_times(obj):
    """Drop the :data:`WALL_CLOCK_KEYS`, recursively."""
    if isinstance(obj, dict):
        return {k: _strip_times(v) for k, v in obj.items() if k not in WALL_CLOCK_KEYS}
    if isinstance(obj, list):
        return [_strip_times(v) for v in obj]
    return obj


def _keys(obj) -> set:
    if isinstance(obj, dict):
        return set(obj).union(*(_keys(v) for v in obj.values()))
    if isinstance(obj, list):
        return set().union(*(_keys(v) for v in obj))
    return set()


def test_only_wall_clock_keys_are_dropped():
    doc = {"peak_time_s": 0.9, "solve_time_s": 1e-4, "runs": [{"time_over_limit_s": 0.1, "wall_time_s": 2.0,
                                                                 "path_end_time_s": 3.5}]}
    assert _strip_times(doc) == {"peak_time_s": 0.9, "runs": [{"time_over_limit_s": 0.1, "path_end_time_s": 3.5}]}


def _summary(problem: Path, out: Path) -> dict:
    assert main(["solve", str(problem), "--out", str(out)]) == 0
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("problem", ["paper_stable_inversion", "direct_min_time", "path_following_short"])
def test_same_problem_file_gives_same_summary(tmp_path, problem, request):
    if problem == "path_following_short":
        f = tmp_path / "path.toml"
        f.write_text(PATH_SHORT)
    else:
        f = ROOT / "problems" / f"{problem}.toml"
    if problem == "paper_stable_inversion":  # the first run: the session's (conftest.py), same command
        run_a = request.getfixturevalue("paper_stable_inversion_run")
        a = json.loads((run_a / "summary.json").read_text())
    else:
        run_a = tmp_path / "a"
        a = _summary(f, run_a)
    b = _summary(f, tmp_path / "b")
    assert _keys(a) & WALL_CLOCK_KEYS  # the list names the keys these summaries carry
    if problem == "paper_stable_inversion":
        assert a["peak_time_s"] == pytest.approx(0.915, abs=1e-3)  # a result, compared below
    assert _strip_times(a) == _strip_times(b)
    assert (run_a / "trajectory.csv").read_text() == (tmp_path / "b" / "trajectory.csv").read_text()
