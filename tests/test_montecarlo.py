"""Monte Carlo robustness study: same seed, same table serially, with processes and on Dask."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flexopt.errors import InvalidInputError
from flexopt.studies import montecarlo as mc

#: short runs (windows after 2 s; the plan ends at 2.7 s) with the 1 s window of tracking_vs_path
CONFIG = mc.StudyConfig(tracking_duration=3.0, path_duration=3.0, mpc_duration=1.0, window=1.0)
SEED = 20261213


@pytest.fixture(scope="module")
def designs():
    return mc.design_controllers(CONFIG)


@pytest.fixture(scope="module")
def serial(designs):
    # the nominal arm (sample 0) and one random draw: 6 simulations
    return mc.run_montecarlo(1, SEED, config=CONFIG, designs=designs, n_jobs=1, progress=False)


def assert_same_rows(serial_table: np.ndarray, other: np.ndarray):
    """``other`` ran the random draw only (no nominal row): bit-identical to the serial draw's rows."""
    a = serial_table[~serial_table["nominal"]]
    assert a.dtype == other.dtype and a.shape == other.shape
    np.testing.assert_array_equal(other["sample"], a["sample"] - 1)
    for name in a.dtype.names:
        if name not in ("sample", "nominal"):
            np.testing.assert_array_equal(a[name], other[name], err_msg=name)


def test_table_layout_and_finite_metrics(serial):
    t = serial.table
    n = len(mc.CONTROLLERS)
    assert t.shape == (2 * n,)
    assert list(t["sample"]) == [0] * n + [1] * n
    assert list(t["controller"]) == list(mc.CONTROLLERS) * 2
    assert list(t["nominal"]) == [True] * n + [False] * n
    np.testing.assert_array_equal(t[["ei", "rho_a", "hub_inertia"]][:n].tolist(), [(1.0, 1.0, 1.0)] * n)
    for m in mc.METRICS:
        assert np.all(np.isfinite(t[m])) and np.all(t[m] >= 0), m
    # the mismatched draw lies in the documented +-10% box
    f = np.array(t[["ei", "rho_a", "hub_inertia"]][n].tolist())
    assert np.all(np.abs(f - 1.0) <= 0.10) and np.all(f != 1.0)
    s = serial.summary()
    assert set(s) == set(mc.CONTROLLERS)
    assert s["path"]["residual_vibration"]["n"] == 1
    # the default plan is the exact one (finite/rest): the nominal run's peak (plan + a small PD correction)
    # is nearer the exact plan's peak than the paper form's
    plans = {p: mc.design_controllers(dataclasses.replace(CONFIG, controllers=("tracking",), tracking_plan=p)).plan
             for p in ("exact", "paper")}
    peak = s["tracking"]["peak_torque"]["nominal"]
    assert abs(peak - plans["exact"].peak_torque) < abs(peak - plans["paper"].peak_torque)


@pytest.fixture(scope="module")
def nominal_scipy():
    """The nominal sample's tracking and path-following rows on the scipy route (solve_ivp, Python RHS)."""
    cfg = dataclasses.replace(CONFIG, controllers=("tracking", "path"), simulator="scipy")
    return {r["controller"]: r for r in mc.run_montecarlo(0, SEED, config=cfg, n_jobs=1, progress=False).rows()}


@pytest.mark.parametrize("simulator", ["scipy", "compiled"])
def test_nominal_sample_reproduces_tracking_vs_path(nominal_scipy, serial, simulator):
    """On each route the study's nominal rows are tracking_vs_path's on the same route to round-off (the
    same integrator on the same closed loop and grid)."""
    from flexopt.studies.tracking_vs_path import compare_tracking_and_path

    from flexopt.studies.tracking_vs_path import EXACT, PATH, TRACKING

    ours = nominal_scipy if simulator == "scipy" else {r["controller"]: r for r in serial.rows() if r["nominal"]}
    rows = compare_tracking_and_path(cases={"nominal": {}}, duration=3.0, simulator=simulator)
    theirs = {"tracking": next(r for r in rows if r["method"] == TRACKING and r["plan"] == EXACT),  # the default plan
              "path": next(r for r in rows if r["method"] == PATH)}
    for key, row in theirs.items():
        for m in mc.METRICS + ("final_offset_m", "residual_vibration_m", "max_deflection_m"):
            assert ours[key][m] == pytest.approx(row[m], rel=1e-12, abs=1e-18), (key, m)


def test_compiled_rows_match_the_scipy_route(serial, nominal_scipy, designs):
    """The default (compiled, CVODES) nominal rows against the scipy route's. Each route controls its local
    error to rtol |x| + atol; the global error of a stable closed loop is taken as <= 100 x that and the two
    routes' errors add: tip metrics within 2 * 100 * (rtol * 0.35 m + atol); the torque K dx within
    sum|gains| times the same bound on states of size <= 10 (SI units: |theta|, |x| < 1, rates < 10)."""
    assert serial.config.simulator == "compiled"
    ours = {r["controller"]: r for r in serial.rows() if r["nominal"]}
    gains = {"tracking": (mc.TRACKING_PD["kp"] + mc.TRACKING_PD["kv"], mc.TRACKING_TOLERANCES["rtol"],
                          mc.TRACKING_TOLERANCES["atol"]),
             "path": (float(np.sum(np.abs(designs.path_controller.K))), 1e-9, 1e-12)}
    for key, (g, rtol, atol) in gains.items():
        tip = 2 * 100 * (rtol * 0.35 + atol)
        assert ours[key]["status"] == nominal_scipy[key]["status"]
        for m in ("residual_vibration", "final_error", "final_offset_m", "residual_vibration_m", "max_deflection_m"):
            assert abs(ours[key][m] - nominal_scipy[key][m]) <= tip, (key, m)
        assert abs(ours[key]["peak_torque"] - nominal_scipy[key]["peak_torque"]) <= g * 2 * 100 * (rtol * 10 + atol)


def test_same_seed_same_table_with_processes(designs, serial):
    par = mc.run_montecarlo(1, SEED, config=CONFIG, designs=designs, n_jobs=2, include_nominal=False,
                            progress=False)
    assert par.backend.startswith("loky")
    assert_same_rows(serial.table, par.table)


def test_same_seed_same_table_on_dask(designs, serial):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        res = mc.run_montecarlo(1, SEED, config=CONFIG, designs=designs, scheduler=cluster.scheduler_address,
                                include_nominal=False, progress=False)
    assert res.backend.startswith("dask")
    assert_same_rows(serial.table, res.table)


def test_different_seeds_differ(designs):
    a, b = mc.draw_samples(8, 1), mc.draw_samples(8, 2)
    assert a.shape == (9, 3) and not np.allclose(a[1:], b[1:])
    np.testing.assert_array_equal(mc.draw_samples(8, 1), a)
    # a larger study extends a smaller one (one (n, 3) draw)
    np.testing.assert_array_equal(mc.draw_samples(3, 1), a[:4])
    only_mpc = dataclasses.replace(CONFIG, controllers=("mpc",))
    d = dataclasses.replace(designs, config=only_mpc)  # the MPC design does not depend on the other fields
    r1 = mc.run_montecarlo(1, 1, config=only_mpc, designs=d, n_jobs=1, include_nominal=False, progress=False)
    r2 = mc.run_montecarlo(1, 2, config=only_mpc, designs=d, n_jobs=1, include_nominal=False, progress=False)
    assert r1.table["ei"][0] != r2.table["ei"][0]
    assert r1.table["residual_vibration"][0] != r2.table["residual_vibration"][0]


def test_distributions():
    rng = np.random.default_rng(0)
    u = mc.UniformMismatch(ei=0.2, rho_a=0.0, hub_inertia=0.05).sample(rng, 2000)
    assert u.shape == (2000, 3)
    assert 0.8 <= u[:, 0].min() < 0.81 and 1.19 < u[:, 0].max() <= 1.2
    np.testing.assert_array_equal(u[:, 1], 1.0)
    n = mc.NormalMismatch(ei=0.1, clip=2.0).sample(rng, 2000)
    assert np.all(np.abs(n[:, 0] - 1) <= 0.2 + 1e-15)
    assert np.std(n[:, 1]) == pytest.approx(0.05, rel=0.1)


@pytest.mark.parametrize("kwargs, field", [
    ({"n_samples": -1}, "n_samples"),
    ({"n_jobs": 0}, "n_jobs"),
    ({"scheduler": 42}, "scheduler"),
])
def test_invalid_inputs(designs, kwargs, field):
    args = {"n_samples": 1, "seed": 0, "config": CONFIG, "designs": designs, "progress": False, **kwargs}
    with pytest.raises(InvalidInputError, match=field):
        mc.run_montecarlo(**args)


@pytest.mark.parametrize("make, field", [
    (lambda: mc.UniformMismatch(ei=1.0), "ei"),
    (lambda: mc.NormalMismatch(ei=0.4, clip=3.0), "clip"),
    (lambda: mc.StudyConfig(controllers=("lqr",)), "controllers"),
    (lambda: mc.StudyConfig(tracking_duration=2.0), "tracking_duration"),
    (lambda: mc.StudyConfig(window=3.0, mpc_duration=2.0), "window"),
    (lambda: mc.StudyConfig(simulator="ode45"), "simulator"),
])
def test_invalid_settings(make, field):
    with pytest.raises(InvalidInputError, match=field):
        make()


def test_outputs_written(serial, tmp_path):
    import csv

    csv_path = serial.write_csv(tmp_path / "montecarlo.csv")
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    n = len(mc.CONTROLLERS)
    assert len(rows) == 2 * n and rows[n]["controller"] == "tracking"
    assert float(rows[4]["residual_vibration"]) == serial.table["residual_vibration"][4]  # exact round trip
    md = serial.summary_markdown()
    assert "| path following (internal model + LQR) | residual vibration [µm] |" in md
    png = serial.plot(tmp_path / "montecarlo.png")
    assert png.stat().st_size > 10_000


def _synthetic(peaks_mpc, statuses_mpc):
    """A MonteCarloResult from a hand-made table: nominal + len(peaks_mpc) draws, all controllers."""
    rows = []
    for i, (pk, st) in enumerate(zip([0.19] + list(peaks_mpc), ["optimal"] + list(statuses_mpc))):
        for c in mc.CONTROLLERS:
            peak = pk if c == "mpc" else 6e-3
            # final_offset_m, residual_vibration_m, settle_time_s, peak_command, saturated_time_s, max_deflection_m
            rows.append((i, i == 0, c, 1.0, 1.0, 1.0, 1e-6, 1e-6, peak, st if c == "mpc" else "optimal", 0,
                         1e-6, 1e-6, 2.0, peak, 0.0, 1e-3))
    table = np.array(rows, dtype=mc._DTYPE)
    return mc.MonteCarloResult(table=table, seed=0, distribution=mc.UniformMismatch(), config=mc.FULL,
                               n_samples=len(peaks_mpc))


def test_summary_states_limit_breaches_and_non_optimal_draws_per_controller():
    """The MPC draws over |tau| <= 0.2 N m and those that ended "infeasible" are counted in the
    summary table (formerly only percentiles of the peak torque were shown)."""
    res = _synthetic([0.19, 0.25, 0.262, 0.2, 0.21], ["optimal", "infeasible", "optimal", "optimal", "infeasible"])
    o = res.outcomes()
    assert o["mpc"]["torque_limit"] == mc.MPC_SHOWCASE["umax"] == 0.2
    assert o["mpc"]["n"] == 5 and o["mpc"]["n_over_limit"] == 3  # 0.2 itself holds the limit
    assert o["mpc"]["worst_torque"] == 0.262
    assert o["mpc"]["n_not_optimal"] == 2 and o["mpc"]["statuses"] == {"infeasible": 2, "optimal": 3}
    assert o["mpc"]["nominal_over_limit"] is False and o["mpc"]["nominal_status"] == "optimal"
    for c in ("tracking", "path"):
        assert o[c]["torque_limit"] is None and o[c]["n_over_limit"] == 0 and o[c]["n_not_optimal"] == 0
    # the robust MPC's rows of the synthetic table hold 0.2 N m (6e-3) and are all optimal
    assert o["mpc_robust"]["torque_limit"] == 0.2 and o["mpc_robust"]["n_over_limit"] == 0
    assert o["mpc_robust"]["n_not_optimal"] == 0
    md = res.summary_markdown()
    assert "| MPC on gamma_ddot (showcase path) | abs(tau) <= 0.2 N m | 3 of 5 | 0.262 | 2 of 5 | 2 infeasible |" in md
    assert "| reference tracking (inversion + PD) | none | – | – | 0 of 5 | – |" in md
    text = res.outcomes_text()
    assert "3 of 5 draws commanding above |tau| <= 0.2 N m (worst 0.262 N m)" in text and "2 infeasible" in text


def test_shared_outcome_columns_on_the_design_plant(serial):
    """Every row carries the shared outcome metrics; on the design plant the command is the applied
    torque, and only the MPC has a limit to be above."""
    t = serial.table
    assert set(mc.OUTCOME_COLUMNS) <= set(t.dtype.names)
    np.testing.assert_array_equal(t["peak_command"], t["peak_torque"])
    assert np.all(t["saturated_time_s"][~np.isin(t["controller"], list(mc.MPC_ROBUST))] == 0.0)
    assert np.all(np.isfinite(t["residual_vibration_m"])) and np.all(t["residual_vibration_m"] >= 0)


def test_evaluation_plant_rows_are_what_run_design_gives():
    """plant = "evaluation": the nominal tracking row is run_design of the same plan on the lab
    set-up's plant of the nominal arm, metric for metric (the study adds nothing of its own)."""
    from flexopt import FlexibleArm
    from flexopt.evaluate import LabSetup, run_design

    cfg = dataclasses.replace(mc.FAST, plant="evaluation", tracking_plan="exact", controllers=("tracking",))
    res = mc.run_montecarlo(0, 0, config=cfg, n_jobs=1, progress=False)
    row = res.rows()[0]
    d = mc.design_controllers(cfg)
    ev = run_design(d.plan, LabSetup().plant(FlexibleArm()), cfg.tracking_duration, planning_arm=FlexibleArm(),
                    window_s=cfg.window)
    for k in ("final_offset_m", "residual_vibration_m", "peak_command", "max_deflection_m", "saturated_time_s"):
        assert row[k] == ev.metrics[k], k
    assert row["status"] == "optimal" and row["peak_torque"] == ev.metrics["peak_torque"]
    assert "evaluation plant: 4 appended modes" in res.summary_markdown()


def test_joint_reference_is_the_spline_bit_for_bit(designs):
    """The study's joint reference (planned once, evaluated in scalar arithmetic) gives the values of
    flexopt.simulate.joint_reference's spline exactly, at the knots, between them, at random times and
    after the end, and survives pickling (it is shipped to the workers)."""
    import pickle

    from flexopt import FlexibleArm
    from flexopt.simulate import joint_reference

    ref = designs.joint_reference
    t = np.linspace(0.0, CONFIG.tracking_duration, int(round(CONFIG.tracking_duration * 1000)) + 1)
    np.testing.assert_array_equal(ref.t, t)
    theirs, _ = joint_reference(designs.plan, FlexibleArm(), t)
    rng = np.random.default_rng(0)
    pts = np.concatenate([t, t[:-1] + 0.37e-3, rng.uniform(0.0, t[-1], 5000), [t[-1] + 0.1, designs.plan.tf]])
    again = pickle.loads(pickle.dumps(ref))
    for x in pts:
        assert ref(float(x)) == theirs(float(x)) == again(float(x)), x


def test_per_draw_cost_reported(serial):
    """Every controller's rows have a positive per-draw cost; one draw of all is their sum; the summary says it."""
    cost = serial.per_draw_s()
    assert set(cost) == set(mc.CONTROLLERS) | {"draw"}
    for c in mc.CONTROLLERS:
        assert cost[c]["n"] == 2  # the nominal arm and the draw
        assert 0 < cost[c]["median"] <= cost[c]["max"] and cost[c]["cpu_mean"] > 0
    assert cost["draw"]["cpu_mean"] == pytest.approx(sum(cost[c]["cpu_mean"] for c in mc.CONTROLLERS), rel=1e-12)
    assert "per-draw cost in the worker" in serial.summary_markdown()
    assert _synthetic([0.19], ["optimal"]).per_draw_s() == {}  # no timings, no claim


def test_robust_mpc_row_runs_the_robust_option(serial):
    """The "mpc_robust" rows are the same MPC design with the fast form's robust option: another run
    than the "mpc" rows, keeping the limit (the issue's 1.001 umax on the output grid) with every
    step optimal on the nominal arm and the draw (the option's own tests cover the worst draws)."""
    t = serial.table
    nom, rob = t[t["controller"] == "mpc"], t[t["controller"] == "mpc_robust"]
    assert rob.size == nom.size == 2
    np.testing.assert_array_equal(rob["ei"], nom["ei"])
    assert np.all(rob["peak_command"] != nom["peak_command"])
    assert np.all(rob["peak_command"] <= 1.001 * mc.TORQUE_LIMITS["mpc_robust"])
    assert np.all(rob["status"] == "optimal")


def test_designs_are_made_once_per_design_fields():
    """design_controllers returns the same design objects for configs that differ only outside
    DESIGN_FIELDS (the plant, the window, the simulator), each with its own config; another
    tracking plan is a new design."""
    cfg = dataclasses.replace(mc.FAST, controllers=("tracking",))
    a = mc.design_controllers(cfg)
    other = dataclasses.replace(cfg, plant="evaluation", window=0.4, simulator="scipy")
    b = mc.design_controllers(other)
    assert b.plan is a.plan and b.joint_reference is a.joint_reference
    assert a.config == cfg and b.config == other
    c = mc.design_controllers(dataclasses.replace(cfg, tracking_plan="paper"))
    assert c.plan is not a.plan and c.plan.peak_torque != a.plan.peak_torque
    # a study with designs of another config is still refused (run_montecarlo's check)
    with pytest.raises(InvalidInputError) as e:
        mc.run_montecarlo(0, 0, config=cfg, designs=c, n_jobs=1, progress=False)
    assert e.value.field == "designs"
