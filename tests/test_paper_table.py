"""The "Paper vs flexopt" table: the printed numbers against flexopt's, within what printing allows."""

import math

import numpy as np
import pytest

from flexopt import FlexibleArm
from flexopt.io.results import to_jsonable
from flexopt.pathfollow.lqr import EQ30_GAIN
from flexopt.pathfollow.problem import gain_comparison
from flexopt.report import PAPER, paper_vs_flexopt, paper_vs_flexopt_markdown


def _half_unit(printed: float, sig: int) -> float:
    """Half a unit in the last of ``sig`` printed significant digits, relative to the value."""
    return 0.5 * 10 ** (math.floor(math.log10(abs(printed))) - sig + 1) / abs(printed)


def test_eq17_coefficients_agree_to_the_printed_digits():
    """(17) prints 92.5, 4.924e6, 1.163e10, 56780, 1.307e8 (3, 4, 4, 4, 4 significant digits): the arm's
    own coefficients are within one unit of the last printed digit (two half-units); four round to
    the printed value and the table says which one does not (-4.92475e6 prints as -4.925e6)."""
    rows = [r for r in paper_vs_flexopt(FlexibleArm()) if r["quantity"].startswith("eq. (17)")]
    sig = {92.5: 3, -4.924e6: 4, 1.163e10: 4, 56780.0: 4, 1.307e8: 4}
    assert len(rows) == 5
    for r in rows:
        assert abs(r["rel_diff"]) <= 2 * _half_unit(r["paper"], sig[r["paper"]]), r
        rounds = abs(r["rel_diff"]) <= _half_unit(r["paper"], sig[r["paper"]])
        assert ("rounds to the printed value" in r["note"]) == rounds, r


def test_eq18_is_the_printed_eq17s_own_roots():
    """(18) prints the zeros to two decimals: the printed (17)'s roots are within 0.005 of them."""
    roots = np.sort(np.sqrt(np.roots(PAPER["eq17_num"]).real))
    np.testing.assert_allclose(roots, PAPER["eq18_zeros"], atol=0.005)
    zero_rows = [r for r in paper_vs_flexopt() if r["quantity"].startswith("right-half-plane zero")]
    assert [r["paper"] for r in zero_rows] == list(PAPER["eq18_zeros"])


def test_gain_rows_compare_30_with_the_lqr_gain_by_entry_and_by_poles():
    arm = FlexibleArm()
    lqr_k = EQ30_GAIN[0] * (1 + 0.01 * np.arange(6))  # any gain: the rows must carry it entry by entry
    path = to_jsonable({"gain_comparison": gain_comparison(arm, lqr_k), "duration": 5.0, "speed": 0.6,
                        "exosystem": {"S": np.array([[0.0, 0, 0], [0, -20, 0], [0, 1, -20]]),
                                      "Q": np.array([[0.3927, -0.3927, -7.85]]), "skew_symmetric": False}})
    rows = paper_vs_flexopt(arm, path=path)
    gains = [r for r in rows if r["quantity"].startswith("gain (30)")]
    np.testing.assert_array_equal([r["paper"] for r in gains], EQ30_GAIN[0])
    np.testing.assert_array_equal([r["flexopt"] for r in gains], lqr_k)
    poles = next(r for r in rows if r["quantity"] == "closed-loop poles of A + B K")
    eig = np.linalg.eigvals(arm.A + arm.B.reshape(-1, 1) @ EQ30_GAIN)
    assert poles["paper"].startswith(f"{np.min(eig.real):.1f}")  # fastest pole of (30) first
    omega = next(r for r in rows if r["quantity"] == "section 5.2: omega_d")
    assert omega["flexopt"] == 20.0 and omega["rel_diff"] == 0.0
    md = paper_vs_flexopt_markdown(rows)
    assert md.count("\n") == len(rows) + 2 and "| gain (30), theta_dot entry | -10.25 |" in md


@pytest.mark.parametrize("inversion", [None, {"tf": 2.7, "yf": -0.35, "p": 12, "closed_loop": {"kp": 4.0, "kv": 0.33},
                                             "cancellation": "laplace"}])
def test_task_rows_come_from_the_run(inversion):
    rows = paper_vs_flexopt(inversion=inversion)
    tasks = [r for r in rows if r["quantity"].startswith(("section 5.1", "joint PD"))]
    assert len(tasks) == (0 if inversion is None else 6)
    if inversion:
        assert all(r["rel_diff"] == 0.0 for r in tasks if r["rel_diff"] is not None)
