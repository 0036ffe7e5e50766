"""Reference tracking (stable inversion + joint PD) against path following (internal model + LQR).

The paper's conclusion (§6): reference tracking is open loop with respect to the tip, so model
mismatch leaves a permanent vibration, while path following removes it. Measured here on the
same task for both: the tip from rest to ``yf = -0.35`` m, simulated for 5 s on the nonlinear
model of a possibly mismatched arm, with both controllers designed on the nominal IST arm.

* Reference tracking: the exact stable-inversion plan (tf = 2.7 s, p = 12) on the nominal arm's
  own transfer function, with the joint PD (22), Kp = 4, Kv = 0.33, around the planned joint
  trajectory of the nominal linear model.
* Path following: path (29) in metres (``output = "tip"``), omega_d = 20, the smooth timing law
  (k = 10, v_d = 0.2: the path is 99.9% complete at gamma = 0.46, t ~ 2.4 s), LQR preset (30).

Metrics: ``final_error = |y(5 s) - yf|``; ``residual_vibration = max |y - y_ref|`` over the last
second, ``y_ref`` each method's own reference (the plan, or the path y_d(gamma(t)), which is still
~1 µm short of yf at 4 s); ``peak_torque``. Cases: nominal, EI and rho*A +-10%, and the nominal arm
started with its tip deflected by 1 mm.
"""

from __future__ import annotations

import numpy as np

from flexopt.arm import IST_ARM, FlexibleArm
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion.tracking import reference_tracking
from flexopt.pathfollow import (PathSpec, SmoothTiming, decaying_step_path, design_path_controller,
                                simulate_path_following)
from flexopt.plant import TransferFunctionPlant
from flexopt.studies.tables import markdown_table, write_rows

__all__ = ["compare_tracking_and_path", "MISMATCH_10", "write_comparison", "tip_deflected"]

MISMATCH_10 = {"nominal": {}, "EI-10%": {"ei": 0.9}, "EI+10%": {"ei": 1.1}, "rhoA-10%": {"rho_a": 0.9},
               "rhoA+10%": {"rho_a": 1.1}}
#: a perturbation: the tip deflected by 1 mm at t = 0 (the paper: path following "still removes the
#: external perturbation"); the one-element arm's state, :func:`tip_deflected` for any arm
PERTURBED_X0 = np.array([0.0, 0.0, 0.0, 0.0, 1e-3, 0.0])


def tip_deflected(arm: FlexibleArm, deflection: float = 1e-3) -> np.ndarray:
    """The arm at rest with its tip deflected by ``deflection`` [m].

    One element (the studies' arm): ``eta1 = deflection``, ``eta2 = 0`` (the paper's two-mode
    coordinates). Any other arm: the static shape of a tip load, ``e = K_ee^-1 c`` scaled to the
    tip deflection (setting one node's deflection alone would be a kink, with far more elastic
    energy than a deflected beam), appended residual modes at rest.
    """
    x0 = np.zeros(arm.n_x)
    if arm.elements == 1 and arm.modes == 2:
        x0[arm.state_names.index("eta1")] = deflection
        return x0
    na = 1 + arm.n_e
    c = arm.output_matrix("eta1")[arm.n_q + 1:arm.n_q + na]
    e = np.linalg.solve(arm.K[1:na, 1:na], c)
    x0[arm.n_q + 1:arm.n_q + na] = deflection * e / (c @ e)
    return x0


def compare_tracking_and_path(cases: dict | None = None, duration: float = 5.0, model: str = "nonlinear",
                              yf: float = -0.35, speed: float = 0.2, progress=None) -> list[dict]:
    """One row per (case, method) with final error, residual vibration and peak torque."""
    cases = dict(MISMATCH_10, **{"tip deflected 1 mm at t=0": "perturbed"}) if cases is None else cases
    nominal = FlexibleArm()
    plan = stable_inversion(TransferFunctionPlant.from_arm(nominal), OutputPlan(tf=2.7, yf=yf))
    spec = PathSpec(exosystem=decaying_step_path(yf, 20.0), timing=SmoothTiming(speed=speed, k=10.0), lqr="eq30",
                    duration=duration, output="tip")
    controller = design_path_controller(spec, nominal)
    rows = []
    for name, factors in cases.items():
        if progress is not None:
            progress(name)
        arm = FlexibleArm(IST_ARM.scaled(**factors) if isinstance(factors, dict) and factors else IST_ARM)
        x0 = tip_deflected(arm) if factors == "perturbed" else None
        rt = reference_tracking(plan, arm, model=model, duration=duration, planning_arm=nominal, x0=x0)
        pf = simulate_path_following(spec, arm, model, controller=controller, x0=x0)
        for method, t, y, ref, tau in (
                ("reference tracking (inversion + PD)", rt.sim.t, rt.sim.tip, rt.y_d, rt.sim.tau),
                ("path following (internal model + LQR)", pf.t, pf.tip, pf.y_d, pf.tau)):
            last = t >= t[-1] - 1.0
            rows.append({"case": name, "method": method, "final_error": float(abs(y[-1] - yf)),
                         "residual_vibration": float(np.max(np.abs(y[last] - ref[last]))),
                         "peak_torque": float(np.max(np.abs(tau)))})
    return rows


def write_comparison(rows: list[dict], directory, name: str = "tracking_vs_path"):
    """CSV and a markdown table (errors in µm)."""
    from pathlib import Path

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_rows(rows, directory / f"{name}.csv")
    table = markdown_table(
        ["case", "method", "final error [µm]", "residual vibration, last 1 s [µm]", "peak torque [mN m]"],
        ([r["case"], r["method"], f"{r['final_error'] * 1e6:.3g}", f"{r['residual_vibration'] * 1e6:.3g}",
          f"{r['peak_torque'] * 1e3:.3g}"] for r in rows))
    (directory / f"{name}.md").write_text(table + "\n")
    return directory / f"{name}.csv", directory / f"{name}.md"
