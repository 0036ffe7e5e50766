"""Figures 5-7 of the paper for a path-following run, plus the timing-law and gain-schedule views.

Uses :mod:`flexopt.plotting` (matplotlib, Agg); the numerical modules never import this one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flexopt.plotting import figure, save
from flexopt.validity import DEFLECTION_WARNING_RATIO

__all__ = ["transient_window", "TRANSIENT_FRACTION", "plot_desired_path", "plot_tracking_error", "plot_deformation",
           "plot_timing_laws", "plot_gain_schedule", "write_figures"]

_UNITS = {"tip_angle": "rad", "tip": "m", "theta": "rad"}


def _label(res) -> str:
    s = res.spec
    law = s.timing.kind.replace("_", "-") + (f", k={s.timing.k:g}" if hasattr(s.timing, "k") else "")
    return f"{res.model}, {law}, v_d={s.speed:g}"


#: a signal's transient has ended once it stays below this fraction of its peak (:func:`transient_window`)
TRANSIENT_FRACTION = 0.01


def _path_end(res) -> float | None:
    """Time at which the run passed the path end (``assess``'s ``path_end_time_s``), or None."""
    return res.assess()["path_end_time_s"]


def transient_window(runs, attrs=("error", "eta1"), fraction: float = TRANSIENT_FRACTION) -> float:
    """End of the time window that figures 5-7 zoom on [s].

    The latest, over ``runs``, of the path end and of the last sample at which a signal of
    ``attrs`` exceeds ``fraction`` of its own peak, times 1.25, capped at the shortest run.

    Parameters
    ----------
    runs : sequence of PathFollowingResult
    attrs : sequence of str
        Signals judged (attributes of the result: ``"error"``, ``"eta1"``, ``"tau"``...).
    fraction : float
        Relative level below which a signal counts as settled.

    Returns
    -------
    float
        The window's end, ``0 < t <= min(run lengths)``.
    """
    runs = list(runs)
    if not runs:
        raise ValueError("transient_window: need at least one run")
    last = 0.0
    for r in runs:
        end = _path_end(r)
        if end is not None:
            last = max(last, end)
        for a in attrs:
            v = np.abs(np.asarray(getattr(r, a), dtype=float))
            above = np.nonzero(v > fraction * v.max())[0] if v.max() > 0 else np.array([], dtype=int)
            if above.size:
                last = max(last, float(r.t[min(above[-1] + 1, r.t.size - 1)]))
    t_max = min(float(r.t[-1]) for r in runs)
    return float(min(t_max, 1.25 * last)) if last > 0 else t_max


def _mark_path_end(ax, res, label: bool = True) -> None:
    end = _path_end(res)
    if end is not None:
        ax.axvline(end, color="0.4", ls=":", lw=1, label=f"path end {end:.3g} s" if label else None)


def plot_desired_path(res, path, zoom: float | None = None) -> Path:
    """Figure 5: desired output ``y_d`` against the path variable ``gamma`` (and the achieved ``y``);
    below, ``y`` and ``y_d(gamma(t))`` against time over the transient ``[0, zoom]``
    (default :func:`transient_window` of the run)."""
    exo = res.spec.exosystem
    unit = _UNITS.get(res.spec.output, "")
    zoom = transient_window([res]) if zoom is None else zoom
    g_end = float(res.gamma[-1])
    yd_end = exo.y_d([g_end])[0, 0]
    gg = np.linspace(exo.gamma0, g_end, 4001)
    yd = exo.y_d(gg)[0]
    scale = max(np.abs(yd).max(), 1e-300)
    settled = np.nonzero(np.abs(yd - yd_end) > 1e-4 * scale)[0]
    g_show = min(g_end, 1.5 * gg[settled[-1]] if settled.size else g_end)
    fig, (ax, ax2) = figure(2, 1, figsize=(6.4, 6.6))
    m = gg <= g_show
    ax.plot(gg[m], yd[m], lw=2, label="desired path $y_d(\\gamma)$")
    k = res.gamma <= g_show
    ax.plot(res.gamma[k], res.y[k], "--", label=f"achieved $y$ vs $\\gamma(t)$ ({_label(res)})")
    ax.set(xlabel="path variable $\\gamma$", ylabel=f"output [{unit}]", title="Fig. 5: desired output vs path variable")
    ax.text(0.98, 0.04, exo.name, transform=ax.transAxes, ha="right", va="bottom", fontsize=8, color="0.3")
    ax.legend(loc="center right", fontsize=8)
    w = res.t <= zoom
    ax2.plot(res.t[w], res.y_d[w], lw=2, label="$y_d(\\gamma(t))$")
    ax2.plot(res.t[w], res.y[w], "--", label="achieved $y(t)$")
    _mark_path_end(ax2, res)
    ax2.set(xlabel="time [s]", ylabel=f"output [{unit}]", xlim=(0, zoom),
            title=f"the same against time, first {zoom:.2g} s (the transient)")
    ax2.legend(loc="lower right", fontsize=8)
    for a in (ax, ax2):
        a.grid(True, alpha=0.3)
    return save(fig, path)


def _three_panel(runs, attr, ylabel, title, path, zoom=None, scale=1.0, zoom_unit=None, limit=None) -> Path:
    """Full length (linear), the transient ``[0, zoom]`` (linear, ``attr`` times ``scale`` in
    ``zoom_unit``, each run's peak in its label) and full length (log) of ``attr`` for each run.

    ``limit`` is ``(value, reference, what)``: +-``value`` lines on the transient panel (drawn when
    within 3 x the peak) and each peak also as a percentage of ``reference`` (``what`` names both).
    """
    zoom = transient_window(runs) if zoom is None else zoom
    fig, (ax1, axz, ax2) = figure(3, 1, figsize=(6.8, 9.6))
    ax2.sharex(ax1)
    quantity = ylabel.split(" [")[0]
    unit = zoom_unit or ylabel.split(" [")[-1].rstrip("]")
    for j, r in enumerate(runs):
        ls = ("-", "--", "-.", ":")[j % 4]
        v = np.asarray(getattr(r, attr), dtype=float)
        i = int(np.argmax(np.abs(v)))
        peak = f"peak {scale * abs(v[i]):.3g} {unit} at {r.t[i]:.3g} s"
        if limit is not None:
            peak += f", {100 * abs(v[i]) / limit[1]:.2g} % of {limit[2][1]}"
        ax1.plot(r.t, v, ls=ls, label=_label(r))
        w = r.t <= zoom
        axz.plot(r.t[w], scale * v[w], ls=ls, label=f"{r.model}: {peak}")
        ax2.semilogy(r.t, np.maximum(np.abs(v), 1e-17), ls=ls, label=_label(r))
    ax1.axvspan(0, zoom, color="0.85", alpha=0.5, lw=0, label=f"zoomed below (first {zoom:.2g} s)")
    ax1.set(ylabel=ylabel, title=title + f", {runs[0].spec.duration:g} s")
    _mark_path_end(axz, runs[0])
    if limit is not None:
        peak = max(float(np.max(np.abs(getattr(r, attr)))) for r in runs)
        if limit[0] <= 3 * peak:  # drawn only where it does not flatten the curves
            for sgn in (1, -1):
                axz.axhline(sgn * scale * limit[0], color="C3", ls="--", lw=1,
                            label=f"+-{limit[2][0]}" if sgn > 0 else None)
    axz.set(xlabel="time [s]", ylabel=f"{quantity} [{unit}]", xlim=(0, zoom), title=f"transient, first {zoom:.2g} s")
    ax2.set(xlabel="time [s]", ylabel=f"|{quantity}| (log)")
    for ax in (ax1, axz, ax2):
        ax.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    axz.legend(fontsize=7, loc="best")
    return save(fig, path)


def plot_tracking_error(runs, path, zoom: float | None = None) -> Path:
    """Figure 6: tracking error ``y - y_d(gamma(t))``: full length, the transient ``[0, zoom]``
    (default :func:`transient_window`), and full length on a log scale."""
    unit = _UNITS.get(runs[0].spec.output, "")
    return _three_panel(runs, "error", f"tracking error [{unit}]", "Fig. 6: tracking error", path, zoom,
                        zoom_unit=f"m{unit}" if unit else None, scale=1e3 if unit else 1.0)


def plot_deformation(runs, path, zoom: float | None = None) -> Path:
    """Figure 7: end-effector deformation ``eta1(t)``: full length, the transient ``[0, zoom]`` in
    mm with the small-deflection limit (5 % of the link, :mod:`flexopt.validity`) when it is in
    range, and full length on a log scale."""
    arm = runs[0].arm
    link = None if arm is None else arm.params.link_length
    limit = None if arm is None else (DEFLECTION_WARNING_RATIO * link, link,
                                      (f"{100 * DEFLECTION_WARNING_RATIO:g} % of the link (small-deflection limit)",
                                       f"the {link:g} m link"))
    return _three_panel(runs, "eta1", "deformation eta1 [m]", "Fig. 7: deformation of the end-effector", path,
                        zoom, scale=1e3, zoom_unit="mm", limit=limit)


def plot_timing_laws(runs, path) -> Path:
    """Torque and ``gamma_dot`` of several runs (both timing laws), first 0.5 s and full length."""
    fig, axes = figure(3, 1, figsize=(6.4, 8.4))
    for r in runs:
        early = r.t <= min(0.5, r.t[-1])
        axes[0].plot(r.t[early], r.tau[early], label=f"{_label(r)} (peak {r.peak_torque:.3g} N m)")
        axes[1].plot(r.t[r.t <= min(0.05, r.t[-1])] * 1e3, r.tau[r.t <= min(0.05, r.t[-1])], label=_label(r))
        axes[2].plot(r.t, r.gamma_dot, label=_label(r))
    axes[0].set(xlabel="time [s]", ylabel="torque [N m]", title="torque, first 0.5 s")
    axes[1].set(xlabel="time [ms]", ylabel="torque [N m]", title="torque, first 50 ms", yscale="symlog")
    axes[1].set_yscale("symlog", linthresh=0.1)
    axes[2].set(xlabel="time [s]", ylabel="path speed $\\dot\\gamma$", title="timing laws")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    return save(fig, path)


def plot_gain_schedule(report: dict, path, schedule=None) -> Path:
    """``|L(v)|`` and the condition number of (27) over the speed range, singular speeds marked."""
    g = report["grid"]
    fig, (ax1, ax2) = figure(2, 1, sharex=True)
    ax1.semilogy(g["speed"], g["norm_L"], ".-")
    ax2.semilogy(g["speed"], g["condition"], ".-")
    for s in report["singular_speeds"]:
        for ax in (ax1, ax2):
            ax.axvline(s["speed"], color="C3", ls="--", lw=1)
        ax1.annotate(f"singular {s['speed']:.4g}", (s["speed"], max(g["norm_L"])), color="C3", fontsize=8)
    if schedule is not None:
        lo, hi = schedule.interval
        ax1.axvspan(lo, hi, color="C2", alpha=0.15,
                    label=f"Chebyshev fit, degree {schedule.degree}, rel. accuracy {schedule.accuracy:.1e}")
        ax1.legend(fontsize=8)
    ax1.set(ylabel="|L(v)|  (Frobenius)", title="gain schedule L(v) = Gamma(v) - K Pi(v)")
    ax2.set(xlabel="path speed v", ylabel="cond of (27)")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
    return save(fig, path)


def write_figures(directory: Path, primary, runs, report: dict, schedule=None) -> None:
    """Write ``fig5_desired_path.png``, ``fig6_tracking_error.png``, ``fig7_deformation.png``,
    ``timing_laws.png`` and ``gain_schedule.png`` into ``directory``.

    Figures 5-7 share one zoom window on the transient (:func:`transient_window` of the runs of
    figures 6 and 7).

    ``primary`` is the run of the problem file; ``runs`` the runs overlaid in figures 6 and 7 (same
    timing law, both models) and in the timing-law figure (all).
    """
    directory = Path(directory)
    same_law = [r for r in runs if r.spec.timing.kind == primary.spec.timing.kind] or [primary]
    zoom = transient_window(same_law)
    plot_desired_path(primary, directory / "fig5_desired_path.png", zoom)
    plot_tracking_error(same_law, directory / "fig6_tracking_error.png", zoom)
    plot_deformation(same_law, directory / "fig7_deformation.png", zoom)
    plot_timing_laws([r for r in runs if r.model == primary.model] or [primary], directory / "timing_laws.png")
    plot_gain_schedule(report, directory / "gain_schedule.png", schedule)
