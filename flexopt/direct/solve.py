"""Direct torque design: solve at fixed ``tf`` or search the minimum time; verify densely; report."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from flexopt import validate
from flexopt.arm import IST_ARM, ArmParameters, FlexibleArm
from flexopt.direct.program import LIMIT_OUTPUTS, DirectProgram
from flexopt.direct.spec import DirectSpec
from flexopt.engine.conic import merge_options, solve_program
from flexopt.engine.search import SearchFailed, search_minimum_time
from flexopt.engine.verify import limit_entry, local_maxima, refine
from flexopt.errors import InvalidInputError, NoSolutionError, SolverError
from flexopt.limits import LIMIT_TOLERANCE, rigid_time_bound
from flexopt.modal import ModalModel, modal_model, simulate_pc
from flexopt.signals import PiecewiseConstantTorque
from flexopt.status import Status

__all__ = ["DirectResult", "direct_design", "verify_limits", "METHODS"]


@dataclass(frozen=True)
class DirectResult:
    """A direct (piecewise-constant) torque design.

    Attributes
    ----------
    spec : DirectSpec
    method : str
        Backend name (``cvxpy``, ``casadi``, ``ipopt``, ``dense``).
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
        ``verify_factor`` times denser than the samples (``|tau|`` and the rate are exact).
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
    """Worst value of each given limit: ``|tau|`` and rate exact, eta1/theta_dot on a grid ``factor`` times denser.

    Returns
    -------
    dict limit name -> {"worst", "limit", "ratio", "at_s"}
    """
    return _report(_limited_traces(model, spec, edges, values, spec.verify_factor if factor is None else factor),
                   spec.limits)


def _report(traces: dict, limits) -> dict:
    return {k: limit_entry(v, t, getattr(limits, k)) for k, (v, t) in traces.items()}


def _limited_traces(model: ModalModel, spec: DirectSpec, edges, values, factor: int) -> dict:
    """Each given limit's quantity and its times: |tau| per sample, the rate per jump, eta1/theta_dot
    simulated exactly on a grid ``factor`` x denser than the samples."""
    lim = spec.limits
    out = {}
    if lim.torque is not None:
        out["torque"] = (values, edges[:-1])
    if lim.torque_rate is not None:
        jumps = np.abs(np.diff(np.concatenate([[0.0], values, [0.0]])))
        out["torque_rate"] = (jumps / float(edges[1] - edges[0]), edges)
    keys = [k for k in LIMIT_OUTPUTS if getattr(lim, k) is not None]
    if keys:
        t = np.linspace(edges[0], edges[-1], (edges.size - 1) * factor + 1)
        ys = simulate_pc(model, edges, values, t, [LIMIT_OUTPUTS[k] for k in keys])
        out.update({k: (ys[LIMIT_OUTPUTS[k]], t) for k in keys})
    return out


#: family method -> (engine backend, its default options; the caller's options update them)
METHODS = {
    "cvxpy": ("cvxpy", {}),
    "casadi": ("highs", {}),
    "ipopt": ("ipopt", {}),
    "dense": ("dense", {}),
}
#: Clarabel's tolerances when CVXPY solves with it (the default for an energy program)
_CLARABEL_TOL = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


def _backend_options(method: str, options: dict | None, kind: str) -> dict:
    merged = merge_options(METHODS[method][1], options)
    if METHODS[method][0] == "cvxpy" and merged.get("solver", "HIGHS" if kind == "lp" else "CLARABEL") == "CLARABEL":
        merged = {**_CLARABEL_TOL, **merged}
    return merged


class _Solver:
    """Solves the program at one ``tf``; counts solves and keeps the last feasible backend word."""

    def __init__(self, prog: DirectProgram, method: str, options):
        self.prog, self.method, self.options = prog, method, options
        self.n_solves = 0
        self.last_status = ""

    def __call__(self, tf: float):
        """``(feasible, torque values or None)``; raises SolverError for backend trouble."""
        program = self.prog.build(tf)
        res = solve_program(program, METHODS[self.method][0],
                            _backend_options(self.method, self.options, program.kind))
        self.n_solves += 1
        if res.status is Status.INFEASIBLE:
            return False, None
        if not res.status.ok:
            raise SolverError(f"the direct program at tf = {tf:.6g} s did not solve", backend=res.backend,
                              backend_status=res.backend_status, status=res.status)
        self.last_status = res.backend_status
        return True, self.prog.torque_from(res.x, tf)


def direct_design(plant, spec: DirectSpec, method: str = "cvxpy", arm: ArmParameters | None = None,
                  options: dict | None = None) -> DirectResult:
    """Design a rest-to-rest piecewise-constant torque.

    Parameters
    ----------
    plant : FlexibleArm, ArmParameters, TransferFunctionPlant or ModalModel
        Design model (its modal realisation is discretised exactly); a SISO python-control
        ``TransferFunction`` or ``StateSpace`` is taken as its TransferFunctionPlant.
    spec : DirectSpec
    method : {"cvxpy", "casadi", "ipopt", "dense"}
        ``ipopt`` does not detect infeasibility reliably, so it is refused for ``objective = "time"``.
        ``dense``: DAQP called directly on the engine's standard form (the equalities eliminated; see
        :mod:`flexopt.engine.conic`), no modelling layer.
    arm : ArmParameters, optional
        Base of the robust models (default: the plant's own arm, else the IST arm). The robust
        models keep a :class:`~flexopt.arm.FlexibleArm` plant's elements, modes and damping.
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
    validate.string("direct.method", method, METHODS)
    if method == "ipopt" and spec.objective == "time":
        raise InvalidInputError("direct.method", "'ipopt' cannot certify infeasibility for the minimum-time "
                                                 "bisection; use 'cvxpy' or 'casadi'")
    model = modal_model(plant, "plant")
    own = plant.params if isinstance(plant, FlexibleArm) else plant if isinstance(plant, ArmParameters) else None
    robust_models = []
    if spec.robust is not None:
        base = arm if arm is not None else (own if own is not None else IST_ARM)
        # the off-nominal arms have the plant arm's discretisation (elements, modes, damping), else one element
        disc = ({"elements": plant.elements, "modes": plant.modes, "damping_ratio": plant.damping_ratio}
                if isinstance(plant, FlexibleArm) else {})
        robust_models = [ModalModel.from_arm(FlexibleArm(base.scaled(ei=e, rho_a=r), **disc))
                         for e, r in spec.robust.models]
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
    if spec.objective != "time":
        tf = spec.tf
        if bound is not None and tf < bound:
            raise infeasible(tf)

        def solve():
            ok, u = sol(tf)
            if not ok:
                raise infeasible(tf)
            return u

        out = refine(solve, lambda u: _check(prog, model, spec, tf, u), spec.max_refinements + 1)
        u, refinements = out.solution, out.refinements
    else:
        try:
            br = search_minimum_time(sol, bound, rel_tol=spec.time_tol, hi=bound * 1.02, lo_is_bound=True,
                                     grow=1.1, max_expansions=39)
        except SearchFailed as exc:
            raise NoSolutionError(f"infeasible: no feasible move time found up to {exc.last:.6g} s (rigid-body "
                                  f"bound {bound:.6g} s)", status=Status.INFEASIBLE, bound=bound) from None
        step = 1 + 10 * spec.time_tol
        state = {"br": br, "rounds": 0}

        def solve():  # the search's answer first; after cuts, the same tf again or, if now infeasible, upward
            state["rounds"] += 1
            b = state["br"]
            if state["rounds"] > 1:
                ok, u2 = sol(b.hi)  # note: last_status now describes u2
                b = replace(b, hi_value=u2) if ok else search_minimum_time(
                    sol, b.hi, rel_tol=spec.time_tol, hi=b.hi * step, check_lo=False, grow=step, max_expansions=10**6)
                state["br"] = b
            return b.hi, b.hi_value

        out = refine(solve, lambda s: _check(prog, model, spec, *s), spec.max_refinements + 1)
        br, refinements = state["br"], out.rounds - 1
        tf, u = br.hi, br.hi_value
        bracket = (float(br.lo), float(tf))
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


def _check(prog: DirectProgram, model, spec, tf, u):
    """Dense check of ``u`` at ``tf``: adds cut times where a state limit is exceeded beyond the
    tolerance; ``(report, passed, added, summary)`` for :func:`flexopt.engine.verify.refine`."""
    edges = prog.edges(tf)
    traces = _limited_traces(model, spec, edges, u, spec.verify_factor)  # simulated once, for both uses
    viol = _report(traces, spec.limits)
    added = False
    for key in LIMIT_OUTPUTS:
        v = viol.get(key)
        if v is None or v["ratio"] <= 1.0 + LIMIT_TOLERANCE:
            continue
        y, t = np.abs(traces[key][0]), traces[key][1]
        L = getattr(spec.limits, key)
        new = {float(t[i] / edges[-1]) for i in local_maxima(y, L * (1.0 - 0.1 * LIMIT_TOLERANCE))} - prog.cuts[key]
        if new:
            prog.cuts[key] |= new
            added = True
    passed = all(v["ratio"] <= 1.0 + LIMIT_TOLERANCE for v in viol.values())
    return viol, passed, added, {"worst_ratio": max((v["ratio"] for v in viol.values()), default=0.0)}
