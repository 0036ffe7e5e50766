"""The problem files of the paper's figures 5-7.

``problems/paper_path_following.toml`` applies the printed gain (30) at a path speed whose tip
deflection stays within the small-deflection model (5 % of the link); the speed 0.1 above it does
not. ``summary.json``'s ``gain_comparison`` sets (30) against the LQR gain: its closed-loop poles are
checked against eigenvalues of ``A + B K`` built here from the arm's mass and stiffness matrices,
and (30)'s poles against the printed values of docs/design-notes.md section 1. The zoom window of
figures 5-7 is checked on a closed-form signal. (The fast variant's deflection warning is checked in
tests/test_divergence_and_validity.py, which runs problems/paper_path_following_fast.toml.)
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg

from flexopt.pathfollow import EQ30_GAIN
from flexopt.pathfollow.plots import TRANSIENT_FRACTION, transient_window
from flexopt.pathfollow.problem import read_path_problem, run
from flexopt.validity import DEFLECTION_WARNING_RATIO

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "problems" / "paper_path_following.toml"
FAST = ROOT / "problems" / "paper_path_following_fast.toml"
U = np.finfo(float).eps / 2  # unit round-off

#: closed-loop eigenvalues of the printed gain (30), u = K x, velocities first (docs/design-notes.md
#: section 1), printed to one decimal
EQ30_POLES_PRINTED = [-415.7, -59.4 - 222.6j, -59.4 + 222.6j, -55.2 - 40.8j, -55.2 + 40.8j, -35.3]


def _doc(path: Path, duration: float, compare: bool, **path_keys) -> dict:
    """A problem file, shortened: the deflection and torque peaks come in the first 0.1 s and the
    path ends at 0.87 s (v_d = 0.6), so 1.5 s keeps every peak and the convergence verdict."""
    doc = tomllib.loads(path.read_text())
    doc["path"].update(duration=duration, compare=compare, **path_keys)
    return doc


@pytest.fixture(scope="module")
def paper():
    """The paper's file (1.5 s) with its comparison runs: (SolveOutput, doc)."""
    doc = _doc(PAPER, 1.5, True)
    return run(doc, PAPER), doc


def test_paper_file_applies_the_printed_gain_within_the_small_deflection_model(paper):
    s = paper[0].summary
    assert s["status"] == "optimal" and s["gain_source"] == "eq30"
    np.testing.assert_array_equal(s["applied_gain"], EQ30_GAIN[0])
    assert s["deflection_ratio"] <= DEFLECTION_WARNING_RATIO
    assert s["deflection_ratio"] == pytest.approx(s["max_deflection_m"] / 0.5, rel=4 * U)  # the IST link, 0.5 m
    primary = s["comparison"][0]
    assert (primary["timing_law"], primary["model"]) == ("smooth", "nonlinear")
    # a warning for each comparison run beyond 5 % (the speed-assigned step), none for the primary run
    beyond = [c for c in s["comparison"][1:] if c["deflection_ratio"] > DEFLECTION_WARNING_RATIO]
    assert beyond and all(c["timing_law"] == "speed_assigned" for c in beyond)
    assert len(s["warnings"]) == len(beyond)
    for c, w in zip(beyond, s["warnings"]):
        assert w.startswith(f"comparison run ({c['timing_law']} law, {c['model']} model)") and "small-deflection" in w


def test_the_paper_speed_is_the_largest_in_steps_of_0_1_within_5_percent(paper):
    """One step of 0.1 above the file's speed, the same run deflects the tip beyond 5 % of the link."""
    doc = paper[1]
    v = doc["path"]["speed"]
    assert v == pytest.approx(round(v, 1), abs=1e-12)
    s = run(_doc(PAPER, 1.5, False, speed=round(v + 0.1, 1)), PAPER).summary
    assert s["deflection_ratio"] > DEFLECTION_WARNING_RATIO and any("small-deflection" in w for w in s["warnings"])


def test_fast_variant_is_the_former_setting():
    """The fast file is the paper's file at v_d = 2 with the LQR gain; everything else is shared."""
    fast, paper = tomllib.loads(FAST.read_text()), tomllib.loads(PAPER.read_text())
    assert fast["path"]["speed"] == 2.0 and fast["path"]["gain"] == "lqr"
    for d in (fast, paper):
        d["path"].pop("speed"), d["path"].pop("gain"), d.pop("title")
    assert fast == paper


def _independent_loop(arm):
    """(A, B) velocities first from M and K alone: M q'' + K q = e_hub tau (no damping on this arm)."""
    assert arm.Cd is None and arm.M.shape == (3, 3)
    n = arm.M.shape[0]
    Minv_K = np.linalg.solve(arm.M, arm.K)
    b = np.linalg.solve(arm.M, np.eye(n)[:, 0])  # the torque acts on the hub angle
    A = np.block([[np.zeros((n, n)), -Minv_K], [np.eye(n), np.zeros((n, n))]])
    B = np.concatenate([b, np.zeros(n)])[:, None]
    return A, B


def _as_complex(pairs) -> np.ndarray:
    return np.array([complex(re, im) for re, im in pairs])


def test_gain_comparison_entries_and_closed_loop_poles(paper):
    s = paper[0].summary
    gc = s["gain_comparison"]
    _, arm, _, _ = read_path_problem(paper[1], allow_evaluate=False)
    assert gc["state_order"] == list(arm.state_names)
    eq, lq = np.asarray(gc["eq30_gain"]), np.asarray(gc["lqr_gain"])
    np.testing.assert_array_equal(eq, EQ30_GAIN[0])
    np.testing.assert_array_equal(lq, s["lqr_gain"])
    rel = (lq - eq) / np.abs(eq)
    np.testing.assert_allclose(gc["rel_diff"], rel, rtol=0, atol=4 * U)
    assert gc["max_abs_rel_diff"] == pytest.approx(np.max(np.abs(rel)), abs=4 * U)
    assert gc["max_abs_rel_diff"] <= 0.011  # the entries agree within about 1 % (docs/design-notes.md §1)

    A, B = _independent_loop(arm)
    for key, K in (("eq30_closed_loop_poles", eq), ("lqr_closed_loop_poles", lq)):
        got = _as_complex(gc[key])
        assert list(got) == sorted(got, key=lambda z: (z.real, z.imag)), key  # sorted by re, then im
        Acl = A + B @ K[None, :]
        ref, vl, vr = scipy.linalg.eig(Acl, left=True, right=True)
        # first-order perturbation bound: |dlambda_i| <= kappa_i ||E||, with E the difference between
        # the model's A + B K and this one plus a backward error of 10 n u ||Acl|| for each eig solve
        kappa = np.linalg.norm(vl, axis=0) * np.linalg.norm(vr, axis=0) / np.abs(np.sum(vl.conj() * vr, axis=0))
        E = np.linalg.norm(arm.A + arm.B @ K[None, :] - Acl, 2) + 2 * 10 * Acl.shape[0] * U * np.linalg.norm(Acl, 2)
        assert got.size == ref.size
        for z, k in zip(ref, kappa):
            assert np.min(np.abs(got - z)) <= 2 * k * E, (key, z, got)
        assert np.all(got.real < 0)

    eq_poles = _as_complex(gc["eq30_closed_loop_poles"])
    printed = np.array(EQ30_POLES_PRINTED)
    # printed to one decimal: each part within half a unit of the last digit
    assert np.all(np.abs(eq_poles.real - printed.real) <= 0.05 + 1e-9)
    assert np.all(np.abs(eq_poles.imag - printed.imag) <= 0.05 + 1e-9)
    # ... but the closed loops do not agree: the fastest pole moves by far more than 10 x the entries
    lq_poles = _as_complex(gc["lqr_closed_loop_poles"])
    assert abs(lq_poles[0] - eq_poles[0]) / abs(eq_poles[0]) > 10 * gc["max_abs_rel_diff"]


def test_gain_comparison_is_none_off_the_one_element_arm():
    from flexopt.arm.model import FlexibleArm
    from flexopt.pathfollow.problem import gain_comparison

    arm = FlexibleArm(elements=2)
    assert gain_comparison(arm, np.zeros(arm.n_x)) is None


def test_transient_window_on_a_closed_form_signal():
    """error = exp(-a t) stays below 1 % of its peak after ln(100)/a; the window is 1.25 x the later
    of that and the path end, to the sample grid."""
    t = np.linspace(0.0, 5.0, 50001)  # dt = 1e-4
    a = 20.0
    settle = math.log(1 / TRANSIENT_FRACTION) / a
    for path_end, expect in ((0.1, 1.25 * settle), (0.5, 1.25 * 0.5), (None, 1.25 * settle)):
        r = SimpleNamespace(t=t, error=np.exp(-a * t), eta1=np.zeros_like(t),
                            assess=lambda end=path_end: {"path_end_time_s": end})
        assert transient_window([r]) == pytest.approx(expect, abs=1.25 * 2e-4)
    long = SimpleNamespace(t=t, error=np.exp(-0.1 * t), eta1=np.zeros_like(t), assess=lambda: {"path_end_time_s": 1})
    assert transient_window([long]) == 5.0  # capped at the run's length


def test_paper_figures_are_written(paper, tmp_path):
    paper[0].figures(tmp_path)
    for name in ("fig5_desired_path", "fig6_tracking_error", "fig7_deformation", "timing_laws", "gain_schedule"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000, name
