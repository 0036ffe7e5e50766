"""Result of a stable-inversion solve."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flexopt.inversion.program import InversionProgram
from flexopt.inversion.spec import InversionSpec
from flexopt.status import Status

__all__ = ["InversionResult", "DIVERGENCE_TOLERANCE", "MONOMIAL_TOLERANCE"]

#: divergent torque at tf over the peak of its bounded part above which a design is not optimal
DIVERGENCE_TOLERANCE = 1e-8

#: worst scaled boundary-condition error of the monomial coefficients (in double precision,
#: relative to ``|yf|``) above which the summary warns that they do not carry the plan
MONOMIAL_TOLERANCE = 1e-9


@dataclass(frozen=True)
class InversionResult:
    """A planned output and its torque.

    Attributes
    ----------
    spec : InversionSpec
        Plant and plan this came from.
    method : str
        ``analytic``, ``casadi`` or ``cvxpy``.
    status : Status
    basis_coefficients : ndarray, shape (p,)
        Coefficients of ``y_d`` in the shifted-Legendre basis on ``[0, tf]`` (how it was solved).
    coefficients : ndarray, shape (p,)
        Monomial coefficients ``a_1..a_p`` of ``y_d(t) = sum a_i t^(i-1)``, t in seconds.
    condition_number : float
        2-norm condition number of the (row-scaled) linear system solved.
    cancellation_residual : float
        Largest amplitude of any ``e^{z t}``, ``Re z >= 0``, left in the torque, relative to the
        peak of the bounded part of the torque (round-off level when cancelled).
    peak_torque, peak_time : float
        ``max |tau|`` [N m] (dense sampling plus local refinement) and where it occurs [s].
    energy : float
        ``int tau^2 dt`` [N^2 m^2 s] over ``[0, tf]`` (plus tails for the finite form); ``inf``
        when the torque diverges beyond floating point (the printed form).
    torque_at_tf : float
        ``tau(tf-)``: the jump where "laplace"/"printed" plans cut the torque to 0.
    solve_time_s : float
        Wall time of the backend solve.
    backend_status : str
        The backend's own status word.
    constraint_violation : float
        ``max |A c - b|`` of the row-scaled constraints.
    torque_amplification : float
        Sum of the torque's closed-form term sizes over its peak: about
        ``log10(torque_amplification)`` digits are lost evaluating it; above ``1e-8 / eps`` the
        status is ``inaccurate``.
    reason : str or None
        Why the status is ``inaccurate`` (None when optimal). A ``"printed"`` plan whose torque
        keeps divergent modes (see :attr:`torque_divergence`) is set to ``inaccurate`` here: the
        optimization succeeded, the design did not.
    """

    spec: InversionSpec
    method: str
    status: Status
    basis_coefficients: np.ndarray
    coefficients: np.ndarray
    condition_number: float
    cancellation_residual: float
    peak_torque: float
    peak_time: float
    energy: float
    torque_at_tf: float
    solve_time_s: float
    backend_status: str
    constraint_violation: float
    torque_amplification: float
    program: InversionProgram = field(repr=False)
    reason: str | None = None

    def __post_init__(self):
        div = self.torque_divergence
        if div is not None and div["log10_ratio_at_tf"] is not None \
                and div["log10_ratio_at_tf"] > math.log10(DIVERGENCE_TOLERANCE):
            why = (f"divergent torque: the conditions leave e^(zt) modes, Re z up to "
                   f"{div['growth_rate_per_s']:.4g} 1/s, with amplitude {div['mode_amplitude']:.3g} x the "
                   f"bounded part's peak at t = 0 and 1e{div['log10_ratio_at_tf']:.1f} x at tf")
            if self.status == Status.OPTIMAL:
                object.__setattr__(self, "status", Status.INACCURATE)
            if self.status == Status.INACCURATE:
                object.__setattr__(self, "reason", why if self.reason is None else f"{self.reason}; {why}")
        if self.status == Status.INACCURATE and self.reason is None:
            object.__setattr__(self, "reason", f"the backend reports {self.backend_status!r}")

    @property
    def torque_divergence(self) -> dict | None:
        """How far the torque of a ``"printed"`` plan diverges (None for the other forms).

        The printed conditions (eq. (11) as printed) do not cancel the modes ``e^{z t}``,
        ``Re z >= 0``: the torque keeps them. Keys: ``mode_amplitude``, the largest ``|alpha_z|``
        relative to the peak of the torque's bounded part (the ``cancellation_residual``);
        ``growth_rate_per_s``, the largest ``Re z`` among the modes left; ``log10_ratio_at_tf``,
        ``log10`` of ``max_z |alpha_z| e^{Re z tf}`` over that peak, i.e. how many orders of
        magnitude the divergent part exceeds the bounded torque at the end of the plan (a
        logarithm, as the ratio itself may overflow). The last two are None when no mode is left. For a plan that cancelled them to round-off
        the last key is still large when ``Re z tf`` is: the torque as written contains them.
        """
        prog = self.program
        if self.spec.plan.cancellation != "printed" or not getattr(prog, "cancellation_rows", None):
            return None
        amps = prog.cancellation_amplitudes(self.basis_coefficients)
        zs = np.array([zd.z for zd, _, _ in prog.cancellation_rows])
        top = float(np.max(amps))
        if top == 0.0 or self.cancellation_residual == 0.0:
            return {"mode_amplitude": 0.0, "growth_rate_per_s": None, "log10_ratio_at_tf": None}
        rel = amps * (self.cancellation_residual / top)  # |alpha_z| over the bounded peak
        with np.errstate(divide="ignore"):
            at_tf = np.log10(rel) + zs.real * self.tf / math.log(10.0)
        live = rel > 0
        return {"mode_amplitude": float(np.max(rel)), "growth_rate_per_s": float(np.max(zs.real[live])),
                "log10_ratio_at_tf": float(np.max(at_tf[live]))}

    @property
    def tf(self) -> float:
        return self.spec.plan.tf

    @property
    def yf(self) -> float:
        return self.spec.plan.yf

    def torque(self, t) -> np.ndarray:
        """Torque [N m] at times ``t`` (closed form), shape like ``t``."""
        t = np.asarray(t, dtype=float)
        return self.program.torque(self.basis_coefficients, t.ravel()).reshape(t.shape)

    def torque_function(self, bounded: bool = False):
        """A fast callable ``tau(t)`` (vectorised; ``.scalar(t)`` for ODE right-hand sides)."""
        return self.program.torque_function(self.basis_coefficients, bounded)

    def output(self, t, derivative: int = 0) -> np.ndarray:
        """Planned output ``y_d`` (or a derivative) at ``t``; ``yf`` after ``tf``."""
        t = np.asarray(t, dtype=float)
        return self.program.output(self.basis_coefficients, t.ravel(), derivative).reshape(t.shape)

    def plan_record(self) -> dict:
        """The planned output as data that rebuilds it without flexopt (the summary's ``plan``).

        Polynomial plans: ``{"basis": "legendre", "domain": [0, tf], "coefficients": c}``, so that
        ``numpy.polynomial.Legendre(c, domain=[0, tf])`` is ``y_d(t)`` on ``[0, tf]`` (numpy maps
        the domain onto its window ``[-1, 1]``: the Legendre polynomials shifted to ``[0, tf]``,
        the basis the plan was solved in). Spline plans: ``{"basis": "bspline", "domain": [0,
        tf], "knots": t, "degree": d, "coefficients": c}`` with the full clamped knot vector in
        seconds (``d`` repeated end knots on each side), so that
        ``scipy.interpolate.BSpline(t, c, d)`` is ``y_d(t)``. Both: ``y_d = 0`` before 0 and
        ``yf`` after tf. The coefficients are :attr:`basis_coefficients` with the conditions
        re-imposed in exact arithmetic (``program.polish``: a change of the solver's round-off),
        so that, evaluated exactly, the written doubles meet the boundary conditions and the
        cancellation to their own rounding, ``u sum_j |w_j c_j|`` for a condition ``w``; the
        monomial :attr:`coefficients` cannot beyond ``p`` of about 12 (see :meth:`monomial_error`).
        """
        c = [float(v) for v in self.program.polish(self.basis_coefficients)]
        domain = [0.0, float(self.tf)]
        if self.spec.plan.basis == "spline":
            knots = np.asarray(self.program.t_knots, float) * self.tf
            knots[-self.program.degree - 1:] = self.tf  # exact end knots (x * tf may round below tf)
            return {"basis": "bspline", "domain": domain, "knots": [float(v) for v in knots],
                    "degree": int(self.program.degree), "coefficients": c}
        return {"basis": "legendre", "domain": domain, "coefficients": c}

    def monomial_error(self) -> float | None:
        """Worst boundary-condition error of the monomial :attr:`coefficients` in double precision.

        ``max_k |y^(k)(t_b) - target| tf^k / |yf|`` over the boundary conditions (``k <
        n_initial`` at 0, ``k < n_final`` at tf), with ``y`` the polynomial ``sum a_i t^(i-1)``
        built from the monomial coefficients and evaluated (Horner, numpy) in double precision:
        the error a user makes rebuilding the plan from them. Relative to ``|yf|`` (absolute when
        ``yf = 0``). None for spline plans (they have no monomial form).
        """
        if self.spec.plan.basis == "spline":
            return None
        from numpy.polynomial import polynomial as P

        a = np.asarray(self.coefficients, float)
        plan, tf = self.spec.plan, self.tf
        scale = abs(plan.yf) if plan.yf != 0 else 1.0
        worst = 0.0
        for k in range(max(plan.n_initial, plan.n_final)):
            d = P.polyder(a, k)
            if k < plan.n_initial:
                worst = max(worst, abs(float(P.polyval(0.0, d))) * tf**k / scale)
            if k < plan.n_final:
                target = plan.yf if k == 0 else 0.0
                worst = max(worst, abs(float(P.polyval(tf, d)) - target) * tf**k / scale)
        return float(worst)

    @property
    def has_tails(self) -> bool:
        """True when the torque continues after ``tf`` (the finite form's stable tails)."""
        return self.spec.plan.cancellation == "finite" and bool(self.program.stable)

    def sample_times(self, rate_hz: float = 1000.0) -> np.ndarray:
        """Uniform samples over ``[0, tf]`` (and over the tails when there are any)."""
        end = self.tf + (self.program.tail_length / 4.0 if self.has_tails else 0.0)
        n = int(np.ceil(end * rate_hz)) + 1
        return np.linspace(0.0, end, n)
