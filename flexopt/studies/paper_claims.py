"""The paper's comparison (§6), posed on an evaluation plant: reference tracking against path following.

The paper concludes that reference tracking (stable inversion + joint PD) "becomes passive" once
its reference reaches the final value and leaves "a permanent vibration", while path following
"still removes the external perturbation" there. Measured here on the same task, actuator and
sensing for both controllers, on the design model and on a plant that is not the design model.

* Task: the tip from rest to ``yf = -0.35`` m, 5 s runs, the torque limit the peak of the exact
  reference-tracking plan (stable inversion on the IST arm's own transfer function, tf = 2.7 s,
  ``cancellation = "finite"``, ``initial_conditions = "rest"``), computed (:func:`torque_limit`).
* Reference tracking: that plan through :func:`~flexopt.evaluate.run_design` (joint PD (22),
  Kp = 4, Kv = 0.33, on the encoder, 200 Hz rate filter).
* Path following: path (29) in metres, omega_d = 20, the LQR gain of the eq30 preset (every entry
  within 1 % of (30), not its closed loop), the smooth timing law
  ``gamma_ddot = -k (gamma_dot - v_d)`` with ``k = TIMING_K`` and the largest ``v_d`` whose
  sampled command stays under the limit on the noise-free nonlinear design model
  (:func:`fastest_speed`, bisection on ``v_d``); then run unchanged on the evaluation plant.
* MPC: the same path (29), the same LQR gain and internal-model law, with the MPC on
  ``gamma_ddot`` of :mod:`flexopt.mpc` on top (:func:`task_mpc`): ``umax`` the task's limit,
  ``v_d = 2``, ``vmax = 2.2`` (the first singular speed is 2.489; the clearance band allows 2.364),
  ``amax = 50``, the default horizon 0.16 s, 10 ms samples and weights; sampled on each plant
  (:class:`~flexopt.mpc.MPCSampled`: the MPC every 10 ms on the true or the Kalman filter's state,
  the inner law at 1 kHz) and, for the limit the MPC keeps in its own prediction, its continuous
  form on the nonlinear design model (:func:`~flexopt.mpc.run_mpc`). The choices are the MPC
  showcase's (``problems/mpc_path_following.toml``), not tuned to this task.
* Evaluation plant: the IST arm with the 16-element beam's next 4 modes, 0.5 % damping on every
  mode; saturation at the limit, a 200 Hz amplifier lag, viscous 2e-5 N m s/rad and Coulomb
  5e-5 N m hub friction; 1 kHz sampling, a 2^20-count encoder, 10 µm tip noise (seed 0); the
  path follower's state from a Kalman filter on the design model.
* After arrival: the arm at rest at ``yf`` with its tip deflected by 1 mm (the static shape of a
  tip load, :func:`~flexopt.studies.tracking_vs_path.tip_deflected`), each controller in its
  end-of-move state (see :func:`after_arrival_controllers`).
* Stability: the spectral radius of each sampled loop, linearised, on the design model and on the
  evaluation arm (:func:`~flexopt.evaluate.observer.joint_pd_loop_matrix`,
  :func:`~flexopt.evaluate.observer.state_feedback_loop_matrix`).

Definitions (every metric on the true tip): ``motion_time_s`` the time after which
``|y - yf| <= 1 % |yf|`` (3.5 mm) for good; ``settle_time_s`` the same with the runner's
0.1 mm band; ``time_over_limit_s`` the time the command spends above the task's limit (on the
design model, which does not saturate, too), ``torque_limit`` that limit; ``path_end_time_s`` and ``mpc_softened_steps`` for the
MPC (its path end, and the steps whose plan used a slack on the torque bound, ``info["softened"]``:
status ``optimal`` within the MPC's margin, ``infeasible`` beyond it);
the others are :data:`flexopt.evaluate.runner.METRICS` (final offset and residual vibration over
the last 1 s). After arrival: ``decay_time_s`` the time after which
``|y - yf| <= 10 µm`` (1 % of the deflection) for good, ``residual_after_1s_m`` the largest
``|y - yf|`` after 1 s.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from flexopt.arm import FlexibleArm
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.evaluate import (Actuator, EvaluationPlant, JointPDTracking, LabSetup, Sensing, StateFeedback, evaluate,
                              run_design)
from flexopt.evaluate.metrics import outcome_metrics, settle_time, time_above
from flexopt.evaluate.observer import joint_pd_loop_matrix, least_stable_mode, state_feedback_loop_matrix
from flexopt.evaluate.spec import COULOMB_SMOOTHING_RAD_S, DEFAULT_SETTLE_BAND_M
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.mpc import FastMPC, MPCSampled, MPCSpec, ReferenceMPC, design_mpc, run_mpc
from flexopt.pathfollow import PathSpec, SmoothTiming, decaying_step_path, design_path_controller
from flexopt.plant import TransferFunctionPlant
from flexopt.studies.tables import markdown_table, write_rows
from flexopt.studies.tracking_vs_path import tip_deflected

__all__ = ["paper_claims", "write_paper_claims", "torque_limit", "exact_plan", "fastest_speed", "evaluation_plant",
           "design_plant", "path_spec",
           "after_arrival_controllers", "task_mpc", "MPC_SPEED", "MPC_VMAX", "MPC_AMAX", "COLUMNS",
           "YF", "DURATION", "TIMING_K", "DEFLECTION_M"]

YF = -0.35
#: every run's length [s] (the plan ends at 2.7 s plus its 0.8 s stable tails; the path at ~3 s)
DURATION = 5.0
#: rate of the smooth timing law [1/s]. Bisecting v_d at k = 10, 5, 2, 1.5, 1, 0.6, 0.3 on the
#: design model gave 0.1 mm settle times of 6.9, 6.0, 4.5, 4.1, 3.7, 3.3, 3.1 s: a slower filter
#: lets a higher v_d through the limit (the torque peak comes from the path's start, where
#: d2y_d/dgamma2 is largest, while gamma_dot is still small); the small-k limit is a constant
#: path acceleration k v_d, capped by v_d below the singular speed 49.8/20 = 2.49.
TIMING_K = 0.3
#: the perturbation after arrival [m]
DEFLECTION_M = 1e-3
MOTION_BAND = 0.01  # of |yf|
DECAY_BAND = 0.01   # of the deflection
AFTER_ARRIVAL_S = 5.0
#: the MPC's requested speed, speed bound and path-acceleration bound (the MPC showcase's,
#: ``problems/mpc_path_following.toml``; vmax below the clearance band 0.95 x 2.489 of the first
#: singular speed); horizon, sample time, weights and margin are :class:`~flexopt.mpc.MPCSpec`'s defaults
MPC_SPEED, MPC_VMAX, MPC_AMAX = 2.0, 2.2, 50.0

COLUMNS = ("section", "case", "controller", "plant", "status", "motion_time_s", "settle_time_s", "final_offset_m",
           "residual_vibration_m", "saturated_time_s", "peak_torque", "peak_command", "decay_time_s",
           "residual_after_1s_m", "spectral_radius", "frequency_rad_s", "damping_ratio", "note", "time_over_limit_s", "path_end_time_s", "mpc_softened_steps", "torque_limit")

RT, PF = "reference tracking (inversion + joint PD)", "path following (internal model + LQR)"
MPC = "MPC on gamma_ddot (same path and inner law)"
#: the plant name of the MPC's continuous-law row (its prediction's assumption)
MPC_CONTINUOUS = "nonlinear design model, continuous inner law on the true state"


def exact_plan(arm: FlexibleArm | None = None, yf: float = YF):
    """The exact reference-tracking plan: stable inversion on the arm's own transfer function,
    tf = 2.7 s, finite cancellation, from rest."""
    arm = FlexibleArm() if arm is None else arm
    return stable_inversion(TransferFunctionPlant.from_arm(arm),
                            OutputPlan(tf=2.7, yf=yf, cancellation="finite", initial_conditions="rest"))


def torque_limit(plan=None) -> float:
    """The task's torque limit [N m]: the exact plan's peak ``max |tau|``."""
    return float((exact_plan() if plan is None else plan).peak_torque)


def evaluation_plant(limit: float, *, friction: float = 1.0, encoder_counts: int = 2**20, noise_scale: float = 1.0,
                     damping_ratio: float = 0.005, seed: int = 0) -> EvaluationPlant:
    """The laboratory set-up (:class:`~flexopt.evaluate.LabSetup`'s defaults): the evaluation arm
    (4 residual modes), saturation at ``limit``, a 200 Hz lag, ``friction`` x (viscous 2e-5,
    Coulomb 5e-5), 1 kHz, the encoder, ``noise_scale`` x 10 µm tip noise, the Kalman observer."""
    lab = LabSetup()
    lab = lab.replace(damping_ratio=damping_ratio, viscous=lab.viscous * friction, coulomb=lab.coulomb * friction,
                      encoder_counts=encoder_counts, tip_noise_m=lab.tip_noise_m * noise_scale, seed=seed)
    return lab.plant(FlexibleArm(), torque_limit=limit)


def design_plant(arm: FlexibleArm) -> EvaluationPlant:
    """The nonlinear design model, ideal actuator, exact encoder, the true state, 1 kHz."""
    return EvaluationPlant(arm, Actuator(), Sensing(1000.0), "nonlinear")


def path_spec(speed: float, k: float = TIMING_K, yf: float = YF) -> PathSpec:
    """Path (29) in metres (omega_d = 20), the smooth timing law, the LQR gain of the eq30 preset
    (entries within 1 % of (30))."""
    return PathSpec(exosystem=decaying_step_path(yf, 20.0), timing=SmoothTiming(speed=speed, k=k), lqr="eq30",
                    duration=DURATION, output="tip")


def task_mpc(limit: float, arm: FlexibleArm | None = None):
    """The MPC on the path speed for the task: path following's path, gain and inner law
    (:func:`path_spec` at ``v_d = MPC_SPEED``), ``umax = limit``, ``vmax = MPC_VMAX``,
    ``amax = MPC_AMAX``, the rest :class:`~flexopt.mpc.MPCSpec`'s defaults; ``(design, first plan)``,
    the first plan the IPOPT reference form's at rest (as the problem files do)."""
    arm = FlexibleArm() if arm is None else arm
    ps = path_spec(MPC_SPEED)
    design = design_mpc(ps, MPCSpec(umax=limit, vmax=MPC_VMAX, amax=MPC_AMAX), arm)
    return design, ReferenceMPC(design).plan_at_rest()


def fastest_speed(limit: float, arm: FlexibleArm | None = None, *, k: float = TIMING_K, lo: float = 0.3,
                  hi: float = 0.7, iterations: int = 8) -> tuple[float, float]:
    """The largest ``v_d`` in ``[lo, hi]`` (to ``(hi - lo) 2^-iterations``) whose sampled command
    stays at or under ``limit`` on the noise-free nonlinear design model; ``(v_d, its peak command)``.

    Bisection: the peak command grows with ``v_d`` (checked at the bracket's ends).

    Raises
    ------
    InvalidInputError
        (field ``speed``) when ``[lo, hi]`` does not bracket the limit.
    """
    arm = FlexibleArm() if arm is None else arm
    plant = design_plant(arm)

    def peak(v):
        c = design_path_controller(path_spec(v, k), arm)
        return run_design(c, plant, DURATION, planning_arm=arm).metrics["peak_command"]

    p_lo, p_hi = peak(lo), peak(hi)
    if not (p_lo <= limit < p_hi):
        raise InvalidInputError("speed", f"v_d in [{lo:g}, {hi:g}] does not bracket the torque limit {limit:.6g} N m "
                                         f"(peak commands {p_lo:.6g}, {p_hi:.6g} N m): widen the bracket (lo, hi)")
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        p = peak(mid)
        if p <= limit:
            lo, p_lo = mid, p
        else:
            hi = mid
    return lo, p_lo


def _run(section, case, controller, plant_name, fn, note="", limit=None):
    row = {"section": section, "case": case, "controller": controller, "plant": plant_name, "note": note}
    try:
        ev = fn()
    except SimulationDivergedError as exc:
        row.update(status=exc.status.value, note=(note + "; " if note else "") + f"diverged at t = {exc.t:.3f} s")
        return row, None
    m = ev.metrics
    row.update(status=m["status"], **{k: m[k] for k in ("settle_time_s", "final_offset_m", "residual_vibration_m",
                                                         "saturated_time_s", "peak_torque", "peak_command")})
    row["motion_time_s"] = settle_time(ev.t, ev.y, ev.yf, MOTION_BAND * abs(ev.yf)) if ev.yf else None
    if limit is not None:  # the held command against the task's limit
        row.update(time_over_limit_s=time_above(ev.t, ev.tau_cmd, limit, held=True), torque_limit=limit)
    if "mpc_n_softened" in m:
        row.update(path_end_time_s=m["path_end_time_s"], mpc_softened_steps=m["mpc_n_softened"])
    return row, ev


def _mpc_continuous_row(design, plan, limit, arm):
    """The MPC's continuous form (:func:`~flexopt.mpc.run_mpc`, the inner law on the true state, as
    in its prediction) on the nonlinear design model, in the motion section's columns."""
    row = {"section": "motion", "case": "design model, continuous law", "controller": MPC, "plant": MPC_CONTINUOUS,
           "note": f"the MPC's own torque bound {design.spec.torque_bound * 1e3:.4f} mN m"}
    try:
        run = run_mpc(design, DURATION, "nonlinear", fast=FastMPC(design), initial_plan=plan)
    except SimulationDivergedError as exc:
        row.update(status=exc.status.value, note=row["note"] + f"; diverged at t = {exc.t:.3f} s")
        return row
    tip = arm.output_matrix("tip") @ run.x
    m, _ = outcome_metrics(run.t, tip, YF, tau=run.tau, tau_cmd=run.tau, tip_deflection=run.eta1,
                           link_length=arm.params.link_length, window_s=1.0, settle_band_m=DEFAULT_SETTLE_BAND_M,
                           torque_limit=limit, held=False)
    row.update(status=str(run.status), **{k: m[k] for k in ("settle_time_s", "final_offset_m", "residual_vibration_m",
                                                             "peak_torque", "peak_command")},
               saturated_time_s=0.0, time_over_limit_s=m["saturated_time_s"], torque_limit=limit,
               motion_time_s=settle_time(run.t, tip, YF, MOTION_BAND * abs(YF)),
               path_end_time_s=run.path_end_time, mpc_softened_steps=run.metrics()["n_softened"])
    return row


def after_arrival_controllers(pf_K: np.ndarray, kp: float = 4.0, kv: float = 0.33):
    """Both controllers as they are once the move is over, in coordinates centred on the final rest
    point (the hub angle is cyclic: the arm's dynamics and the tip output are invariant under a
    shift of theta, so the run starts at the origin plus the deflected shape).

    Reference tracking: the plan's torque and tails are over (e^-40 by 3.5 s) and the joint
    reference is constant, so what acts is the joint PD about it, its rate filter at rest.
    Path following: ``omega(gamma)`` has decayed to its constant mode (``gamma`` ~ 2, e^-40), where
    ``L(v_d) omega = -K x_f`` (checked in the tests), so the law is ``u = K (x - x_f)`` on the
    observer's estimate, the filter converged to the rest point (the deflection unknown to it).
    """
    rt = JointPDTracking(lambda t: 0.0, 0.0, None, lambda t: (0.0, 0.0), kp=kp, kv=kv)
    pf = StateFeedback(pf_K, 0.0)
    return rt, pf


def paper_claims(progress=None, *, fast: bool = False, seed: int = 0, runs: dict | None = None) -> list[dict]:
    """The study's rows (keys :data:`COLUMNS`): motion on the design model and on the evaluation
    plant, sensitivity (friction, encoder, noise), after arrival, and the loops' stability.

    ``fast`` drops the sensitivity rows and bisects ``v_d`` to 1/16 of the bracket, not 1/256.
    ``runs`` (optional, a dict) receives the :class:`~flexopt.evaluate.Evaluation` behind each
    simulated row (None where it diverged), for :func:`write_paper_claims`'s figure."""
    say = progress or (lambda s: None)
    nominal = FlexibleArm()
    plan = exact_plan(nominal)
    limit = torque_limit(plan)
    say("timing law")
    t0 = time.perf_counter()
    speed, speed_peak = fastest_speed(limit, nominal, iterations=4 if fast else 8)
    pf = design_path_controller(path_spec(speed), nominal)
    law = (f"v_d = {speed:.4f}, k = {TIMING_K:g} (bisection on v_d: peak command {speed_peak * 1e3:.4f} mN m "
           f"<= limit {limit * 1e3:.4f} mN m on the design model; {time.perf_counter() - t0:.0f} s)")

    say("MPC design")
    t0 = time.perf_counter()
    mpc, mpc_plan = task_mpc(limit, nominal)
    mpc_note = (f"v_d = {MPC_SPEED:g}, vmax = {MPC_VMAX:g}, amax = {MPC_AMAX:g}, horizon {mpc.spec.horizon:g} s, "
                f"Ts = {mpc.spec.sample_time:g} s, umax = the limit ({time.perf_counter() - t0:.0f} s to design)")

    # (name, run on a plant): the same task, limit and plants; a fresh MPC solver per run
    controllers = [
        (RT, lambda p: run_design(plan, p, DURATION, planning_arm=nominal)),
        (PF, lambda p: run_design(pf, p, DURATION, planning_arm=nominal)),
        (MPC, lambda p: run_design(MPCSampled(mpc, FastMPC(mpc), mpc_plan), p, DURATION, planning_arm=nominal)),
    ]
    rows = []
    runs = {} if runs is None else runs
    cases = [("design model", "nonlinear design model, ideal actuator, full state", design_plant(nominal)),
             ("evaluation plant", "evaluation plant", evaluation_plant(limit, seed=seed))]
    if not fast:
        cases += [(f"friction {f:g}x", "evaluation plant", evaluation_plant(limit, friction=f, seed=seed))
                  for f in (0.0, 2.0)]
        cases += [(f"encoder 2^{b}", "evaluation plant", evaluation_plant(limit, encoder_counts=2**b, seed=seed))
                  for b in (16, 24)]
        cases += [(f"tip noise {s:g}x", "evaluation plant", evaluation_plant(limit, noise_scale=s, seed=seed))
                  for s in (0.0, 3.0)]
    for case, plant_name, plant in cases:
        for name, run in controllers:
            say(f"{case}: {name}")
            row, ev = _run("motion" if case in ("design model", "evaluation plant") else "sensitivity", case, name,
                           plant_name, lambda: run(plant), note={PF: law, MPC: mpc_note}.get(name, ""), limit=limit)
            rows.append(row)
            runs[(case, name)] = ev
        if case == "design model":
            say("design model: MPC, continuous law")
            rows.append(_mpc_continuous_row(mpc, mpc_plan, limit, nominal))

    # after arrival: the 1 mm tip deflection at the rest point, each controller at the end of its move
    rt_end, pf_end = after_arrival_controllers(pf.K)
    saturated = EvaluationPlant(nominal, Actuator(limit), Sensing(1000.0), "nonlinear")
    for plant_name, plant, design in (("nonlinear design model, ideal actuator, full state", design_plant(nominal),
                                       None),
                                      ("nonlinear design model, saturated at the limit, full state", saturated, None),
                                      ("evaluation plant", evaluation_plant(limit, seed=seed), nominal)):
        x0 = tip_deflected(plant.arm, DEFLECTION_M)
        for name, ctl in ((RT, rt_end), (PF, pf_end)):
            say(f"after arrival, {plant_name}: {name}")
            row, ev = _run("after arrival", "1 mm tip deflection at rest at yf", name, plant_name,
                           lambda: evaluate(ctl, plant, AFTER_ARRIVAL_S, design_arm=design, x0=x0,
                                            window_s=AFTER_ARRIVAL_S - 1.0,
                                            settle_band_m=DECAY_BAND * DEFLECTION_M))
            if ev is not None:
                row.update(motion_time_s=None, settle_time_s=None, decay_time_s=ev.metrics["settle_time_s"],
                           residual_after_1s_m=float(np.max(np.abs(ev.y[ev.t >= 1.0] - ev.yf))))
            rows.append(row)
            runs[("after arrival", plant_name, name)] = ev

    # stability of the sampled loops, linearised (no saturation, quantisation or Coulomb friction;
    # with its at-rest slope as a second line)
    ev_plant = evaluation_plant(limit, seed=seed)
    act = ev_plant.actuator
    at_rest = Actuator(act.torque_limit, act.bandwidth_hz, act.viscous + act.coulomb / COULOMB_SMOOTHING_RAD_S)
    sen = ev_plant.sensing
    for label, arm, a in (("design model, ideal actuator", nominal, None),
                          ("evaluation arm, ideal actuator", ev_plant.arm, None),
                          ("evaluation arm, lag + viscous friction", ev_plant.arm, act),
                          ("evaluation arm, lag + viscous + Coulomb slope at rest", ev_plant.arm, at_rest)):
        for name, M in ((RT, joint_pd_loop_matrix(arm, sen, 4.0, 0.33, 200.0, a)),
                        (PF, state_feedback_loop_matrix(arm, nominal, pf.K, sen, a)),
                        (MPC, state_feedback_loop_matrix(arm, nominal, mpc.K, sen, a))):
            mode = least_stable_mode(M, sen.dt)
            rows.append({"section": "stability", "case": label, "controller": name, "plant": "linearised sampled loop",
                         "status": "stable" if mode["spectral_radius"] < 1.0 else "unstable",
                         "spectral_radius": mode["spectral_radius"], "frequency_rad_s": mode["frequency_rad_s"],
                         "damping_ratio": mode["damping_ratio"],
                         "decay_time_s": (np.log(1.0 / DECAY_BAND) / mode["decay_rate_per_s"]
                                          if mode["decay_rate_per_s"] > 0 else None),
                         "note": {RT: "PD on the exact encoder", PF: "LQR + Kalman (tip, encoder)",
                                  MPC: "its inner law at the path's end, u = K (x - x_f): LQR + Kalman; the MPC's "
                                       "gamma_ddot no longer moves the torque once omega(gamma) has decayed"}[name]})
    for ctl in (PF, MPC):
        loop = next(r for r in rows if r["section"] == "stability" and r["controller"] == ctl
                    and r["case"] == "evaluation arm, lag + viscous friction")
        if loop["spectral_radius"] >= 1.0:
            for r in rows:
                if r["controller"] == ctl and r["plant"] == "evaluation plant" and r["status"] != "diverged":
                    r["note"] = (f"sampled loop unstable on this plant (spectral radius "
                                 f"{loop['spectral_radius']:.5f}, {loop['frequency_rad_s']:.0f} rad/s): the run "
                                 "completed, its vibration grows" + ("; " + r["note"] if r["note"] else ""))
    return rows


def _fmt(v, scale=1.0, digits=3):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, str):
        return v
    return f"{v * scale:.{digits}g}"


def write_paper_claims(rows: list[dict], directory, runs: dict | None = None, name: str = "paper_claims"):
    """``<name>.csv`` (:data:`COLUMNS`), ``<name>.md`` (lengths in µm, torques in mN m) and, with
    ``runs``, ``<name>.png`` (the tip after arrival, both controllers, on the evaluation plant)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    csv = write_rows(rows, directory / f"{name}.csv", COLUMNS)
    motion = [r for r in rows if r["section"] in ("motion", "sensitivity")]
    after = [r for r in rows if r["section"] == "after arrival"]
    stab = [r for r in rows if r["section"] == "stability"]
    parts = [
        "Motion: tip from rest to yf = -0.35 m, 5 s. Motion time: |y - yf| <= 3.5 mm (1 % of yf) for good; "
        "settle: <= 0.1 mm for good; offset and residual vibration (offset removed) over the last 1 s; over "
        "limit: the command above the task's limit (also where nothing saturates); MPC: its path end and the "
        "steps it could not keep its torque bound (infeasible, softened).", "",
        markdown_table(["case", "controller", "status", "motion [s]", "settle [s]", "final offset [µm]",
                        "residual vib. [µm]", "saturated [s]", "over limit [s]", "peak torque [mN m]",
                        "peak command [mN m]", "path end [s]", "MPC steps softened"],
                       ([r["case"], r["controller"], r["status"], _fmt(r.get("motion_time_s"), digits=4),
                         _fmt(r.get("settle_time_s"), digits=4), _fmt(r.get("final_offset_m"), 1e6),
                         _fmt(r.get("residual_vibration_m"), 1e6), _fmt(r.get("saturated_time_s")),
                         _fmt(r.get("time_over_limit_s")), _fmt(r.get("peak_torque"), 1e3, 4),
                         _fmt(r.get("peak_command"), 1e3, 4), _fmt(r.get("path_end_time_s"), digits=4),
                         _fmt(r.get("mpc_softened_steps"))] for r in motion)),
        "", "After arrival: at rest at yf, tip deflected by 1 mm, each controller in its end-of-move state, 5 s. "
            "Decay: |y - yf| <= 10 µm for good. The MPC has no row here: at its path's end its law is path "
            "following's, u = K (x - x_f) (omega(gamma) has decayed, so gamma_ddot no longer moves the torque), "
            "and so is its response.", "",
        markdown_table(["plant", "controller", "status", "decay to 1 % [s]", "max |y - yf| after 1 s [µm]",
                        "peak torque [mN m]"],
                       ([r["plant"], r["controller"], r["status"], _fmt(r.get("decay_time_s"), digits=4),
                         _fmt(r.get("residual_after_1s_m"), 1e6), _fmt(r.get("peak_torque"), 1e3, 4)]
                        for r in after)),
        "", "Stability: the sampled loops (1 kHz) linearised; the least-stable eigenvalue as s = ln(z)/dt.", "",
        markdown_table(["loop", "controller", "spectral radius", "|s| [rad/s]", "damping", "1 % decay [s]",
                        "status"],
                       ([r["case"], r["controller"], f"{r['spectral_radius']:.6f}", _fmt(r["frequency_rad_s"], 1, 4),
                         _fmt(r["damping_ratio"]), _fmt(r.get("decay_time_s"), digits=3), r["status"]]
                        for r in stab)),
    ]
    law = next((r["note"] for r in rows if r["controller"] == PF and r["section"] == "motion"), "")
    mpc_note = next((r["note"] for r in rows if r["controller"] == MPC and r["section"] == "motion"
                     and r.get("plant") != MPC_CONTINUOUS), "")
    parts += ["", f"Path following timing law: {law}."]
    if mpc_note:
        parts += ["", f"MPC: {mpc_note}."]
    md = directory / f"{name}.md"
    md.write_text("\n".join(parts) + "\n")
    out = [csv, md]
    if runs:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
        for (key, ev) in runs.items():
            if ev is None or key[0] != "after arrival":
                continue
            if "ideal actuator" in key[1]:
                continue
            k = 0 if key[1] == "evaluation plant" else 1
            ax[k].plot(ev.t, (ev.y - ev.yf) * 1e3, lw=0.8, label=key[2])
        for a, title in zip(ax, ("evaluation plant", "design model, saturated at the limit")):
            a.set(title=f"after arrival, {title}", xlabel="t [s]", ylabel="y - yf [mm] (symlog)")
            a.set_yscale("symlog", linthresh=1e-2)
            a.legend(fontsize=7)
            a.grid(alpha=0.3)
        fig.tight_layout()
        png = directory / f"{name}.png"
        fig.savefig(png, dpi=120)
        plt.close(fig)
        out.append(png)
    return tuple(out)
