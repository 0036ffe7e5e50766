"""The direct IPOPT backend reads its return word through the residual check of flexopt.status."""

import numpy as np
import pytest

from flexopt.engine.conic import ConicProgram, solve_program
from flexopt.status import Status


def _lp():
    # min x0 + x1  s.t.  x0 + 2 x1 >= 1,  0 <= x <= 1: optimum x = (0, 0.5)
    return ConicProgram(g=np.array([1.0, 1.0]), A=np.array([[1.0, 2.0]]), lba=np.array([1.0]),
                        uba=np.array([np.inf]), lbx=np.zeros(2), ubx=np.ones(2))


def test_ipopt_reports_its_constraint_residual():
    res = solve_program(_lp(), "ipopt")
    assert res.status is Status.OPTIMAL
    assert res.info["constraint_residual"] <= 1e-10  # the backend's constr_viol_tol
    assert res.x == pytest.approx([0.0, 0.5], abs=1e-8)


@pytest.mark.parametrize("residual_ok", [True, False])
def test_stalled_search_direction_is_a_failure_unless_the_point_is_feasible(monkeypatch, residual_ok):
    """IPOPT's Search_Direction_Becomes_Too_Small: kept as inaccurate only when the point meets the
    constraints to constr_viol_tol; otherwise solver_error and no point."""
    import casadi as ca

    real = ca.nlpsol

    class Stalled:
        def __init__(self, *a, **k):
            self._s = real(*a, **k)

        def __call__(self, **kw):
            sol = self._s(**kw)
            if not residual_ok:
                sol = dict(sol, x=0 * sol["x"])  # the reported point x = 0 violates x0 + 2 x1 >= 1 by 1
            return sol

        def stats(self):
            return dict(self._s.stats(), return_status="Search_Direction_Becomes_Too_Small")

    monkeypatch.setattr(ca, "nlpsol", Stalled)
    res = solve_program(_lp(), "ipopt")
    if residual_ok:
        assert res.status is Status.INACCURATE and res.x is not None
        assert "residual check passed" in res.info["accepted_after"]
        assert "accepted" in res.backend_status
    else:
        assert res.status is Status.SOLVER_ERROR and res.x is None
