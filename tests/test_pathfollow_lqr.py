"""The LQR (28) in the paper's sign (u = +K x): preset vs the printed gain (30), closed loop, weights.

References: eq. (30) of the paper; docs/design-notes.md §1 (weights, closed-loop eigenvalues of (30));
an independent Riccati solution (scipy) and the cost of a gain from a Lyapunov equation.
"""

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov

from flexopt import InvalidInputError
from flexopt.pathfollow import EQ30_GAIN, LQRWeights, lqr_gain

GAIN_TOL = 0.02  # the issue: every entry of (30) within 2 %


def _cost(arm, w, K, x0):
    """J = x0' P x0 for u = K x (Lyapunov), with the cross term."""
    Acl = arm.A + arm.B @ K
    Qk = w.Q + K.T @ w.R @ K + w.N @ K + K.T @ w.N.T
    P = solve_continuous_lyapunov(Acl.T, -Qk)
    return float(x0 @ P @ x0)


def test_eq30_preset_reproduces_printed_gain(arm):
    d = lqr_gain(arm.A, arm.B, LQRWeights.eq30(arm))
    rel = np.abs(d.K - EQ30_GAIN) / np.abs(EQ30_GAIN)
    assert rel.max() <= GAIN_TOL, rel
    assert rel.max() <= 0.011  # "within about 1 %" (docs/design-notes.md §1)
    assert d.K.shape == (1, 6) and d.hurwitz
    assert np.all(np.linalg.eigvals(arm.A + arm.B @ d.K).real < 0)


def test_printed_gain_closed_loop_matches_facts(arm):
    """(30) with u = K x and velocities-first states is Hurwitz; eigenvalues as in docs/design-notes.md §1."""
    ev = np.linalg.eigvals(arm.A + arm.B @ EQ30_GAIN)
    assert np.all(ev.real < 0)
    ref = np.array([-35.3, -55.2 + 40.8j, -55.2 - 40.8j, -59.4 + 222.6j, -59.4 - 222.6j, -415.7])
    for r in ref:
        assert np.min(np.abs(ev - r)) <= 0.003 * abs(r), (r, ev)
    # and with the opposite sign (python-control's u = -K x) the loop is unstable
    assert np.any(np.linalg.eigvals(arm.A - arm.B @ EQ30_GAIN).real > 0)


def test_gain_is_optimal_and_matches_independent_riccati(arm):
    rng = np.random.default_rng(3)
    base = LQRWeights.eq30(arm)
    N = base.Q @ np.array([[1e-3], [0], [0], [1e-3], [-5e-4], [0]])  # in range(Q), so [[Q, N], [N', R]] >= 0
    w = LQRWeights(base.Q, base.R, N)
    d = lqr_gain(arm.A, arm.B, w)
    P = solve_continuous_are(arm.A, arm.B, w.Q, w.R, s=w.N)
    K_ref = -np.linalg.solve(w.R, arm.B.T @ P + w.N.T)
    np.testing.assert_allclose(d.K, K_ref, rtol=1e-6)
    x0 = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0])
    j_opt = _cost(arm, w, d.K, x0)
    assert j_opt == pytest.approx(float(x0 @ P @ x0), rel=1e-6)
    for _ in range(5):  # any perturbed gain costs more
        K2 = d.K * (1 + 0.02 * rng.normal(size=d.K.shape))
        if np.all(np.linalg.eigvals(arm.A + arm.B @ K2).real < 0):
            assert _cost(arm, w, K2, x0) > j_opt


@pytest.mark.parametrize("kwargs,field", [
    (dict(Q=np.triu(np.ones((6, 6))), R=1.0), "lqr.Q"),          # not symmetric
    (dict(Q=-np.eye(6), R=1.0), "lqr.Q"),                        # not PSD
    (dict(Q=np.eye(6), R=0.0), "lqr.R"),
    (dict(Q=np.eye(6), R=-1.0), "lqr.R"),
    (dict(Q=np.eye(6), R=1.0, N=np.ones((5, 1))), "lqr.N"),
    (dict(Q=np.eye(6), R=1.0, N=10 * np.ones((6, 1))), "lqr.N"),  # [[Q, N], [N', R]] indefinite
    (dict(Q=np.ones((6, 5)), R=1.0), "lqr.Q"),
    (dict(Q=np.full((6, 6), np.nan), R=1.0), "lqr.Q"),
])
def test_bad_weights(kwargs, field):
    with pytest.raises(InvalidInputError, match=field):
        LQRWeights(**kwargs)


def test_weights_of_the_wrong_size_for_the_plant(arm):
    with pytest.raises(InvalidInputError, match="lqr.Q"):
        lqr_gain(arm.A, arm.B, LQRWeights(np.eye(4), 1.0))
    with pytest.raises(InvalidInputError, match="lqr.q_diag"):
        LQRWeights.from_terms(arm, q_diag=[1.0, 2.0])
