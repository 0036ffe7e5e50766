"""Catalogue of bad inputs, the categories not already covered by test_inversion_cli.py,
test_io_cli.py, test_direct_cli.py and test_pathfollow_problem.py.

Each CLI case checks: the exit code (2 invalid input, 3 no solution), exactly one stderr line, no
traceback, the offending key or value named, and no output directory (nor temporary directory)
left behind. API cases check the typed exception class and its field.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from flexopt import InvalidInputError, NoSolutionError, SingularConditionsError
from flexopt.cli import main
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.io import SolveOutput, write_results
from flexopt.limits import Limits
from flexopt.plant import TransferFunctionPlant

from _problem_texts import PATH_SHORT, PLANT_EQ17

INV = PLANT_EQ17 + "[inversion]\ntf = 2.7\nyf = -0.35\n"
DIRECT = PLANT_EQ17 + "[limits]\ntorque = 6.139e-3\n[direct]\nyf = -0.35\ntf = 2.0\n"
PATH = PATH_SHORT


def _run(tmp_path, capsys, text, code, *must_contain, name="p.toml"):
    f = tmp_path / name
    f.write_text(text)
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for word in must_contain:
        assert word in err, (word, err)
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []  # no temporary directory
    return err


# --------------------------------------------------------------------------- exit 2 through the CLI
CLI_BAD = [
    # malformed TOML in other positions than test_inversion_cli's
    ("toml: duplicate key", INV + "tf = 3.0\n", "not valid TOML"),
    ("toml: unterminated string", INV + 'method = "analytic\n', "not valid TOML"),
    ("toml: not UTF-8", None, "not UTF-8"),
    # unknown keys and wrong types in tables not yet covered
    ("unknown key in [plant]", INV.replace("[plant]\n", "[plant]\ngain = 2.0\n"), "plant.gain"),
    ("unknown key in [limits]", INV + "[limits]\ntorq = 1.0\n", "limits.torq"),
    ("unknown key in [arm]", INV + "[arm]\nlength = 0.5\n", "arm.length"),
    ("unknown top-level key", "solver = 'x'\n" + INV, "solver"),
    ("plant.num not an array", INV.replace("num = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]", "num = 92.5"), "plant.num"),
    ("plant.num string entry", INV.replace("92.5", '"92.5"'), "plant.num[0]"),
    ("yf boolean", INV.replace("yf = -0.35", "yf = true"), "inversion.yf"),
    ("n_initial float", INV + "n_initial = 4.0\n", "inversion.n_initial"),
    ("n_final zero", INV + "n_final = 0\n", "inversion.n_final"),
    ("method not a string", INV + "method = 1\n", "inversion.method"),
    ("[inversion] not a table", PLANT_EQ17 + "inversion = 3\n", "inversion"),
    ("closed_loop.kp negative", INV + "[closed_loop]\nkp = -1.0\n", "closed_loop.kp"),
    # NaN / inf in places not yet covered
    ("inf in den", INV.replace("56780.0", "inf"), "plant.den[2]"),
    ("nan limit", INV + "[limits]\ntorque = nan\n", "limits.torque"),
    ("inf arm override", INV + "[arm]\nei = inf\n", "arm.ei"),
    ("nan closed-loop gain", INV + "[closed_loop]\nkv = nan\n", "closed_loop.kv"),
    # tf <= 0 and p below the minimum in the other families
    ("direct tf zero", DIRECT.replace("tf = 2.0", "tf = 0.0"), "direct.tf"),
    ("spline without coefficients", INV + 'basis = "spline"\n', "inversion.coefficients"),
    # plants
    ("zero denominator", INV.replace("den = [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]", "den = [0.0, 0.0]"),
     "plant.den"),
    ("empty numerator", INV.replace("num = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]", "num = []"), "plant.num"),
    ("nearly repeated zeros", INV.replace("num = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]",
                                          "num = [1.0, -200.00001, 10000.001]"), "repeated"),
    # contradictory limits / objectives
    ("limits with the analytic method", INV + 'method = "analytic"\n[limits]\ntorque = 1e-2\n', "inversion.method"),
    ("limits with the printed form", INV + 'cancellation = "printed"\n[limits]\ntorque = 1e-2\n',
     "inversion.cancellation"),
    ("time objective without limits", INV + "[objective]\nkind = \"time\"\n", "objective.kind"),
    ("zero torque limit", INV + "[limits]\ntorque = 0.0\n", "limits.torque"),
    ("negative joint speed limit", INV + "[limits]\njoint_speed = -1.0\n", "limits.joint_speed"),
    # path following: exosystem/regulator through the CLI
    ("path speed nan", PATH.replace("speed = 1.0", "speed = nan"), "path.speed"),
    ("path duration negative", PATH.replace("duration = 0.5", "duration = -0.5"), "path.duration"),
]


@pytest.mark.parametrize("label,text,key", CLI_BAD, ids=[c[0] for c in CLI_BAD])
def test_bad_input_exits_2_naming_the_key(tmp_path, capsys, label, text, key):
    if text is None:  # a Latin-1 byte in a comment
        f = tmp_path / "p.toml"
        f.write_bytes(INV.encode() + b"# caf\xe9\n")
        out = tmp_path / "out"
        assert main(["solve", str(f), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and key in err and "Traceback" not in err
        assert not out.exists()
        return
    err = _run(tmp_path, capsys, text, 2, key)
    assert "invalid input" in err


# --------------------------------------------------------------------------- exit 3 through the CLI
def test_infeasible_limits_below_rigid_bound_exit_3(tmp_path, capsys):
    """Inversion under a torque limit at a tf below the rigid-body bound (1.601 s at 6.139e-3 N m)."""
    err = _run(tmp_path, capsys, INV.replace("tf = 2.7", "tf = 1.2") + "[limits]\ntorque = 6.139e-3\n", 3,
               "no solution", "rigid-body bound")
    assert "1.6" in err


def test_contradictory_limits_exit_3(tmp_path, capsys):
    """tf above the rigid bound but a tip-deflection limit no plan can meet (1 nm) at p = 20."""
    text = INV.replace("tf = 2.7", "tf = 2.2") + "coefficients = 20\n[limits]\ntorque = 6.139e-3\ntip_deflection = 1e-9\n"
    _run(tmp_path, capsys, text, 3, "no solution", "limits cannot be met")


def test_singular_regulator_speed_exit_2_through_subprocess(tmp_path):
    """The real console: a speed on the singular set v* = 49.77/20 gives one line, no traceback."""
    f = tmp_path / "p.toml"
    f.write_text(PATH.replace("speed = 1.0", "speed = 2.4886229340962673"))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "flexopt", "solve", str(f), "--out", str(out)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "path.speed" in proc.stderr and "singular" in proc.stderr
    assert not out.exists()


def test_missing_problem_file_exit_2_names_the_path(tmp_path, capsys):
    missing = tmp_path / "nowhere" / "p.toml"
    assert main(["solve", str(missing), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "p.toml" in err and "problem file" in err
    assert not (tmp_path / "out").exists()


def test_problem_path_is_a_directory_exit_2(tmp_path, capsys):
    assert main(["solve", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "does not exist or is not a file" in err


def test_unwritable_output_directory_exit_2(tmp_path, capsys):
    """--out under a regular file (works as root too, unlike chmod). The problem: the paper's
    inversion without its closed-loop simulations (what is written is what fails, not the solve)."""
    f = tmp_path / "p.toml"
    f.write_text(INV)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory\n")
    out = blocker / "results"
    assert main(["solve", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "--out" in err and "a_file" in err
    assert blocker.read_text() == "not a directory\n"


def test_out_pointing_at_an_existing_file_is_refused_and_kept(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text(INV)
    victim = tmp_path / "notes.txt"
    victim.write_text("precious\n")
    code = main(["solve", str(f), "--out", str(victim)])
    capsys.readouterr()
    assert victim.is_file() and victim.read_text() == "precious\n"
    assert code == 2


def test_nan_is_never_written_and_leaves_no_directory(tmp_path):
    """A runner's summary with a NaN or a column with inf: refused, nothing written, an earlier
    result intact."""
    out = tmp_path / "run"
    with pytest.raises(Exception, match="non-finite"):
        write_results(out, SolveOutput(summary={"status": "optimal", "nested": {"v": [1.0, math.inf]}}))
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_outputs_contain_no_nan(tmp_path):
    """The printed form's energy is infinite: summary.json carries null, never NaN/Infinity."""
    f = tmp_path / "p.toml"
    f.write_text(INV + 'cancellation = "printed"\n')
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 0
    for name in ("summary.json", "trajectory.csv"):
        text = (out / name).read_text().lower()
        assert "nan" not in text and "inf" not in text, name


# --------------------------------------------------------------------------- typed exceptions (API)
API_PLANTS = [
    ("improper", [1.0, 2.0, 3.0], [1.0, 1.0], "plant.num", "improper"),
    ("zero numerator", [0.0], [1.0, 1.0], "plant.num", "zero"),
    ("zero denominator", [1.0], [0.0], "plant.den", "zero"),
    ("N(0) = 0", [1.0, -3.0, 0.0], [1.0, 0.0, 0.0, 0.0], "plant.num", "N(0) = 0"),
    ("repeated", [1.0, -4.0, 4.0], [1.0, 0.0, 0.0, 0.0], "plant.num", "repeated"),
    ("nearly repeated complex", np.real(np.poly([1 + 10j, 1 - 10j, 1 + 10.000001j, 1 - 10.000001j])),
     [1.0, 0, 0, 0, 0, 0], "plant.num", "repeated"),
    ("inf", [1.0, math.inf], [1.0, 1.0], "plant.num", "finite"),
    ("not numbers", ["a"], [1.0, 1.0], "plant.num", "real coefficients"),
    ("2-D", [[1.0, 2.0]], [1.0, 1.0, 1.0], "plant.num", "1-D"),
]


@pytest.mark.parametrize("label,num,den,field,words", API_PLANTS, ids=[c[0] for c in API_PLANTS])
def test_bad_plants_raise_typed_error(label, num, den, field, words):
    with pytest.raises(InvalidInputError, match=words.replace("(", r"\(").replace(")", r"\)")) as info:
        TransferFunctionPlant(num, den)
    assert info.value.field == field and isinstance(info.value, ValueError)


PAPER = TransferFunctionPlant([92.5, 0.0, -4.924e6, 0.0, 1.163e10], [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0])


@pytest.mark.parametrize("kwargs,field", [
    (dict(tf=math.nan, yf=1.0), "inversion.tf"),
    (dict(tf=1.0, yf=math.inf), "inversion.yf"),
    (dict(tf=True, yf=1.0), "inversion.tf"),
    (dict(tf=1.0, yf=1.0, n_initial=-1), "inversion.n_initial"),
    (dict(tf=1.0, yf=1.0, initial_conditions="still"), "inversion.initial_conditions"),
    (dict(tf=1.0, yf=1.0, basis="fourier"), "inversion.basis"),
])
def test_bad_plans_raise_typed_error(kwargs, field):
    with pytest.raises(InvalidInputError) as info:
        OutputPlan(**kwargs)
    assert info.value.field == field


def test_plan_of_wrong_type_and_limits_of_wrong_type():
    with pytest.raises(InvalidInputError) as info:
        stable_inversion(PAPER, {"tf": 2.7, "yf": -0.35})
    assert info.value.field == "plan"
    from flexopt.inversion.limited import design_with_limits

    with pytest.raises(InvalidInputError) as info:
        design_with_limits(PAPER, OutputPlan(tf=2.7, yf=-0.35), {"torque": 1.0})
    assert info.value.field == "limits"
    with pytest.raises(InvalidInputError) as info:
        Limits(torque=math.nan)
    assert info.value.field == "limits.torque"


def test_infeasible_limits_raise_no_solution_with_bound():
    from flexopt.inversion.limited import design_with_limits

    with pytest.raises(NoSolutionError) as info:
        design_with_limits(PAPER, OutputPlan(tf=1.2, yf=-0.35, initial_conditions="rest"), Limits(torque=6.139e-3))
    assert info.value.status.value == "infeasible"
    assert info.value.bound == pytest.approx(2 * math.sqrt(0.35 / (1.163e10 / 1.307e8 * 6.139e-3)), rel=1e-6)


def test_singular_regulator_speed_raises_typed_error():
    from flexopt.pathfollow import SingularRegulatorError

    assert issubclass(SingularRegulatorError, (InvalidInputError, NoSolutionError))


# --------------------------------------------------------------------------- bugs shown by the property tests
def test_exactly_singular_tf_raises_typed_error():
    """(s - 1)/s^2, rest, laplace, p = 3: the conditions a1 = 0, 2 a2 + 4 a3 = 1, a2 + 2 a3 = 0 are
    singular at tf = 2/z = 2 (hand calculation: a2 = -2 a3, a3 (tf^2 - 2 tf) = yf)."""
    plant = TransferFunctionPlant([1.0, -1.0], [1.0, 0.0, 0.0])
    plan = OutputPlan(tf=2.0, yf=1.0, n_initial=1, n_final=1, cancellation="laplace", initial_conditions="rest")
    with pytest.raises(SingularConditionsError):
        stable_inversion(plant, plan)


def test_numerically_singular_tf_is_not_reported_optimal():
    """(s - 10)/s^2 at tf = 2/z = 0.2 s: the same singular set, scaled (condition ~1e16)."""
    plant = TransferFunctionPlant([1.0, -10.0], [1.0, 0.0, 0.0])
    plan = OutputPlan(tf=0.2, yf=1.0, n_initial=1, n_final=1, cancellation="laplace", initial_conditions="rest")
    with pytest.raises(SingularConditionsError) as info:
        stable_inversion(plant, plan)
    assert info.value.exit_code == 4 and "condition" in str(info.value)


def test_finite_form_needs_n_final_at_least_relative_degree():
    plant = TransferFunctionPlant([1.0, -1.0806046117362795, 1.0], [1.0, 0.0, 1.0, 0.0, 0.0])  # r = 2
    with pytest.raises(InvalidInputError) as info:
        stable_inversion(plant, OutputPlan(tf=2.0, yf=1.0, n_initial=2, n_final=1, cancellation="finite",
                                           initial_conditions="rest"))
    assert info.value.field == "inversion.n_final"


@pytest.mark.parametrize("n_final,holds", [(1, False), (2, True)])
def test_finite_form_with_small_n_final_does_not_hold_the_output(n_final, holds):
    """Why the refusal above is right: built past the spec's check, the finite form with n_final
    below the relative degree (2) gives a torque whose output from rest leaves yf after tf (it
    would need an impulse at tf), while n_final = 2 holds it."""
    import scipy.signal as sig

    from flexopt.inversion.backends import EqualityQP, solve_qp
    from flexopt.inversion.program import InversionProgram
    from flexopt.inversion.solve import make_result
    from flexopt.inversion.spec import InversionSpec

    plant = TransferFunctionPlant([1.0, -1.0806046117362795, 1.0], [1.0, 0.0, 1.0, 0.0, 0.0])
    plan = OutputPlan(tf=2.0, yf=1.0, n_initial=2, n_final=2, cancellation="finite", initial_conditions="rest")
    spec = InversionSpec(plant, plan)  # checked with n_final = 2, then n_final set past the check
    object.__setattr__(spec, "plan", _unchecked(plan, n_final=n_final))
    prog = InversionProgram(spec)
    R, r = prog.energy_operator
    sol = solve_qp(EqualityQP(R=R, r=r, A=prog.A_eq, b=prog.b_eq), "analytic")
    res = make_result(prog, sol.c, "analytic", sol.status, sol.backend_status, sol.solve_time_s, 1.0)
    sys_ = plant.statespace()
    ss = sig.StateSpace(np.asarray(sys_.A), np.asarray(sys_.B), np.asarray(sys_.C), np.asarray(sys_.D))
    t = np.linspace(0.0, 2.0, 8001)
    u = res.torque(t)
    u[-1] = res.torque(np.array([np.nextafter(2.0, 0)]))[0]
    _, y, x = sig.lsim(ss, u, t)
    t2 = np.linspace(2.0, 2.5, 2001)
    _, y2, _ = sig.lsim(ss, res.torque(t2), t2 - 2.0, X0=x[-1])
    # the first-order hold over 1e-4 s steps errs by ~(omega dt)^2 |y|: 1e-3 is far above that
    # and far below the 0.1 the missing impulse leaves
    assert (np.max(np.abs(y2 - 1.0)) < 1e-3) == holds
    assert holds or np.max(np.abs(y2 - 1.0)) > 0.1


def _unchecked(plan, **changes):
    """A copy of an OutputPlan with fields changed past its validation (to show what it prevents)."""
    import copy

    out = copy.copy(plan)
    for k, v in changes.items():
        object.__setattr__(out, k, v)
    return out
