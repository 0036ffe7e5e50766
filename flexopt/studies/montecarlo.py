"""Monte Carlo robustness study: three controllers designed on the nominal arm, run on mismatched arms.

Each sample draws factors for the flexural rigidity ``EI``, the mass per length ``rho*A`` and the
hub inertia ``I_H`` (default: independent, uniform on ``1 +- 10%``; see :class:`UniformMismatch`
and :class:`NormalMismatch`) and simulates, on the **nonlinear** model of that arm:

* ``"tracking"``: reference tracking, the stable-inversion plan (tf = 2.7 s, p = 12; the exact
  form by default, the paper's with ``tracking_plan = "paper"``, see :class:`StudyConfig`) on the
  nominal arm's own transfer function plus the joint PD (22) (Kp = 4, Kv = 0.33) around the
  joint trajectory planned on the nominal linear model
  (:func:`flexopt.inversion.tracking.reference_tracking`); task: the tip from rest to
  ``yf = -0.35`` m, as in :mod:`flexopt.studies.tracking_vs_path`.
* ``"path"``: path following, path (29) in metres (``output = "tip"``), omega_d = 20, smooth timing
  law (k = 10, v_d = 0.2), LQR preset (30), controller designed on the nominal arm
  (:func:`flexopt.pathfollow.simulate_path_following`); same task.
* ``"mpc"``: the MPC on ``gamma_ddot`` of :mod:`flexopt.mpc` on its showcase path (the paper's
  section 5.2 path: tip angle to pi/8 rad, i.e. the tip to 0.2258 m, v_d = 2, speed target 2.2, ``|tau| <= 0.2``
  N m, horizon 0.16 s, Ts = 10 ms; as ``problems/mpc_path_following.toml``). A *different task*:
  its numbers compare with the other two in kind, not one to one. Its first plan at rest comes
  from the IPOPT reference form, computed once on the nominal design.
* ``"mpc_robust"``: the same MPC model with the fast form's robust option (``robust =
  "disturbance"``: an offset-free estimate of the mismatch's effect on the torque and a margin
  growing over the horizon, docs/guide/mpc.md), aiming at v_d (its speed target,
  :func:`flexopt.mpc.design.robust_target`); same task as ``"mpc"``.

Metrics per (sample, controller), all in SI units (tip position in metres, also for the MPC):

* ``residual_vibration = max |y - y_ref|`` over the last ``window`` seconds (default 1 s), ``y``
  the tip position and ``y_ref`` the controller's own reference (the plan; the path
  ``y_d(gamma(t))``);
* ``final_error = |y(T) - y_final|`` (``y_final`` the task's final tip position);
* ``peak_torque = max |tau|`` over the run (the total applied torque);
* the shared outcome metrics of :mod:`flexopt.evaluate.metrics` (:data:`OUTCOME_COLUMNS`, the names
  of ``summary.json``'s ``evaluation``): ``final_offset_m``, ``residual_vibration_m`` (offset
  removed: unlike ``residual_vibration``, which keeps the offset and refers to the controller's own
  reference), ``settle_time_s`` (band 1e-4 m; inf when the run ends outside it), ``peak_command``,
  ``saturated_time_s`` (above :data:`TORQUE_LIMITS`), ``max_deflection_m``.

With ``StudyConfig(plant="evaluation")`` every run goes through :func:`flexopt.evaluate.run_design`
on the draw's evaluation plant (``lab``: appended modes, damping, amplifier, friction, encoder,
tip sensor, Kalman observer), the MPC as :class:`~flexopt.mpc.MPCSampled`; a run that diverges is
a row with status ``diverged`` and infinite metrics.

Determinism: all factors are drawn up front in the calling process from
``numpy.random.default_rng(seed)`` (one ``(n, 3)`` draw, so the first rows of a larger study are
the samples of a smaller one); the controllers are designed once there and shipped to the workers,
with what does not depend on the draw (reference tracking's joint reference, planned on the nominal
linear model: :class:`~flexopt.simulate.JointReference`); every task builds its own solver objects (no warm-start
state crosses tasks). The table is therefore identical serially, with joblib processes and on a
Dask cluster (checked in ``tests/test_montecarlo.py``). Wall times are kept out of the table.

Parallelism: :func:`joblib.Parallel` with a tqdm progress bar (``return_as="generator"``),
``backend="loky"`` processes with ``n_jobs`` workers; with ``scheduler="tcp://host:port"`` (or a
``distributed.Client``) the same call runs under ``joblib.parallel_config(backend="dask")``.

Cost: :meth:`MonteCarloResult.per_draw_s` (also a line of the summary and ``run_study``'s
``per_draw_s``) gives each controller's seconds per draw in its worker, to size a cluster. On the
design plant the tracking and path-following runs are compiled by default
(``StudyConfig.simulator = "compiled"``, :mod:`flexopt.simcore`): with ``"scipy"`` their nonlinear
simulations take nearly all of a draw, scipy's DOP853 calling the Python right-hand side
~65 000-80 000 times per 5 s run (``benchmarks/bench_montecarlo.py`` and ``benchmarks/README.md``).

Example
-------
>>> from flexopt.studies.montecarlo import run_montecarlo, FAST          # doctest: +SKIP
>>> res = run_montecarlo(8, seed=1, n_jobs=2, config=FAST)              # doctest: +SKIP
>>> res.summary()["path"]["residual_vibration"]["median"]              # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flexopt.arm import IST_ARM, FlexibleArm
from flexopt import validate
from flexopt.errors import InvalidInputError, SimulationDivergedError
from flexopt.evaluate import (DEFAULT_SETTLE_BAND_M, DEFAULT_VELOCITY_FILTER_HZ, JointPDTracking, LabSetup, evaluate,
                              outcome_metrics, run_design)
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.mpc import FastMPC, MPCSampled, MPCSpec, ReferenceMPC, design_mpc, run_mpc
from flexopt.mpc.design import robust_target
from flexopt.pathfollow.compiled import SIMULATORS
from flexopt.pathfollow import (PathSpec, SmoothTiming, decaying_step_path, design_path_controller,
                                simulate_path_following)
from flexopt.plant import TransferFunctionPlant
from flexopt.plotting import figure, save
from flexopt import simcore
from flexopt.simulate import MODELS, JointPD, JointReference, joint_reference, simulate
from flexopt.studies.tables import markdown_table, write_rows

__all__ = [
    "showcase_mpc_design",
    "showcase_mpc_spec",
    "UniformMismatch",
    "NormalMismatch",
    "StudyConfig",
    "FULL",
    "FAST",
    "CONTROLLERS",
    "METRICS",
    "Designs",
    "design_controllers",
    "draw_samples",
    "run_montecarlo",
    "MonteCarloResult",
    "TORQUE_LIMITS",
    "plot_montecarlo",
    "run_study",
]

#: controllers of the study, in table order
CONTROLLERS = ("tracking", "path", "mpc", "mpc_robust")
LABELS = {"tracking": "reference tracking (inversion + PD)", "path": "path following (internal model + LQR)",
          "mpc": "MPC on gamma_ddot (showcase path)",
          "mpc_robust": "MPC on gamma_ddot, robust option (showcase path)"}
#: per-row metrics [m, m, N m]
METRICS = ("residual_vibration", "final_error", "peak_torque")
#: the shared outcome metrics of every row (flexopt.evaluate.metrics; ``settle_time_s`` is inf when the
#: run ends outside the band)
OUTCOME_COLUMNS = ("final_offset_m", "residual_vibration_m", "settle_time_s", "peak_command", "saturated_time_s",
                   "max_deflection_m")
#: the plants a study runs on (:class:`StudyConfig`)
PLANTS = ("design", "evaluation")
#: reference tracking's plan forms (:class:`StudyConfig`): (cancellation, initial_conditions)
TRACKING_PLANS = {"paper": ("laplace", "torque"), "exact": ("finite", "rest")}
#: table labels of the shared metrics (the study's own metrics are labelled by their names)
METRIC_LABELS = {"residual_vibration_m": "residual vibration, offset removed", "settle_time_s": "settle time (1e-4 m)",
                 "peak_command": "peak command", "saturated_time_s": "time over the limit"}
#: the metrics :meth:`MonteCarloResult.summary` gives percentiles of
SUMMARY_METRICS = METRICS + ("residual_vibration_m", "settle_time_s", "peak_command", "saturated_time_s")
#: mismatched parameters, in the column order of the drawn factors
PARAMETERS = ("ei", "rho_a", "hub_inertia")
PERCENTILES = (5.0, 25.0, 50.0, 75.0, 95.0)
#: seconds an idle loky worker stays alive (reused by a following study within that time)
LOKY_IDLE_TIMEOUT = 20

#: the MPC showcase (``problems/mpc_path_following.toml``): path, speed (the smooth law's v_d), limits, and
#: the speed the MPC's cost pulls towards: ``speed_target`` = vmax for the nominal MPC (as in the problem
#: file); the robust option aims at :func:`flexopt.mpc.design.robust_target` of it (v_d, where its margins
#: are measured; as the problem's ``compare_robust``)
MPC_SHOWCASE = {"yf": math.pi / 8, "omega_d": 20.0, "speed": 2.0, "k": 10.0, "umax": 0.2, "vmax": 2.2,
                "amax": 50.0, "horizon": 0.16, "sample_time": 0.01, "speed_target": 2.2}


#: the torque limit [N m] each controller is designed to hold (the MPC's ``umax``; reference tracking
#: and path following have none). A draw breaks it when its ``peak_torque`` exceeds it (the MPC's own
#: ``torque_limit_held`` test, no tolerance).
TORQUE_LIMITS = {"tracking": None, "path": None, "mpc": MPC_SHOWCASE["umax"], "mpc_robust": MPC_SHOWCASE["umax"]}


@dataclass(frozen=True)
class UniformMismatch:
    """Independent factors uniform on ``[1 - w, 1 + w]`` for ``EI``, ``rho*A`` and the hub inertia.

    Parameters
    ----------
    ei, rho_a, hub_inertia : float
        Half widths ``w`` in ``[0, 1)`` (default 0.10: +-10%).
    """

    ei: float = 0.10
    rho_a: float = 0.10
    hub_inertia: float = 0.10

    def __post_init__(self):
        for p in PARAMETERS:  # a relative spread
            object.__setattr__(self, p, validate.number(p, getattr(self, p), nonnegative=True, below=1))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Factors, shape ``(n, 3)``, columns ``ei, rho_a, hub_inertia`` (one ``rng.random((n, 3))`` draw)."""
        w = np.array([getattr(self, p) for p in PARAMETERS])
        return 1.0 + w * (2.0 * rng.random((n, len(PARAMETERS))) - 1.0)

    def describe(self) -> str:
        return ", ".join(f"{p} x U[1 - {getattr(self, p):g}, 1 + {getattr(self, p):g}]" for p in PARAMETERS)


@dataclass(frozen=True)
class NormalMismatch:
    """Independent factors ``1 + s N(0, 1)``, clipped to ``1 +- clip s`` (keeps every parameter > 0).

    Parameters
    ----------
    ei, rho_a, hub_inertia : float
        Relative standard deviations ``s`` in ``[0, 1)`` (default 0.05).
    clip : float
        Clipping in standard deviations (default 3); ``clip * s`` must stay below 1.
    """

    ei: float = 0.05
    rho_a: float = 0.05
    hub_inertia: float = 0.05
    clip: float = 3.0

    def __post_init__(self):
        for p in PARAMETERS:  # a relative spread
            object.__setattr__(self, p, validate.number(p, getattr(self, p), nonnegative=True, below=1))
        object.__setattr__(self, "clip", validate.number("clip", self.clip, positive=True))
        if max(getattr(self, p) for p in PARAMETERS) * self.clip >= 1:
            raise InvalidInputError("clip", f"must keep clip * std below 1 (positive parameters), got {self.clip!r}")

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Factors, shape ``(n, 3)`` (one ``rng.standard_normal((n, 3))`` draw)."""
        s = np.array([getattr(self, p) for p in PARAMETERS])
        z = np.clip(rng.standard_normal((n, len(PARAMETERS))), -self.clip, self.clip)
        return 1.0 + s * z

    def describe(self) -> str:
        return ", ".join(f"{p} x (1 + {getattr(self, p):g} N(0, 1))" for p in PARAMETERS) + \
            f", clipped at {self.clip:g} sigma"


@dataclass(frozen=True)
class StudyConfig:
    """Durations and options of the runs (the designs do not depend on them, except the path spec).

    Attributes
    ----------
    yf : float
        Tip target of the tracking and path tasks [m].
    tracking_duration, path_duration, mpc_duration : float
        Simulated time per controller [s]; tracking needs ``>= 2.7 + window`` for the residual
        window to lie after the plan.
    window : float
        Residual-vibration window at the end of each run [s].
    model : {"nonlinear", "linear"}
        Simulated plant model.
    controllers : tuple of str
        Subset of :data:`CONTROLLERS`.
    plant : {"design", "evaluation"}
        ``"design"``: each draw's arm as the design model, the laws continuous on the true state
        (the study as it always was). ``"evaluation"``: each draw's arm as an evaluation plant
        (``lab``: appended modes, damping, amplifier, friction, encoder, tip sensor, observer), every
        controller run sampled by :func:`flexopt.evaluate.run_design`; saturation at
        :data:`TORQUE_LIMITS` (the MPC's limit; none for the two others).
    lab : LabSetup
        The evaluation plant's set-up (``plant = "evaluation"``).
    tracking_plan : {"exact", "paper"}
        Reference tracking's plan: the exact one (``"finite"``, ``"rest"``: the arm at rest at tf on
        its design model, so what remains is the mismatch's; the default) or the paper's form
        (``cancellation = "laplace"``, torque initial conditions: it leaves ~1 µm of its own residual
        on the design model, whatever the mismatch).
    simulator : {"compiled", "scipy"}
        The design plant's tracking and path-following runs: the closed loop compiled into one
        CasADi expression and integrated by CVODES (:mod:`flexopt.simcore`, the default; the same
        tolerances, 100-300 times faster, the tip within ~1e-10 m of the other route), or scipy's
        ``solve_ivp`` on the Python right-hand side (:func:`flexopt.simulate.simulate`); the MPC's
        sample intervals on the same route (:func:`flexopt.mpc.run_mpc`'s ``simulator``). The
        evaluation plant always runs its own sampled loop.
    """

    yf: float = -0.35
    tracking_duration: float = 5.0
    path_duration: float = 5.0
    mpc_duration: float = 2.0
    window: float = 1.0
    model: str = "nonlinear"
    controllers: tuple = CONTROLLERS
    plant: str = "design"
    lab: LabSetup = LabSetup()
    tracking_plan: str = "exact"
    simulator: str = "compiled"

    def __post_init__(self):
        for name in ("tracking_duration", "path_duration", "mpc_duration", "window"):
            object.__setattr__(self, name, validate.number(name, getattr(self, name), positive=True))
        if self.tracking_duration < 2.7:
            raise InvalidInputError("tracking_duration",
                                    f"must be >= the plan's tf = 2.7 s, got {self.tracking_duration!r}")
        if self.window > min(self.tracking_duration, self.path_duration, self.mpc_duration):
            raise InvalidInputError("window", f"must not exceed the shortest duration, got {self.window!r}")
        validate.string("model", self.model, MODELS)
        validate.string("plant", self.plant, PLANTS)
        validate.instance("lab", self.lab, LabSetup)
        validate.string("tracking_plan", self.tracking_plan, TRACKING_PLANS)
        validate.string("simulator", self.simulator, SIMULATORS)
        ctrl = tuple(self.controllers)
        bad = [c for c in ctrl if c not in CONTROLLERS]
        if bad or not ctrl or len(set(ctrl)) != len(ctrl):
            raise InvalidInputError("controllers",
                                    f"must be distinct names from {', '.join(CONTROLLERS)}, got {ctrl!r}")
        object.__setattr__(self, "controllers", tuple(c for c in CONTROLLERS if c in ctrl))


#: the study's settings (5 s runs as in tracking_vs_path, MPC 2 s)
FULL = StudyConfig()
#: shorter runs for ``fast`` (CI, notebooks): a 0.5 s residual window, still after the plan (2.7 s), after
#: the path is 99.9% complete (~2.4 s; y_d is still ~20 µm short of yf at 3.2 s) and after the MPC's
#: path end (~0.29 s)
FAST = StudyConfig(tracking_duration=3.2, path_duration=3.2, mpc_duration=1.0, window=0.5)


@dataclass(frozen=True)
class Designs:
    """The controllers designed once on the nominal arm (picklable; shipped to every worker).

    Attributes
    ----------
    config : StudyConfig
    plan : InversionResult or None
        Exact stable-inversion plan (tracking).
    path_spec : PathSpec or None
    path_controller : PathController or None
    mpc_design : MPCDesign or None
    mpc_initial_plan : ndarray, shape (N,), or None
        The IPOPT reference form's plan at rest (the RTI's first linearisation point).
    mpc_robust_design : MPCDesign or None
        The design of the robust option's runs: ``mpc_design`` at its ``robust_speed_target``
        (:func:`flexopt.mpc.design.robust_target`); None unless ``"mpc_robust"`` is run.
    mpc_robust_initial_plan : ndarray, shape (N,), or None
        Its plan at rest.
    design_time_s : float
    joint_reference : JointReference or None
        Reference tracking's joint trajectory, planned once on the nominal linear model over
        ``config.tracking_duration`` (it does not depend on the draw).
    """

    config: StudyConfig
    plan: object = None
    path_spec: object = None
    path_controller: object = None
    mpc_design: object = None
    mpc_initial_plan: np.ndarray | None = None
    mpc_robust_design: object = None
    mpc_robust_initial_plan: np.ndarray | None = None
    design_time_s: float = 0.0
    joint_reference: object = None


#: reference tracking's joint PD (22) gains and integrator tolerances, as in
#: :func:`flexopt.inversion.tracking.reference_tracking` (the study runs its steps with the joint
#: reference planned once; ``tests/test_montecarlo.py`` checks the rows against that function)
TRACKING_PD = {"kp": 4.0, "kv": 0.33}
TRACKING_TOLERANCES = {"rtol": 1e-10, "atol": 1e-13}
#: rate of the joint reference's samples and of the design-plant tracking run's output [Hz]
TRACKING_RATE_HZ = 1000.0


def tracking_reference(plan, duration: float) -> JointReference:
    """The plan's joint reference on the nominal linear model over ``[0, duration]`` at
    :data:`TRACKING_RATE_HZ` (the samples of :func:`flexopt.simulate.joint_reference`)."""
    t = np.linspace(0.0, duration, int(round(duration * TRACKING_RATE_HZ)) + 1)
    ref, _ = joint_reference(plan, FlexibleArm(), t)
    return ref


#: the :class:`StudyConfig` fields the designs depend on (the plant, the window, the model and the
#: simulator only change how the designs are run)
DESIGN_FIELDS = ("yf", "tracking_duration", "path_duration", "mpc_duration", "controllers", "tracking_plan")
#: designs already made in this process, keyed on :data:`DESIGN_FIELDS` (the studies on the design and
#: on the evaluation plant share them)
_DESIGNS: dict = {}


def design_controllers(config: StudyConfig = FULL) -> Designs:
    """Design the study's controllers on the nominal IST arm (a few seconds; MPC dominates).

    The designs are deterministic functions of the config's :data:`DESIGN_FIELDS` (all immutable):
    a second call with the same values returns the first call's designs (with ``config`` replaced and
    the first call's ``design_time_s``), so the two plants' studies of one run design once. Tasks never
    change the designs (each builds its own solver objects).
    """
    validate.instance("config", config, StudyConfig)
    key = tuple(getattr(config, f) for f in DESIGN_FIELDS)
    if key in _DESIGNS:
        return dataclasses.replace(_DESIGNS[key], config=config)
    if len(_DESIGNS) >= 4:  # a few configs per process at most; drop the oldest
        _DESIGNS.pop(next(iter(_DESIGNS)))
    _DESIGNS[key] = designs = _design_controllers(config)
    return designs


def _design_controllers(config: StudyConfig) -> Designs:
    t0 = time.perf_counter()
    nominal = FlexibleArm()
    out = {}
    if "tracking" in config.controllers:
        cancellation, ics = TRACKING_PLANS[config.tracking_plan]
        out["plan"] = stable_inversion(TransferFunctionPlant.from_arm(nominal),
                                       OutputPlan(tf=2.7, yf=config.yf, cancellation=cancellation,
                                                  initial_conditions=ics))
        out["joint_reference"] = tracking_reference(out["plan"], config.tracking_duration)
    if "path" in config.controllers:
        spec = PathSpec(exosystem=decaying_step_path(config.yf, 20.0), timing=SmoothTiming(speed=0.2, k=10.0),
                        lqr="eq30", duration=config.path_duration, output="tip")
        out["path_spec"] = spec
        out["path_controller"] = design_path_controller(spec, nominal)
    if {"mpc", "mpc_robust"} & set(config.controllers):  # one model: the robust option is the fast form's
        out["mpc_design"] = design = showcase_mpc_design(config.mpc_duration, nominal)
        out["mpc_initial_plan"] = ReferenceMPC(design).plan_at_rest()
    if "mpc_robust" in config.controllers:
        # the robust option at its own speed target (the cost only: no rebuild), from its own plan at rest
        out["mpc_robust_design"] = robust = design.with_speed_target(design.robust_speed_target)
        out["mpc_robust_initial_plan"] = ReferenceMPC(robust).plan_at_rest()
    return Designs(config=config, design_time_s=time.perf_counter() - t0, **out)


def showcase_mpc_spec(**spec) -> MPCSpec:
    """The :class:`~flexopt.mpc.MPCSpec` of :data:`MPC_SHOWCASE` (limits, horizon, sample time, speed
    target: ``speed_target``, or :func:`~flexopt.mpc.design.robust_target` of it when ``spec`` sets
    ``robust = "disturbance"``);
    ``spec`` sets further fields (e.g. ``robust``, or the target itself)."""
    s = MPC_SHOWCASE
    target = s["speed_target"] if spec.get("robust", "none") == "none" else robust_target(s["speed_target"], s["speed"])
    return MPCSpec(**{"umax": s["umax"], "vmax": s["vmax"], "amax": s["amax"], "horizon": s["horizon"],
                      "sample_time": s["sample_time"], "speed_target": target, **spec})


def showcase_mpc_design(duration: float, arm: FlexibleArm | None = None, **spec):
    """The MPC of :data:`MPC_SHOWCASE` on ``arm`` (default IST) over ``duration`` [s]: its path (tip
    angle), the smooth law's ``v_d`` and ``k``, the gain (30) preset; ``spec`` sets further
    :class:`~flexopt.mpc.MPCSpec` fields (e.g. ``robust``)."""
    s = MPC_SHOWCASE
    ps = PathSpec(exosystem=decaying_step_path(s["yf"], s["omega_d"]), timing=SmoothTiming(speed=s["speed"], k=s["k"]),
                  lqr="eq30", duration=duration, output="tip_angle")
    return design_mpc(ps, showcase_mpc_spec(**spec), FlexibleArm() if arm is None else arm)


def draw_samples(n_samples: int, seed, distribution=None, include_nominal: bool = True) -> np.ndarray:
    """All factors of a study, drawn up front: shape ``(n_samples + include_nominal, 3)``.

    Row 0 is the nominal arm ``(1, 1, 1)`` when ``include_nominal``; the others come from one
    ``distribution.sample(numpy.random.default_rng(seed), n_samples)`` call.
    """
    n_samples = validate.integer("n_samples", n_samples, minimum=0)
    distribution = UniformMismatch() if distribution is None else distribution
    if not callable(getattr(distribution, "sample", None)):
        raise InvalidInputError("distribution", "must have a sample(rng, n) -> (n, 3) method, e.g. UniformMismatch()")
    draws = np.asarray(distribution.sample(np.random.default_rng(seed), int(n_samples)), dtype=float)
    if draws.shape != (n_samples, len(PARAMETERS)) or not np.all(np.isfinite(draws)) or np.any(draws <= 0):
        raise InvalidInputError("distribution", f"sample() must return finite positive factors of shape "
                                                f"({n_samples}, {len(PARAMETERS)}), got shape {draws.shape}")
    if include_nominal:
        draws = np.vstack([np.ones((1, len(PARAMETERS))), draws])
    return draws


def _describe_lab(lab: LabSetup) -> str:
    enc = "exact encoder" if lab.encoder_counts is None else f"encoder {lab.encoder_counts} counts/rev"
    amp = "ideal amplifier" if lab.bandwidth_hz is None else f"{lab.bandwidth_hz:g} Hz amplifier"
    return (f"{lab.residual_modes} appended modes ({lab.residual_elements}-element beam), damping ratio "
            f"{lab.damping_ratio:g} on every mode; {amp}, viscous friction {lab.viscous:g} N m s/rad, Coulomb "
            f"{lab.coulomb:g} N m; {lab.rate_hz:g} Hz sampling, {enc}, tip sensor noise {lab.tip_noise_m:g} m; "
            f"{lab.observer} observer for the state-feedback laws; saturation at the MPC's limit (none for the others)")


# ----------------------------------------------------------------------------------------- workers
def _arm(factors) -> FlexibleArm:
    return FlexibleArm(IST_ARM.scaled(**{p: float(f) for p, f in zip(PARAMETERS, factors)}))


def _metrics(t, y, ref, tau, y_final, window, deflection, link_length, torque_limit=None, tau_cmd=None,
             held=False) -> dict:
    """The study's own metrics (``residual_vibration`` against the reference, ``final_error``,
    ``peak_torque``) and the shared outcome metrics (:data:`OUTCOME_COLUMNS`)."""
    last = t >= t[-1] - window - 1e-12
    out, _ = outcome_metrics(t, y, y_final, tau=tau, tau_cmd=tau_cmd, tip_deflection=deflection,
                             link_length=link_length, window_s=window, settle_band_m=DEFAULT_SETTLE_BAND_M,
                             torque_limit=torque_limit, held=held)
    row = {"residual_vibration": float(np.max(np.abs(y[last] - ref[last]))),
           "final_error": float(abs(y[-1] - y_final)), "peak_torque": float(np.max(np.abs(tau)))}
    row.update({k: out[k] for k in OUTCOME_COLUMNS})
    if row["settle_time_s"] is None:  # the run ends outside the band
        row["settle_time_s"] = math.inf
    return row


def _joint_reference(d: Designs) -> JointReference:
    """The study's joint reference (planned here if ``d`` came without one)."""
    return d.joint_reference if d.joint_reference is not None else tracking_reference(d.plan, d.config.tracking_duration)


def _run_tracking(d: Designs, arm: FlexibleArm) -> dict:
    # reference_tracking(plan, arm, model, duration, planning_arm=nominal) step by step, the joint
    # reference planned once for the study instead of once per draw
    c, plan = d.config, d.plan
    ref = _joint_reference(d)
    t = ref.t
    if c.simulator == "compiled":  # the same closed loop in CVODES; the reference as the planning model's states
        sim = simcore.simulate_tracking(arm, plan, t, **TRACKING_PD, model=c.model, reference_arm=FlexibleArm(),
                                        **TRACKING_TOLERANCES)
    else:
        f = plan.torque_function()
        sim = simulate(arm, t, f.scalar, JointPD(TRACKING_PD["kp"], TRACKING_PD["kv"], ref), model=c.model,
                       breakpoints=[plan.tf], **TRACKING_TOLERANCES)
    return {**_metrics(sim.t, sim.tip, plan.output(t), sim.tau, c.yf, c.window, sim.eta1, arm.params.link_length),
            "status": str(sim.status), "fallbacks": 0}


def _run_path(d: Designs, arm: FlexibleArm) -> dict:
    c = d.config
    run = simcore.simulate_path_following if c.simulator == "compiled" else simulate_path_following
    pf = run(d.path_spec, arm, c.model, controller=d.path_controller)
    return {**_metrics(pf.t, pf.tip, pf.y_d, pf.tau, c.yf, c.window, pf.eta1, arm.params.link_length),
            "status": str(pf.status), "fallbacks": 0}


def _target(v) -> str:
    """A speed target for the summary's text (None: the path's v_d)."""
    return f"v_d = {MPC_SHOWCASE['speed']:g}" if v is None else f"{v:g}"


def _mpc_design(d: Designs, robust: str):
    """The MPC design and its plan at rest for the option ``robust`` ("none": the nominal MPC's)."""
    if robust == "none" or d.mpc_robust_design is None:
        return d.mpc_design, d.mpc_initial_plan
    return d.mpc_robust_design, d.mpc_robust_initial_plan


def _run_mpc(d: Designs, arm: FlexibleArm, robust: str = "none") -> dict:
    c = d.config
    # a fresh solver per task: no warm-start state crosses tasks, so results do not depend on scheduling
    design, plan0 = _mpc_design(d, robust)
    run = run_mpc(design, c.mpc_duration, c.model, arm=arm, fast=FastMPC(design, robust=robust), initial_plan=plan0,
                  simulator=c.simulator)
    p = arm.params
    scale = p.hub_radius + p.link_length  # tip angle [rad] -> tip position [m]
    tip = arm.output_matrix("tip") @ run.x  # (r + L) theta + tip deflection
    ref = scale * run.y_d
    return {**_metrics(run.t, tip, ref, run.tau, scale * MPC_SHOWCASE["yf"], c.window, run.eta1, p.link_length,
                       torque_limit=MPC_SHOWCASE["umax"]),
            "status": str(run.status), "fallbacks": int(sum(bool(s.fallback) for s in run.steps))}


def _run_evaluation(d: Designs, controller: str, arm: FlexibleArm) -> dict:
    """One controller sampled on the evaluation plant of ``arm`` (:attr:`StudyConfig.lab`)."""
    c = d.config
    nominal = FlexibleArm()
    plant = c.lab.plant(arm, torque_limit=TORQUE_LIMITS[controller], model=c.model)
    if controller == "tracking":
        design, duration, y_final = d.plan, c.tracking_duration, c.yf
    elif controller == "path":
        design, duration, y_final = d.path_controller, c.path_duration, c.yf
    else:  # a fresh solver per task, as on the design plant
        p = nominal.params
        robust = MPC_ROBUST[controller]
        mpc, plan0 = _mpc_design(d, robust)
        design = MPCSampled(mpc, FastMPC(mpc, robust=robust), plan0, y_final=MPC_SHOWCASE["yf"])
        duration, y_final = c.mpc_duration, (p.hub_radius + p.link_length) * MPC_SHOWCASE["yf"]
    try:
        if controller == "tracking":  # run_design's reference tracking, the joint reference planned once
            f = d.plan.torque_function()
            ctl = JointPDTracking(f.scalar, d.plan.yf, d.plan.output, _joint_reference(d), **TRACKING_PD,
                                  velocity_filter_hz=DEFAULT_VELOCITY_FILTER_HZ, torque_array=f)
            ev = evaluate(ctl, plant, duration, window_s=c.window, settle_band_m=DEFAULT_SETTLE_BAND_M)
        else:
            ev = run_design(design, plant, duration, planning_arm=nominal, window_s=c.window)
    except SimulationDivergedError as exc:
        return {**dict.fromkeys(("residual_vibration", "final_error", "peak_torque", *OUTCOME_COLUMNS), math.inf),
                "status": str(exc.status), "fallbacks": 0}
    row = _metrics(ev.t, ev.y, ev.y_ref, ev.tau, y_final, c.window, ev.tip_deflection, arm.params.link_length,
                   torque_limit=TORQUE_LIMITS[controller], tau_cmd=ev.tau_cmd, held=True)
    return {**row, "status": str(ev.status), "fallbacks": int(ev.metrics.get("mpc_n_fallback", 0))}


#: the fast form's robust option per MPC row (:class:`~flexopt.mpc.FastMPC`, docs/guide/mpc.md)
MPC_ROBUST = {"mpc": "none", "mpc_robust": "disturbance"}

_RUNNERS = {"tracking": _run_tracking, "path": _run_path, "mpc": _run_mpc,
            "mpc_robust": functools.partial(_run_mpc, robust=MPC_ROBUST["mpc_robust"])}


def _task(designs: Designs, index: int, controller: str, factors) -> dict:
    """One (sample, controller) simulation, in a worker. Returns the row and its wall time."""
    t0, c0 = time.perf_counter(), time.process_time()
    if designs.config.plant == "evaluation":
        row = _run_evaluation(designs, controller, _arm(factors))
    else:
        row = _RUNNERS[controller](designs, _arm(factors))
    return {"sample": int(index), "controller": controller, **dict(zip(PARAMETERS, map(float, factors))), **row,
            "wall_time_s": time.perf_counter() - t0, "cpu_time_s": time.process_time() - c0}


def _parallel_map(tasks: list, n_jobs: int, scheduler, progress: bool, desc: str) -> list:
    """Run ``tasks`` (tuples of arguments of :func:`_task`) through joblib, in order."""
    from contextlib import ExitStack

    from joblib import Parallel, delayed, parallel_config
    from tqdm import tqdm

    with ExitStack() as stack:
        if scheduler is not None:
            try:
                import distributed
            except ImportError as exc:  # pragma: no cover - optional dependency
                raise InvalidInputError("scheduler", "a Dask scheduler needs the 'distributed' package "
                                                     "(pip install 'flexopt[dask]')") from exc
            if isinstance(scheduler, distributed.Client):
                client = scheduler
            elif isinstance(scheduler, str):
                client = stack.enter_context(distributed.Client(scheduler))
            else:
                raise InvalidInputError("scheduler", f"must be a scheduler address 'tcp://host:port' or a "
                                                     f"distributed.Client, got {type(scheduler).__name__}")
            stack.enter_context(parallel_config(backend="dask", client=client))
            n_jobs = -1
        else:
            # idle workers exit after LOKY_IDLE_TIMEOUT s (joblib's default, 300 s, keeps them and any pipe
            # they inherited alive for 5 minutes after the study)
            stack.enter_context(parallel_config(backend="loky", idle_worker_timeout=LOKY_IDLE_TIMEOUT))
        gen = Parallel(n_jobs=n_jobs, return_as="generator")(delayed(_task)(*t) for t in tasks)
        return list(tqdm(gen, total=len(tasks), desc=desc, disable=not progress, leave=False))


# ----------------------------------------------------------------------------------------- results
_DTYPE = [("sample", "i4"), ("nominal", "?"), ("controller", "U16"), ("ei", "f8"), ("rho_a", "f8"),
          ("hub_inertia", "f8"), ("residual_vibration", "f8"), ("final_error", "f8"), ("peak_torque", "f8"),
          ("status", "U16"), ("fallbacks", "i4"), *((k, "f8") for k in OUTCOME_COLUMNS)]


@dataclass(frozen=True)
class MonteCarloResult:
    """A Monte Carlo study.

    Attributes
    ----------
    table : numpy structured array, shape (n_rows,)
        One row per (sample, controller), sorted by sample then controller in :data:`CONTROLLERS`
        order. Fields: ``sample`` (0 is the nominal arm when included), ``nominal``, ``controller``,
        the factors ``ei``, ``rho_a``, ``hub_inertia``, the metrics ``residual_vibration`` [m],
        ``final_error`` [m], ``peak_torque`` [N m], the simulation/MPC ``status`` and ``fallbacks``
        (MPC steps that applied the shifted plan; 0 for the others). No wall times (they vary).
    seed : int or None
    distribution : UniformMismatch, NormalMismatch or any object with ``sample(rng, n)``
    config : StudyConfig
    n_samples : int
        Random draws (the nominal row excluded).
    design_time_s, run_time_s : float
    task_times_s, task_cpu_s : ndarray, shape (n_rows,)
        Wall and CPU (process) time of each row's simulation, in its worker (same order as ``table``).
    backend : str
        ``"sequential"``, ``"loky (n_jobs=...)"`` or ``"dask (address)"``.
    """

    table: np.ndarray
    seed: object
    distribution: object
    config: StudyConfig
    n_samples: int
    design_time_s: float = 0.0
    run_time_s: float = 0.0
    task_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    task_cpu_s: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    backend: str = ""

    def rows(self) -> list[dict]:
        """The table as a list of dicts (Python scalars)."""
        return [{k: r[k].item() for k in self.table.dtype.names} for r in self.table]

    def select(self, controller: str, include_nominal: bool = False) -> np.ndarray:
        """Rows of one controller (the random draws only, unless ``include_nominal``)."""
        m = self.table["controller"] == controller
        if not include_nominal:
            m &= ~self.table["nominal"]
        return self.table[m]

    def summary(self) -> dict:
        """``{controller: {metric: {n, mean, min, max, p5, p25, median, p75, p95}}}`` over the random draws
        (the nominal row is reported apart, under ``"nominal"``), for :data:`SUMMARY_METRICS`."""
        out = {}
        for c in self.config.controllers:
            rows = self.select(c)
            nom = self.table[(self.table["controller"] == c) & self.table["nominal"]]
            out[c] = {}
            for m in SUMMARY_METRICS:
                v = rows[m]
                d = {"n": int(v.size)}
                if v.size:
                    # an infinite value (a run that never settles, a diverged run) has no interpolated
                    # percentiles: then each percentile is a sample's own value
                    q = np.percentile(v, PERCENTILES, method="linear" if np.all(np.isfinite(v)) else "inverted_cdf")
                    d.update(mean=float(np.mean(v)), min=float(np.min(v)), max=float(np.max(v)),
                             **{("median" if p == 50 else f"p{p:g}"): float(x) for p, x in zip(PERCENTILES, q)})
                d["nominal"] = float(nom[m][0]) if nom.size else None
                out[c][m] = d
        return out

    def per_draw_s(self) -> dict:
        """What one draw costs in its worker, to size a cluster: ``{controller: {"n", "median", "mean",
        "max", "cpu_median", "cpu_mean"}, "draw": {"cpu_mean", "wall_mean"}}`` [s].

        Per controller over all its rows (the nominal included): the wall time of the simulation in
        the worker (``median``, ``mean``, ``max``) and its CPU (process) time. ``"draw"``: the sum over
        the controllers of the means, one draw of every controller; a study of ``n`` draws on ``w``
        workers of the same speed takes about ``n * draw["cpu_mean"] / w`` seconds plus the designs
        (:attr:`design_time_s`, made once in the calling process).
        """
        out = {}
        wall, cpu = np.asarray(self.task_times_s, float), np.asarray(self.task_cpu_s, float)
        for c in self.config.controllers:
            m = self.table["controller"] == c
            if wall.shape != m.shape or not m.any():  # a table made without timings
                continue
            w, u = wall[m], cpu[m]
            out[c] = {"n": int(m.sum()), "median": float(np.median(w)), "mean": float(np.mean(w)),
                      "max": float(np.max(w)), "cpu_median": float(np.median(u)), "cpu_mean": float(np.mean(u))}
        if out:
            out["draw"] = {"cpu_mean": float(sum(v["cpu_mean"] for v in out.values())),
                           "wall_mean": float(sum(v["mean"] for v in out.values()))}
        return out

    def outcomes(self) -> dict:
        """Per controller, over the random draws: limit breaches and statuses other than optimal.

        Returns
        -------
        dict
            ``{controller: {"n": draws, "torque_limit": N m or None, "n_over_limit": int,
            "worst_torque": N m, "n_not_optimal": int, "statuses": {status: count},
            "nominal_over_limit": bool or None, "nominal_status": str or None}}``; a draw breaks the
            limit when its command exceeds it, ``peak_command > torque_limit`` (:data:`TORQUE_LIMITS`;
            on the design plant the command is the applied torque, on an evaluation plant the
            amplifier clips it), ``n_over_limit`` is 0 without a limit; ``worst_torque`` is the
            largest ``peak_command``.
        """
        out = {}
        for c in self.config.controllers:
            rows = self.select(c)
            nom = self.table[(self.table["controller"] == c) & self.table["nominal"]]
            lim = TORQUE_LIMITS.get(c)
            statuses: dict = {}
            for st in rows["status"]:
                statuses[str(st)] = statuses.get(str(st), 0) + 1
            out[c] = {"n": int(rows.size), "torque_limit": lim,
                      "n_over_limit": int(np.sum(rows["peak_command"] > lim)) if lim is not None else 0,
                      "worst_torque": float(np.max(rows["peak_command"])) if rows.size else None,
                      "n_not_optimal": int(np.sum(rows["status"] != "optimal")),
                      "statuses": dict(sorted(statuses.items())),
                      "nominal_over_limit": (bool(nom["peak_command"][0] > lim) if lim is not None else False)
                      if nom.size else None,
                      "nominal_status": str(nom["status"][0]) if nom.size else None}
        return out

    def outcomes_text(self) -> str:
        """One sentence per controller: draws over the torque limit and draws not optimal."""
        parts = []
        for c, o in self.outcomes().items():
            if o["torque_limit"] is None:
                lim = "no torque limit"
            else:
                lim = (f"{o['n_over_limit']} of {o['n']} draws commanding above |tau| <= {o['torque_limit']:g} N m "
                       f"(worst {o['worst_torque']:.3g} N m)")
            other = {k: v for k, v in o["statuses"].items() if k != "optimal"}
            st = (f"{o['n_not_optimal']} of {o['n']} ended with a status other than optimal"
                  + (" (" + ", ".join(f"{v} {k}" for k, v in other.items()) + ")" if other else ""))
            parts.append(f"{LABELS[c]}: {lim}; {st}.")
        return " ".join(parts)

    def summary_markdown(self) -> str:
        """Markdown: the settings and one table of percentiles (residual and error in µm, torque in mN m)."""
        c = self.config
        lines = [
            "# Monte Carlo robustness study",
            "",
            f"- samples: {self.n_samples} random draws (seed {self.seed}) plus the nominal arm"
            if self.table["nominal"].any() else f"- samples: {self.n_samples} random draws (seed {self.seed})",
            f"- mismatch: {getattr(self.distribution, 'describe', lambda: repr(self.distribution))()}",
            f"- plant: {c.model} model; controllers designed on the nominal IST arm" + (
                "; each draw's arm as the design model, the laws continuous on the true state" if c.plant == "design"
                else f"; each draw's arm as an evaluation plant: {_describe_lab(c.lab)}") + (
                "; tracking and path following integrated compiled (CasADi CVODES)" if c.plant == "design"
                and c.simulator == "compiled" else ""),
            f"- reference tracking's plan: {c.tracking_plan} (cancellation, initial conditions = "
            f"{', '.join(TRACKING_PLANS[c.tracking_plan])})",
            f"- durations: tracking {c.tracking_duration:g} s, path following {c.path_duration:g} s, "
            f"MPC {c.mpc_duration:g} s; residual window: last {c.window:g} s",
            "- tracking and path following: tip to yf = "
            f"{c.yf:g} m; MPC: its showcase path (tip angle pi/8, |tau| <= {MPC_SHOWCASE['umax']:g} N m), speed "
            f"target {_target(MPC_SHOWCASE['speed_target'])} (robust option: "
            f"{_target(robust_target(MPC_SHOWCASE['speed_target'], MPC_SHOWCASE['speed']))})",
            f"- run: {self.backend}, designs {self.design_time_s:.1f} s, simulations {self.run_time_s:.1f} s wall "
            f"({float(np.sum(self.task_cpu_s)):.1f} s CPU in the workers)",
        ]
        cost = self.per_draw_s()
        if cost:
            lines.append("- per-draw cost in the worker (CPU s, mean; wall median): " + ", ".join(
                f"{LABELS[k].split(' (')[0]} {v['cpu_mean']:.2f} s ({v['median']:.2f} s)" for k, v in cost.items()
                if k != "draw") + f"; one draw of every controller {cost['draw']['cpu_mean']:.2f} s CPU: n draws on "
                f"w workers take about n x {cost['draw']['cpu_mean']:.2f} / w s")
        lines.append("")
        units = {"residual_vibration": (1e6, "µm"), "final_error": (1e6, "µm"), "peak_torque": (1e3, "mN m"),
                 "residual_vibration_m": (1e6, "µm"), "peak_command": (1e3, "mN m"), "settle_time_s": (1.0, "s"),
                 "saturated_time_s": (1e3, "ms")}
        stats = ("nominal", "median", "p5", "p25", "p75", "p95", "max")
        s = self.summary()
        body = []
        for ctrl in c.controllers:
            for m in SUMMARY_METRICS:
                k, u = units[m]
                d = s[ctrl][m]
                body.append([LABELS[ctrl], f"{METRIC_LABELS.get(m, m.replace('_', ' '))} [{u}]",
                             *("–" if d.get(key) is None else f"{d[key] * k:.3g}" for key in stats)])
        lines.append(markdown_table(["controller", "metric", *stats], body))
        out_rows = []
        for ctrl, o in self.outcomes().items():
            lim = o["torque_limit"]
            other = {k: v for k, v in o["statuses"].items() if k != "optimal"}
            out_rows.append([LABELS[ctrl], "none" if lim is None else f"abs(tau) <= {lim:g} N m",
                             "–" if lim is None else f"{o['n_over_limit']} of {o['n']}",
                             "–" if lim is None or o["worst_torque"] is None else f"{o['worst_torque']:.3g}",
                             f"{o['n_not_optimal']} of {o['n']}",
                             ", ".join(f"{v} {k}" for k, v in other.items()) or "–",
                             "–" if o["nominal_status"] is None else
                             o["nominal_status"] + (", over the limit" if o["nominal_over_limit"] else "")])
        lines += ["", "Outcomes of the random draws (a draw breaks the limit when its peak command exceeds it: the "
                  "applied torque on the design plant, the command before the amplifier's saturation on an "
                  "evaluation plant):", "",
                  markdown_table(["controller", "torque limit", "draws over the limit", "worst peak command [N m]",
                                  "draws not optimal", "their statuses", "nominal arm"], out_rows)]
        fb = self.table["fallbacks"][np.isin(self.table["controller"], list(MPC_ROBUST))]
        if fb.size:
            lines += ["", f"MPC steps that fell back to the shifted plan: median {np.median(fb):g}, max {fb.max()} "
                          f"per run (of {int(math.ceil(c.mpc_duration / MPC_SHOWCASE['sample_time'] - 1e-9))})."]
        return "\n".join(lines) + "\n"

    def write_csv(self, path) -> Path:
        """All rows (columns: the table's fields, in order); floats as their shortest exact round-trip text."""
        return write_rows(self.rows(), path, self.table.dtype.names)

    def plot(self, path) -> Path:
        """See :func:`plot_montecarlo`."""
        return plot_montecarlo(self, path)


def run_montecarlo(n_samples: int = 16, seed=0, *, distribution=None, config: StudyConfig = FULL,
                   designs: Designs | None = None, n_jobs: int = -1, scheduler=None, include_nominal: bool = True,
                   progress: bool = True) -> MonteCarloResult:
    """Run the study.

    Parameters
    ----------
    n_samples : int
        Random draws (each simulated with every controller of ``config``).
    seed : int, SeedSequence or None
        For ``numpy.random.default_rng``; all draws are made here, never in a worker.
    distribution : UniformMismatch or NormalMismatch, optional
        Mismatch of ``EI``, ``rho*A``, hub inertia; default uniform +-10% on each.
    config : StudyConfig
        :data:`FULL` (default) or :data:`FAST` or your own.
    designs : Designs, optional
        Reuse controllers designed by :func:`design_controllers` (must match ``config``).
    n_jobs : int
        joblib workers (``loky`` processes; ``1`` runs in this process, ``-1`` all cores). Ignored
        with ``scheduler`` (all Dask workers are used).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address ``"tcp://host:port"`` (a client is opened and closed here) or a
        client: the same joblib call, under ``joblib.parallel_config(backend="dask")``.
    include_nominal : bool
        Add the nominal arm as sample 0 (reported apart from the statistics).
    progress : bool
        tqdm progress bar.

    Returns
    -------
    MonteCarloResult
    """
    n_jobs = validate.integer("n_jobs", n_jobs, nonzero=True)  # joblib: -1 = every core
    validate.instance("config", config, StudyConfig)
    distribution = UniformMismatch() if distribution is None else distribution
    factors = draw_samples(n_samples, seed, distribution, include_nominal)
    if designs is None:
        designs = design_controllers(config)
    elif designs.config != config:
        raise InvalidInputError("designs", "were made for another StudyConfig; pass config=designs.config")
    tasks = [(designs, i, c, tuple(f)) for i, f in enumerate(factors) for c in config.controllers]
    if scheduler is not None:
        backend = f"dask ({scheduler if isinstance(scheduler, str) else getattr(scheduler, 'scheduler', scheduler)})"
    else:
        backend = "sequential" if n_jobs == 1 else f"loky (n_jobs={n_jobs})"
    t0 = time.perf_counter()
    out = _parallel_map(tasks, n_jobs, scheduler, progress, desc="Monte Carlo")
    run_time = time.perf_counter() - t0
    order = {c: k for k, c in enumerate(CONTROLLERS)}
    out.sort(key=lambda r: (r["sample"], order[r["controller"]]))
    table = np.array([(r["sample"], include_nominal and r["sample"] == 0, r["controller"], r["ei"], r["rho_a"],
                       r["hub_inertia"], r["residual_vibration"], r["final_error"], r["peak_torque"], r["status"],
                       r["fallbacks"], *(r[k] for k in OUTCOME_COLUMNS)) for r in out], dtype=_DTYPE)
    return MonteCarloResult(table=table, seed=seed, distribution=distribution, config=config, n_samples=int(n_samples),
                            design_time_s=designs.design_time_s, run_time_s=run_time,
                            task_times_s=np.array([r["wall_time_s"] for r in out]),
                            task_cpu_s=np.array([r["cpu_time_s"] for r in out]), backend=backend)


def plot_montecarlo(result: MonteCarloResult, path) -> Path:
    """Box plots of each metric per controller (log scale), the samples as points, the nominal as a star.

    Values below 1e-12 m (1e-6 µm) or 1e-6 N m are drawn at that floor (log axis). Returns the PNG path.
    """
    units = {"residual_vibration": (1e6, "residual vibration, last window [µm]"),
             "final_error": (1e6, "final error [µm]"), "peak_torque": (1e3, "peak torque [mN m]")}
    ctrls = result.config.controllers
    fig, axes = figure(1, len(METRICS), figsize=(4.0 * len(METRICS), 3.8))
    axes = np.atleast_1d(axes)
    floor = {"residual_vibration": 1e-6, "final_error": 1e-6, "peak_torque": 1e-3}  # display floor, scaled units
    for ax, m in zip(axes, METRICS):
        k, label = units[m]
        data = [np.maximum(result.select(c)[m] * k, floor[m]) for c in ctrls]
        pos = np.arange(1, len(ctrls) + 1)
        if any(d.size for d in data):
            ax.boxplot([d if d.size else [np.nan] for d in data], positions=pos, widths=0.5, showfliers=False)
        for p, d in zip(pos, data):
            if d.size:
                off = np.linspace(-0.15, 0.15, d.size) if d.size > 1 else np.zeros(1)  # deterministic spread
                ax.plot(p + off, d, ".", color="C0", alpha=0.6, ms=4)
        for p, c in zip(pos, ctrls):
            nom = result.table[(result.table["controller"] == c) & result.table["nominal"]]
            if nom.size:
                ax.plot(p, max(nom[m][0] * k, floor[m]), "*", color="C3", ms=11,
                        label="nominal" if p == pos[0] else None)
        ax.set_yscale("log")
        ax.set_xticks(pos, list(ctrls))
        ax.set(ylabel=label)
        ax.grid(True, which="both", alpha=0.3)
    if result.table["nominal"].any():
        axes[0].legend(loc="best")
    where = "design plant" if result.config.plant == "design" else "evaluation plant"
    fig.suptitle(f"Monte Carlo: {result.n_samples} draws, {result.config.model} model, {where} (MPC on its own "
                 f"showcase path); values below 1e-12 m are drawn at 1e-12 m", fontsize=10)
    return save(fig, path)


def run_study(n_samples: int | None = None, seed: int = 0, n_jobs: int = -1, scheduler=None,
              out_dir="results/montecarlo", fast: bool = False, progress: bool = True, plant: str = "design",
              stem: str = "montecarlo", tracking_plan: str = "exact") -> dict:
    """Run the study and write ``<stem>.csv``, ``<stem>_summary.md``, ``<stem>.png`` into ``out_dir``.

    ``n_samples`` defaults to 48 (``fast``: 3, with :data:`FAST` durations); ``plant`` and
    ``tracking_plan`` as :class:`StudyConfig`. Returns ``{"result": MonteCarloResult, "csv": Path,
    "summary": Path, "figure": Path, "per_draw_s": MonteCarloResult.per_draw_s()}``.
    """
    out_dir = Path(out_dir)
    n = (3 if fast else 48) if n_samples is None else n_samples
    config = dataclasses.replace(FAST if fast else FULL, plant=plant, tracking_plan=tracking_plan)
    res = run_montecarlo(n, seed, config=config, n_jobs=n_jobs, scheduler=scheduler, progress=progress)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"csv": res.write_csv(out_dir / f"{stem}.csv"), "summary": out_dir / f"{stem}_summary.md",
             "figure": res.plot(out_dir / f"{stem}.png")}
    paths["summary"].write_text(res.summary_markdown())
    return {"result": res, **paths, "per_draw_s": res.per_draw_s()}
