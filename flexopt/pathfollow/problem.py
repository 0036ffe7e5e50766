"""The ``[path]`` problem kind of ``flexopt solve``: read, design, simulate, write.

Keys (every one checked; unknown keys refused, errors name the dotted key)::

    [path]
    speed = 2.0               # v_d > 0 (below the first singular speed, 2.4886 for (29) with omega_d = 20)
    yf = 0.39269908169872414  # path (29): final value (pi/8 rad of tip angle) ...
    omega_d = 20.0            # ... and its rate; or give a [path.exosystem] table instead
    duration = 5.0            # [s]
    model = "nonlinear"       # "linear" | "nonlinear"
    output = "tip_angle"      # "tip_angle" (y/(r+L), rad) | "tip" (m) | "theta" (rad)
    gain = "lqr"              # "lqr" (solve (28)) | "eq30" (the printed gain (30) verbatim; one-element arm only)
    sample_rate = 2000.0      # [Hz] >= 2000 (plus 200 log-spaced samples in the first 50 ms)
    compare = true            # also run the other timing law and the other model (summary "comparison")
    simulator = "compiled"    # "compiled" (CVODES, flexopt.pathfollow.compiled) | "scipy" (solve_ivp DOP853)

    [path.timing]
    law = "smooth"            # "smooth" (gamma_ddot = -k (gamma_dot - v_d), gamma_dot(0) = 0) | "speed_assigned"
    k = 10.0                  # [1/s], smooth law
    allow_beyond_singular = false   # speed_assigned only

    [path.lqr]
    preset = "eq30"           # or explicit: q_tip (weight on tip position^2), q_diag (n_x), Q (n_x x n_x), R, N (n_x)

    [path.exosystem]          # optional, instead of yf/omega_d: any S (q x q), Q (1 x q), omega0 (q), gamma0
    [path.schedule]           # optional: speed_range = [0, 5], tol = 1e-10, singular_tol = 1e-3
    [arm]                     # optional, see flexopt.io.problem.read_arm_model
    [evaluate]                # optional: the sampled law on an evaluation plant (flexopt.evaluate.problem)

Status (``summary.json``): ``optimal`` when the primary run converged, i.e. passed the path end and
ended with ``|error| <= 1e-3 |yf|`` (see :mod:`flexopt.pathfollow.simulation`), and kept
``gamma_dot`` outside the clearance band ``singular_tol`` around every singular speed; else
``inaccurate`` with ``reason`` (a sentence) and ``reason_codes`` (``"not_converged"``,
``"singular_clearance"``); the numbers judged are under ``convergence``. A simulation that diverges
or leaves the model's domain writes a summary with status ``diverged`` (``message`` with the time
and the state, ``diverged_at_s``, ``diverged_state``) and exits with code 4. ``max_deflection_m``
and ``deflection_ratio`` (over the link length) are reported, with a ``warnings`` entry above 5 %
(the small-deflection model's validity; :mod:`flexopt.validity`), one per comparison run too.
``gain_comparison`` sets the printed gain (30) against the LQR gain (:func:`gain_comparison`).
``simulator`` is the requested route, ``backend`` the primary run's integrator (``"casadi.cvodes"``,
or the scipy route's when a compiled run diverged and was rerun there, or its timing law is not
expressible in CasADi); every ``comparison`` entry has its own ``backend``. Both routes are asked for
rtol 1e-9, atol 1e-12 (CVODES runs at a hundredth of them, :mod:`flexopt.cvodes`) and agree on the
tip within ``2 * 100 (rtol |y| + atol)``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from flexopt.arm.model import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.evaluate.problem import read_evaluate, run_evaluation
from flexopt.io.problem import TableReader, read_arm_model
from flexopt.io.results import SolveOutput, diverged_output
from flexopt.pathfollow.exosystem import Exosystem, decaying_step_path
from flexopt.pathfollow.lqr import EQ30_GAIN, LQRWeights
from flexopt.pathfollow.plots import write_figures
from flexopt.pathfollow.plant import PATH_OUTPUTS
from flexopt.pathfollow.regulator import SingularRegulatorError, conditioning_report
from flexopt.pathfollow.compiled import SIMULATORS, simulate
from flexopt.pathfollow.simulation import GAIN_SOURCES, PathSpec, design_path_controller
from flexopt.pathfollow.timing import SmoothTiming, SpeedAssigned
from flexopt.simulate import MODELS
from flexopt.status import Status
from flexopt.validity import add_warning

__all__ = ["run", "read_path_problem", "gain_comparison"]


def _prefixed(exc: InvalidInputError, prefix: str = "path") -> InvalidInputError:
    field = exc.field if exc.field.startswith(prefix + ".") else f"{prefix}.{exc.field}"
    if isinstance(exc, SingularRegulatorError):
        return SingularRegulatorError(field, exc.message, speed=exc.speed, zero=exc.zero, eigenvalue=exc.eigenvalue,
                                      singular_speed=exc.singular_speed)
    return InvalidInputError(field, exc.message)


def _is_flat_list(v) -> bool:
    return isinstance(v, list) and bool(v) and not isinstance(v[0], list)


def _read_exosystem(t: TableReader, raw: dict) -> Exosystem:
    """``yf``/``omega_d`` (the path (29)) or a ``[path.exosystem]`` table; ``raw`` is the ``[path]`` dict."""
    exo_t = t.table("exosystem", None)
    has_29 = t.has("yf") or t.has("omega_d")
    if exo_t is not None:
        if has_29:
            raise InvalidInputError(t.key("exosystem"), "give either yf and omega_d (the path (29)) or a "
                                                        "[path.exosystem] table, not both")
        S = exo_t.matrix("S")
        Q = exo_t.numbers("Q") if _is_flat_list(raw.get("exosystem", {}).get("Q")) else exo_t.matrix("Q")
        omega0 = exo_t.numbers("omega0")
        gamma0 = exo_t.number("gamma0", 0.0)
        exo_t.finish()
        return Exosystem(np.array(S), np.array(Q), np.array(omega0), gamma0, name="custom exosystem")
    yf = t.number("yf")
    omega_d = t.number("omega_d", positive=True)
    return decaying_step_path(yf, omega_d)


def _read_lqr(t: TableReader, arm: FlexibleArm) -> LQRWeights:
    lq = t.table("lqr")
    if lq.has("preset"):
        lq.string("preset", choices=("eq30",))
        others = [k for k in ("q_tip", "q_diag", "Q", "R", "N") if lq.has(k)]
        if others:
            raise InvalidInputError(lq.key(others[0]), "cannot be combined with preset; drop the preset to give "
                                                       "explicit weights")
        lq.finish()
        return LQRWeights.eq30(arm)
    q_tip = lq.number("q_tip", None, nonnegative=True)
    q_diag = lq.numbers("q_diag", None)
    Q = lq.matrix("Q", None)
    if q_tip is None and q_diag is None and Q is None:
        n = arm.n_x
        raise InvalidInputError(lq.key("Q"), f"state weight is required but missing: give Q ({n}x{n}), q_diag ({n}) "
                                             "and/or q_tip, or preset = 'eq30'")
    R = lq.number("R", positive=True)
    N = lq.numbers("N", None)
    lq.finish()
    try:
        return LQRWeights.from_terms(arm, q_tip=q_tip or 0.0, q_diag=q_diag, Q=Q, R=R,
                                     N=None if N is None else np.array(N).reshape(-1, 1))
    except InvalidInputError as exc:
        raise _prefixed(exc) from None


def read_path_problem(doc: dict, *, allow_evaluate: bool = True):
    """Parse and validate a ``[path]`` problem document.

    Returns
    -------
    (spec, arm, model, options) : PathSpec, FlexibleArm, str, dict
        ``options`` holds ``compare``, ``speed_range``, ``k`` (for the comparison's smooth law),
        ``simulator`` (:data:`flexopt.pathfollow.compiled.SIMULATORS`) and ``evaluate`` (the ``[evaluate]`` request or None; the table is refused as unknown unless
        ``allow_evaluate``).
    """
    top = TableReader(doc, "")
    t = top.table("path")
    arm = read_arm_model(top.table("arm", None))
    evaluate_req = read_evaluate(top.table("evaluate", None), arm, "path") if allow_evaluate else None
    top.string("title", None)
    top.string("description", None)
    top.finish()
    try:
        speed = t.number("speed", positive=True)
        exo = _read_exosystem(t, doc.get("path", {}))
        duration = t.number("duration", positive=True)
        model = t.string("model", choices=MODELS)
        output = t.string("output", "tip_angle", choices=PATH_OUTPUTS)
        gain = t.string("gain", "lqr", choices=GAIN_SOURCES)
        fs = t.number("sample_rate", 2000.0, minimum=2000.0)
        compare = t.boolean("compare", True)
        simulator = t.string("simulator", "compiled", choices=SIMULATORS)
        tim = t.table("timing")
        law = tim.string("law", choices=("smooth", "speed_assigned"))
        k = tim.number("k", 10.0 if law == "speed_assigned" else None, positive=True)
        if k is None:
            raise InvalidInputError(tim.key("k"), "is required but missing (rate of the smooth law, 1/s)")
        beyond = tim.boolean("allow_beyond_singular", False)
        tim.finish()
        weights = _read_lqr(t, arm)
        sch = t.table("schedule", None)
        speed_range, tol, sing_tol = [0.0, 5.0], 1e-10, 1e-3
        if sch is not None:
            speed_range = sch.numbers("speed_range", speed_range, min_length=2)
            if len(speed_range) != 2 or not 0 <= speed_range[0] < speed_range[1]:
                raise InvalidInputError(sch.key("speed_range"), f"must be [v_lo, v_hi] with 0 <= v_lo < v_hi, "
                                                                f"got {speed_range}")
            tol = sch.number("tol", tol, positive=True)
            sing_tol = sch.number("singular_tol", sing_tol, positive=True, maximum=0.5)
            sch.finish()
        t.finish()
        timing = SmoothTiming(speed, k) if law == "smooth" else SpeedAssigned(speed)
        spec = PathSpec(exosystem=exo, timing=timing, lqr=weights, gain=gain, duration=duration, output=output,
                        sample_rate=fs, singular_tol=sing_tol, schedule_tol=tol, allow_beyond_singular=beyond)
    except InvalidInputError as exc:
        raise _prefixed(exc) from None
    yf = doc["path"].get("yf") if isinstance(doc.get("path"), dict) else None
    return spec, arm, model, {"compare": compare, "speed_range": speed_range, "k": k, "yf": yf,
                              "evaluate": evaluate_req, "simulator": simulator}


def _pairs(z) -> list[list[float]]:
    return [[float(np.real(v)), float(np.imag(v))] for v in np.atleast_1d(z)]


def _sorted_poles(arm: FlexibleArm, K) -> list[list[float]]:
    """Eigenvalues of ``A + B K`` as ``[re, im]`` pairs, sorted by real part, then imaginary part."""
    z = np.linalg.eigvals(arm.A + arm.B @ np.reshape(K, (1, -1)))
    return _pairs(z[np.lexsort((z.imag, z.real))])


def gain_comparison(arm: FlexibleArm, lqr_k) -> dict | None:
    """The printed gain (30) against the LQR gain solved on ``arm``, entry by entry and by closed loop.

    Parameters
    ----------
    arm : FlexibleArm
        The design arm; (30) exists only for the one-element (6-state) arm.
    lqr_k : array_like, shape (n_x,)
        The LQR gain (velocities first, ``u = K x``).

    Returns
    -------
    dict or None
        None for an arm other than the 6-state one; else ``state_order``, ``eq30_gain``,
        ``lqr_gain``, ``rel_diff`` (``(lqr - eq30) / |eq30|`` per entry), ``max_abs_rel_diff``, and
        ``eq30_closed_loop_poles``, ``lqr_closed_loop_poles`` (eigenvalues of ``A + B K`` as
        ``[re, im]`` pairs, sorted by real part, then imaginary part). Entries within about 1 %
        do not make the closed loops agree: on the IST arm the fastest pole is -415.7 with (30) and
        -273.5 with the LQR gain (docs/design-notes.md section 1).
    """
    lqr_k = np.asarray(lqr_k, dtype=float).ravel()
    if lqr_k.size != EQ30_GAIN.shape[1] or arm.n_x != EQ30_GAIN.shape[1]:
        return None
    eq = EQ30_GAIN[0]
    rel = (lqr_k - eq) / np.abs(eq)
    return {"state_order": list(arm.state_names), "eq30_gain": eq, "lqr_gain": lqr_k, "rel_diff": rel,
            "max_abs_rel_diff": float(np.max(np.abs(rel))),
            "eq30_closed_loop_poles": _sorted_poles(arm, eq), "lqr_closed_loop_poles": _sorted_poles(arm, lqr_k)}


def run(doc: dict, source: Path) -> SolveOutput:
    """``flexopt solve`` entry point for a ``[path]`` problem (see the module docstring for keys)."""
    spec, arm, model, opts = read_path_problem(doc)
    t0 = time.perf_counter()
    try:
        ctrl = design_path_controller(spec, arm)
    except InvalidInputError as exc:
        raise _prefixed(exc) from None
    design_s = time.perf_counter() - t0
    report = conditioning_report(ctrl.plant, spec.exosystem, ctrl.K, opts["speed_range"], n_grid=201,
                                 singular_tol=spec.singular_tol)
    try:
        primary = simulate(spec, arm, model, controller=ctrl, simulator=opts["simulator"])
    except SimulationDivergedError as exc:
        return diverged_output(exc, {"problem": "path", "source": str(source), "model": model,
                                     "speed": spec.speed, "timing": spec.timing.params(),
                                     "duration": spec.duration})
    runs, skipped = [primary], []

    def also(sp, m, c):
        try:
            runs.append(simulate(sp, arm, m, controller=c, simulator=opts["simulator"]))
        except SimulationDivergedError as exc:
            skipped.append({"timing_law": sp.timing.kind, "model": m, "status": exc.status, "reason": str(exc)})

    if opts["compare"]:
        other_law = SpeedAssigned(spec.speed) if spec.timing.kind == "smooth" else SmoothTiming(spec.speed, opts["k"])
        other_model = "linear" if model == "nonlinear" else "nonlinear"
        also(spec, other_model, ctrl)
        try:
            spec2 = dataclasses.replace(spec, timing=other_law, allow_beyond_singular=False)
            ctrl2 = design_path_controller(spec2, arm)
        except InvalidInputError as exc:
            skipped.append({"timing_law": other_law.kind, "reason": str(exc)})
        else:
            for m in (model, other_model):
                also(spec2, m, ctrl2)

    judged = primary.assess(opts["yf"])
    deflection, deflection_warnings = primary.deflection()
    m = primary.metrics()
    reg = ctrl.regulator
    exo = spec.exosystem
    lqr_k = ctrl.lqr.K[0]
    summary = {
        "status": judged["status"],
        "reason": judged["reason"],
        "reason_codes": judged["reason_codes"],
        "convergence": {k: v for k, v in judged.items() if k not in ("status", "reason", "reason_codes")},
        "problem": "path",
        "source": str(source),
        "model": model,
        "output": spec.output,
        "output_note": "tip angle y/(r+L) [rad] (the paper's yf = pi/8 is an angle)" if spec.output == "tip_angle"
        else spec.output,
        "state_order": list(arm.state_names),
        "speed": spec.speed,
        "timing": spec.timing.params(),
        "duration": spec.duration,
        "exosystem": {"name": exo.name, "S": exo.S, "Q": exo.Q, "omega0": exo.omega0, "gamma0": exo.gamma0,
                      "eigenvalues": _pairs(exo.eigenvalues), "skew_symmetric": exo.skew_symmetric,
                      "bounded": exo.bounded},
        "lqr_gain": lqr_k,
        # the printed gain (30) exists only for the one-element arm: None for other arms
        "lqr_gain_eq30": EQ30_GAIN[0] if lqr_k.size == EQ30_GAIN.shape[1] else None,
        "lqr_gain_rel_diff_eq30": (lqr_k - EQ30_GAIN[0]) / np.abs(EQ30_GAIN[0]) if lqr_k.size == EQ30_GAIN.shape[1]
        else None,
        "lqr_weights": {"name": ctrl.lqr.weights.name, "Q": ctrl.lqr.weights.Q, "R": ctrl.lqr.weights.R,
                        "N": ctrl.lqr.weights.N},
        "gain_comparison": gain_comparison(arm, lqr_k),
        "gain_source": spec.gain,
        "applied_gain": ctrl.K[0],
        "closed_loop_poles": _pairs(ctrl.closed_loop_poles),
        "regulator": {"speed": reg.speed, "Pi": reg.Pi, "Gamma": reg.Gamma, "L": ctrl.L, "norm_L":
                      float(np.linalg.norm(ctrl.L)), "condition": reg.condition, "residual": reg.residual,
                      "torque_step_L_omega0": float((ctrl.L @ exo.omega0)[0])},
        "singular_speeds": [s.speed for s in ctrl.singular_speeds],
        "singular_speed_details": [s.as_dict() for s in ctrl.singular_speeds],
        "conditioning": report,
        "schedule": None if ctrl.schedule is None else {
            "interval": list(ctrl.schedule.interval), "degree": ctrl.schedule.degree,
            "accuracy": ctrl.schedule.accuracy, "n_check": ctrl.schedule.n_check,
            "max_residual": ctrl.schedule.max_residual, "max_condition": ctrl.schedule.max_condition},
        **{k: m[k] for k in ("peak_torque", "peak_torque_time", "initial_torque", "final_tracking_error",
                             "max_tracking_error", "rms_tracking_error", "final_deformation", "max_deformation",
                             "residual_vibration", "residual_window_s")},
        **deflection,
        "samples": int(primary.t.size),
        "sample_rate": spec.sample_rate,
        "design_wall_time_s": design_s,
        "simulation_wall_time_s": primary.wall_time_s,
        "simulator": opts["simulator"],
        "backend": primary.backend,
        "comparison": [{**r.metrics(), "backend": r.backend} for r in runs],
        "comparison_skipped": skipped,
        "warnings": [],
    }
    add_warning(summary, *deflection_warnings)
    for r in runs[1:]:  # the comparison runs leave the small-deflection model too (the speed-assigned step)
        add_warning(summary, *(f"comparison run ({r.spec.timing.kind} law, {r.model} model): {w}"
                               for w in r.deflection()[1]))
    add_warning(summary, *(f"comparison run ({d['timing_law']} law, {d['model']} model) diverged: {d['reason']}"
                           for d in skipped if d.get("status") == Status.DIVERGED))

    def figures(d: Path) -> None:
        write_figures(d, primary, runs, report, ctrl.schedule)

    req = opts["evaluate"]
    extra = run_evaluation(req, ctrl, summary, {} if req is None else {
        "kind": "path following (the internal-model law sampled, on the design model's state)",
        "observer": req.plant.sensing.observer, "process_noise": req.plant.sensing.process_noise}, planning_arm=arm,
        loop_gain=ctrl.K)
    return SolveOutput(summary=summary, columns=primary.columns(), figures=figures, extra_tables=extra)
