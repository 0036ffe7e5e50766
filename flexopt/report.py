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
    return {
        "preset": arm.params.name,
        "parameters": arm.params.as_dict(),
        "transfer_function": {"num": num.tolist(), "den": den.tolist(), "input": "tau [N m]",
                              "output": "tip position (r+L)*theta + eta1 [m]"},
        "poles": _pairs(arm.poles()),
        "zeros": _pairs(arm.zeros("tip")),
        "natural_frequencies_rad_s": arm.natural_frequencies().tolist(),
        "clamped_frequencies_rad_s": arm.clamped_frequencies().tolist(),
        "rigid_inertia_kg_m2": arm.rigid_inertia,
        "rigid_gain": arm.rigid_gain,
        "state_order": list(arm.state_names),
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
    lines = [f"flexible arm, preset {rep['preset']!r}", "parameters (SI):"]
    lines += [f"  {k:12s} = {v:.6g}" for k, v in p.items()]
    lines.append("torque -> tip transfer function:")
    lines.append(f"  num: {_poly_str(rep['transfer_function']['num'])}")
    lines.append(f"  den: {_poly_str(rep['transfer_function']['den'])}")
    fmt = lambda z: ", ".join(f"{re:.6g}{im:+.6g}j" if im else f"{re:.6g}" for re, im in z)  # noqa: E731
    lines.append(f"poles: {fmt(rep['poles'])}")
    lines.append(f"zeros: {fmt(rep['zeros'])}")
    lines.append("natural frequencies [rad/s]: " + ", ".join(f"{w:.5g}" for w in rep["natural_frequencies_rad_s"]))
    lines.append(f"rigid inertia J0 = {rep['rigid_inertia_kg_m2']:.6g} kg m^2, rigid gain = {rep['rigid_gain']:.6g}")
    return "\n".join(lines)
