"""Plain-data reports of the arm model (used by ``flexopt model`` and ``flexopt reproduce``)."""

from __future__ import annotations

import numpy as np

from flexopt.arm.model import FlexibleArm

__all__ = ["model_report", "format_model_report"]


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
