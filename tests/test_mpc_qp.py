"""The QP backends of the fast MPC form: one interface, the same solution, the warm start dropped on request."""

import numpy as np
import pytest

from flexopt.mpc.qp import OSQP_DEFAULTS, QP_SOLVERS, QPBackend
from flexopt.status import Status

# min x'Px/2 + q'x over |x_i| <= 1 (the simple-bound rows first, as FastMPC lays them out), x2 + x3 <= 0.05
# and x1 - x2 <= 5; the unconstrained minimiser (2, 0.3, -0.2) leaves x1 <= 1 and x2 + x3 <= 0.05 active
P = np.array([[2.0, 0.2, 0.0], [0.2, 1.0, 0.1], [0.0, 0.1, 1.0]])
Q = -P @ np.array([2.0, 0.3, -0.2])
A = np.vstack([np.eye(3), [[0.0, 1.0, 1.0], [1.0, -1.0, 0.0]]])
L = np.array([-1.0, -1.0, -1.0, -np.inf, -np.inf])
U = np.array([1.0, 1.0, 1.0, 0.05, 5.0])
#: DAQP solves the KKT system of its final active set: the same point as ours up to rounding
DAQP_TOL = 1e-12
#: OSQP stops on residuals <= eps_abs + eps_rel * (norms <= 10 here); the error in x is at most the
#: residual over the smallest eigenvalue of P (polishing usually recovers the active-set point exactly)
OSQP_TOL = 10 * max(OSQP_DEFAULTS["eps_abs"], OSQP_DEFAULTS["eps_rel"]) / np.linalg.eigvalsh(P).min()


def _exact():
    """The solution from the KKT system of the active set {x1 = 1, x2 + x3 = 0.05}, checked optimal."""
    act = A[[0, 3]]
    kkt = np.block([[P, act.T], [act, np.zeros((2, 2))]])
    sol = np.linalg.solve(kkt, np.r_[-Q, U[[0, 3]]])
    x, lam = sol[:3], sol[3:]
    assert np.all(lam > 0) and np.all(A @ x <= U + 1e-15) and np.all(A @ x >= L - 1e-15)
    return x


def _build(name):
    return QP_SOLVERS[name](P, Q, A, L, U, {}, np.arange(A.shape[0]))


def _solve(backend):
    return backend.solve(P, Q, A, L, U, np.zeros(3) if backend.needs_x0 else None, False)


@pytest.mark.parametrize("name", sorted(QP_SOLVERS))
def test_backend_has_the_interface_and_the_exact_solution(name):
    backend = _build(name)
    assert isinstance(backend, QPBackend) and backend.name == name
    x, status, words, iterations = _solve(backend)
    assert status is Status.OPTIMAL and isinstance(words, str) and iterations >= 1
    np.testing.assert_allclose(x, _exact(), rtol=0, atol=DAQP_TOL if name == "daqp" else OSQP_TOL)


def test_backends_agree_and_a_non_backend_is_not_one():
    xs = [_solve(_build(name))[0] for name in sorted(QP_SOLVERS)]
    assert np.max(np.abs(xs[0] - xs[1])) <= OSQP_TOL + DAQP_TOL

    class Partial:  # no drop_warm_start
        name, settings, needs_x0 = "partial", {}, False

        def solve(self, P, q, A, l, u, x0, shifted):
            return None, Status.SOLVER_ERROR, "", 0

    assert not isinstance(Partial(), QPBackend)


def test_daqp_warm_start_is_used_and_dropped():
    """Warm-started from its own working set DAQP only checks it; after drop_warm_start it starts cold again."""
    backend = _build("daqp")
    cold = _solve(backend)[3]
    warm = _solve(backend)[3]
    backend.drop_warm_start()
    again = _solve(backend)[3]
    assert warm == 1 < cold and again == cold
