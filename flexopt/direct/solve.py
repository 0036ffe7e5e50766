"""Direct torque design: solve at fixed ``tf`` or search the minimum time; verify densely; report."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from flexopt.arm import IST_ARM, ArmParameters, FlexibleArm
from flexopt.direct.backends import BACKENDS, solve_program
from flexopt.direct.program import LIMIT_OUTPUTS, DirectProgram
from flexopt.direct.spec import DirectSpec
from flexopt.errors import InvalidInputError, NoSolutionError, SolverError
from flexopt.limits import LIMIT_TOLERANCE, rigid_time_bound
from flexopt.modal import ModalModel, modal_model, simulate_pc
from flexopt.signals import PiecewiseConstantTorque
from flexopt.status import Status

__all__ = ["DirectResult", "direct_design", "verify_limits"]


@dataclass(frozen=True)
class DirectResult:
    """A direct (piecewise-constant) torque design.

    Attributes
    ----------
    spec : DirectSpec
    method : str
        Backend name (``cvxpy``, ``casadi``, ``ipopt``).
    status : Status
    tf : float
        Move time [s] (for minimum time: the feasible end of the final bracket).
    edges : ndarray, shape (N + 1,)
        Sample edges ``j tf / N`` [s].
    values : ndarray, shape (N,)
        Torque on each interval [N m]; 0 after ``tf``.
    peak_torque, energy, max_rate : float
        ``max |tau|`` [N m], ``int tau^2 dt`` [N^2 m^2 s], largest jump / sample period [N m/s].
    limit_violations : dict
        Per given limit: ``{"worst": w, "limit": L, "ratio": w / L, "at_s": t}`` verified on a grid
        ``verify_factor`` times denser than the samples (|tau| and the rate are exact).
    bracket : tuple (lo, hi) or None
        Minimum time: ``lo`` infeasible (or the rigid bound), ``hi = tf`` feasible [s].
    rigid_bound : float or None
        ``2 sqrt(|yf|/(g torque))`` [s] when there is a torque limit.
    solve_time_s : float
        Wall time of the whole design (all solves, builds and verification).
    n_solves : int
        Number of programs solved.
    backend_status : str
        The backend's own status word of the final solve.
    terminal_error : float
        ``max |y - yf|`` over 0.5 s after ``tf`` on the design model [m] (exact simulation).
    refinements : int
        Rounds of cuts added by the dense verification.
    """

    spec: DirectSpec
    method: str
    status: Status
    tf: float
    edges: np.ndarray
    values: np.ndarray
    peak_torque: float
    energy: float
    max_rate: float
    limit_violations: dict
    bracket: tuple | None
    rigid_bound: float | None
    solve_time_s: float
    n_solves: int
    backend_status: str
    terminal_error: float
    refinements: int
    model: ModalModel = field(repr=False)

    def torque_signal(self) -> PiecewiseConstantTorque:
        return PiecewiseConstantTorque(self.edges, self.values)

    def torque(self, t) -> np.ndarray:
        """Torque [N m] at times ``t`` [s] (zero-order hold, 0 after ``tf``)."""
        return self.torque_signal()(t)

    def simulate(self, t, names=("tip",)) -> dict:
        """Outputs of the design model at times ``t`` (exact), dict name -> ndarray like ``t``."""
        return simulate_pc(self.model, self.edges, self.values, t, names)

    def sample_times(self, rate_hz: float = 1000.0, after: float = 0.5) -> np.ndarray:
        end = self.tf + after
        return np.linspace(0.0, end, int(math.ceil(end * rate_hz)) + 1)


def verify_limits(model: ModalModel, spec: DirectSpec, edges, values, factor: int | None = None) -> dict:
    """Worst value of each given limit: |tau| and rate exact, eta1/theta_dot on a grid ``factor``x denser.

    Returns
    -------
    dict limit name -> {"worst", "limit", "ratio", "at_s"}
    """
    lim = spec.limits
    factor = spec.verify_factor if factor is None else factor
    sig = PiecewiseConstantTorque(edges, values)
    out = {}
    if lim.torque is not None:
        k = int(np.argmax(np.abs(values)))
        out["torque"] = {"worst": sig.peak, "limit": lim.torque, "ratio": sig.peak / lim.torque,
                         "at_s": float(edges[k])}
    if lim.torque_rate is not None:
        jumps = np.abs(np.diff(np.concatenate([[0.0], values, [0.0]])))
        h = float(edges[1] - edges[0])
        k = int(np.argmax(jumps))
        out["torque_rate"] = {"worst": float(jumps[k] / h), "limit": lim.torque_rate,
                              "ratio": float(jumps[k] / h / lim.torque_rate), "at_s": float(edges[k])}
    keys = [k for k in LIMIT_OUTPUTS if getattr(lim, k) is not None]
    if keys:
        t = np.linspace(edges[0], edges[-1], (edges.size - 1) * factor + 1)
        ys = simulate_pc(model, edges, values, t, [LIMIT_OUTPUTS[k] for k in keys])
        for k in keys:
            y = np.abs(ys[LIMIT_OUTPUTS[k]])
            i = int(np.argmax(y))
            L = getattr(lim, k)
            out[k] = {"worst": float(y[i]), "limit": L, "ratio": float(y[i] / L), "at_s": float(t[i])}
    return out


def _violated_times(model, spec, edges, values, key, factor) -> list[float]:
    """Times (fractions of tf) of local maxima above the limit on the dense grid."""
    L = getattr(spec.limits, key)
    t = np.linspace(edges[0], edges[-1], (edges.size - 1) * factor + 1)
    y = np.abs(simulate_pc(model, edges, values, t, [LIMIT_OUTPUTS[key]])[LIMIT_OUTPUTS[key]])
    over = y > L * (1.0 - 0.1 * LIMIT_TOLERANCE)
    peaks = np.flatnonzero(over & (y >= np.roll(y, 1)) & (y >= np.roll(y, -1)))
    return [float(t[i] / edges[-1]) for i in peaks]


class _Solver:
    def __init__(self, prog: DirectProgram, method: str, options):
        self.prog, self.method, self.options = prog, method, options
        self.n_solves = 0
        self.last_status = ""  # backend status word of the last accepted (feasible) solve

    def solve(self, tf: float):
        """Torque values or None (infeasible); raises SolverError for backend trouble."""
        res = solve_program(self.prog.build(tf), self.method, self.options)
        self.n_solves += 1
        if res.status is Status.INFEASIBLE:
            return None, res
        if not res.status.ok:
            raise SolverError(f"the direct program at tf = {tf:.6g} s did not solve", backend=res.backend,
                              backend_status=res.backend_status, status=res.status)
        self.last_status = res.backend_status
        return self.prog.torque_from(res.x, tf), res


def direct_design(plant, spec: DirectSpec, method: str = "cvxpy", arm: ArmParameters | None = None,
                  options: dict | None = None) -> DirectResult:
    """Design a rest-to-rest piecewise-constant torque.

    Parameters
    ----------
    plant : FlexibleArm, ArmParameters, TransferFunctionPlant or ModalModel
        Design model (its modal realisation is discretised exactly).
    spec : DirectSpec
    method : {"cvxpy", "casadi", "ipopt"}
        ``ipopt`` does not detect infeasibility reliably, so it is refused for ``objective = "time"``.
    arm : ArmParameters, optional
        Base of the robust models (default: the plant's own arm, else the IST arm).
    options : dict, optional
        Passed to the backend untouched.

    Raises
    ------
    NoSolutionError
        Status ``infeasible``: ``tf`` below the rigid-body bound (message and ``bound`` give it), or
        no torque meets the limits at ``tf``.
    SolverError
        The backend stopped without an answer (its own status kept).
    """
    t0 = time.perf_counter()
    if method not in BACKENDS:
        raise InvalidInputError("direct.method", f"must be one of {', '.join(BACKENDS)}, got {method!r}")
    if method == "ipopt" and spec.objective == "time":
        raise InvalidInputError("direct.method", "'ipopt' cannot certify infeasibility for the minimum-time "
                                                 "bisection; use 'cvxpy' or 'casadi'")
    model = modal_model(plant, "plant")
    own = plant.params if isinstance(plant, FlexibleArm) else plant if isinstance(plant, ArmParameters) else None
    robust_models = []
    if spec.robust is not None:
        base = arm if arm is not None else (own if own is not None else IST_ARM)
        robust_models = [ModalModel.from_arm(FlexibleArm(base.scaled(ei=e, rho_a=r))) for e, r in spec.robust.models]
    prog = DirectProgram(model, spec, robust_models)
    sol = _Solver(prog, method, options)
    lim = spec.limits
    bound = rigid_time_bound(model.rigid_gain, spec.yf, lim.torque) if lim.torque is not None else None

    def infeasible(tf):
        if bound is not None and tf < bound:
            return NoSolutionError(f"infeasible: tf = {tf:.6g} s is below the rigid-body bound "
                                   f"2 sqrt(|yf|/(g torque)) = {bound:.5f} s for |tau| <= {lim.torque:g} N m; "
                                   "raise tf or the torque limit", status=Status.INFEASIBLE, bound=bound)
        return NoSolutionError(f"infeasible: no {spec.samples}-sample torque meets the limits and rest-to-rest "
                               f"conditions at tf = {tf:.6g} s" + (f" (rigid-body bound {bound:.5f} s)" if bound else "")
                               + "; raise tf, relax the limits or add samples", status=Status.INFEASIBLE, bound=bound)

    bracket = None
    refinements = 0
    if spec.objective != "time":
        tf = spec.tf
        if bound is not None and tf < bound:
            raise infeasible(tf)
        while True:
            u, _ = sol.solve(tf)
            if u is None:
                raise infeasible(tf)
            if not _refine(prog, model, spec, tf, u):
                break
            refinements += 1
            if refinements > spec.max_refinements:
                break
    else:
        lo = bound
        u_lo, _ = sol.solve(lo)
        if u_lo is not None:  # the elastic modes happen to be at rest after the bang-bang
            tf, u = lo, u_lo
        else:
            hi, u = lo * 1.02, None
            for _ in range(40):
                u, _ = sol.solve(hi)
                if u is not None:
                    break
                lo, hi = hi, hi * 1.1
            if u is None:
                raise NoSolutionError(f"infeasible: no feasible move time found up to {hi:.6g} s (rigid-body bound "
                                      f"{bound:.6g} s)", status=Status.INFEASIBLE, bound=bound)
            while True:
                while hi - lo > spec.time_tol * hi:
                    mid = 0.5 * (lo + hi)
                    um, _ = sol.solve(mid)
                    if um is None:
                        lo = mid
                    else:
                        hi, u = mid, um
                if not _refine(prog, model, spec, hi, u) or refinements >= spec.max_refinements:
                    break
                refinements += 1
                u2, _ = sol.solve(hi)
                if u2 is not None:  # note: last_status now describes u2
                    u = u2
                    continue  # re-verify at the same tf
                lo, hi = hi, hi * (1 + 10 * spec.time_tol)
                while True:
                    u, _ = sol.solve(hi)
                    if u is not None:
                        break
                    lo, hi = hi, hi * (1 + 10 * spec.time_tol)
            tf = hi
        bracket = (float(lo), float(tf))
    edges = prog.edges(tf)
    viol = verify_limits(model, spec, edges, u)
    sig = PiecewiseConstantTorque(edges, u)
    t_after = np.linspace(tf, tf + 0.5, 5001)
    term = float(np.max(np.abs(simulate_pc(model, edges, u, t_after)["tip"] - spec.yf)))
    status = Status.OPTIMAL
    if any(v["ratio"] > 1.0 + LIMIT_TOLERANCE for v in viol.values()):
        status = Status.INACCURATE
    return DirectResult(spec=spec, method=method, status=status, tf=float(tf), edges=edges, values=u,
                        peak_torque=sig.peak, energy=sig.energy, max_rate=sig.max_rate(), limit_violations=viol,
                        bracket=bracket, rigid_bound=bound, solve_time_s=time.perf_counter() - t0,
                        n_solves=sol.n_solves, backend_status=sol.last_status, terminal_error=term,
                        refinements=refinements, model=model)


def _refine(prog: DirectProgram, model, spec, tf, u) -> bool:
    """Add cut times where a dense check exceeds a state limit by more than the tolerance; True if any."""
    viol = verify_limits(model, spec, prog.edges(tf), u)
    added = False
    for key in LIMIT_OUTPUTS:
        v = viol.get(key)
        if v is not None and v["ratio"] > 1.0 + LIMIT_TOLERANCE:
            new = set(_violated_times(model, spec, prog.edges(tf), u, key, spec.verify_factor)) - prog.cuts[key]
            if new:
                prog.cuts[key] |= new
                added = True
    return added
