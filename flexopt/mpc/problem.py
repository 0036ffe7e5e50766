"""The ``[mpc]`` problem kind of ``flexopt solve``: MPC on the path speed, against the smooth baseline.

The file carries a ``[path]`` table (read by :func:`flexopt.pathfollow.problem.read_path_problem`:
path, ``speed`` = v_d, ``duration``, ``model``, LQR; its ``[path.timing]`` is the *baseline* timing
law, simulated in the same run; its ``simulator`` is the route of every simulation of the run, the
MPC's sample intervals included) and an ``[mpc]`` table (every key checked, errors name it)::

    [mpc]
    umax = 0.2              # torque limit [N m], > 0
    vmax = 2.2              # largest gamma_dot, 0 < vmax <= (1 - singular_margin) * first singular speed, >= v_d
    amax = 50.0             # largest |gamma_ddot| [1/s^2], > 0
    speed_target = 2.2      # the speed the cost w_speed (gamma_dot - speed_target)^2 pulls towards,
                            # 0 < speed_target <= vmax; default the path's v_d ([path] speed)
    horizon = 0.16          # [s], > 0 and >= one period of the slowest flexible mode (0.128 s)
    sample_time = 0.01      # MPC sample [s]
    subdivisions = 5        # prediction points per sample (torque constrained every sample_time/subdivisions)
    torque_margin = 0.02    # relative tightening of umax inside the MPC (inter-point ripple, nonlinear plant)
    singular_margin = 0.05  # clearance band kept below the first singular speed
    output_rate = 2000.0    # inner-loop output rate [Hz] (>= 1000); the limit is checked there
    path_end_tol = 1e-3     # path end: y_d(gamma) within path_end_tol*|yf| of yf from then on
    reference = true        # also solve the IPOPT form on every state (timing, first-move difference)
    both_models = true      # also run the other plant model than [path].model
    qp_solver = "daqp"      # fast form's QP solver: "daqp" (dual active set, DAQP) or "osqp"
    robust = "none"         # or "disturbance": the fast form holds umax against a mismatch estimate
    robust_margin = 0.06    # with robust: margin at the first prediction point [fraction of umax]
    robust_growth = 0.25    # with robust: what the margin grows by up to the horizon's end [umax]
    robust_rate = 5.0       # with robust: largest change of the first move from the last [1/s^2]
    robust_move_weight = 0.5  # with robust: cost Ts*w*(a_i - a_{i-1})^2 on the moves' changes, >= 0
    robust_gain = 1.0       # with robust: update gain of the mismatch estimate, (0, 1]; 1 = unfiltered
    actuator_lag_hz = 200.0 # optional: the fast form predicts the inner law held at inner_rate_hz through
    inner_rate_hz = 1000.0  # this first-order amplifier lag (both or neither; default: continuous, lag-free)
    baselines = false       # also the fastest smooth law within umax and the offline optimum
                            # (flexopt.mpc.baselines; summary key "baselines"; a few s more)
    compare_robust = false  # also run the robust fast form (robust = "disturbance", the robust_* keys
                            # above) on every model and the [evaluate] plant (summary "robust_comparison")
    compare_lag_aware = false  # with compare_robust and an [evaluate] amplifier bandwidth: also the robust
                            # fast form predicting through that lag, on the [evaluate] plant with
                            # observer "kalman_lag" (robust_comparison.evaluation_lag_aware)
    [mpc.weights]           # error = 100.0, speed = 1.0, accel = 1e-3
    [mpc.daqp]              # DAQP settings passed through (iter_limit, primal_tol, ...; names checked)
    [mpc.osqp]              # OSQP settings passed through (eps_abs, eps_rel, max_iter, ...)
    [mpc.ipopt]             # IPOPT options passed through (tol, max_iter, ...)

    [evaluate]              # optional: the MPC on an evaluation plant (flexopt.evaluate.problem):
                            # gamma_ddot decided every sample_time, the inner law and the observer
                            # at [evaluate.sensing].rate_hz (which must divide sample_time)

``summary.json`` reports ``max_deflection_m`` and ``deflection_ratio`` (over the link length) of
the primary run, with a ``warnings`` entry above 5 % (:mod:`flexopt.validity`); every entry of
``runs`` carries them too. When the primary MPC run's simulation diverges or leaves the model's
domain, the summary has status ``diverged`` (``message`` with the time and the state,
``diverged_at_s``, ``diverged_state``) and the exit code is 4; a diverging baseline or other-model
run is left out (its keys ``null``, ``runs[model]`` says ``diverged``) with a ``warnings`` entry.

With ``baselines = true`` the summary gains ``baselines`` (:func:`baselines_summary`): per model the
smooth law at the file's ``k`` and the fastest smooth law within ``umax`` (``smooth_fastest``), the
offline optimum (IPOPT on the linear design model over the whole motion) replayed through the
plant, and the MPC itself, each with ``max_torque``, ``time_over_limit_s``, ``path_end_time_s`` and
``status``; ``offline_optimum`` its NLP figures (IPOPT word, iterations, solve time, the warm starts'
arrival times); ``mpc_gap_to_optimum`` the MPC's relative gap in path end time on each model;
``kinematic_lower_bound_s`` the bound any timing law obeys; ``offline_optimum_variants`` the same
NLP at the MPC's tightened torque bound and with ``gamma_dot <= v_d`` (arrival times on the linear
design model; ``speed_at_most_target`` with ``gamma_dot <=`` the MPC's ``speed_target`` when it lies
below ``vmax`` and differs from ``v_d``), which split the MPC's gap into the margin, the speed its cost
asks for, and the rest. The comparison is at equal top speed (``comparison``): the fastest smooth law
aims at the MPC's speed target (``smooth_fastest.speed``), the file's smooth law at ``v_d``, the
offline optimum keeps ``0 <= gamma_dot <= vmax`` as the MPC does; ``speed`` (v_d), ``speed_target``
and ``vmax`` are repeated there. With ``compare_robust = true`` too, every model's entry also has
``mpc_robust`` and ``mpc_robust_gap_to_optimum`` (:func:`add_robust_gaps`).

With ``compare_robust = true`` (and ``robust = "none"``, so that the file's MPC is the nominal one)
the summary gains ``robust_comparison`` (:func:`robust_comparison`): the same design's fast form
with ``robust = "disturbance"``, aiming at ``min(speed_target, v_d)`` (``speed_target`` there: the
robust option's margins are measured at ``v_d``, :func:`robust_speed_target`), run on every model
(``max_torque``, ``torque_limit_held``, ``time_over_limit_s``, ``path_end_time_s``, ``n_softened``,
``n_fallback``, ``status``; a diverging
run: ``status`` and ``message``) and, with an ``[evaluate]`` table, on the evaluation plant
(``evaluation``: ``peak_command``, ``saturated_time_s``, ``path_end_time_s``, ``mpc_n_softened``,
``status``).

With ``compare_lag_aware = true`` too (it needs ``compare_robust = true`` and an ``[evaluate]`` table whose
actuator has a ``bandwidth_hz``), ``robust_comparison`` gains ``evaluation_lag_aware``: the robust fast
form predicting the inner law held at the control rate through the amplifier's lag
(``actuator_lag_hz`` = ``[evaluate.actuator] bandwidth_hz``, ``inner_rate_hz`` = ``[evaluate.sensing]
rate_hz``) with the margins of :data:`LAG_AWARE_ROBUST_MARGINS`, on the same evaluation plant with
``observer = "kalman_lag"`` (the filter that knows the lag, whose lag state the MPC starts from): the
keys of ``evaluation`` plus ``loop_spectral_radius`` (the linear sampled loop with that filter), and the
choices (``observer``, ``actuator_lag_hz``, ``inner_rate_hz``, ``robust_margin``, ``robust_growth``).
A key rather than automatic with ``compare_robust``: the run uses another observer than the file's
``[evaluate.sensing]`` asks for, which a file should say, and files without the key keep their summaries
(it adds a second prediction model and evaluation run: ~0.6 s on the showcase).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from flexopt.errors import InvalidInputError, SimulationDivergedError, SolverError
from flexopt.evaluate.design import run_design
from flexopt.evaluate.observer import sampled_loop_spectral_radius
from flexopt.evaluate.problem import run_evaluation
from flexopt.io.problem import TableReader
from flexopt.io.results import SolveOutput, diverged_output
from flexopt.mpc import baselines as mpc_baselines
from flexopt.mpc.closedloop import crossing_time, run_mpc, time_over
from flexopt.mpc.design import design_mpc
from flexopt.mpc.fast import FastMPC
from flexopt.mpc.plots import write_figures
from flexopt.mpc.reference import ReferenceMPC
from flexopt.mpc.sampled import MPCSampled
from flexopt.mpc.spec import (QP_SOLVER_NAMES, ROBUST_GAIN, ROBUST_GROWTH, ROBUST_MARGIN, ROBUST_MOVE_WEIGHT,
                              ROBUST_NAMES, ROBUST_RATE, MPCSpec, MPCWeights)
from flexopt.pathfollow.problem import read_path_problem
from flexopt.pathfollow.compiled import simulate as simulate_path
from flexopt.status import Status
from flexopt.validity import add_warning

__all__ = ["run", "read_mpc_problem", "baselines_summary", "robust_comparison", "robust_speed_target",
           "add_robust_gaps", "LAG_AWARE_ROBUST_MARGINS"]

#: length of the offline optimum's plan beyond the MPC's path end (it must contain the optimum's
#: path end; the torque is constrained over all of it, the plan's last sample is 0)
OFFLINE_PLAN_MARGIN_S = 0.09

#: the robust option's margins with the lag-aware prediction (``compare_lag_aware``): ``robust_margin``
#: 0.03 and ``robust_growth`` 0.1 instead of the defaults (0.06 / 0.25, measured for the lag-blind
#: prediction). With ``"kalman_lag"`` they hold umax on the 64 draws of ``draw_samples(64, 0)`` and the
#: nominal arm (0 of 65 over 1.001 umax, worst 0.9851 on the 1 % damping plant, 0.9930 on the Monte
#: Carlo lab; ``draw_samples(64, 1)``: 0 of 65, worst 0.9551 / 0.9617; the showcase's plant with its
#: noise: 0 of 65, worst 0.9858) and end the path at 0.3334 s on the nominal arm, earlier than the
#: lag-free robust MPC with ``"kalman"`` (0.3356 s); the defaults with the lag-aware prediction end at
#: 0.3479 s; docs/design-notes.md §9
LAG_AWARE_ROBUST_MARGINS = {"robust_margin": 0.03, "robust_growth": 0.1}

_SPEC_FIELDS = {"umax", "vmax", "amax", "horizon", "sample_time", "subdivisions", "torque_margin",
                "singular_margin", "weights", "osqp", "ipopt", "qp_solver", "daqp", "robust", "robust_margin",
                "robust_growth", "robust_rate", "robust_gain", "robust_move_weight", "speed_target",
                "actuator_lag_hz", "inner_rate_hz"}


def _prefixed(exc: InvalidInputError) -> InvalidInputError:
    head = exc.field.split(".")[0].split(" ")[0]
    if exc.field.startswith(("mpc.", "path.")):
        return exc
    prefix = "mpc" if head in _SPEC_FIELDS else "path"
    return InvalidInputError(f"{prefix}.{exc.field}", exc.message)


def _passthrough(t: TableReader | None, raw: dict) -> dict:
    if t is None:
        return {}
    out = {}
    for k, v in raw.items():
        if isinstance(v, bool):
            out[k] = t.boolean(k)
        elif isinstance(v, int):
            out[k] = t.integer(k)
        elif isinstance(v, float):
            out[k] = t.number(k)
        elif isinstance(v, str):
            out[k] = t.string(k)
        else:
            raise InvalidInputError(t.key(k), f"solver options must be numbers, booleans or strings, got {v!r}")
    t.finish()
    return out


def read_mpc_problem(doc: dict):
    """Parse ``[path]`` (+ ``[arm]``) and ``[mpc]``.

    Returns
    -------
    (path_spec, mpc_spec, arm, model, options)
    """
    path_doc = {k: v for k, v in doc.items() if k != "mpc"}
    path_spec, arm, model, path_opts = read_path_problem(path_doc)
    raw = doc.get("mpc", {})
    t = TableReader(raw, "mpc")
    try:
        w = t.table("weights", None)
        weights = MPCWeights() if w is None else MPCWeights(
            error=w.number("error", 100.0, nonnegative=True), speed=w.number("speed", 1.0, nonnegative=True),
            accel=w.number("accel", 1e-3, positive=True))
        if w is not None:
            w.finish()
        spec = MPCSpec(
            umax=t.number("umax", positive=True),
            vmax=t.number("vmax", positive=True),
            amax=t.number("amax", positive=True),
            horizon=t.number("horizon", 0.16, positive=True),
            sample_time=t.number("sample_time", 0.01, positive=True),
            subdivisions=t.integer("subdivisions", 5, minimum=1),
            torque_margin=t.number("torque_margin", 0.02, nonnegative=True, maximum=0.5),
            singular_margin=t.number("singular_margin", 0.05, positive=True, maximum=0.99),
            weights=weights,
            osqp=_passthrough(t.table("osqp", None), raw.get("osqp", {})),
            ipopt=_passthrough(t.table("ipopt", None), raw.get("ipopt", {})),
            qp_solver=t.string("qp_solver", "daqp", choices=QP_SOLVER_NAMES),
            daqp=_passthrough(t.table("daqp", None), raw.get("daqp", {})),
            robust=t.string("robust", "none", choices=ROBUST_NAMES),
            robust_margin=t.number("robust_margin", ROBUST_MARGIN, nonnegative=True, maximum=0.5),
            robust_growth=t.number("robust_growth", ROBUST_GROWTH, nonnegative=True, maximum=0.5),
            robust_rate=t.number("robust_rate", ROBUST_RATE, positive=True),
            robust_gain=t.number("robust_gain", ROBUST_GAIN, positive=True, maximum=1.0),
            robust_move_weight=t.number("robust_move_weight", ROBUST_MOVE_WEIGHT, nonnegative=True),
            speed_target=t.number("speed_target", None, positive=True),
            actuator_lag_hz=t.number("actuator_lag_hz", None, positive=True),
            inner_rate_hz=t.number("inner_rate_hz", None, positive=True),
        )
        opts = {"output_rate": t.number("output_rate", 2000.0, minimum=1000.0),
                "path_end_tol": t.number("path_end_tol", 1e-3, positive=True, maximum=0.5),
                "reference": t.boolean("reference", True),
                "both_models": t.boolean("both_models", True),
                "baselines": t.boolean("baselines", False),
                "compare_robust": t.boolean("compare_robust", False),
                "compare_lag_aware": t.boolean("compare_lag_aware", False)}
        t.finish()
    except InvalidInputError as exc:
        raise _prefixed(exc) from None
    if opts["compare_robust"] and spec.robust != "none":
        raise InvalidInputError("mpc.compare_robust", "compares the nominal MPC with the robust one: set robust = "
                                f"\"none\" (got {spec.robust!r}) or compare_robust = false")
    opts["yf"] = doc["path"].get("yf") if isinstance(doc.get("path"), dict) else None
    opts["simulator"] = path_opts["simulator"]
    req = opts["evaluate"] = path_opts["evaluate"]
    if req is not None:  # the MPC decides at its own sample: whole control periods of the evaluation loop
        periods = spec.sample_time * req.plant.sensing.rate_hz
        if abs(periods - round(periods)) > 1e-9 * periods or round(periods) < 1:
            raise InvalidInputError("evaluate.sensing.rate_hz", f"must make mpc.sample_time = {spec.sample_time:g} s a "
                                    f"whole number of control periods, got {req.plant.sensing.rate_hz:g} Hz "
                                    f"({periods:.6g} periods)")
    opts["lag_aware"] = _lag_aware_fields(spec, opts, req)
    return path_spec, spec, arm, model, opts


def _lag_aware_fields(spec: MPCSpec, opts: dict, req) -> dict | None:
    """The spec fields of the lag-aware robust run (``compare_lag_aware``), checked; None when it is off."""
    if not opts["compare_lag_aware"]:
        return None
    field = "mpc.compare_lag_aware"
    if not opts["compare_robust"]:
        raise InvalidInputError(field, "adds a run to the robust comparison: set compare_robust = true too, or "
                                       "compare_lag_aware = false")
    if req is None or req.plant.actuator.bandwidth_hz is None:
        raise InvalidInputError(field, "predicts through the evaluation plant's amplifier lag: it needs an "
                                       "[evaluate] table with [evaluate.actuator] bandwidth_hz (got "
                                       f"{'no [evaluate] table' if req is None else 'no bandwidth_hz'}); add it, "
                                       "or set compare_lag_aware = false")
    fields = {"actuator_lag_hz": float(req.plant.actuator.bandwidth_hz),
              "inner_rate_hz": float(req.plant.sensing.rate_hz), **LAG_AWARE_ROBUST_MARGINS}
    try:
        dataclasses.replace(spec, robust="disturbance", **fields)
    except InvalidInputError as exc:
        raise InvalidInputError(field, f"the lag-aware prediction at the evaluation plant's bandwidth "
                                       f"{fields['actuator_lag_hz']:g} Hz and control rate "
                                       f"{fields['inner_rate_hz']:g} Hz is refused ({exc.field}: {exc.message}); "
                                       "change [evaluate], or set compare_lag_aware = false") from None
    return fields


def run(doc: dict, source: Path) -> SolveOutput:
    """``flexopt solve`` entry point for an ``[mpc]`` problem (keys in the module docstring)."""
    path_spec, spec, arm, model, opts = read_mpc_problem(doc)
    t0 = time.perf_counter()
    try:
        design = design_mpc(path_spec, spec, arm)
    except InvalidInputError as exc:
        raise _prefixed(exc) from None
    fast = FastMPC(design)
    reference = ReferenceMPC(design) if opts["reference"] else None
    build_s = time.perf_counter() - t0
    exo = path_spec.exosystem
    y_final = float(opts["yf"]) if opts["yf"] is not None else float(exo.y_d([exo.gamma0 + 1e3])[0, 0])
    models = [model] + ([m for m in ("linear", "nonlinear") if m != model] if opts["both_models"] else [])
    runs, baselines = {}, {}
    # plan at rest (the RTI linearisation around a zero plan is degenerate there), computed once
    initial_plan = (reference if reference is not None else ReferenceMPC(design)).plan_at_rest()
    diverged = []  # runs other than the primary MPC run that diverged: left out, with a warning
    for i, m in enumerate(models):
        try:
            runs[m] = run_mpc(design, path_spec.duration, m, fast=fast, reference=reference if i == 0 else None,
                              initial_plan=initial_plan, output_rate=opts["output_rate"], y_final=y_final,
                              path_end_tol=opts["path_end_tol"], simulator=opts["simulator"])
        except SimulationDivergedError as exc:
            if i == 0:
                return diverged_output(exc, {"problem": "mpc", "source": str(source), "model": model,
                                             "torque_limit": spec.umax, "speed": path_spec.speed,
                                             "duration": path_spec.duration})
            diverged.append(("MPC", m, exc))
        try:
            # the file's timing law through the plant, on [path].simulator's route (compiled by default)
            baselines[m] = simulate_path(path_spec, arm, m, controller=design.baseline, simulator=opts["simulator"])
        except SimulationDivergedError as exc:
            baselines[m] = None
            diverged.append(("baseline", m, exc))
    primary, base = runs[model], baselines[model]
    pm = primary.metrics()
    deflection, deflection_warnings = primary.deflection()
    b_end = None if base is None else crossing_time(base.t, base.gamma, primary.gamma_end)
    end = primary.path_end_time
    # the run's status: the loop always completes (failed steps fall back and are counted in
    # n_fallback / step_statuses); "optimal" only when no step fell back and the run met its spec
    met = pm["torque_limit_held"] and end is not None
    status = Status.OPTIMAL if (met and primary.status.ok and primary.status == Status.OPTIMAL) else Status.INACCURATE

    def per_model(m):
        if m not in runs:
            return {"model": m, "status": Status.DIVERGED,
                    "message": next(str(e) for kind, mm, e in diverged if kind == "MPC" and mm == m)}
        r, b = runs[m].metrics(), baselines[m]
        # the integrator the closed loop actually ran on ("+scipy..." when an interval was rerun there)
        r.update({"backend": runs[m].backend, "integration_time_s": runs[m].integration_time_s,
                  "baseline_backend": None if b is None else b.backend})
        if b is None:
            r.update(dict.fromkeys(("baseline_max_torque", "baseline_time_over_limit_s", "baseline_path_end_time_s",
                                    "baseline_final_tracking_error")))
            r["baseline_status"] = Status.DIVERGED
            return r
        r.update({"baseline_max_torque": b.peak_torque, "baseline_time_over_limit_s": time_over(b.t, b.tau, spec.umax),
                  "baseline_path_end_time_s": crossing_time(b.t, b.gamma, runs[m].gamma_end),
                  "baseline_final_tracking_error": b.final_tracking_error})
        return r

    def of_base(fn):
        return None if base is None else fn(base)

    summary = {
        "status": status,
        "problem": "mpc",
        "source": str(source),
        "model": model,
        "simulator": opts["simulator"],
        "torque_limit": spec.umax,
        "torque_bound_in_mpc": spec.torque_bound,
        "max_torque": pm["max_torque"],
        "torque_limit_held": pm["torque_limit_held"],
        "time_over_limit_s": pm["time_over_limit_s"],
        "baseline": {"timing": path_spec.timing.params()},
        "baseline_max_torque": of_base(lambda b: b.peak_torque),
        "baseline_time_over_limit_s": of_base(lambda b: time_over(b.t, b.tau, spec.umax)),
        "baseline_time_over_110pct_limit_s": of_base(lambda b: time_over(b.t, b.tau, 1.1 * spec.umax)),
        "path_end_definition": f"first time gamma >= gamma_end, where |y_d(gamma) - yf| <= {opts['path_end_tol']:g}*|yf| "
                               "for all gamma >= gamma_end",
        "gamma_end": primary.gamma_end,
        "path_end_time_s": end,
        "baseline_path_end_time_s": b_end,
        "path_end_delay_s": None if end is None or b_end is None else end - b_end,
        "final_tracking_error": pm["final_tracking_error"],
        "baseline_final_tracking_error": of_base(lambda b: b.final_tracking_error),
        "max_tracking_error": pm["max_tracking_error"],
        "speed": path_spec.speed,
        "speed_target": design.speed_target,
        "vmax": spec.vmax,
        "vmax_rule": f"vmax <= (1 - singular_margin) * first singular speed = {(1 - spec.singular_margin):g} * "
                     f"{design.first_singular_speed:.6g}",
        "first_singular_speed": design.first_singular_speed,
        "gamma_dot_max": pm["gamma_dot_max"],
        "gamma_dot_min": pm["gamma_dot_min"],
        "amax": spec.amax,
        "horizon_s": spec.n_steps * spec.sample_time,
        "horizon_steps": spec.n_steps,
        "sample_time_s": spec.sample_time,
        "prediction_step_s": spec.fine_step,
        "slowest_mode_period_s": design.mode_period,
        "step_time_median_s": pm["step_time_median_s"],
        "step_time_p99_s": pm["step_time_p99_s"],
        "qp_time_median_s": pm["qp_time_median_s"],
        "share_outside_qp": pm["share_outside_qp"],
        "reference_step_time_median_s": pm.get("reference_step_time_median_s"),
        "reference_to_fast_ratio": pm.get("reference_to_fast_ratio"),
        "first_move_max_diff": pm.get("first_move_max_diff"),
        "first_move_median_diff": pm.get("first_move_median_diff"),
        "first_move_max_diff_rel_amax": pm.get("first_move_max_diff_rel_amax"),
        "first_move_p95_diff": pm.get("first_move_p95_diff"),
        "first_move_max_diff_step": pm.get("first_move_max_diff_step"),
        "first_move_max_diff_softened": pm.get("first_move_max_diff_softened"),
        "first_move_max_diff_unsoftened": pm.get("first_move_max_diff_unsoftened"),
        "n_fallback": pm["n_fallback"],
        "n_softened": pm["n_softened"],
        "max_torque_slack": pm["max_torque_slack"],
        "step_statuses": pm["step_statuses"],
        "qp_solver": fast.backend,
        "qp_time_p99_s": pm["qp_time_p99_s"],
        "torque_margin": spec.torque_margin,
        "robust": spec.robust,
        "schedule": {"interval": list(design.schedule.interval), "degree": design.schedule.degree,
                     "accuracy": design.schedule.accuracy},
        "prediction_schedule": {"form": "rational P(v)/d(v)", "degree": list(design.model.rational.degree),
                                "accuracy": design.model.rational.accuracy},
        "prediction_kernel": design.model.kernel,
        "omega_fit_error": design.model.omega_fit_error,
        "build_time_s": build_s,
        "reference_build_time_s": None if reference is None else reference.build_time_s,
        "solver_setups": fast.n_setups,
        **deflection,
        "runs": {m: per_model(m) for m in models},
        "warnings": [],
    }
    if opts["baselines"]:
        summary["baselines"] = baselines_summary(design, runs, baselines, y_final, opts)
    add_warning(summary, *deflection_warnings)
    add_warning(summary, *(f"{kind} run on the {m} model diverged (left out): {exc}" for kind, m, exc in diverged))

    def figures(d: Path) -> None:
        write_figures(d, primary, base)

    if base is None:
        add_warning(summary, "no figures: they compare the MPC with the baseline, whose simulation diverged")
    req = opts["evaluate"]
    sampled = None if req is None else MPCSampled(design, fast, initial_plan, y_final=y_final,
                                                  path_end_tol=opts["path_end_tol"])
    if opts["compare_robust"]:
        summary["robust_comparison"] = robust_comparison(design, models, initial_plan, y_final, opts, arm, path_spec)
        if "baselines" in summary:
            add_robust_gaps(summary["baselines"], summary["robust_comparison"])
    extra = run_evaluation(req, sampled, summary, {} if req is None else {
        "kind": "MPC on gamma_ddot at its sample time, the internal-model law sampled at the control rate "
                "on the design model's state",
        "mpc_sample_time_s": spec.sample_time, "qp_solver": fast.backend,
        "observer": req.plant.sensing.observer, "process_noise": req.plant.sensing.process_noise}, planning_arm=arm,
        loop_gain=design.K)
    return SolveOutput(summary=summary, columns=primary.columns(), figures=figures if base is not None else None,
                       extra_tables=extra)


def robust_speed_target(design) -> float | None:
    """The speed target of the robust form in :func:`robust_comparison`: ``design.robust_speed_target``
    (:func:`flexopt.mpc.design.robust_target`: ``min(speed_target, v_d)``, None when that is ``v_d``)."""
    return design.robust_speed_target


def robust_comparison(design, models, initial_plan, y_final: float, opts: dict, arm, path_spec) -> dict:
    """The robust fast form (``robust = "disturbance"``) of the same design on every model and, when
    the file has an ``[evaluate]`` table, on its evaluation plant (keys in the module docstring); it
    aims at :func:`robust_speed_target` (``speed_target`` in the result), from its own plan at rest when
    that differs from the design's target (``initial_plan`` otherwise)."""
    target = robust_speed_target(design)
    if (design.speed if target is None else target) != design.speed_target:
        design = design.with_speed_target(target)
        initial_plan = ReferenceMPC(design).plan_at_rest()
    robust = FastMPC(design, robust="disturbance")
    out: dict = {"robust": robust.robust, "speed_target": design.speed_target}
    for m in models:
        try:
            r = run_mpc(design, path_spec.duration, m, fast=robust, initial_plan=initial_plan,
                        output_rate=opts["output_rate"], y_final=y_final, path_end_tol=opts["path_end_tol"],
                        simulator=opts.get("simulator", "compiled"))
        except SimulationDivergedError as exc:
            out[m] = {"status": exc.status, "message": str(exc)}
            continue
        rm = r.metrics()
        out[m] = {"max_torque": rm["max_torque"], "torque_limit_held": rm["torque_limit_held"],
                  "time_over_limit_s": rm["time_over_limit_s"], "path_end_time_s": r.path_end_time,
                  "n_softened": rm["n_softened"], "n_fallback": rm["n_fallback"], "status": r.status}
    req = opts["evaluate"]
    if req is not None:
        out["evaluation"] = _sampled_evaluation(design, robust, initial_plan, req.plant, y_final, opts, arm)
        if opts.get("lag_aware"):
            out["evaluation_lag_aware"] = _lag_aware_evaluation(design, initial_plan, y_final, opts, arm)
    return out


def _lag_aware_evaluation(design, initial_plan, y_final: float, opts: dict, arm) -> dict:
    """The robust fast form predicting through the amplifier lag (``opts["lag_aware"]``) on the
    ``[evaluate]`` plant with ``observer = "kalman_lag"`` (``robust_comparison.evaluation_lag_aware``).

    The plan at rest is ``initial_plan``: it comes from the reference (IPOPT) form, which is lag-free
    and has no robust margins, so the lag and margin fields do not change it."""
    fields, req = opts["lag_aware"], opts["evaluate"]
    lag_design = design_mpc(design.path_spec, dataclasses.replace(design.spec, **fields), design.arm)
    plant = dataclasses.replace(req.plant, sensing=dataclasses.replace(req.plant.sensing, observer="kalman_lag"))
    entry = {"observer": "kalman_lag", **fields}
    entry["loop_spectral_radius"] = sampled_loop_spectral_radius(plant.arm, arm, lag_design.K, plant.sensing,
                                                                 plant.actuator)
    entry.update(_sampled_evaluation(lag_design, FastMPC(lag_design, robust="disturbance"), initial_plan, plant,
                                     y_final, opts, arm))
    return entry


def _sampled_evaluation(design, fast, initial_plan, plant, y_final: float, opts: dict, arm) -> dict:
    """The MPC ``fast`` sampled on ``plant`` over the ``[evaluate]`` request's duration and windows:
    ``peak_command``, ``saturated_time_s``, ``path_end_time_s``, ``mpc_n_softened``, ``status``
    (a diverging run: ``status`` and ``message``)."""
    req = opts["evaluate"]
    sampled = MPCSampled(design, fast, initial_plan, y_final=y_final, path_end_tol=opts["path_end_tol"])
    try:
        ev = run_design(sampled, plant, req.duration, window_s=req.window_s, settle_band_m=req.settle_band_m,
                        planning_arm=arm)
    except SimulationDivergedError as exc:
        return {"status": exc.status, "message": str(exc)}
    return {k: ev.metrics.get(k) for k in ("peak_command", "saturated_time_s", "path_end_time_s", "mpc_n_softened",
                                           "status")}


def add_robust_gaps(baselines: dict, comparison: dict) -> None:
    """Put the robust MPC of ``comparison`` (:func:`robust_comparison`) beside the nominal one in
    ``baselines`` (:func:`baselines_summary`), per model: ``mpc_robust`` (``speed_target``, ``max_torque``,
    ``time_over_limit_s``, ``path_end_time_s``, ``status``) and ``mpc_robust_gap_to_optimum`` (relative to
    the replayed offline optimum on that model; None when either path end is missing); ``comparison``
    says the robust MPC's speed target."""
    target = comparison.get("speed_target")
    if target is not None and baselines.get("comparison"):
        baselines["comparison"] += (f"; the robust MPC aims at {target:g} (min(speed_target, v_d): the robust "
                                    "option's margins are measured at v_d)")
    for m, entry in baselines.get("models", {}).items():
        r = comparison.get(m)
        if not isinstance(r, dict) or "max_torque" not in r:
            continue
        entry["mpc_robust"] = {"kind": "MPC on gamma_ddot, robust option (fast form)",
                               "speed_target": comparison.get("speed_target"), "max_torque": r["max_torque"],
                               "time_over_limit_s": r["time_over_limit_s"], "path_end_time_s": r["path_end_time_s"],
                               "status": "within limit" if r["torque_limit_held"] else "limit broken"}
        end_r, end_opt = r["path_end_time_s"], entry["offline_optimum"]["path_end_time_s"]
        entry["mpc_robust_gap_to_optimum"] = None if end_r is None or end_opt is None else end_r / end_opt - 1.0


def baselines_summary(design, runs: dict, smooth_runs: dict, y_final: float, opts: dict) -> dict:
    """The ``baselines`` entry of ``summary.json``: the MPC against the fastest smooth law within the
    limit and against the offline optimum (:mod:`flexopt.mpc.baselines`), on each model run.

    Parameters
    ----------
    design : MPCDesign
    runs : dict of str -> MPCRun
        The MPC runs by model (``"linear"`` must be there: its plan warm-starts the offline optimum).
    smooth_runs : dict of str -> PathFollowingResult or None
        The smooth law of the problem file by model.
    y_final : float
    opts : dict
        ``output_rate``, ``path_end_tol``, ``simulator`` (the smooth law's route, default compiled).
    """
    spec, exo = design.spec, design.path_spec.exosystem
    gamma_end = next(iter(runs.values())).gamma_end
    out = {"torque_limit": spec.umax, "gamma_end": gamma_end,
           "kinematic_lower_bound_s": mpc_baselines.kinematic_lower_bound(gamma_end, exo.gamma0, spec.vmax, spec.amax),
           "speed": design.speed, "speed_target": design.speed_target, "vmax": spec.vmax,
           "comparison": f"the fastest smooth law within the limit aims at the MPC's speed target "
                         f"{design.speed_target:g} (the same top speed as the MPC's cost); the smooth law at the "
                         f"file's k at the path's v_d = {design.speed:g}; the offline optimum and the MPC keep "
                         f"0 <= gamma_dot <= vmax = {spec.vmax:g}",
           "models": {}}
    fastest = {}
    k_start = design.path_spec.timing.params().get("k", 10.0)
    for m in runs:
        # the second model's bracket starts next to the first one's (the two peaks differ by < 1 %)
        prev = next(iter(fastest.values()), None)
        fastest[m] = mpc_baselines.fastest_smooth_law(
            design, m, gamma_end=gamma_end, output_rate=max(opts["output_rate"], 2000.0),
            k_start=k_start if prev is None else prev.k, widen=2.0 if prev is None else 1.02,
            n_checks=2 if prev is None else 0, simulator=opts.get("simulator", "compiled"))
    mpc_lin = runs.get("linear")
    first = fastest[next(iter(fastest))]
    warm = {"smooth_fastest": mpc_baselines.sampled_smooth_plan(first.k, first.speed, spec.sample_time, 200)}
    ends = [r.path_end_time for r in runs.values() if r.path_end_time is not None]
    if mpc_lin is not None:
        warm = {"mpc": np.array([s.accel for s in mpc_lin.steps]), **warm}
    plan_duration = (max(ends) if ends else design.path_spec.duration) + OFFLINE_PLAN_MARGIN_S
    opt = mpc_baselines.offline_optimum(design, gamma_end=gamma_end, plan_duration=plan_duration, warm_starts=warm,
                                        subdivisions=max(1, round(spec.sample_time * opts["output_rate"])))
    out["offline_optimum"] = {
        "kind": "offline optimum: the plan with the earliest path end, IPOPT over the whole motion on the linear "
                "design model (a local optimum, from each warm start)",
        "arrival_time_s": opt.arrival_time_s, "status": opt.status, "ipopt_status": opt.ipopt_status,
        "iterations": opt.iterations, "solve_time_s": opt.solve_time_s, "build_time_s": opt.build_time_s,
        "best_start": opt.best_start, "starts": opt.starts, "max_torque_on_grid": opt.max_torque_grid,
        "plan_duration_s": opt.model.N * opt.model.Ts, "grid_step_s": opt.model.dt,
        "plan": opt.plan.tolist()}
    # where the MPC's gap comes from: the same NLP at the MPC's tightened torque bound, with gamma_dot <= v_d
    # (the path's speed, the MPC's target when speed_target is unset) and, when the target lies below vmax
    # and differs from v_d, with gamma_dot <= the target (at target = vmax it is the optimum itself, at
    # target = v_d the v_d variant); each from the optimum scaled down
    variants = {"at_mpc_torque_bound": {"umax": spec.torque_bound, "vmax": spec.vmax},
                "speed_at_most_v_d": {"umax": spec.umax, "vmax": min(design.speed, spec.vmax)}}
    if design.speed_target < spec.vmax and design.speed_target != design.speed:
        variants["speed_at_most_target"] = {"umax": spec.umax, "vmax": design.speed_target}
    out["offline_optimum_variants"] = {}
    for name, lim in variants.items():
        scale = min(lim["umax"] / spec.umax, lim["vmax"] / spec.vmax)
        try:
            var = mpc_baselines.offline_optimum(design, gamma_end=gamma_end, plan_duration=plan_duration,
                                                warm_starts={"optimum_scaled": scale * opt.plan},
                                                subdivisions=opt.model.M, **lim)
            out["offline_optimum_variants"][name] = {
                **lim, "arrival_time_s": var.arrival_time_s, "status": var.status, "ipopt_status": var.ipopt_status,
                "iterations": var.iterations, "solve_time_s": var.solve_time_s}
        except SolverError as exc:
            out["offline_optimum_variants"][name] = {**lim, "arrival_time_s": None, "status": exc.status,
                                                     "message": str(exc)}
    for m, r in runs.items():
        rep = mpc_baselines.replay_plan(design, opt.plan, m, output_rate=opts["output_rate"], y_final=y_final,
                                        path_end_tol=opts["path_end_tol"], simulator=opts.get("simulator", "compiled"))
        with np.errstate(invalid="ignore", divide="ignore"):  # a replay has no QP times (share_outside_qp)
            rm = rep.metrics()
        b = smooth_runs.get(m)
        fs = fastest[m]
        entry = {
            "smooth_file_k": None if b is None else {
                "kind": "smooth timing law of the problem file", "k": k_start, "speed": design.speed,
                "max_torque": b.peak_torque,
                "time_over_limit_s": time_over(b.t, b.tau, spec.umax),
                "path_end_time_s": crossing_time(b.t, b.gamma, gamma_end),
                "status": "within limit" if b.peak_torque <= spec.umax else "limit broken"},
            "smooth_fastest": {**fs.summary(), "status": ("within limit" if fs.point.max_torque <= spec.umax
                                                          else "limit broken") + ("" if fs.monotone else
                                                                                  ", peak not monotone in k")},
            "mpc": {"kind": "MPC on gamma_ddot (fast form)", "speed_target": design.speed_target,
                    "max_torque": r.max_torque,
                    "time_over_limit_s": time_over(r.t, r.tau, spec.umax),
                    "path_end_time_s": r.path_end_time,
                    "status": "within limit" if r.max_torque <= spec.umax else "limit broken"},
            "offline_optimum": {"kind": "offline optimum replayed through the plant", "max_torque": rm["max_torque"],
                                "time_over_limit_s": rm["time_over_limit_s"], "path_end_time_s": rm["path_end_time_s"],
                                "torque_excess_rel": rm["max_torque"] / spec.umax - 1.0,
                                "status": "within limit" if rm["max_torque"] <= spec.umax else "limit broken"},
        }
        end_mpc, end_opt = r.path_end_time, rm["path_end_time_s"]
        entry["mpc_gap_to_optimum"] = None if end_mpc is None or end_opt is None else end_mpc / end_opt - 1.0
        out["models"][m] = entry
    return out
