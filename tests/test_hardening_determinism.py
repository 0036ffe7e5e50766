"""Determinism (issue 8): the same problem file gives the same ``summary.json``, timings excluded."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flexopt.cli import main

from _problem_texts import PATH_SHORT

ROOT = Path(__file__).resolve().parents[1]


def _strip_times(obj):
    """Drop every key whose name contains "time" (wall times), recursively."""
    if isinstance(obj, dict):
        return {k: _strip_times(v) for k, v in obj.items() if "time" not in k.lower()}
    if isinstance(obj, list):
        return [_strip_times(v) for v in obj]
    return obj


def _summary(problem: Path, out: Path) -> dict:
    assert main(["solve", str(problem), "--out", str(out)]) == 0
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("problem", ["paper_stable_inversion", "direct_min_time", "path_following_short"])
def test_same_problem_file_gives_same_summary(tmp_path, problem):
    if problem == "path_following_short":
        f = tmp_path / "path.toml"
        f.write_text(PATH_SHORT)
    else:
        f = ROOT / "problems" / f"{problem}.toml"
    a = _summary(f, tmp_path / "a")
    b = _summary(f, tmp_path / "b")
    assert _strip_times(a) == _strip_times(b)
    assert (tmp_path / "a" / "trajectory.csv").read_text() == (tmp_path / "b" / "trajectory.csv").read_text()
