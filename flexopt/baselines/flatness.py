"""Flatness baseline: python-control ``flatsys.point_to_point`` with its minimal polynomial basis.

For a 6-state rest-to-rest problem the minimal basis has ``2 (n + 1) = 14`` polynomials and the
trajectory is fully fixed by the boundary conditions, so the only design freedom is ``T``; the
minimum time at a torque limit is found by bisection on the peak torque, from a bracket whose
ends are checked (2.898 s on the minimum-time study's task; at 2.7 s it needs 1.151 tau_max).

``SystemTrajectory.eval`` costs ~1.5 ms per time point, so the torque (a polynomial of degree
13 in ``t``, being a combination of flat-output derivatives) is evaluated at 28 Chebyshev nodes
and interpolated exactly by a Chebyshev series; the fit residual is checked.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from flexopt import validate
from flexopt.baselines.result import BaselineResult
from flexopt.engine.search import SearchFailed, search_minimum_time
from flexopt.errors import InvalidInputError, NoSolutionError, SolverError
from flexopt.limits import rigid_time_bound
from flexopt.modal import modal_model
from flexopt.plant import as_plant
from flexopt.signals import SmoothTorque
from flexopt.status import Status

__all__ = ["flatness_trajectory", "flatness_min_time", "tip_system", "rest_state"]


def tip_system(model):
    """``(A, B, C)`` of the torque-to-tip model: a FlexibleArm or a TransferFunctionPlant (C of shape (1, n))."""
    import control

    model = as_plant(model, "model")
    if hasattr(model, "A") and hasattr(model, "C"):
        return np.asarray(model.A), np.asarray(model.B), np.asarray(model.C[:1])
    if hasattr(model, "num") and hasattr(model, "den"):
        ss = control.tf2ss(control.tf(model.num, model.den))
        return np.asarray(ss.A), np.asarray(ss.B), np.asarray(ss.C)
    raise InvalidInputError("model", f"flatness needs a FlexibleArm or TransferFunctionPlant, got {type(model).__name__}")


def rest_state(A, C, yf):
    """The rest state of ``x' = A x`` (one rigid mode: a 1-D null space of A) with output ``C x = yf``."""
    from scipy.linalg import null_space

    ns = null_space(A)
    if ns.shape[1] != 1:
        raise InvalidInputError("model", "expected a one-dimensional set of rest states (one rigid mode)")
    v = ns[:, 0]
    return v * yf / float(C[0] @ v)


def flatness_trajectory(model, yf: float, T: float, basis_size: int | None = None):
    """Rest-to-rest flat trajectory of duration ``T`` [s].

    Returns
    -------
    (torque, peak) : (numpy.polynomial.Chebyshev on [0, T], float)
        The torque [N m] as a polynomial and its peak ``max |tau|`` on ``[0, T]``.
    """
    import control
    import control.flatsys as fs

    A, B, C = tip_system(model)
    sys = control.ss(A, B, C, 0)
    fsys = fs.LinearFlatSystem(sys)
    n = A.shape[0]
    N = 2 * (n + 1) if basis_size is None else basis_size
    xf = rest_state(A, C, yf)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "minimal basis specified; optimization not possible"
        try:
            traj = fs.point_to_point(fsys, [0.0, T], np.zeros(n), 0.0, xf, 0.0, basis=fs.PolyFamily(N, T))
        except ValueError as exc:
            raise SolverError(str(exc), backend="control.flatsys", backend_status="ValueError",
                              status=Status.SOLVER_ERROR) from None
    deg = N - 1
    k = np.arange(2 * (deg + 1))
    nodes = 0.5 * T * (1 - np.cos(np.pi * (k + 0.5) / k.size))
    _, u = traj.eval(nodes)
    u = np.asarray(u, float).ravel()
    poly = np.polynomial.Chebyshev.fit(nodes, u, deg, domain=[0.0, T])
    if np.max(np.abs(poly(nodes) - u)) > 1e-8 * max(np.max(np.abs(u)), 1e-300):
        raise SolverError("the flat torque is not the expected polynomial", backend="control.flatsys",
                          backend_status="fit_residual", status=Status.SOLVER_ERROR)
    t = np.linspace(0.0, T, 4001)
    peak = float(np.max(np.abs(poly(t))))
    return poly, peak


def flatness_min_time(model, yf: float, torque: float, lo: float | None = None, hi: float | None = None,
                      rtol: float = 1e-4, max_expansions: int = 30) -> BaselineResult:
    """Shortest ``T`` whose flat trajectory keeps ``|tau| <= torque``, by bisection.

    Parameters
    ----------
    model : FlexibleArm or TransferFunctionPlant
    yf : float
        Target tip position [m].
    torque : float
        Torque limit [N m], > 0.
    lo, hi : float, optional
        Initial bracket [s]. Default ``lo``: the rigid-body bound ``2 sqrt(|yf| / (g torque))``
        (:func:`flexopt.limits.rigid_time_bound`; no design is faster), ``hi = 2 lo``. Both ends
        are checked before bisecting (:func:`flexopt.engine.search.search_minimum_time`): while
        ``lo`` is feasible the bracket moves down (``hi = lo``, ``lo = lo / 2``), while ``hi`` is
        infeasible it moves up (``lo = hi``, ``hi = 2 hi``), at most ``max_expansions`` times in all.
    rtol : float
        The bisection stops when ``hi - lo <= rtol * hi``.

    Returns
    -------
    BaselineResult
        ``tf`` the feasible end of the final bracket; ``info["bracket"]`` the bracket,
        ``info["bracket_peaks"]`` the peak torque at its ends (above and at most ``torque``).

    Raises
    ------
    InvalidInputError
        ``torque`` not > 0, or a bracket end not > 0 or ``lo >= hi``.
    NoSolutionError
        No feasible ``T`` found within ``max_expansions`` doublings.
    """
    torque = validate.number("torque", torque, positive=True)
    t0 = time.perf_counter()
    lo = rigid_time_bound(modal_model(model).rigid_gain, yf, torque) if lo is None else lo
    lo = validate.number("lo", lo, positive=True)
    hi = validate.number("hi", 2.0 * lo if hi is None else hi, positive=True)
    if not lo < hi:
        raise InvalidInputError("lo", f"must be below hi = {hi!r}, got {lo!r}")
    n = 0

    def feasible(T):
        nonlocal n
        n += 1
        p = flatness_trajectory(model, yf, T)[1]
        return p <= torque, p

    try:
        br = search_minimum_time(feasible, float(lo), hi=float(hi), rel_tol=rtol, max_expansions=max_expansions)
    except SearchFailed as exc:
        raise NoSolutionError(f"flatness: no bracket [lo, hi] with peak(lo) > {torque:.6g} N m >= peak(hi) "
                              f"after {max_expansions} expansions (last [{exc.lo:.6g}, {exc.hi:.6g}] s); raise "
                              "max_expansions or give lo and hi", status=Status.INFEASIBLE) from None
    lo, hi, p_lo, p_hi, expansions = br.lo, br.hi, br.lo_value, br.hi_value, br.expansions
    poly, pk = flatness_trajectory(model, yf, hi)
    fun = SmoothTorque(lambda t: poly(t), hi)
    return BaselineResult(name="flatness (python-control, minimal basis)", tf=float(hi), peak_torque=pk,
                          torque=fun, solve_time_s=time.perf_counter() - t0,
                          info={"bracket": [float(lo), float(hi)], "bracket_peaks": [float(p_lo), float(p_hi)],
                                "expansions": expansions, "n_solves": n + 1, "basis": 14})
