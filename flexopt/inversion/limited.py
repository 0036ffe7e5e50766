"""Stable inversion under limits: torque, torque rate, tip deflection, joint speed; objectives
energy / peak / minimum time.

The plan stays an output polynomial whose torque is bounded by construction (the cancellation
equalities of :mod:`flexopt.inversion.program`); the limits become linear inequalities on the
coefficients at constraint points. A constraint on a grid is not a constraint on the interval,
so after each solve every limited quantity is evaluated on a verification grid at least 10x
denser than the constraint points (torque and rate from the closed form; eta1 and theta_dot by
exact first-order-hold simulation of the arm's linear model on a fine grid), the points where a
limit is exceeded are added to the constraint set, and the program is solved again, until the
worst excess is below ``LIMIT_TOLERANCE`` (0.1%) of each limit.

Outcomes: only a proven infeasibility says "infeasible" (:class:`~flexopt.errors.NoSolutionError`,
exit 3): the rigid-body bound, CVXPY's ``infeasible`` / ``infeasible_or_unbounded`` (the objectives
are bounded below, so the latter is infeasibility) and IPOPT's ``Infeasible_Problem_Detected``.
A backend that crashed or stopped without a usable answer (an exception, a ``LinAlgError``,
``solver_error``, ``user_limit``, ``infeasible_inaccurate``, an IPOPT failure exit) raises
:class:`~flexopt.errors.SolverError` with the mapped status (exit 4: the problem may have a
solution), and numerically singular conditions raise
:class:`~flexopt.errors.SingularConditionsError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, NoSolutionError, SolverError
from flexopt.inversion.backends import CVXPY_STATUS, IPOPT_STATUS, EqualityQP, check_conditions, compress, solve_qp
from flexopt.inversion.program import InversionProgram
from flexopt.inversion.result import InversionResult
from flexopt.inversion.solve import make_result
from flexopt.inversion.factory import make_program
from flexopt.inversion.spec import InversionSpec, OutputPlan
from flexopt.limits import LIMIT_TOLERANCE, OBJECTIVES, Limits, rigid_time_bound
from flexopt.plant import TransferFunctionPlant
from flexopt.status import Status, ipopt_status

__all__ = ["LimitedDesign", "design_with_limits", "minimum_time", "LIMITED_METHODS"]

LIMITED_METHODS = ("cvxpy", "casadi")

#: CVXPY words whose INFEASIBLE reading is not a proof here: Clarabel's "almost infeasible" stop
#: (a certificate only at reduced accuracy) is reported as a solver failure, not "limits cannot be met"
_UNPROVEN_INFEASIBLE = ("infeasible_inaccurate",)


@dataclass(frozen=True)
class LimitedDesign:
    """A plan designed under limits.

    Attributes
    ----------
    result : InversionResult
        The plan (coefficients, closed-form torque, reports).
    limits : Limits
    objective : str
    worst : dict
        Verified worst value of each limited quantity on the dense grid (``torque`` [N m],
        ``torque_rate`` [N m/s], ``tip_deflection`` [m], ``joint_speed`` [rad/s]).
    violations : dict
        ``worst / limit - 1`` where positive (0 when the limit holds), per limit.
    iterations : int
        Constraint-exchange rounds.
    constraint_points : int
        Number of time points carrying constraints in the final program.
    bracket : tuple or None
        ``(infeasible tf, feasible tf)`` from the minimum-time search.
    solve_time_s : float
        Total wall time (all rounds; the whole search for minimum time).
    """

    result: InversionResult
    limits: Limits
    objective: str
    worst: dict
    violations: dict
    iterations: int
    constraint_points: int
    bracket: tuple | None = None
    solve_time_s: float = 0.0
    history: list = field(default_factory=list, repr=False)

    @property
    def tf(self) -> float:
        return self.result.tf


class _ArmResponse:
    """Exact first-order-hold response of the arm's linear model (eta1, theta_dot) to torques."""

    def __init__(self, arm: FlexibleArm, dt: float):
        n = arm.n_x
        A, B = arm.A, arm.B
        M = np.zeros((n + 2, n + 2))
        M[:n, :n] = A * dt
        M[:n, n] = B[:, 0] * dt
        M[n, n + 1] = 1.0
        E = expm(M)
        self.Ad = E[:n, :n]
        G1, G2 = E[:n, n], E[:n, n + 1]
        self.B0 = G1 - G2  # x_{k+1} = Ad x_k + B0 u_k + B1 u_{k+1}
        self.B1 = G2
        self.rows = {"tip_deflection": 4, "joint_speed": 0}

    def simulate(self, U: np.ndarray) -> np.ndarray:
        """States for torque samples ``U`` of shape (N, k): returns (N, 6, k)."""
        N, k = U.shape
        X = np.zeros((N, self.Ad.shape[0], k))
        x = np.zeros((self.Ad.shape[0], k))
        b0, b1 = self.B0[:, None], self.B1[:, None]
        for i in range(N - 1):
            x = self.Ad @ x + b0 * U[i] + b1 * U[i + 1]
            X[i + 1] = x
        return X


def _local_maxima(v: np.ndarray, threshold: float, max_points: int) -> np.ndarray:
    """Indices of local maxima of ``v`` above ``threshold`` (largest first, at most max_points)."""
    interior = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:])) + 1
    cand = np.concatenate([[0, v.size - 1], interior])
    cand = cand[v[cand] > threshold]
    return cand[np.argsort(-v[cand])][:max_points]


class _LimitedProgram:
    """Constraint rows for one plan and its limits, with the dense verification grids."""

    def __init__(self, prog: InversionProgram, limits: Limits, arm: FlexibleArm, n_points: int):
        self.prog, self.limits = prog, limits
        tf = prog.tf
        end = tf + (prog.tail_length / 4.0 if prog.form == "finite" and prog.stable else 0.0)
        self.end = end
        # verification grid for the closed-form quantities (>= 10x denser than the constraint points)
        self.t_dense = np.linspace(0.0, end, max(20 * n_points, 20_001))
        self.t_dense[-1] = np.nextafter(end, 0) if prog.form != "finite" else end
        self.points = np.linspace(0.0, self.t_dense[-1], n_points)
        self.sim = None
        if limits.tip_deflection is not None or limits.joint_speed is not None:
            dt = min(2e-4, end / (20 * n_points))
            self.t_sim = np.arange(0.0, end + 0.5 * dt, dt)
            self.t_sim[-1] = min(self.t_sim[-1], self.t_dense[-1])
            resp = _ArmResponse(arm, float(np.mean(np.diff(self.t_sim))))
            Phi, phi = prog.torque_matrix(self.t_sim)
            X = resp.simulate(np.column_stack([Phi, phi * prog.yf]))
            self.sim = {name: X[:, row, :] for name, row in resp.rows.items()}  # (N, p+1)
            self.sim_points = np.arange(0, self.t_sim.size, max(1, self.t_sim.size // n_points))

    def rows(self, pts_torque, sim_idx):
        """Inequality rows ``|M c + m| <= bound`` and the limit each row belongs to."""
        prog, lim = self.prog, self.limits
        Ms, ms, bounds, kinds = [], [], [], []
        if lim.torque is not None:
            Phi, phi = prog.torque_matrix(pts_torque)
            Ms.append(Phi), ms.append(phi * prog.yf), bounds.append(np.full(len(pts_torque), lim.torque))
            kinds += ["torque"] * len(pts_torque)
        if lim.torque_rate is not None:
            Phi, phi = prog.torque_matrix(pts_torque, derivative=1)
            Ms.append(Phi), ms.append(phi * prog.yf), bounds.append(np.full(len(pts_torque), lim.torque_rate))
            kinds += ["torque_rate"] * len(pts_torque)
        for name in ("tip_deflection", "joint_speed"):
            bound = getattr(lim, name)
            if bound is None:
                continue
            S = self.sim[name][sim_idx]
            Ms.append(S[:, :-1]), ms.append(S[:, -1]), bounds.append(np.full(len(sim_idx), bound))
            kinds += [name] * len(sim_idx)
        if not Ms:
            return np.zeros((0, prog.p)), np.zeros(0), np.zeros(0), []
        return np.vstack(Ms), np.concatenate(ms), np.concatenate(bounds), kinds

    def verify(self, c):
        """Worst values on the dense grids and where they are exceeded."""
        prog, lim = self.prog, self.limits
        worst, excess_t, excess_sim = {}, [], []
        tau = np.abs(prog.torque(c, self.t_dense))
        worst["torque"] = float(tau.max())
        if lim.torque is not None:
            excess_t.extend(self.t_dense[_local_maxima(tau, lim.torque * (1 + 0.1 * LIMIT_TOLERANCE), 50)])
        Phi, phi = prog.torque_matrix(self.t_dense, derivative=1)
        rate = np.abs(Phi @ c + phi * prog.yf)
        worst["torque_rate"] = float(rate.max())
        if lim.torque_rate is not None:
            excess_t.extend(self.t_dense[_local_maxima(rate, lim.torque_rate * (1 + 0.1 * LIMIT_TOLERANCE), 50)])
        if self.sim is not None:
            cc = np.concatenate([c, [1.0]])
            for name in ("tip_deflection", "joint_speed"):
                v = np.abs(self.sim[name] @ cc)
                worst[name] = float(v.max())
                bound = getattr(lim, name)
                if bound is not None:
                    excess_sim.extend(_local_maxima(v, bound * (1 + 0.1 * LIMIT_TOLERANCE), 50).tolist())
        viol = {k: max(0.0, worst[k] / v - 1.0) for k, v in lim.as_dict().items() if v is not None}
        return worst, viol, np.array(sorted(set(excess_t))), np.array(sorted(set(excess_sim)), dtype=int)


def _compressed_energy(prog):
    """``(R~, r~)`` with ``||R~ c + r~|| = ||R c + r||`` and only p + 1 rows (QR of ``[R r]``)."""
    R, r = prog.energy_operator
    small = compress(EqualityQP(R=R, r=r, A=prog.A_eq, b=prog.b_eq))
    return small.R, small.r


def _energy_scale(prog) -> float:
    """sqrt of the energy of the unconstrained minimum-energy plan (objective scaling)."""
    R, r = prog.energy_operator
    c = solve_qp(EqualityQP(R=R, r=r, A=prog.A_eq, b=prog.b_eq), "analytic").c
    return max(float(np.linalg.norm(R @ c + r)), 1e-300)


def _solve_program(prog, rows, objective, method, options):
    """One convex program: equalities, |M c + m| <= s*bound (peak/ratio) or <= bound (energy).

    Returns ``(c, s, status, backend status, time)``; ``c`` is None when the backend left no usable
    point. A backend exception (``cvxpy.error.SolverError``, a ``LinAlgError``) raises
    :class:`SolverError` with status ``solver_error``; a CVXPY ``infeasible_inaccurate`` is
    reported as ``solver_error`` (an inaccurate certificate proves nothing). IPOPT's
    ``Search_Direction_Becomes_Too_Small`` point is kept (``inaccurate``, the backend status says
    so) only when it meets the equalities and the limit rows to IPOPT's ``tol``.
    """
    M, m, bound, kinds = rows
    R, r = _compressed_energy(prog)
    p = prog.p
    t0 = time.perf_counter()
    # scaling: rows by their bound (|.| <= 1 or <= s), the energy by that of the unconstrained plan
    if len(kinds):
        M, m, bound = M / bound[:, None], m / bound, np.ones_like(bound)
    escale = _energy_scale(prog)
    # which rows scale with the objective variable s
    if objective == "peak":
        scaled = np.array([k == "torque" for k in kinds], dtype=bool)
    elif objective == "ratio":
        scaled = np.ones(len(kinds), dtype=bool)
    else:
        scaled = np.zeros(len(kinds), dtype=bool)
    if method == "cvxpy":
        import cvxpy as cp

        c = cp.Variable(p)
        cons = [prog.A_eq @ c == prog.b_eq]
        s = cp.Variable() if objective in ("peak", "ratio") else None
        if len(kinds):
            expr = M @ c + m
            fixed = ~scaled
            if fixed.any():
                cons += [cp.abs(expr[np.flatnonzero(fixed)]) <= bound[fixed]]
            if scaled.any():
                cons += [cp.abs(expr[np.flatnonzero(scaled)]) <= s * bound[scaled]]
        if objective == "energy":
            obj = cp.Minimize(cp.sum_squares((R @ c + r) / escale))
        else:
            if not scaled.any():  # peak without a torque limit: bound the torque at the points
                Phi, phi = prog.torque_matrix(np.linspace(0, np.nextafter(prog.tf, 0), 400))
                cons += [cp.abs(Phi @ c + phi * prog.yf) <= s]
            obj = cp.Minimize(s)
        problem = cp.Problem(obj, cons)
        solver = options.get("solver", "CLARABEL")
        try:
            problem.solve(solver=solver, **{k: v for k, v in options.items() if k != "solver"})
        except cp.error.SolverError as exc:
            raise SolverError(str(exc), backend=f"cvxpy[{solver}]", backend_status="solver_error",
                              status=Status.SOLVER_ERROR) from None
        except np.linalg.LinAlgError as exc:
            raise SolverError(f"linear algebra failed in the solver: {exc}", backend=f"cvxpy[{solver}]",
                              backend_status="LinAlgError", status=Status.SOLVER_ERROR) from None
        status = CVXPY_STATUS.get(problem.status, Status.SOLVER_ERROR)
        if problem.status in _UNPROVEN_INFEASIBLE:
            status = Status.SOLVER_ERROR
        value = None if c.value is None else np.asarray(c.value, float)
        sval = None if s is None or s.value is None else float(s.value)
        if value is not None and not (np.all(np.isfinite(value)) and (sval is None or np.isfinite(sval))):
            value, status = None, (status if not status.ok else Status.SOLVER_ERROR)
        return value, sval, status, f"cvxpy[{solver}]:{problem.status}", time.perf_counter() - t0
    if method == "casadi":
        import casadi as ca

        opti = ca.Opti()
        c = opti.variable(p)
        s = opti.variable() if objective in ("peak", "ratio") else None
        opti.subject_to(ca.mtimes(ca.DM(prog.A_eq), c) == ca.DM(prog.b_eq))
        if len(kinds):
            expr = ca.mtimes(ca.DM(M), c) + ca.DM(m)
            ub = ca.DM(bound) if s is None else ca.if_else(ca.DM(scaled.astype(float)), s, 1.0) * ca.DM(bound)
            opti.subject_to(expr <= ub)
            opti.subject_to(-ub <= expr)
        if objective == "energy":
            opti.minimize(ca.sumsqr(ca.mtimes(ca.DM(R / escale), c) + ca.DM(r / escale)))
        else:
            if not scaled.any():
                Phi, phi = prog.torque_matrix(np.linspace(0, np.nextafter(prog.tf, 0), 400))
                e2 = ca.mtimes(ca.DM(Phi), c) + ca.DM(phi * prog.yf)
                opti.subject_to(e2 <= s)
                opti.subject_to(-s <= e2)
            opti.minimize(s)
        ipopt = {"tol": 1e-12, "print_level": 0, "sb": "yes", "max_iter": 500}
        ipopt.update(options.get("ipopt", {}))
        opti.solver("ipopt", {"print_time": False}, ipopt)
        try:
            sol = opti.solve()
            value = np.asarray(sol.value(c), float).ravel()
            sval = None if s is None else float(sol.value(s))
        except RuntimeError:  # a failure exit (or an evaluation error): IPOPT's word says which
            value, sval = None, None
            try:
                value = np.asarray(opti.debug.value(c), float).ravel()
                sval = None if s is None else float(opti.debug.value(s))
            except RuntimeError:
                value, sval = None, None
        except np.linalg.LinAlgError as exc:
            raise SolverError(f"linear algebra failed in the solver: {exc}", backend="casadi[ipopt]",
                              backend_status="LinAlgError", status=Status.SOLVER_ERROR) from None
        ret = str(opti.stats().get("return_status", "unknown"))
        residual = None
        if value is not None and np.all(np.isfinite(value)) and (sval is None or np.isfinite(sval)):
            # the residual check of a stalled search direction: equalities and limit rows, as posed
            viol = [np.abs(prog.A_eq @ value - prog.b_eq)]
            if len(kinds):
                lim = np.where(scaled, sval if sval is not None else 1.0, 1.0) * bound
                viol.append(np.abs(M @ value + m) - lim)
            residual = float(max(np.max(v) if v.size else 0.0 for v in viol))
        status, accepted = ipopt_status(ret, residual, float(ipopt.get("constr_viol_tol", ipopt["tol"])),
                                        IPOPT_STATUS)
        bstat = f"casadi[ipopt]:{ret}" + (f"; accepted: {accepted}" if accepted else "")
        if not status.ok:
            value = None
        return value, sval, status, bstat, time.perf_counter() - t0
    raise InvalidInputError("inversion.method", f"limited designs need one of {', '.join(LIMITED_METHODS)}, "
                                                f"got {method!r}")


def _design(prog, limits, arm, objective, method, options, n_points, max_rounds):
    """Constraint exchange until every limit holds densely within LIMIT_TOLERANCE."""
    lp = _LimitedProgram(prog, limits, arm, n_points)
    pts = lp.points.copy()
    sim_idx = lp.sim_points.copy() if lp.sim is not None else np.zeros(0, int)
    total = 0.0
    history = []
    for rnd in range(1, max_rounds + 1):
        rows = lp.rows(pts, sim_idx)
        c, sval, status, bstat, dt = _solve_program(prog, rows, objective, method, options)
        total += dt
        if c is None or not status.ok:  # proven infeasible, or a backend that left no usable point
            return None, status, bstat, total, rnd, None, None, len(pts), history, sval
        worst, viol, extra_t, extra_sim = lp.verify(c)
        history.append({"round": rnd, "points": len(pts), "worst_violation": max(viol.values(), default=0.0)})
        if objective == "ratio":
            # feasibility problem: the limits scale with s; compare the verified ratio with 1
            ratio = max((worst[k] / v for k, v in limits.as_dict().items() if v is not None), default=0.0)
            done = all((worst[k] / v) <= (sval if sval is not None else ratio) * (1 + LIMIT_TOLERANCE)
                       for k, v in limits.as_dict().items() if v is not None)
            sval = ratio
        else:
            done = max(viol.values(), default=0.0) <= LIMIT_TOLERANCE
        if done or (extra_t.size == 0 and extra_sim.size == 0):
            return c, status, bstat, total, rnd, worst, viol, len(pts) + len(sim_idx), history, sval
        pts = np.unique(np.concatenate([pts, extra_t]))
        sim_idx = np.unique(np.concatenate([sim_idx, extra_sim])).astype(int)
    return c, Status.INACCURATE, bstat + " (limit refinement did not converge)", total, max_rounds, worst, viol, \
        len(pts) + len(sim_idx), history, sval


def _check(plant, plan, limits, objective, method):
    if isinstance(plant, FlexibleArm):
        plant = TransferFunctionPlant.from_arm(plant)
    if not isinstance(limits, Limits):
        raise InvalidInputError("limits", f"must be a Limits, got {type(limits).__name__}")
    if objective not in OBJECTIVES:
        raise InvalidInputError("objective.kind", f"must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if method not in LIMITED_METHODS:
        raise InvalidInputError("inversion.method", f"limited designs need one of {', '.join(LIMITED_METHODS)}, "
                                                    f"got {method!r} (the analytic method has no inequalities)")
    if plan.cancellation == "printed":
        raise InvalidInputError("inversion.cancellation", "limits need a bounded torque: use 'laplace' or 'finite'")
    return plant


def _rigid_bound(plant, plan, limits):
    if limits.torque is None:
        return None
    g = float(plant.num[-1] / plant.den[-3]) if plant.den.size >= 3 and plant.den[-1] == 0 and plant.den[-2] == 0 \
        else None
    return None if g is None or g <= 0 else rigid_time_bound(g, plan.yf, limits.torque)


def design_with_limits(plant, plan: OutputPlan, limits: Limits, objective: str = "energy", method: str = "cvxpy",
                       arm: FlexibleArm | None = None, options: dict | None = None, n_points: int = 300,
                       max_rounds: int = 12) -> LimitedDesign:
    """Design a plan under limits for a fixed ``tf`` (objective ``energy`` or ``peak``).

    Raises
    ------
    NoSolutionError
        When the limits are proven impossible to meet at this ``tf`` (status ``infeasible``): below
        the rigid-body bound ``2 sqrt(|yf| / (g tau_max))`` (the message gives that bound), or a
        backend's certificate of infeasibility.
    SolverError
        When the backend failed or stopped without a usable answer (status ``solver_error`` or
        ``iteration_limit``; the problem may have a solution), and
        :class:`~flexopt.errors.SingularConditionsError` when the conditions are numerically singular.
    """
    plant = _check(plant, plan, limits, objective, method)
    if objective == "time":
        return minimum_time(plant, plan, limits, method=method, arm=arm, options=options, n_points=n_points)
    bound = _rigid_bound(plant, plan, limits)
    if bound is not None and plan.tf < bound:
        raise NoSolutionError(f"tf = {plan.tf:g} s is below the rigid-body bound {bound:.6g} s for |tau| <= "
                              f"{limits.torque:g} N m (2 sqrt(|yf| / (g tau_max))): no design can meet it",
                              status=Status.INFEASIBLE, bound=bound)
    prog = _program(plant, plan, method)
    arm = arm if arm is not None else FlexibleArm()
    c, status, bstat, total, rounds, worst, viol, npts, history, _ = _design(
        prog, limits, arm, objective, method, dict(options or {}), n_points, max_rounds)
    if status == Status.INFEASIBLE:
        raise NoSolutionError(f"the limits cannot be met at tf = {plan.tf:g} s with p = {prog.p} coefficients "
                              f"({bstat}); try a longer tf, more coefficients or looser limits"
                              + (f"; the rigid-body bound is {bound:.6g} s" if bound else ""),
                              status=Status.INFEASIBLE, bound=bound)
    if c is None or not status.ok:
        raise SolverError(f"no usable solution at tf = {plan.tf:g} s with p = {prog.p} coefficients ({status.value}); "
                          "the limits may still be met: try other solver options or the other method",
                          backend=method, backend_status=bstat, status=status)
    res = make_result(prog, c, method, status, bstat, total, float(np.linalg.cond(prog.A_eq)))
    return LimitedDesign(result=res, limits=limits, objective=objective, worst=worst, violations=viol,
                         iterations=rounds, constraint_points=npts, solve_time_s=total, history=history)


def _program(plant, plan, method):
    """The inversion program of ``plan``, its conditions checked (singular: SingularConditionsError)."""
    prog = make_program(InversionSpec(plant, plan))
    check_conditions(EqualityQP(R=np.zeros((0, prog.p)), r=np.zeros(0), A=prog.A_eq, b=prog.b_eq), method)
    return prog


def minimum_time(plant, plan: OutputPlan, limits: Limits, method: str = "cvxpy", arm: FlexibleArm | None = None,
                 options: dict | None = None, n_points: int = 300, rel_tol: float = 1e-3,
                 tf_max: float | None = None) -> LimitedDesign:
    """Shortest ``tf`` whose plan meets the limits (bisection over feasibility programs).

    Each feasibility program minimises ``s`` with every limit scaled by ``s`` (verified densely);
    ``tf`` is feasible when ``s <= 1``. The search starts at the rigid-body bound (infeasible for a
    flexible plant) and grows an upper bound until feasible, then bisects to ``rel_tol``. Without
    a torque limit (no rigid-body bound) the starting ``lo`` is checked to be infeasible, and
    lowered until it is. ``plan.tf`` is ignored (any positive value). Returns the energy-optimal
    design at the feasible end of the final bracket.

    The feasibility program always has a solution (``s`` is free), so a backend that answers
    anything but a usable point on it has failed: :class:`SolverError` (never "infeasible at
    this tf"), with the mapped status (``solver_error`` for an "infeasible" answer).
    """
    plant = _check(plant, plan, limits, "time", method)
    if not limits.any:
        raise InvalidInputError("limits", "minimum time needs at least one limit")
    arm = arm if arm is not None else FlexibleArm()
    options = dict(options or {})
    t_start = time.perf_counter()
    bound = _rigid_bound(plant, plan, limits)
    history = []

    def ratio_at(tf):
        pl = OutputPlan(**{**plan.__dict__, "tf": tf})
        prog = _program(plant, pl, method)
        c, status, bstat, _, rounds, worst, viol, npts, _, s = _design(prog, limits, arm, "ratio", method, options,
                                                                       n_points, 12)
        if c is None or not status.ok or s is None or not np.isfinite(s):
            why = (" (an 'infeasible' answer on a program that always has a solution)"
                   if status == Status.INFEASIBLE else "")
            raise SolverError(f"the feasibility program at tf = {tf:.6g} s failed{why}; the minimum-time search "
                              "cannot go on", backend=method, backend_status=bstat,
                              status=Status.SOLVER_ERROR if status in (Status.INFEASIBLE, Status.OPTIMAL,
                                                                       Status.INACCURATE) else status)
        history.append({"tf": tf, "ratio": s})
        return s

    lo = bound if bound is not None else 0.05 * max(plan.tf, 1.0)
    hi = None  # the bracket's feasible end, once one is known
    if bound is None:  # lo is the bracket's infeasible end: check it, and lower it until it is
        floor = 1e-3 * lo
        while ratio_at(lo) <= 1.0:
            hi, lo = lo, lo / 1.6
            if lo < floor:
                raise InvalidInputError("limits", f"the limits are met at every tf tried down to {hi:.3g} s: they do "
                                                  "not bound the motion time; tighten them or use objective "
                                                  "'energy' with a given tf")
    if hi is None:
        hi = max(lo * 1.25, 1e-3)
        limit_hi = tf_max if tf_max is not None else 100.0 * hi
        while ratio_at(hi) > 1.0:
            lo, hi = hi, hi * 1.6
            if hi > limit_hi:
                raise NoSolutionError(f"no feasible tf found up to {limit_hi:g} s", status=Status.INFEASIBLE,
                                      bound=bound)
    while (hi - lo) > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        if ratio_at(mid) <= 1.0:
            hi = mid
        else:
            lo = mid
    final = design_with_limits(plant, OutputPlan(**{**plan.__dict__, "tf": hi}), limits, "energy", method, arm,
                               options, n_points)
    return LimitedDesign(result=final.result, limits=limits, objective="time", worst=final.worst,
                         violations=final.violations, iterations=final.iterations,
                         constraint_points=final.constraint_points, bracket=(lo, hi),
                         solve_time_s=time.perf_counter() - t_start, history=history)
