"""python-control ``optimal.solve_ocp`` baseline (collocation), with its true residual.

Collocation on ``N`` time points (default 40) with a minimum-energy cost, ``|tau| <= torque`` and
the terminal state fixed to rest at ``yf``. python-control reports success down to ~1.65 s for
the task, but its grid aliases the 233 rad/s mode: simulating its torque (linear interpolation
between the time points, 0 after ``tf``) exactly on the model leaves ~1 mm (tests/test_baselines.py).
"""

from __future__ import annotations

import time

import numpy as np

from flexopt.baselines.flatness import rest_state, tip_system
from flexopt.baselines.result import BaselineResult
from flexopt.signals import SmoothTorque
from flexopt.status import Status

__all__ = ["collocation_design"]


def collocation_design(model, yf: float, torque: float, tf: float = 1.65, n_points: int = 40,
                       method: str = "collocation") -> BaselineResult:
    """Solve the rest-to-rest OCP with python-control; ``info`` keeps its success flag and message."""
    import control
    import control.optimal as opt

    A, B, C = tip_system(model)
    sys = control.ss(A, B, C, 0)
    n = A.shape[0]
    xf = rest_state(A, C, yf)
    tp = np.linspace(0.0, tf, n_points)
    cost = opt.quadratic_cost(sys, None, np.eye(1))
    cons = [opt.input_range_constraint(sys, [-torque], [torque])]
    term = [opt.state_range_constraint(sys, xf, xf)]
    t0 = time.perf_counter()
    res = opt.solve_ocp(sys, tp, np.zeros(n), cost, cons, terminal_constraints=term,
                        trajectory_method=method, print_summary=False)
    dt = time.perf_counter() - t0
    u = np.asarray(res.inputs, float).ravel()
    ok = bool(res.success) and np.all(np.isfinite(u))
    status = Status.OPTIMAL if ok else Status.SOLVER_ERROR
    if not np.all(np.isfinite(u)):
        u = np.zeros_like(tp)
    sig = SmoothTorque(lambda t: np.interp(t, tp, u), tf, tuple(tp[1:-1]))
    return BaselineResult(name=f"python-control {method} (N = {n_points})", tf=tf,
                          peak_torque=float(np.max(np.abs(u))), torque=sig, solve_time_s=dt, status=status,
                          info={"success": bool(res.success), "message": str(res.message), "n_points": n_points})
