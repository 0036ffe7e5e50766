"""Plain-data reports of the arm model (used by ``flexopt model`` and ``flexopt reproduce``)."""

from __future__ import annotations

import numpy as np

from flexopt.arm.model import FlexibleArm
from flexopt.arm.params import EQ17_DENOMINATOR, EQ17_NUMERATOR

__all__ = ["model_report", "format_model_report", "evaluation_arm_table", "PAPER", "PAPER_COLUMNS", "paper_vs_flexopt",
           "paper_vs_flexopt_markdown"]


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


#: The paper's printed numbers: eq. (17) (the non-zero coefficients of
#: :data:`~flexopt.arm.params.EQ17_NUMERATOR`, and ``d2, d0`` of the monic denominator
#: ``s^2 (s^4 + d2 s^2 + d0)`` of :data:`~flexopt.arm.params.EQ17_DENOMINATOR`), the zeros (18), the
#: task of section 5.1 and the path of section 5.2 (gain (30) is :data:`flexopt.pathfollow.lqr.EQ30_GAIN`).
PAPER = {"eq17_num": EQ17_NUMERATOR[::2], "eq17_den": EQ17_DENOMINATOR[2:5:2], "eq17_sig": (3, 4, 4, 4, 4),
         "eq18_zeros": (49.77, 225.29),
         "tf": 2.7, "yf": -0.35, "p": 12, "kp": 4.0, "kv": 0.33, "path_yf": float(np.pi / 8), "omega_d": 20.0,
         "path_duration": 5.0}

PAPER_COLUMNS = ("quantity", "paper", "flexopt", "rel_diff", "note")


def _row(quantity, paper, flexopt, note="") -> dict:
    rel = None
    if isinstance(paper, (int, float)) and isinstance(flexopt, (int, float)) and paper != 0:
        rel = (float(flexopt) - float(paper)) / abs(float(paper))
    return {"quantity": quantity, "paper": paper, "flexopt": flexopt, "rel_diff": rel, "note": note}


def paper_vs_flexopt(arm: FlexibleArm | None = None, inversion: dict | None = None, path: dict | None = None,
                     path_fast: dict | None = None) -> list[dict]:
    """The paper's printed numbers against flexopt's, one row each (:data:`PAPER_COLUMNS`).

    Parameters
    ----------
    arm : FlexibleArm, optional
        The design model (default the IST arm): eq. (17)'s coefficients, poles, zeros (18).
    inversion, path, path_fast : dict, optional
        ``summary.json`` of the paper's stable-inversion run, of its path-following figures and of
        the fast variant (``flexopt reproduce`` passes them), as read from JSON (lists, not
        arrays): the task and the gain rows.
    """
    arm = FlexibleArm() if arm is None else arm
    num, den = arm.tf_coefficients("tip")
    num, den = np.asarray(num, float) / den[0], np.asarray(den, float) / den[0]
    def printed_note(paper, value, sig):
        shown = float(f"{value:.{sig - 1}e}")
        if shown == paper:
            return f"rounds to the printed value ({sig} digits)"
        return (f"prints as {shown:g} at {sig} digits, not the paper's {paper:g}: within one unit of the last "
                "digit, as the paper's digits are not mutually consistent at the last place")
    rows = [_row(f"eq. (17) numerator, s^{k} coefficient", p, float(num[i]), printed_note(p, num[i], sig))
            for p, i, k, sig in zip(PAPER["eq17_num"], (0, 2, 4), (4, 2, 0), PAPER["eq17_sig"][:3])]
    rows += [_row(f"eq. (17) denominator, s^{k} coefficient of s^4 + d2 s^2 + d0", p, float(den[i]),
                  printed_note(p, den[i], sig))
             for p, i, k, sig in zip(PAPER["eq17_den"], (2, 4), (2, 0), PAPER["eq17_sig"][3:])]
    printed_poles = np.sort(np.sqrt(-np.roots([1.0, *PAPER["eq17_den"]]).real))
    for w_p, w in zip(printed_poles, np.sort(arm.natural_frequencies())):
        rows.append(_row("flexible pole [rad/s] (from the printed denominator)", float(w_p), float(w), ""))
    z = np.sort([v.real for v in arm.zeros("tip") if v.real > 0])
    printed = np.sort(np.sqrt(np.roots(PAPER["eq17_num"]).real))  # the printed numerator in s^2: real roots
    for z_p, z_m, z_17 in zip(PAPER["eq18_zeros"], z, printed):
        rows.append(_row("right-half-plane zero (18) [rad/s]", z_p, float(z_m),
                         f"the arm's tip zero; the printed (17)'s own root is {z_17:.6g}"))
    if inversion:
        cl = inversion.get("closed_loop") or {}
        rows += [_row("section 5.1: tf [s]", PAPER["tf"], inversion.get("tf")),
                 _row("section 5.1: yf [m]", PAPER["yf"], inversion.get("yf")),
                 _row("section 5.1: polynomial degree p", PAPER["p"], inversion.get("p")),
                 _row("joint PD (22): Kp", PAPER["kp"], cl.get("kp")),
                 _row("joint PD (22): Kv", PAPER["kv"], cl.get("kv")),
                 _row("section 5.1: cancellation conditions", "eq. (11)/(21) as printed", inversion.get("cancellation"),
                      "eq. (11) as printed is wrong; flexopt's 'laplace' is the paper's intent, 'finite' the exact "
                      "form (docs/design-notes.md)")]
    if path:
        exo = path.get("exosystem") or {}
        rows += [_row("section 5.2: path yf [rad]", PAPER["path_yf"], float(exo["Q"][0][0]) if exo.get("Q") else None,
                      "the steered output is the tip angle"),
                 _row("section 5.2: omega_d", PAPER["omega_d"], -float(exo["S"][1][1]) if exo.get("S") else None),
                 _row("section 5.2: exosystem S + S' = 0 (section 4)", "assumed", "no" if not exo.get("skew_symmetric",
                      True) else "yes", "path (29) is generated by an S with eigenvalues -omega_d (double) and 0, not "
                      "skew-symmetric; the regulator equations (27) need only that S and the zeros share no "
                      "eigenvalue"),
                 _row("section 5.2: simulated time [s]", PAPER["path_duration"], path.get("duration")),
                 _row("section 5.2: path speed v_d", "not given", path.get("speed"),
                      f"flexopt's choice, with the {path.get('gain_source', '?')} gain; its peak tip deflection "
                      f"{path.get('deflection_ratio', float('nan')):.1%} of the link (problems/paper_path_following.toml "
                      "says why)" + (f"; the fast variant: v_d = {path_fast.get('speed')} with the "
                                     f"{path_fast.get('gain_source', '?')} gain, "
                                     f"{path_fast.get('deflection_ratio', float('nan')):.1%}" if path_fast else ""))]
        gc = path.get("gain_comparison")
        if gc:
            names = gc["state_order"]
            for name, k30, klqr in zip(names, gc["eq30_gain"], gc["lqr_gain"]):
                rows.append(_row(f"gain (30), {name} entry", float(k30), float(klqr),
                                 "flexopt's LQR (Q = 1e5 C_tip' C_tip + 0.085 e1 e1', R = 1) against the printed entry"))

            def poles(p):
                return ", ".join(f"{re:.1f}" + (f"±{abs(im):.0f}j" if im else "") for re, im in p if im >= 0)
            rows.append(_row("closed-loop poles of A + B K", poles(gc["eq30_closed_loop_poles"]),
                             poles(gc["lqr_closed_loop_poles"]),
                             "paper column: the printed (30); flexopt column: the LQR gain. Entries within 1 % "
                             "do not make the closed loops agree"))

            def moduli(p):  # one per pole pair or real pole, largest first
                return sorted((float(np.hypot(re, im)) for re, im in p if im >= 0), reverse=True)
            for i, (m30, mq) in enumerate(zip(moduli(gc["eq30_closed_loop_poles"]),
                                             moduli(gc["lqr_closed_loop_poles"]))):
                rows.append(_row(f"closed-loop pole modulus {i + 1} [rad/s]", m30, mq,
                                 "|s| of each pole (pairs once), sorted, (30) against the LQR gain"))
    return rows


def paper_vs_flexopt_markdown(rows: list[dict]) -> str:
    """The rows as a markdown table (numbers to 6 significant digits, relative differences to 2)."""
    def fmt(v):
        if v is None:
            return "–"
        if isinstance(v, float):
            return f"{v:.6g}"
        return str(v)
    lines = ["| quantity | paper | flexopt | relative difference | note |", "|---|---|---|---|---|"]
    for r in rows:
        rel = "–" if r["rel_diff"] is None else f"{r['rel_diff']:+.2g}"
        lines.append(f"| {r['quantity']} | {fmt(r['paper'])} | {fmt(r['flexopt'])} | {rel} | {r['note']} |")
    return "\n".join(lines) + "\n"
