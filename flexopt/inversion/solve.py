"""Stable inversion: from a spec to a planned output and its torque."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as npleg
from scipy.optimize import minimize_scalar

from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, SolverError
from flexopt.inversion.backends import INACCURATE_CONDITION, EqualityQP, solve_qp
from flexopt.inversion.program import (UNIT_GRID_MAX, InversionProgram, TorqueFunction, composite_gauss_legendre,
                                       unit_grid)
from flexopt.inversion.result import InversionResult
from flexopt.inversion.factory import make_program
from flexopt.inversion.spec import InversionSpec, OutputPlan
from flexopt.plant import TransferFunctionPlant, as_plant
from flexopt.status import Status

__all__ = ["stable_inversion", "peak_abs", "make_result", "MAX_EVALUATION_LOSS"]

#: eps * (torque terms / peak) above which the torque is flagged inaccurate (fewer than 8 digits)
MAX_EVALUATION_LOSS = 1e-8


def peak_abs(fun, t0: float, t1: float, n: int, values: np.ndarray | None = None) -> tuple[float, float]:
    """``max |fun|`` on ``[t0, t1]``: dense sampling then a bounded local refinement.

    ``values``: ``fun`` on ``linspace(t0, t1, n)`` when the caller has them already.
    """
    t = np.linspace(t0, t1, n)
    v = np.abs(fun(t) if values is None else values)
    i = int(np.argmax(v))
    lo, hi = t[max(i - 1, 0)], t[min(i + 1, n - 1)]
    best_t, best_v = t[i], v[i]
    if hi > lo:
        scalar = getattr(fun, "scalar", None)  # a torque function's one-point route (no arrays)
        one = (lambda s: -abs(scalar(s))) if scalar is not None else (lambda s: -abs(fun(np.array([s]))[0]))
        r = minimize_scalar(one, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12 * max(1.0, t1)})
        if -r.fun > best_v:
            best_t, best_v = float(r.x), float(-r.fun)
    return float(best_v), float(best_t)


def stable_inversion(plant, plan: OutputPlan, method: str = "analytic", options: dict | None = None) -> InversionResult:
    """Plan a rest-to-rest output whose inverse torque is bounded (stable inversion, the paper's section 3).

    Parameters
    ----------
    plant : TransferFunctionPlant, FlexibleArm, control.TransferFunction or control.StateSpace
        The plant ``N(s)/D(s)`` (an arm is converted with its torque-to-tip transfer function, a SISO
        python-control system with :meth:`TransferFunctionPlant.from_control`).
    plan : OutputPlan
        Final time and value, boundary conditions, number of coefficients, cancellation form.
    method : {"analytic", "casadi", "cvxpy"}
        ``analytic``: the linear system (21) when ``p`` is the minimum, else the KKT point of
        ``min int tau^2`` under the same equalities. ``casadi`` (Opti + IPOPT) and ``cvxpy``
        (Clarabel by default; ``options={"solver": "OSQP"}`` for OSQP) pose the same program
        with the equalities as constraints.
    options : dict, optional
        Passed to the backend untouched.

    Returns
    -------
    InversionResult

    Raises
    ------
    InvalidInputError
        Bad plant, plan or method (the field is named).
    SolverError
        The backend failed (its status is kept; CLI exit 4); an inaccurate solution is returned
        with ``status = inaccurate``. :class:`~flexopt.errors.SingularConditionsError` (a
        ``SolverError``) when the conditions are numerically singular, whichever the method.
    """
    plant = as_plant(plant)
    if isinstance(plant, FlexibleArm):
        plant = TransferFunctionPlant.from_arm(plant)
    if not isinstance(plan, OutputPlan):
        raise InvalidInputError("plan", f"must be an OutputPlan, got {type(plan).__name__}")
    spec = InversionSpec(plant, plan)
    prog = make_program(spec)
    if method == "analytic" and prog.A_eq.shape[0] == prog.A_eq.shape[1]:
        # the square system (21) has one solution: the objective is not needed (nor its quadrature)
        R, r = np.zeros((0, prog.p)), np.zeros(0)
    else:
        R, r = prog.energy_operator
    qp = EqualityQP(R=R, r=r, A=prog.A_eq, b=prog.b_eq)
    sol = solve_qp(qp, method, options)
    if not sol.status.ok:
        why = ""
        if "infeasible" in sol.backend_status.lower():  # mapped to solver_error by the backend
            why = "; the backend answered infeasible, but full-rank conditions always have a solution"
        raise SolverError(f"no usable solution ({sol.status.value}{why})", backend=sol.backend,
                          backend_status=sol.backend_status, status=sol.status)
    cond = sol.info["condition_number"] if "condition_number" in sol.info else _conditions_condition(prog)
    return make_result(prog, sol.c, method, sol.status, sol.backend_status, sol.solve_time_s, cond)


@lru_cache(maxsize=4)
def _unit_quadrature(intervals: int, p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The composite Gauss-Legendre nodes and weights of :func:`composite_gauss_legendre` on ``[0, 1]`` and
    ``legvander(2 u - 1, p - 1)`` at the nodes (read-only, the last few kept)."""
    u, w = composite_gauss_legendre(0.0, 1.0, intervals)
    V = npleg.legvander(2.0 * u - 1.0, p - 1)
    for a in (u, w, V):
        a.setflags(write=False)
    return u, w, V


def _conditions_condition(prog) -> float:
    """2-norm condition number of the program's (row-scaled) conditions, computed once per program."""
    return prog.conditions_condition


def make_result(prog: InversionProgram, c, method: str, status, backend_status: str, solve_time_s: float,
                condition_number: float, grid: tuple | None = None, energy_operator: bool | tuple = False,
                grid_values: np.ndarray | None = None) -> InversionResult:
    """Assemble an :class:`InversionResult` from a program and its coefficients (reports included).

    ``grid``: optional ``(t, V)``, a grid and its Vandermonde matrix (:meth:`TorqueFunction.on_grid`)
    built once for many coefficient vectors; used for the peak search when ``t`` is its grid.
    ``energy_operator``: the energy as ``||R c + r||^2`` from the program's ``energy_operator`` (the same
    quadrature, one product; for programs that hold it already) instead of evaluating the torque there, or a
    factor ``(R, r)`` given with the same norm (e.g. its compressed p + 1 rows).
    ``grid_values``: ``tau`` of ``c`` on ``grid``'s times when the caller has them (a limited design's last
    verification, the same evaluation :meth:`TorqueFunction.on_grid` makes here), used with ``grid``; on
    such a grid, ending at ``tf`` less an ulp, ``torque_at_tf`` is its last value.
    """
    plan, plant = prog.plan, prog.plant
    tf = plan.tf
    end = tf + (prog.tail_length / 4.0 if prog.form == "finite" and prog.stable else 0.0)
    zmax = max([abs(z) for z in plant.zeros] + [1.0])
    n = int(min(400_000, max(20_001, 20 * end * zmax)))

    fun = prog.torque_function(c)  # the closed form for these coefficients, built once (vector and scalar routes)
    t1 = min(end, np.nextafter(tf, 0)) if prog.form != "finite" else end
    values = tau_end = None
    if grid is not None and grid[1] is not None and grid[0].size == n and grid[0][0] == 0.0 and grid[0][-1] == t1 \
            and isinstance(fun, TorqueFunction):
        # the same grid as linspace(0, t1, n): its matrix is built already (and the values, when given)
        values = fun.on_grid(grid[0], grid[1]) if grid_values is None else grid_values
        if prog.form != "finite":  # the grid ends at tf less an ulp: tau(tf-) is its last value
            tau_end = float(values[-1])
    elif isinstance(fun, TorqueFunction) and prog.form != "finite" and n * prog.p <= UNIT_GRID_MAX:
        # the grid in normalised time, x = 2 j / (n - 1) - 1, whose Vandermonde matrix is the same for every
        # tf: the samples sit within an ulp of linspace(0, t1, n) (t1 = tf less an ulp), and the peak is
        # refined on the scalar closed form after
        xs, V = unit_grid(n, prog.p)
        values = fun.on_grid(np.minimum((xs + 1.0) * (0.5 * tf), t1), V)
    peak, peak_t = peak_abs(fun, 0.0, t1, n, values)
    bounded_peak = peak
    if prog.form == "printed":  # the divergent modes dominate the torque: relate to the bounded part
        bounded_peak, _ = peak_abs(prog.torque_function(c, bounded=True), 0.0, np.nextafter(tf, 0), n)
    amps = prog.cancellation_amplitudes(c)
    residual = float(amps.max() / bounded_peak) if amps.size else 0.0
    if energy_operator is not False and prog.form != "printed":
        R, r = prog.energy_operator if energy_operator is True else energy_operator
        energy = float(np.sum((R @ c + r) ** 2))
    elif isinstance(fun, TorqueFunction) and prog.form == "laplace" and not prog.tail_length:
        # the program's quadrature in normalised time (its nodes do not depend on tf, only their number):
        # the polynomial part from a kept Vandermonde matrix; nodes and weights within an ulp of quadrature's
        u, wu, V = _unit_quadrature(int(prog.quadrature_intervals), prog.p)
        energy = float(np.sum((wu * prog.tf) * fun.on_grid(np.minimum(u * prog.tf, np.nextafter(prog.tf, 0)), V) ** 2))
    else:
        x, w = prog.quadrature
        with np.errstate(over="ignore"):
            energy = float(np.sum(w * fun(x) ** 2))  # inf for the printed form's divergence
    viol = float(np.max(np.abs(prog.A_eq @ c - prog.b_eq))) if prog.A_eq.size else 0.0
    # the bounded torque's terms: fun's own unless the printed form's divergent modes are in it
    terms = fun.term_size() if isinstance(fun, TorqueFunction) and prog.form != "printed" else prog.term_size(c)
    amplification = terms / bounded_peak if bounded_peak > 0 else 0.0
    cond_a = _conditions_condition(prog)
    if cond_a > INACCURATE_CONDITION and status == Status.OPTIMAL:
        # the same data gets the same status whichever backend solved it (the analytic backend
        # flags this itself; IPOPT and Clarabel converge on such data and say "optimal")
        status = Status.INACCURATE
        backend_status = f"{backend_status}; ill-conditioned conditions (condition number {cond_a:.2g})"
    if np.finfo(float).eps * amplification > MAX_EVALUATION_LOSS and status == Status.OPTIMAL:
        status = Status.INACCURATE  # the closed form cancels: few digits of the torque survive
        backend_status = f"{backend_status}; torque terms {amplification:.2g} x its peak"
    return InversionResult(
        spec=prog.spec, method=method, status=status, basis_coefficients=c,
        coefficients=prog.monomial_coefficients(c), condition_number=condition_number,
        cancellation_residual=residual, peak_torque=peak, peak_time=peak_t, energy=energy,
        torque_at_tf=tau_end if tau_end is not None else float(fun(np.array([np.nextafter(tf, 0)]))[0]),
        solve_time_s=solve_time_s,
        backend_status=backend_status, constraint_violation=viol, torque_amplification=amplification,
        program=prog)
