"""Where the small-deflection model stops being valid, as ``summary.json`` reports it.

The nonlinear arm model is "quadratic in the deformation": it keeps terms up to second order in
the elastic coordinates, which is a small-deflection assumption. Every problem kind that
simulates reports the largest tip deflection it saw (``max_deflection_m``), that over the link
length (``deflection_ratio``), and a ``warnings`` entry when the ratio exceeds
:data:`DEFLECTION_WARNING_RATIO`: a result beyond it is outside the model's validity, whatever
status the design has.
"""

from __future__ import annotations

import math

__all__ = ["DEFLECTION_WARNING_RATIO", "deflection_fields", "add_warning"]

#: tip deflection over link length above which the small-deflection model is flagged
DEFLECTION_WARNING_RATIO = 0.05


def deflection_fields(max_deflection_m: float, link_length_m: float) -> tuple[dict, list[str]]:
    """Summary fields and warnings for the largest tip deflection of a run.

    Parameters
    ----------
    max_deflection_m : float
        Largest ``|tip deflection|`` seen [m] (``eta1`` for the assumed-modes arm).
    link_length_m : float
        Link length L [m], > 0.

    Returns
    -------
    fields : dict
        ``{"max_deflection_m": ..., "deflection_ratio": ...}``.
    warnings : list of str
        One entry when ``deflection_ratio > DEFLECTION_WARNING_RATIO``, else empty.
    """
    d = float(abs(max_deflection_m))
    if not (math.isfinite(d) and link_length_m > 0):
        raise ValueError(f"deflection_fields: need a finite deflection and L > 0, got {d}, {link_length_m}")
    ratio = d / float(link_length_m)
    warnings = []
    if ratio > DEFLECTION_WARNING_RATIO:
        warnings.append(f"tip deflection {d:.4g} m is {100 * ratio:.1f}% of the link length "
                        f"({link_length_m:g} m), above {100 * DEFLECTION_WARNING_RATIO:g}%: the "
                        f"small-deflection ('quadratic in the deformation') model is outside its validity")
    return {"max_deflection_m": d, "deflection_ratio": ratio}, warnings


def add_warning(summary: dict, *messages: str) -> dict:
    """Append messages to ``summary["warnings"]`` (created on first use); returns the summary."""
    if messages:
        summary.setdefault("warnings", []).extend(messages)
    return summary
