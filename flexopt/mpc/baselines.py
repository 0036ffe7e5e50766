"""Fair baselines for the MPC on the path speed: the fastest admissible smooth law and the offline optimum.

The MPC (:mod:`flexopt.mpc.fast`) keeps ``|u| <= umax`` for the inner law ``u = K x + L(gamma_dot)
omega(gamma)``. Two timing laws put its path end time in context:

* :func:`fastest_smooth_law`: the largest rate ``k`` of the smooth law ``gamma_ddot = -k (gamma_dot -
  v)`` whose torque stays within ``umax`` on the plant, ``v`` the MPC's speed target
  (:attr:`~flexopt.mpc.design.MPCDesign.speed_target`, default the path's ``v_d``: the law aims at the
  same top speed as the MPC's cost, so the comparison is of the timing, not of the target), found by a bracketing search
  on ``k`` (bisection safeguarding false-position steps; both bracket ends are simulated) stopped at a
  bracket width of :data:`K_RTOL` relative. The torque is checked on the inner-loop output grid (the
  grid of the MPC's ``max_torque`` and ``time_over_limit_s``). The peak grows with ``k``; this is
  checked on a few points (``monotone``), not assumed. The smooth law's largest ``|gamma_ddot|`` is
  ``k v``, so ``k`` is also kept at or below ``amax / v``.
* :func:`offline_optimum`: the plan of path accelerations (held over each MPC sample) with the
  earliest path end, from rest, subject to ``|u| <= umax`` at every point of a grid as fine as the
  inner-loop output, ``0 <= gamma_dot <= vmax`` and ``|gamma_ddot| <= amax``, solved once over the
  whole motion by IPOPT on the MPC's prediction model (:class:`~flexopt.mpc.model.PredictionModel`:
  error coordinates, exact discretisation, the linear design model). The arrival time ``T`` is a
  decision variable (free final time) with ``gamma(T; a) >= gamma_end``: ``gamma`` is piecewise
  quadratic in ``T`` and linear in ``a``, so the constraint is C1 and the grid (and the exact
  discretisation built on it) stays fixed. A bisection on ``T`` would need a feasibility verdict from
  each solve, and a local solver's "infeasible" is not a certificate. The result is a *local*
  optimum: it is solved from several warm starts (the MPC's closed-loop plan, the smooth law) and the
  best is kept (on the showcase both starts reach the same arrival time to 1e-9 s, earlier than
  either start's own). The torque is exact on the grid up to the prediction's cubic-hold error,
  ``O(dt^4)`` (~4e-5 relative at 0.5 ms on the showcase, estimated by Richardson from a grid twice as
  coarse); on the nonlinear plant the replayed plan exceeds ``umax`` by the model mismatch.

The path end is :func:`~flexopt.mpc.closedloop.crossing_time` at
:func:`~flexopt.mpc.closedloop.path_end_gamma`, as for the MPC. :func:`kinematic_lower_bound` is an
independent bound on any timing law's path end (``gamma_dot <= vmax`` and ``|gamma_ddot| <= amax``
from rest).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from flexopt import simcore
from flexopt.errors import InvalidInputError, SolverError
from flexopt.mpc.casadi_fns import prediction_callback
from flexopt.mpc.closedloop import MPCRun, crossing_time, run_mpc, time_over
from flexopt.mpc.design import MPCDesign
from flexopt.mpc.fast import ReplayPlan
from flexopt.mpc.model import PredictionModel
# the smooth law's simulators (SIMULATORS): both asked for rtol 1e-9, atol 1e-12 (CVODES at a hundredth of
# them), they agree on the torque to ~1e-8 relative, far inside the bracket K_RTOL the search stops at
from flexopt.pathfollow.compiled import SIMULATORS
from flexopt.pathfollow.simulation import PathFollowingResult, design_path_controller, simulate_path_following
from flexopt.pathfollow.timing import SmoothTiming
from flexopt.status import IPOPT_STATUS, Status, ipopt_status
from flexopt.validate import integer, number, string

__all__ = ["SmoothLawPoint", "FastestSmoothLaw", "OfflineOptimum", "smooth_law_point", "fastest_smooth_law",
           "offline_optimum", "sampled_smooth_plan", "replay_plan", "kinematic_lower_bound", "K_RTOL",
           "OFFLINE_IPOPT", "SIMULATORS"]


#: relative width of the final bisection bracket on ``k``. The smooth law's path end moves by
#: ``dT/dk ~ 1/k^2`` (``gamma = v_d (t - (1 - exp(-k t)) / k)``), so the bracket costs at most
#: ``K_RTOL / k`` s (~1.4e-4 s at k ~ 7, 0.05 % of the path end), far below the gaps compared
K_RTOL = 1e-3

#: IPOPT options of the offline optimum (limited-memory Hessian: the prediction gives exact first
#: derivatives only)
OFFLINE_IPOPT = {"tol": 1e-8, "acceptable_tol": 1e-6, "constr_viol_tol": 1e-9, "max_iter": 1000, "print_level": 0,
                 "sb": "yes", "mu_strategy": "adaptive", "hessian_approximation": "limited-memory"}

#: weight of ``Ts sum a_i^2`` added to the arrival time (it makes the plan after arrival unique). It
#: moves the optimum's arrival time by at most ``ACCEL_REGULARISATION * amax^2 * plan_duration``
#: (1e-9 * 2500 * 0.4 = 1e-6 s for the showcase)
ACCEL_REGULARISATION = 1e-9


@dataclass(frozen=True)
class SmoothLawPoint:
    """One simulation of the smooth law at rate ``k``: peak torque on the output grid, time over the
    limit, path end time (None if not reached); ``result`` the simulation."""

    k: float
    max_torque: float
    time_over_limit_s: float
    path_end_time_s: float | None
    result: PathFollowingResult = field(repr=False, default=None)


@dataclass(frozen=True)
class FastestSmoothLaw:
    """Outcome of :func:`fastest_smooth_law`.

    Attributes
    ----------
    k : float
        The largest rate found whose peak torque is within ``umax`` (the bracket's lower end).
    k_over : float or None
        The bracket's upper end (peak above ``umax``); None when ``k`` is capped by ``amax / v_d``.
    point : SmoothLawPoint
        The run at ``k``.
    monotone : bool
        Whether the peak torque was non-decreasing in ``k`` on the checked points.
    checks : list of (k, max_torque)
        The monotonicity checks and every bisection point, sorted by ``k``.
    rtol : float
    capped_by_amax : bool
    model : str
    speed : float or None
        The law's ``v`` (its final speed).
    """

    k: float
    k_over: float | None
    point: SmoothLawPoint
    monotone: bool
    checks: list
    rtol: float
    capped_by_amax: bool
    model: str
    speed: float | None = None

    def summary(self) -> dict:
        """JSON-able figures of the law."""
        p = self.point
        return {"kind": "smooth timing law, the largest k within the torque limit (bracketing search on k)",
                "k": self.k, "speed": self.speed,
                "k_over_limit": self.k_over, "k_rtol": self.rtol, "capped_by_amax": self.capped_by_amax,
                "max_torque": p.max_torque, "time_over_limit_s": p.time_over_limit_s,
                "path_end_time_s": p.path_end_time_s, "monotone_in_k": self.monotone,
                "peak_torque_vs_k": [[float(k), float(u)] for k, u in self.checks],
                "status": Status.OPTIMAL if self.monotone else Status.INACCURATE}


@dataclass(frozen=True)
class OfflineOptimum:
    """Outcome of :func:`offline_optimum`.

    Attributes
    ----------
    plan : ndarray, shape (N,)
        Path accelerations held over each MPC sample (the last one is 0).
    arrival_time_s : float
        The NLP's arrival time ``T`` (``gamma(T) = gamma_end`` on its own grid).
    model : PredictionModel
        The prediction model over the whole plan.
    max_torque_grid : float
        ``max |u|`` on the NLP's grid (the numpy reference prediction of the plan).
    status : Status
    ipopt_status : str
    iterations : int
    solve_time_s : float
        Over all starts.
    build_time_s : float
        Building the prediction model and the NLP.
    starts : dict
        Per warm start: its own arrival time, the optimum's arrival time from it, IPOPT word, iterations.
    best_start : str
    """

    plan: np.ndarray
    arrival_time_s: float
    model: PredictionModel = field(repr=False)
    max_torque_grid: float
    status: Status
    ipopt_status: str
    iterations: int
    solve_time_s: float
    build_time_s: float
    starts: dict
    best_start: str


def kinematic_lower_bound(gamma_end: float, gamma0: float, vmax: float, amax: float) -> float:
    """Earliest time any timing law from rest reaches ``gamma_end`` with ``gamma_dot <= vmax`` and
    ``|gamma_ddot| <= amax`` (full acceleration to ``vmax``, then ``vmax``), ignoring the torque [s]."""
    d = float(gamma_end) - float(gamma0)
    if d <= 0:
        return 0.0
    d_acc = vmax**2 / (2.0 * amax)
    if d <= d_acc:
        return math.sqrt(2.0 * d / amax)
    return vmax / amax + (d - d_acc) / vmax


def _smooth_controller(design: MPCDesign, speed: float):
    """The path-following controller with a gain schedule on ``[0, speed]`` (the design's baseline if it
    is scheduled on that range, else one designed for the smooth law at ``speed``)."""
    base = design.baseline
    if base.scheduled_gain is not None and speed == design.speed:
        return base
    spec = dataclasses.replace(design.path_spec, timing=SmoothTiming(speed, 10.0))
    return design_path_controller(spec, design.arm)


def _law_speed(design: MPCDesign, speed: float | None) -> float:
    """The smooth law's ``v``: ``speed`` checked against ``(0, vmax]``, default the MPC's speed target."""
    if speed is None:
        return design.speed_target
    return number("speed", speed, positive=True, maximum=design.spec.vmax)


def smooth_law_point(design: MPCDesign, k: float, model: str = "linear", *, gamma_end: float,
                     output_rate: float = 2000.0, duration: float | None = None, controller=None,
                     simulator: str = "compiled", speed: float | None = None) -> SmoothLawPoint:
    """Simulate the smooth law ``gamma_ddot = -k (gamma_dot - v)`` through the plant (design arm).

    Parameters
    ----------
    design : MPCDesign
    k : float
        Rate [1/s], > 0.
    model : {"linear", "nonlinear"}
    gamma_end : float
        Path end (:func:`~flexopt.mpc.closedloop.path_end_gamma`).
    output_rate : float
        Output grid [Hz] (>= 2000, the path simulation's minimum), where the torque is checked.
    duration : float, optional
        Default the path spec's.
    controller : PathController, optional
        A controller of the design scheduled on ``[0, v]`` (default built by the function).
    simulator : {"compiled", "scipy"}
        :data:`SIMULATORS`.
    speed : float, optional
        The law's ``v``, ``0 < v <= vmax``; default the MPC's speed target
        (:attr:`~flexopt.mpc.design.MPCDesign.speed_target`).

    Raises
    ------
    InvalidInputError
        ``k`` not positive (field ``k``), ``output_rate`` below 2000 Hz (field ``output_rate``),
        ``simulator`` not one of :data:`SIMULATORS` (field ``simulator``), ``speed`` outside ``(0, vmax]``
        (field ``speed``).
    SimulationDivergedError
        From the simulation.
    """
    k = number("k", k, positive=True)
    output_rate = number("output_rate", output_rate, minimum=2000.0)
    simulate = simcore.simulate_path_following if string("simulator", simulator, SIMULATORS) == "compiled" \
        else simulate_path_following
    speed = _law_speed(design, speed)
    ctrl = _smooth_controller(design, speed) if controller is None else controller
    spec = dataclasses.replace(ctrl.spec, timing=SmoothTiming(speed, k), sample_rate=output_rate,
                               duration=design.path_spec.duration if duration is None else duration)
    res = simulate(spec, design.arm, model, controller=dataclasses.replace(ctrl, spec=spec))
    umax = design.spec.umax
    return SmoothLawPoint(k=k, max_torque=float(np.max(np.abs(res.tau))),
                          time_over_limit_s=time_over(res.t, res.tau, umax),
                          path_end_time_s=crossing_time(res.t, res.gamma, gamma_end), result=res)


def fastest_smooth_law(design: MPCDesign, model: str = "linear", *, gamma_end: float, output_rate: float = 2000.0,
                       k_start: float = 10.0, widen: float = 2.0, rtol: float = K_RTOL,
                       n_checks: int = 2, simulator: str = "compiled", speed: float | None = None) -> FastestSmoothLaw:
    """Largest ``k`` of the smooth law whose torque stays within ``umax`` on the plant (bracketing search).

    The law is ``gamma_ddot = -k (gamma_dot - v)``, ``v = speed`` (default the MPC's speed target,
    :attr:`~flexopt.mpc.design.MPCDesign.speed_target`: the same top speed as the MPC aims at).
    A bracket ``k_lo`` (peak within ``umax``) ``< k_hi`` (peak above) is found from ``k_start`` by
    factors of ``widen`` (``k <= amax / v`` always), then narrowed until ``k_hi - k_lo <= rtol k_lo``
    (:data:`K_RTOL`: the path end it leaves open is ``~ rtol / k`` s). Each narrowing step evaluates
    the false-position estimate of the crossing ``peak(k) = umax`` and the point ``rtol k / 2`` past it
    on the far side (the peak is nearly linear in ``k`` near the crossing, so the pair usually closes
    the bracket); after 6 such steps the midpoint is used (plain bisection). Only evaluated peaks move
    the bracket, so its ends are verified, whatever the steps. Monotonicity of the peak in ``k`` is
    checked on every evaluated point plus ``n_checks`` points below the bracket (``k / 2 .. k``).
    ``simulator`` (:data:`SIMULATORS`) is that of every point (:func:`smooth_law_point`).

    Raises
    ------
    InvalidInputError
        ``rtol`` outside ``(0, 0.5]`` (field ``rtol``), ``n_checks`` < 0 (``n_checks``), ``k_start``
        not positive (``k_start``), ``widen`` not above 1 (``widen``), ``simulator`` not one of
        :data:`SIMULATORS` (``simulator``), ``speed`` outside ``(0, vmax]`` (``speed``).
    SolverError
        No ``k`` down to 1e-6 keeps the limit (status ``infeasible``).
    """
    rtol = number("rtol", rtol, positive=True, maximum=0.5)
    n_checks = integer("n_checks", n_checks, minimum=0)
    widen = number("widen", widen, minimum=1.0 + 1e-9)
    simulator = string("simulator", simulator, SIMULATORS)
    speed = _law_speed(design, speed)
    k_cap = design.spec.amax / speed
    k_start = min(number("k_start", k_start, positive=True), k_cap)
    ctrl = _smooth_controller(design, speed)
    umax = design.spec.umax
    seen: dict[float, SmoothLawPoint] = {}

    def over(k):
        if k not in seen:
            seen[k] = smooth_law_point(design, k, model, gamma_end=gamma_end, output_rate=output_rate, controller=ctrl,
                                       simulator=simulator, speed=speed)
        return seen[k].max_torque - umax

    capped = False
    if over(k_start) <= 0:
        lo, hi = k_start, None
        while hi is None:
            if lo >= k_cap:
                capped = True
                break
            k = min(widen * lo, k_cap)
            if over(k) <= 0:
                lo = k
            else:
                hi = k
    else:
        hi, lo = k_start, None
        while lo is None:
            k = hi / widen
            if k < 1e-6:
                raise SolverError(f"no smooth law within the torque limit {umax:g} N m down to k = {k:.3g}",
                                  backend="bisection", backend_status="no bracket", status=Status.INFEASIBLE)
            if over(k) <= 0:
                lo = k
            else:
                hi = k
    steps = 0
    while hi is not None and hi - lo > rtol * lo:
        f_lo, f_hi = over(lo), over(hi)
        if steps < 6 and f_hi > f_lo:
            ks = lo + (hi - lo) * (-f_lo) / (f_hi - f_lo)
            ks = min(max(ks, lo + 0.01 * (hi - lo)), hi - 0.01 * (hi - lo))
            probes = [ks, ks + 0.5 * rtol * lo] if over(ks) <= 0 else [ks, ks - 0.5 * rtol * lo]
        else:
            probes = [0.5 * (lo + hi)]
        steps += 1
        for k in probes:
            if lo < k < hi:
                if over(k) <= 0:
                    lo = k
                else:
                    hi = k
    for k in np.linspace(0.5 * lo, lo, n_checks + 1)[:-1]:
        over(float(k))
    ks = sorted(seen)
    peaks = [seen[k].max_torque for k in ks]
    monotone = bool(np.all(np.diff(peaks) >= -1e-9 * umax))  # rounding of the integrator's rtol 1e-9
    return FastestSmoothLaw(k=lo, k_over=hi, point=seen[lo], monotone=monotone, checks=list(zip(ks, peaks)),
                            rtol=rtol, capped_by_amax=capped, model=model, speed=speed)


def sampled_smooth_plan(k: float, speed: float, sample_time: float, n: int) -> np.ndarray:
    """The smooth law as a plan held over each sample: the mean of ``gamma_ddot = k v exp(-k t)`` over
    each interval, so that ``gamma_dot`` matches the law at every sample (shape (n,))."""
    t = sample_time * np.arange(n + 1)
    return speed * (np.exp(-k * t[:-1]) - np.exp(-k * t[1:])) / sample_time


def _gamma_weights(T, Ts: float, N: int):
    """``gamma(T) - gamma0 = sum_i a_i g_i(T)`` from rest with ``a_i`` held on ``[i Ts, (i+1) Ts)``
    (numpy array or CasADi expression ``T``); returns the list ``g_i``."""
    import casadi as ca  # deferred: CasADi only for the offline optimum

    out = []
    for i in range(N):
        s = T - i * Ts
        inside = ca.fmin(ca.fmax(s, 0.0), Ts)
        out.append(0.5 * inside**2 + Ts * ca.fmax(s - Ts, 0.0))
    return out


def _arrival_time(plan, Ts: float, gamma0: float, gamma_end: float) -> float | None:
    """First time the plan from rest reaches ``gamma_end`` (exact, piecewise quadratic), None if never."""
    g, v = gamma0, 0.0
    for i, a in enumerate(plan):
        g1 = g + v * Ts + 0.5 * a * Ts**2
        if g1 >= gamma_end:
            if abs(a) < 1e-14:
                return i * Ts + (gamma_end - g) / v
            disc = max(v * v + 2.0 * a * (gamma_end - g), 0.0)
            return i * Ts + (-v + math.sqrt(disc)) / a
        g, v = g1, v + a * Ts
    return None


def offline_optimum(design: MPCDesign, *, gamma_end: float, plan_duration: float, warm_starts: dict,
                    subdivisions: int = 20, ipopt: dict | None = None, umax: float | None = None,
                    vmax: float | None = None) -> OfflineOptimum:
    """Earliest path end over all plans held over the MPC samples, from rest, on the linear design model.

    Parameters
    ----------
    design : MPCDesign
        Limits ``umax`` (not the MPC's tightened bound), ``vmax``, ``amax`` and the sample time.
    gamma_end : float
    plan_duration : float
        Length of the plan [s] (rounded up to whole samples), longer than the path end; the torque
        is constrained over all of it and the last entry is 0 (held beyond, constant speed).
    warm_starts : dict of str -> array_like
        Named plans (one entry per sample; cut or padded with zeros) to start IPOPT from; the best
        converged solution is kept.
    subdivisions : int
        Constraint points per sample (20 at 10 ms: the 2 kHz output grid of the MPC's check).
    ipopt : dict, optional
        IPOPT options over :data:`OFFLINE_IPOPT`.
    umax : float, optional
        Torque bound of the NLP (default the design's limit ``spec.umax``; e.g. the MPC's tightened
        ``spec.torque_bound`` to compare at equal bounds).
    vmax : float, optional
        Largest ``gamma_dot`` of the NLP (default ``spec.vmax``; e.g. the path's ``v_d``, or the
        speed the MPC's cost pulls towards), ``0 < vmax <= spec.vmax`` (the schedule's range).

    Raises
    ------
    InvalidInputError
        No warm start (field ``warm_starts``); ``umax`` not positive (``umax``); ``vmax`` outside
        ``(0, spec.vmax]`` (``vmax``).
    SolverError
        No start gave an acceptable solution (each start's IPOPT word in the message), e.g. when
        ``gamma_end`` cannot be reached within ``plan_duration``.
    """
    import casadi as ca  # deferred: CasADi only for the offline optimum

    if not warm_starts:
        raise InvalidInputError("warm_starts", "give at least one named plan to start from")
    subdivisions = integer("subdivisions", subdivisions, minimum=1)
    plan_duration = number("plan_duration", plan_duration, positive=True)
    spec = design.spec
    umax = spec.umax if umax is None else number("umax", umax, positive=True)
    vmax = spec.vmax if vmax is None else number("vmax", vmax, positive=True, maximum=spec.vmax)
    t0 = time.perf_counter()
    ospec = dataclasses.replace(spec, horizon=plan_duration, subdivisions=subdivisions)
    base = design.baseline
    m = PredictionModel(design.arm.A, design.arm.B, base.K, base.plant.C, design.path_spec.exosystem,
                        design.model.rational, ospec, D=base.plant.D)
    exo = design.path_spec.exosystem
    N, Ts = m.N, m.Ts
    state = (np.zeros(design.arm.n_x), float(exo.gamma0), 0.0, np.asarray(exo.omega(exo.gamma0), float))
    torque = prediction_callback(m, ("u",), name="offline_torque", state=state)
    z = ca.MX.sym("z", N + 1)
    a, T = z[:N], z[N]
    gam = exo.gamma0 + ca.dot(ca.vertcat(*_gamma_weights(T, Ts, N)), a)
    u = torque(a)
    g = ca.vertcat(u, ca.mtimes(ca.DM(m.Gk), a), gam - gamma_end)
    lbg = np.concatenate([np.full(m.nf, -umax), np.zeros(N), [0.0]])
    ubg = np.concatenate([np.full(m.nf, umax), np.full(N, vmax), [np.inf]])
    lbx = np.concatenate([np.full(N, -spec.amax), [0.0]])
    ubx = np.concatenate([np.full(N, spec.amax), [N * Ts]])
    lbx[N - 1] = ubx[N - 1] = 0.0
    f = T + ACCEL_REGULARISATION * Ts * ca.sumsqr(a)
    options = {**OFFLINE_IPOPT, **(ipopt or {})}
    opts = {"ipopt." + k: v for k, v in options.items()}
    opts["print_time"] = False
    try:
        solver = ca.nlpsol("offline_optimum", "ipopt", {"x": z, "f": f, "g": g}, opts)
    except RuntimeError as exc:
        raise SolverError(f"building the offline NLP failed: {exc}", backend="ipopt", backend_status="build",
                          status=Status.SOLVER_ERROR) from exc
    build = time.perf_counter() - t0
    starts, best, solve_time = {}, None, 0.0
    for name, plan0 in warm_starts.items():
        p0 = np.zeros(N)
        p = np.asarray(plan0, float).ravel()[:N]
        p0[:p.size] = np.clip(p, -spec.amax, spec.amax)
        p0[N - 1] = 0.0
        T0 = _arrival_time(p0, Ts, exo.gamma0, gamma_end)
        x0 = np.concatenate([p0, [N * Ts if T0 is None else T0]])
        s0 = time.perf_counter()
        try:
            sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            word = str(solver.stats().get("return_status", "unknown"))
            iters = int(solver.stats().get("iter_count", 0))
        except RuntimeError as exc:  # evaluation errors: this start fails, the others may not
            sol, word, iters = None, f"RuntimeError: {exc}", 0
        dt_solve = time.perf_counter() - s0
        solve_time += dt_solve
        entry = {"start_arrival_time_s": T0, "ipopt_status": word, "iterations": iters, "solve_time_s": dt_solve,
                 "arrival_time_s": None, "status": Status.SOLVER_ERROR}
        if sol is not None:
            zs = np.array(sol["x"]).ravel()
            gv = np.array(sol["g"]).ravel()
            residual = float(max(np.max(lbg - gv), np.max(gv - ubg), np.max(lbx - zs), np.max(zs - ubx), 0.0)) \
                if np.all(np.isfinite(gv)) and np.all(np.isfinite(zs)) else None
            status, _ = ipopt_status(word, residual, float(options["constr_viol_tol"]), IPOPT_STATUS)
            entry.update(status=status, arrival_time_s=float(zs[N]), constraint_residual=residual)
            if status.ok and (best is None or zs[N] < best[1][N]):
                best = (name, zs, status, word, iters)
        starts[name] = entry
    if best is None:
        raise SolverError("the offline optimum found no solution from any start: "
                          + "; ".join(f"{k}: {v['ipopt_status']}" for k, v in starts.items()),
                          backend="ipopt", backend_status="no solution", status=Status.SOLVER_ERROR)
    name, zs, status, word, iters = best
    plan = zs[:N].copy()
    u_check = m.linearise_numpy(*state, plan).u
    return OfflineOptimum(plan=plan, arrival_time_s=float(zs[N]), model=m,
                          max_torque_grid=float(np.max(np.abs(u_check))), status=status, ipopt_status=word,
                          iterations=iters, solve_time_s=solve_time, build_time_s=build, starts=starts,
                          best_start=name)


def replay_plan(design: MPCDesign, plan, model: str = "linear", *, duration: float | None = None,
                output_rate: float = 2000.0, y_final: float | None = None, path_end_tol: float = 1e-3,
                simulator: str = "compiled") -> MPCRun:
    """The fixed plan (entry ``k`` over the ``k``-th MPC sample, the last one held) through the plant
    by :func:`~flexopt.mpc.closedloop.run_mpc` with :class:`~flexopt.mpc.fast.ReplayPlan`, on its route
    ``simulator``."""
    return run_mpc(design, design.path_spec.duration if duration is None else duration, model,
                   fast=ReplayPlan(design, plan), output_rate=output_rate, y_final=y_final, path_end_tol=path_end_tol,
                   simulator=simulator)
