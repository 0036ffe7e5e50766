"""Figures of an MPC run against the smooth baseline: path speed, torque, path error."""

from __future__ import annotations

from pathlib import Path

from flexopt.plotting import figure, save

__all__ = ["plot_speed", "plot_torque", "plot_path_error", "write_figures"]


def plot_speed(run, baseline, path) -> Path:
    """``gamma_dot(t)`` of the MPC and the baseline against ``v_d``, the MPC's speed target (when it
    differs from ``v_d``), ``vmax`` and the singular speed."""
    d = run.design
    fig, ax = figure()
    ax.plot(run.t, run.gamma_dot, label="MPC")
    ax.plot(baseline.t, baseline.gamma_dot, "--", label=f"baseline ({baseline.spec.timing.kind})")
    ax.axhline(d.speed, color="k", lw=0.8, ls=":", label=f"$v_d$ = {d.speed:g}")
    if d.speed_target != d.speed:
        ax.axhline(d.speed_target, color="C2", lw=0.8, ls="-.", label=f"MPC speed target = {d.speed_target:g}")
    ax.axhline(d.spec.vmax, color="C3", lw=0.8, ls="--", label=f"vmax = {d.spec.vmax:g}")
    ax.axhline(d.first_singular_speed, color="C3", lw=1.2, label=f"singular speed {d.first_singular_speed:.4g}")
    ax.set(xlabel="time [s]", ylabel="path speed $\\dot\\gamma$", title=f"path speed ({run.model} plant)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, path)


def plot_torque(run, baseline, path) -> Path:
    """Torque of the MPC and the baseline against ``+-umax`` (first 0.6 s and full length)."""
    umax = run.design.spec.umax
    fig, axes = figure(2, 1)
    for ax, tmax in zip(axes, (min(0.6, run.t[-1]), run.t[-1])):
        m, mb = run.t <= tmax, baseline.t <= tmax
        ax.plot(run.t[m], run.tau[m], label=f"MPC (max {run.max_torque:.4g} N m)")
        ax.plot(baseline.t[mb], baseline.tau[mb], "--", label=f"baseline (max {baseline.peak_torque:.4g} N m)")
        for s in (1, -1):
            ax.axhline(s * umax, color="C3", lw=0.9, label="limit" if s == 1 else None)
        ax.set(xlabel="time [s]", ylabel="torque [N m]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"torque against the limit {umax:g} N m ({run.model} plant)")
    axes[0].legend(fontsize=8)
    return save(fig, path)


def plot_path_error(run, baseline, path) -> Path:
    """Path error ``y - y_d(gamma)`` of the MPC and the baseline."""
    fig, ax = figure()
    ax.plot(run.t, run.error, label="MPC")
    ax.plot(baseline.t, baseline.error, "--", label="baseline")
    end = run.path_end_time
    if end is not None:
        ax.axvline(end, color="C0", lw=0.8, ls=":", label=f"MPC path end {end:.3f} s")
    ax.set(xlabel="time [s]", ylabel="path error [rad]", title=f"path error ({run.model} plant)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, path)


def write_figures(directory, run, baseline) -> None:
    """Write ``mpc_speed.png``, ``mpc_torque.png`` and ``mpc_path_error.png``."""
    directory = Path(directory)
    plot_speed(run, baseline, directory / "mpc_speed.png")
    plot_torque(run, baseline, directory / "mpc_torque.png")
    plot_path_error(run, baseline, directory / "mpc_path_error.png")
