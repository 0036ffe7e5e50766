"""Plain-data reports of the arm model (used by ``flexopt model`` and ``flexopt reproduce``)."""

from __future__ import annotations

import numpy as np

from flexopt.arm.model import FlexibleArm

__all__ = ["model_report", "format_model_report", "evaluation_arm_table"]


def _pairs(z) -> list[list[float]]:
    return [[float(np.real(v)), float(np.imag(v))] for v in z]


def model_report(arm: FlexibleArm) -> dict:
    """JSON-able description of the model: parameters, TF, poles, zeros, frequencies."""
    num, den = arm.tf_coefficients("tip")
    accuracy = arm.tf_accuracy("tip")
    warnings = []
    finite = bool(np.all(np.isfinite(num)) and np.all(np.isfinite(den)) and np.isfinite(accuracy))
    if not accuracy <= 1e-8:
        warnings.append(f"the transfer function's monomial coefficients are off by {accuracy:.2g} (relative) "
                        "across the poles and zeros at this model size: read the poles and zeros, not num/den")
    return {
        "preset": arm.params.name,
        "parameters": arm.params.as_dict(),
        **arm.discretisation,
        "transfer_function": {"num": num.tolist() if finite else None, "den": den.tolist() if finite else None,
                              "input": "tau [N m]",
                              "output": "tip position (r+L)*theta + tip deflection [m]",
                              "relative_accuracy": accuracy if finite else None},
        "poles": _pairs(arm.poles()),
        "zeros": _pairs(arm.zeros("tip")),
        "natural_frequencies_rad_s": arm.natural_frequencies().tolist(),
        "clamped_frequencies_rad_s": arm.clamped_frequencies().tolist(),
        "rigid_inertia_kg_m2": arm.rigid_inertia,
        "rigid_gain": arm.rigid_gain,
        "state_order": list(arm.state_names),
        "warnings": warnings,
    }


def _poly_str(c) -> str:
    n = len(c) - 1
    terms = []
    for k, v in enumerate(c):
        if v == 0:
            continue
        p = n - k
        s = f"{v:.6g}" + ("" if p == 0 else (" s" if p == 1 else f" s^{p}"))
        terms.append(s)
    return " + ".join(terms).replace("+ -", "- ")


def format_model_report(rep: dict) -> str:
    p = rep["parameters"]
    lines = [f"flexible arm, preset {rep['preset']!r}: {rep['elements']} element(s), {rep['modes']} elastic "
             f"coordinate(s), damping ratio {rep['damping_ratio']}", "parameters (SI):"]
    lines += [f"  {k:12s} = {v:.6g}" for k, v in p.items()]
    lines.append("torque -> tip transfer function:")
    tf = rep["transfer_function"]
    lines.append(f"  num: {_poly_str(tf['num'])}" if tf["num"] is not None else "  num: (not representable)")
    lines.append(f"  den: {_poly_str(tf['den'])}" if tf["den"] is not None else "  den: (not representable)")
    fmt = lambda z: ", ".join(f"{re:.6g}{im:+.6g}j" if im else f"{re:.6g}" for re, im in z)  # noqa: E731
    lines.append(f"poles: {fmt(rep['poles'])}")
    lines.append(f"zeros: {fmt(rep['zeros'])}")
    lines.append("natural frequencies [rad/s]: " + ", ".join(f"{w:.5g}" for w in rep["natural_frequencies_rad_s"]))
    lines.append(f"rigid inertia J0 = {rep['rigid_inertia_kg_m2']:.6g} kg m^2, rigid gain = {rep['rigid_gain']:.6g}")
    lines += [f"warning: {w}" for w in rep["warnings"]]
    return "\n".join(lines)


def _positive_real(z) -> list[float]:
    z = np.asarray(z)
    return sorted(float(v.real) for v in z if v.real > 0 and abs(v.imag) <= 1e-9 * abs(v))


def evaluation_arm_table(design: FlexibleArm, ev: FlexibleArm) -> str:
    """Markdown: the design model's poles and NMP zeros against an evaluation arm's, undamped with
    the appended modes statically corrected, the same uncorrected (for comparison), and with the
    evaluation arm's damping."""
    bare = FlexibleArm(ev.params, elements=ev.elements, modes=ev.modes, residual_modes=ev.residual_modes,
                       residual_elements=ev.residual_elements)
    wd, we = design.natural_frequencies(), bare.natural_frequencies()
    cols = [_positive_real(design.zeros()), _positive_real(bare.zeros()),
            _positive_real(bare.zeros(static_correction=False)), _positive_real(ev.zeros())]
    cell = lambda xs, i: f"{xs[i]:.3f}" if i < len(xs) else "–"  # noqa: E731
    z = ev.damping_ratio
    damp = f"{z[0]:g}" if np.all(z == z[0]) else ", ".join(f"{v:g}" for v in z)
    lines = [f"Design model: {design!r}", "", f"Evaluation arm: {ev!r}", "",
             f"| | design model | evaluation arm, undamped | appended uncorrected, undamped | evaluation arm, "
             f"damping {damp} |", "| --- | --- | --- | --- | --- |"]
    for i in range(len(we)):
        lines.append(f"| elastic pole {i + 1} [rad/s] | {cell(wd, i)} | {cell(we, i)} | {cell(we, i)} | "
                     f"{cell(we, i)} (undamped frequency) |")
    for i in range(max(len(c) for c in cols)):
        lines.append(f"| real NMP zero {i + 1} [rad/s] | " + " | ".join(cell(c, i) for c in cols) + " |")
    cz = [v for v in np.asarray(bare.zeros()) if v.real > 0 and v.imag > 1e-9 * abs(v)]
    if cz:
        lines += ["", "Complex right-half-plane zeros of the undamped evaluation arm: "
                  + ", ".join(f"{v.real:.2f} ± {v.imag:.2f}j" for v in cz) + " rad/s."]
    lines += ["", "The appended modes are statically corrected: each adds b c (1/(s^2 + 2 zeta w s + w^2) - "
              "1/w^2), so the design model's low-frequency behaviour is kept; appended uncorrected, the first "
              "NMP zero moves onto the first pole. Modal damping moves the zeros too."]
    return "\n".join(lines) + "\n"
