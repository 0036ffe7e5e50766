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
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as npleg
from scipy.linalg import expm

from flexopt.arm.model import FlexibleArm
from flexopt.engine.conic import ConicProgram, merge_options, solve_program
from flexopt.engine.search import SearchFailed, search_minimum_time
from flexopt.engine.verify import limit_entry, local_maxima, refine
from flexopt import validate
from flexopt.errors import InvalidInputError, NoSolutionError, SolverError
from flexopt.inversion.backends import EqualityQP, check_conditions, compress, solve_qp
from flexopt.inversion.program import UNIT_GRID_MAX, InversionProgram, TorqueFunction, unit_grid
from flexopt.inversion.result import InversionResult
from flexopt.inversion.solve import make_result
from flexopt.inversion.factory import make_program
from flexopt.inversion.spec import InversionSpec, OutputPlan
from flexopt.limits import LIMIT_TOLERANCE, OBJECTIVES, Limits, rigid_time_bound
from flexopt.modal import modal_model
from flexopt.plant import TransferFunctionPlant, as_plant
from flexopt.status import Status

__all__ = ["LimitedDesign", "design_with_limits", "minimum_time", "LIMITED_METHODS"]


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
    limit_report : dict
        Per given limit ``{"worst", "limit", "ratio", "at_s"}`` on the dense grids: the report every
        design family gives (:func:`flexopt.engine.verify.limit_entry`).
    iterations : int
        Constraint-exchange rounds.
    constraint_points : int
        Number of time points carrying constraints in the final program.
    bracket : tuple or None
        ``(infeasible tf, feasible tf)`` from the minimum-time search.
    solve_time_s : float
        Total wall time (all rounds; the whole search for minimum time).
    solves : int
        Programs solved (QPs and LPs, every constraint-exchange round counted; for minimum time the
        whole search and the final energy design).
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
    limit_report: dict = field(default_factory=dict)
    solves: int = 0

    @property
    def tf(self) -> float:
        return self.result.tf


class _ArmResponse:
    """Exact first-order-hold response of the arm's linear model (tip deflection, theta_dot) to torques."""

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
        # output rows of the limited quantities: the tip deflection (the arm's "eta1" output, a sum of
        # modal coordinates on a reduced arm) and theta_dot (state 0), for any number of elastic coordinates
        speed = np.zeros(n)
        speed[0] = 1.0
        self.rows = {"tip_deflection": arm.output_matrix("eta1"), "joint_speed": speed}

    def simulate(self, U: np.ndarray) -> np.ndarray:
        """States for torque samples ``U`` of shape (N, k): returns (N, n_x, k)."""
        N, k = U.shape
        X = np.zeros((N, self.Ad.shape[0], k))
        x = np.zeros((self.Ad.shape[0], k))
        b0, b1 = self.B0[:, None], self.B1[:, None]
        for i in range(N - 1):
            x = self.Ad @ x + b0 * U[i] + b1 * U[i + 1]
            X[i + 1] = x
        return X

    def outputs(self, X: np.ndarray) -> dict:
        """The limited quantities of states ``X`` (N, n_x, k): name -> (N, k)."""
        out = {}
        for name, c in self.rows.items():
            idx = np.flatnonzero(c)
            if idx.size == 1 and c[idx[0]] == 1.0:
                out[name] = X[:, idx[0], :]  # a single state (one-element arm: eta1 is state 4)
            else:
                out[name] = np.einsum("n,Nnk->Nk", c, X)
        return out


class _Prepared:
    """What a limited design on one program needs before any limit is known, built once per program and
    ``n_points`` (:func:`_prepare`): the dense verification grid and its Vandermonde matrix, the constraint
    points and their torque rows, the energy objective's factor. A design with a new limit on the same
    plant and plan (a sweep over limits) re-solves with these, building none of them again."""

    def __init__(self, prog, n_points: int):
        self.prog, self.n_points = prog, n_points
        tf = prog.tf
        end = tf + (prog.tail_length / 4.0 if prog.form == "finite" and prog.stable else 0.0)
        self.end = end
        # verification grid for the closed-form quantities (>= 10x denser than the constraint points),
        # inside [0, tf) when the torque is cut at tf: the grid make_result's peak search takes too
        last = np.nextafter(end, 0) if prog.form != "finite" else end
        n_dense = max(20 * n_points, 20_001)
        self._vander = self._energy = None
        if isinstance(prog, InversionProgram) and prog.form != "finite" and n_dense * prog.p <= UNIT_GRID_MAX:
            # the grid in normalised time (the one make_result's peak search lays): its Vandermonde matrix is the
            # same for every tf, kept once per (grid size, p); the times sit within an ulp of
            # linspace(0, last, n_dense)
            xs, self._vander = unit_grid(n_dense, prog.p)
            self.t_dense = np.minimum((xs + 1.0) * (0.5 * tf), last)
        else:
            self.t_dense = np.linspace(0.0, last, n_dense)
        self.points = np.linspace(0.0, last, n_points)
        for a in (self.t_dense, self.points):
            a.setflags(write=False)
        self._energy_rows = None
        self._rows: dict = {}
        self._states: dict = {}

    @property
    def vander(self):
        """``legvander(2 t/tf - 1, p - 1)`` on the dense grid (polynomial programs of moderate size), or None.

        A grid that runs past tf (the finite form's tails) keeps only the rows of its times before tf: the rows
        :meth:`TorqueFunction.on_grid` takes (``V[t < tf]``, a copy it made per evaluation before)."""
        prog = self.prog
        if self._vander is None and isinstance(prog, InversionProgram) and self.t_dense.size * prog.p <= 4_000_000:
            t = self.t_dense
            inside = t < prog.tf
            if inside.all():
                self._vander = npleg.legvander(2.0 * t / prog.tf - 1.0, prog.p - 1)
            else:  # legvander is elementwise in t: these rows are those of the whole grid's matrix, bit for bit
                self._vander = npleg.legvander(2.0 * t[inside] / prog.tf - 1.0, prog.p - 1)
            self._vander.setflags(write=False)
        return self._vander

    @property
    def energy(self):
        """The energy objective's factor (:func:`_energy_factor`, scaled), computed on first use."""
        if self._energy is None:
            self._energy, self._energy_rows = _energy_factor(self.prog)
        return self._energy

    @property
    def energy_rows(self):
        """``(R, r)``: the unscaled p + 1-row factor, ``||R c + r||^2`` the energy of ``c`` (:func:`_energy_factor`)."""
        if self._energy_rows is None:
            self._energy, self._energy_rows = _energy_factor(self.prog)
        return self._energy_rows

    def torque_rows(self, derivative: int):
        """``torque_matrix(points, derivative)`` at the initial constraint points, computed once."""
        if derivative not in self._rows:
            Phi, phi = self.prog.torque_matrix(self.points, derivative=derivative)
            Phi.setflags(write=False)
            phi.setflags(write=False)
            self._rows[derivative] = (Phi, phi)
        return self._rows[derivative]

    def state_response(self, arm: FlexibleArm):
        """``(t_sim, outputs, sim_points)``: the tip deflection and hub speed of every basis function (and of
        ``yf``) on a fine grid, by exact first-order-hold simulation of ``arm``'s linear model; computed once
        per arm model (keyed on its matrices' bytes, the last two kept), as the plan's torque does not
        depend on the limits."""
        key = (arm.A.tobytes(), arm.B.tobytes(), arm.output_matrix("eta1").tobytes())
        hit = self._states.get(key)
        if hit is not None:
            return hit
        prog, end, n_points = self.prog, self.end, self.n_points
        dt = min(2e-4, end / (20 * n_points))
        t_sim = np.arange(0.0, end + 0.5 * dt, dt)
        t_sim[-1] = min(t_sim[-1], self.t_dense[-1])
        resp = _ArmResponse(arm, float(np.mean(np.diff(t_sim))))
        Phi, phi = prog.torque_matrix(t_sim)
        # name -> (N, p+1), copies: a view would keep the whole (N, n_x, p+1) state array alive in the cache
        sim = {k: np.ascontiguousarray(v) for k, v in
               resp.outputs(resp.simulate(np.column_stack([Phi, phi * prog.yf]))).items()}
        for a in (t_sim, *sim.values()):
            a.setflags(write=False)
        out = (t_sim, sim, np.arange(0, t_sim.size, max(1, t_sim.size // n_points)))
        self._states[key] = out
        while len(self._states) > 2:
            self._states.pop(next(iter(self._states)))
        return out

    def values(self, c, derivative: int = 0) -> np.ndarray:
        """``tau^(derivative)`` of ``c`` on the dense grid (with the cached Vandermonde matrix when there is one)."""
        V = self.vander
        if V is None:
            return self.prog.torque_values(c, self.t_dense, derivative=derivative)
        return TorqueFunction(self.prog, c, derivative=derivative).on_grid(self.t_dense, V)

    def values_together(self, c) -> tuple[np.ndarray, np.ndarray]:
        """``(tau, tau')`` of ``c`` on the dense grid: :meth:`values` for derivatives 0 and 1, bit for bit, the
        modes' exponentials computed once for both (:meth:`TorqueFunction.on_grid_together`)."""
        V = self.vander
        if V is None:
            return self.values(c), self.values(c, derivative=1)
        f0, f1 = (TorqueFunction(self.prog, c, derivative=k) for k in (0, 1))
        tau, rate = TorqueFunction.on_grid_together([f0, f1], self.t_dense, V)
        return tau, rate


#: prepared programs, least recently used last out (each holds ~2 (20 n_points x p) doubles)
_PREPARED: OrderedDict = OrderedDict()
_PREPARED_MAX = 4


def _read_only(prog) -> None:
    """Make the arrays ``prog`` holds now read-only (those it computes later on first use stay its own)."""
    for v in vars(prog).values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)


def _prepare(plant, plan, method, n_points: int) -> _Prepared:
    """The prepared program of ``plan`` on ``plant`` (:class:`_Prepared`), built once and reused.

    Keyed on the plant's exact coefficients and name and on the (frozen) plan: never stale, as a
    different plant or plan is a different key; bounded to :data:`_PREPARED_MAX` entries. The
    conditions are checked (singular: SingularConditionsError) when it is built.
    """
    key = (plant.num.tobytes(), plant.den.tobytes(), plant.name, plan, int(n_points))
    prep = _PREPARED.get(key)
    if prep is not None:
        _PREPARED.move_to_end(key)
        return prep
    prep = _Prepared(_program(plant, plan, method), n_points)
    _read_only(prep.prog)  # shared by every design on this plant and plan (LimitedDesign.program)
    _PREPARED[key] = prep
    while len(_PREPARED) > _PREPARED_MAX:
        _PREPARED.popitem(last=False)
    return prep


class _LimitedProgram:
    """Constraint rows for one plan and its limits, with the dense verification grids."""

    def __init__(self, prep: _Prepared, limits: Limits, arm: FlexibleArm | None):
        prog = prep.prog
        self.prep, self.prog, self.limits = prep, prog, limits
        self.end = prep.end
        self.t_dense, self.points = prep.t_dense, prep.points
        self.sim = None
        self.last_torque = None
        if limits.tip_deflection is not None or limits.joint_speed is not None:
            # the state limits' model: the IST arm when none is given (built only when a state is limited)
            self.t_sim, self.sim, self.sim_points = prep.state_response(arm if arm is not None else FlexibleArm())

    def _torque_rows(self, pts, derivative):
        return self.prep.torque_rows(derivative) if pts is self.points else self.prog.torque_matrix(pts, derivative=derivative)

    def rows(self, pts_torque, sim_idx):
        """Inequality rows ``|M c + m| <= bound`` and the limit each row belongs to."""
        prog, lim = self.prog, self.limits
        Ms, ms, bounds, kinds = [], [], [], []
        if lim.torque is not None:
            Phi, phi = self._torque_rows(pts_torque, 0)
            Ms.append(Phi), ms.append(phi * prog.yf), bounds.append(np.full(len(pts_torque), lim.torque))
            kinds += ["torque"] * len(pts_torque)
        if lim.torque_rate is not None:
            Phi, phi = self._torque_rows(pts_torque, 1)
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
        """Worst values on the dense grids, the report per given limit, and where limits are exceeded."""
        lim = self.limits
        signed, rate = self.prep.values_together(c)
        self.last_torque = (c, signed)  # tau of the last c verified: the result's peak search reuses it
        values = {"torque": (np.abs(signed), self.t_dense), "torque_rate": (np.abs(rate), self.t_dense)}
        if self.sim is not None:
            cc = np.concatenate([c, [1.0]])
            values.update({name: (np.abs(self.sim[name] @ cc), self.t_sim) for name in ("tip_deflection", "joint_speed")})
        worst = {k: float(v.max()) for k, (v, _) in values.items()}
        report, excess_t, excess_sim = {}, [], []
        for k, bound in lim.as_dict().items():
            if bound is None:
                continue
            v, t = values[k]
            report[k] = limit_entry(v, t, bound)
            idx = local_maxima(v, bound * (1 + 0.1 * LIMIT_TOLERANCE), 50)
            if t is self.t_dense:  # closed-form quantities: new constraint times
                excess_t.extend(t[idx])
            else:  # simulated quantities: new constraint samples of the simulation grid
                excess_sim.extend(idx.tolist())
        viol = {k: max(0.0, worst[k] / v - 1.0) for k, v in lim.as_dict().items() if v is not None}
        return worst, viol, report, np.array(sorted(set(excess_t))), np.array(sorted(set(excess_sim)), dtype=int)


def _energy_factor(prog):
    """``((R~, r~) / e, (R~, r~))`` with ``||R~ c + r~|| = ||R c + r||`` in only p + 1 rows (QR of ``[R r]``) and
    ``e`` the norm of the unconstrained minimum-energy plan's residual (the objective's scale).

    ``(R, r)``: the program's ``energy_factor`` (p + k rows from tf-independent factors, the same norm as the
    quadrature's to rounding) when it has one, else its ``energy_operator`` (the quadrature's rows)."""
    fac = getattr(prog, "energy_factor", None)
    R, r = fac if fac is not None else prog.energy_operator
    # the p + 1-row factor first: the same norm for every c, so the same minimiser and scale, from a
    # (p + 1) x p system instead of the quadrature's thousands of rows
    small = compress(EqualityQP(R=R, r=r, A=prog.A_eq, b=prog.b_eq))
    # a scale only (the minimiser of every program it enters does not depend on it): the null-space solve on
    # the (p + 1)-row system without the analytic method's preconditioning and refinement steps
    c = solve_qp(small, "analytic", {"precondition": False}).c
    scale = max(float(np.linalg.norm(small.R @ c + small.r)), 1e-300)
    out = ((small.R / scale, small.r / scale), (small.R, small.r))
    for a in (*out[0], *out[1]):  # cached on the prepared plan, shared by every design on it
        a.setflags(write=False)
    return out


#: family method -> (engine backend, default options; the caller's options update them). Not
#: preconditioned: posed as the inversion's programs are (``x = P y``, objective divided by ``s``),
#: the unconstrained paper-plant case's objective is ~2e-7 in ``y`` and Clarabel's absolute gap
#: tolerance leaves it 1.6e-4 off (docs/design-notes.md, section 5)
METHODS = {"cvxpy": ("cvxpy", {}), "casadi": ("ipopt", {"ipopt": {"tol": 1e-12, "constr_viol_tol": 1e-12}}),
           "dense": ("dense", {})}
LIMITED_METHODS = tuple(METHODS)


def _program_at(prog, rows, objective, energy=None) -> ConicProgram:
    """The conic program of one exchange round: the cancellation equalities, each limit row
    ``|M c + m| <= bound`` scaled to ``<= 1`` (``<= s`` for the rows the objective scales: the
    torque rows for ``peak``, every row for ``ratio``), and the objective (energy: the
    least-squares factor ``energy`` of :func:`_energy_factor`, the same every round; peak / ratio: ``s``)."""
    M, m, bound, kinds = rows
    if len(kinds):
        M, m = M / bound[:, None], m / bound
    p = prog.p
    if objective == "peak":
        scaled = np.array([k == "torque" for k in kinds], dtype=bool)
    else:
        scaled = np.full(len(kinds), objective == "ratio", dtype=bool)
    has_s = objective in ("peak", "ratio")
    if has_s and not scaled.any():  # peak without a torque limit: bound the torque at 400 points
        Phi, phi = prog.torque_matrix(np.linspace(0, np.nextafter(prog.tf, 0), 400))
        M, m = np.vstack([M, Phi]), np.concatenate([m, phi * prog.yf])
        scaled = np.concatenate([scaled, np.ones(400, bool)])
    n = p + has_s
    blocks = [(np.hstack([prog.A_eq, np.zeros((prog.A_eq.shape[0], n - p))]), prog.b_eq, prog.b_eq)]
    fixed = ~scaled
    if fixed.any():
        blocks.append((np.hstack([M[fixed], np.zeros((fixed.sum(), n - p))]), -1.0 - m[fixed], 1.0 - m[fixed]))
    if scaled.any():  # -s <= M c + m <= s as M c - s <= -m and M c + s >= -m
        k = int(scaled.sum())
        blocks.append((np.hstack([M[scaled], -np.ones((k, 1))]), np.full(k, -np.inf), -m[scaled]))
        blocks.append((np.hstack([M[scaled], np.ones((k, 1))]), -m[scaled], np.full(k, np.inf)))
    g = np.zeros(n)
    R = r = None
    if has_s:
        g[-1] = 1.0
    else:
        R, r = energy
    return ConicProgram(g=g, A=np.vstack([b[0] for b in blocks]), lba=np.concatenate([b[1] for b in blocks]),
                        uba=np.concatenate([b[2] for b in blocks]), lbx=np.full(n, -np.inf), ubx=np.full(n, np.inf),
                        R=R, r=r)


@dataclass(frozen=True)
class _Exchange:
    """Outcome of the constraint exchange at one ``tf`` (:func:`_design`).

    ``c`` is None when a round's backend left no usable point (``status`` says why); ``s`` is the
    verified ratio (objective ``ratio``) or the program's peak (``peak``)."""

    c: np.ndarray | None
    s: float | None
    status: Status
    backend_status: str
    solve_time_s: float
    rounds: int
    worst: dict | None
    violations: dict | None
    report: dict | None
    constraint_points: int
    history: list
    torque_values: np.ndarray | None = None  # tau of c on the dense grid (its last verification)


def _design(prep, limits, arm, objective, method, options, max_rounds) -> _Exchange:
    """Constraint exchange until every limit holds densely within LIMIT_TOLERANCE."""
    prog = prep.prog
    lp = _LimitedProgram(prep, limits, arm)
    state = {"pts": lp.points,  # replaced (never changed in place) when points are added
             "sim": lp.sim_points.copy() if lp.sim is not None else np.zeros(0, int)}
    backend, opts = METHODS[method][0], merge_options(METHODS[method][1], options)
    t0 = time.perf_counter()
    energy = prep.energy if objective == "energy" else None  # once per program, not per round
    last = {"total": time.perf_counter() - t0}

    def solve():  # timed whole: the program's rows, the backend's set-up and its solve
        t0 = time.perf_counter()
        res = solve_program(_program_at(prog, lp.rows(state["pts"], state["sim"]), objective, energy), backend, opts)
        last.update(res=res, total=last["total"] + time.perf_counter() - t0)
        if res.x is None or not res.status.ok:
            return None
        return res.x[:prog.p], (float(res.x[-1]) if objective in ("peak", "ratio") else None)

    def check(sol):
        c, s = sol
        worst, viol, report, extra_t, extra_sim = lp.verify(c)
        given = {k: v for k, v in limits.as_dict().items() if v is not None}
        if objective == "ratio":  # the limits scale with s: compare the verified ratios with s
            ratio = max((worst[k] / v for k, v in given.items()), default=0.0)
            passed = all(worst[k] / v <= (s if s is not None else ratio) * (1 + LIMIT_TOLERANCE)
                         for k, v in given.items())
            s = ratio
        else:
            passed = max(viol.values(), default=0.0) <= LIMIT_TOLERANCE
        added = not passed and bool(extra_t.size or extra_sim.size)
        summary = {"points": len(state["pts"]), "worst_violation": max(viol.values(), default=0.0)}
        if added:
            state["pts"] = np.unique(np.concatenate([state["pts"], extra_t]))
            state["sim"] = np.unique(np.concatenate([state["sim"], extra_sim])).astype(int)
        return (worst, viol, report, s), passed, added, summary

    out = refine(solve, check, max_rounds)
    res = last["res"]
    history = list(out.history)
    status, bstat = res.status, f"{res.backend}:{res.backend_status}"
    if out.solution is None:  # proven infeasible, or a backend that left no usable point
        return _Exchange(None, None, status, bstat, last["total"], out.rounds, None, None, None, len(state["pts"]),
                         history)
    worst, viol, report, s = out.report
    if out.exhausted:
        status, bstat = Status.INACCURATE, bstat + " (limit refinement did not converge)"
    c = out.solution[0]
    tau = lp.last_torque[1] if lp.last_torque is not None and lp.last_torque[0] is c else None
    return _Exchange(c, s, status, bstat, last["total"], out.rounds, worst, viol, report,
                     len(state["pts"]) + len(state["sim"]), history, tau)


def _check(plant, plan, limits, objective, method):
    plant = as_plant(plant)
    if isinstance(plant, FlexibleArm):
        plant = TransferFunctionPlant.from_arm(plant)
    validate.instance("limits", limits, Limits)
    validate.string("objective.kind", objective, OBJECTIVES)
    if method not in LIMITED_METHODS:
        raise InvalidInputError("inversion.method", f"limited designs need one of {', '.join(LIMITED_METHODS)}, "
                                                    f"got {method!r} (the analytic method has no inequalities)")
    if plan.cancellation == "printed":
        raise InvalidInputError("inversion.cancellation", "limits need a bounded torque: use 'laplace' or 'finite'")
    return plant


@lru_cache(maxsize=64)
def _rigid_gain(num: bytes, den: bytes) -> float | None:
    """The rigid mode's gain of the plant with these (normalised) coefficients, None when the plant has not
    the modal form (rigid mode + oscillatory modes); once per plant (keyed on its exact coefficients)."""
    try:
        return modal_model(TransferFunctionPlant(np.frombuffer(num), np.frombuffer(den))).rigid_gain
    except InvalidInputError:  # not a rigid body plus oscillatory modes: no bound
        return None


def _rigid_bound(plant, plan, limits):
    """The rigid-body bound for a torque limit, when the plant has the modal form (rigid mode + oscillatory modes)."""
    if limits.torque is None:
        return None
    g = _rigid_gain(plant.num.tobytes(), plant.den.tobytes())
    return rigid_time_bound(g, plan.yf, limits.torque) if g is not None and g > 0 else None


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

    Notes
    -----
    ``arm`` is the model whose tip deflection ``eta1`` and hub speed ``theta_dot`` the state limits
    bound (simulated, linear); default the ``plant`` itself when it is a
    :class:`~flexopt.arm.FlexibleArm` (of any number of elements), else the IST arm.
    """
    arm = plant if arm is None and isinstance(plant, FlexibleArm) else arm
    plant = _check(plant, plan, limits, objective, method)
    validate.integer("max_rounds", max_rounds, minimum=1)
    if objective == "time":
        return minimum_time(plant, plan, limits, method=method, arm=arm, options=options, n_points=n_points)
    bound = _rigid_bound(plant, plan, limits)
    if bound is not None and plan.tf < bound:
        raise NoSolutionError(f"tf = {plan.tf:g} s is below the rigid-body bound {bound:.6g} s for |tau| <= "
                              f"{limits.torque:g} N m (2 sqrt(|yf| / (g tau_max))): no design can meet it",
                              status=Status.INFEASIBLE, bound=bound)
    prep = _prepare(plant, plan, method, n_points)
    prog = prep.prog
    ex = _design(prep, limits, arm, objective, method, dict(options or {}), max_rounds)
    if ex.status == Status.INFEASIBLE:
        raise NoSolutionError(f"the limits cannot be met at tf = {plan.tf:g} s with p = {prog.p} coefficients "
                              f"({ex.backend_status}); try a longer tf, more coefficients or looser limits"
                              + (f"; the rigid-body bound is {bound:.6g} s" if bound else ""),
                              status=Status.INFEASIBLE, bound=bound)
    if ex.c is None or not ex.status.ok:
        raise SolverError(f"no usable solution at tf = {plan.tf:g} s with p = {prog.p} coefficients "
                          f"({ex.status.value}); the limits may still be met: try other solver options or the other "
                          "method", backend=method, backend_status=ex.backend_status, status=ex.status)
    res = make_result(prog, ex.c, method, ex.status, ex.backend_status, ex.solve_time_s,
                      prog.conditions_condition, grid=(prep.t_dense, prep.vander),
                      energy_operator=prep.energy_rows, grid_values=ex.torque_values)
    return LimitedDesign(result=res, limits=limits, objective=objective, worst=ex.worst, violations=ex.violations,
                         iterations=ex.rounds, constraint_points=ex.constraint_points, solve_time_s=ex.solve_time_s,
                         history=ex.history, limit_report=ex.report, solves=ex.rounds)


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
    flexible plant) and grows an upper bound until feasible, then closes the bracket to ``rel_tol`` by
    regula falsi on ``log(s)`` (Illinois-weighted, each step kept inside the bracket; bisection where
    the margin is not finite; :func:`flexopt.engine.search.search_minimum_time`). Without
    a torque limit (no rigid-body bound) the starting ``lo`` is checked to be infeasible, and
    lowered until it is. ``plan.tf`` is ignored (any positive value). Returns the energy-optimal
    design at the feasible end of the final bracket.

    The feasibility program always has a solution (``s`` is free), so a backend that answers
    anything but a usable point on it has failed: :class:`SolverError` (never "infeasible at
    this tf"), with the mapped status (``solver_error`` for an "infeasible" answer). ``arm``: as
    for :func:`design_with_limits`.
    """
    arm = plant if arm is None and isinstance(plant, FlexibleArm) else arm
    plant = _check(plant, plan, limits, "time", method)
    validate.number("rel_tol", rel_tol, positive=True, maximum=0.5)
    if not limits.any:
        raise InvalidInputError("limits", "minimum time needs at least one limit")
    options = dict(options or {})
    t_start = time.perf_counter()
    bound = _rigid_bound(plant, plan, limits)
    history = []

    def feasible(tf):
        pl = OutputPlan(**{**plan.__dict__, "tf": tf})
        ex = _design(_prepare(plant, pl, method, n_points), limits, arm, "ratio", method, options, 12)
        if ex.c is None or not ex.status.ok or ex.s is None or not np.isfinite(ex.s):
            why = (" (an 'infeasible' answer on a program that always has a solution)"
                   if ex.status == Status.INFEASIBLE else "")
            raise SolverError(f"the feasibility program at tf = {tf:.6g} s failed{why}; the minimum-time search "
                              "cannot go on", backend=method, backend_status=ex.backend_status,
                              status=Status.SOLVER_ERROR if ex.status in (Status.INFEASIBLE, Status.OPTIMAL,
                                                                          Status.INACCURATE) else ex.status)
        history.append({"tf": tf, "ratio": ex.s, "solves": ex.rounds})
        return ex.s <= 1.0, ex.s

    # from the rigid-body bound (infeasible for a flexible plant), else from a guess that is checked
    # and lowered while feasible
    lo = bound if bound is not None else 0.05 * max(plan.tf, 1.0)
    hi0 = max(lo * 1.25, 1e-3)
    kw = dict(hi=hi0, hi_max=tf_max if tf_max is not None else 100.0 * hi0, check_lo=bound is None, lo_min=1e-3 * lo)
    try:
        br = search_minimum_time(feasible, lo, rel_tol=rel_tol, grow=1.6, shrink=1.6, max_expansions=10**6,
                                 margin=lambda s: float(np.log(max(s, 1e-300))), **kw)
    except SearchFailed as exc:
        if exc.direction == "down":
            raise InvalidInputError("limits", f"the limits are met at every tf tried down to {exc.last:.3g} s: they "
                                              "do not bound the motion time; tighten them or use objective 'energy' "
                                              "with a given tf") from None
        raise NoSolutionError(f"no feasible tf found up to {kw['hi_max']:g} s", status=Status.INFEASIBLE,
                              bound=bound) from None
    lo, hi = br.lo, br.hi
    final = design_with_limits(plant, OutputPlan(**{**plan.__dict__, "tf": hi}), limits, "energy", method, arm,
                               options, n_points)
    return LimitedDesign(result=final.result, limits=limits, objective="time", worst=final.worst,
                         violations=final.violations, iterations=final.iterations,
                         constraint_points=final.constraint_points, bracket=(lo, hi),
                         solve_time_s=time.perf_counter() - t_start, history=history, limit_report=final.limit_report,
                         solves=sum(h["solves"] for h in history) + final.solves)
