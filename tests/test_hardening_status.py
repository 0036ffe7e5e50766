"""Solver-status discipline: every backend status maps onto the one project vocabulary
(:class:`flexopt.status.Status`), real non-optimal solves are reported or raised with that status
(never NaN), and inaccurate solutions are flagged in ``summary.json``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from flexopt import SolverError
from flexopt.cli import main
from flexopt.engine import conic as direct_backends
from flexopt.inversion import OutputPlan, stable_inversion
from flexopt.inversion import backends as inv_backends
from flexopt.plant import TransferFunctionPlant
from flexopt.status import Status

from _problem_texts import PLANT_EQ17

PLANT = TransferFunctionPlant([92.5, 0.0, -4.924e6, 0.0, 1.163e10], [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0])
PLAN16 = OutputPlan(tf=2.7, yf=-0.35, coefficients=16)


def _maps():
    maps = {"inversion.CVXPY_STATUS": inv_backends.CVXPY_STATUS, "inversion.IPOPT_STATUS": inv_backends.IPOPT_STATUS,
            "direct.HIGHS_STATUS": direct_backends.HIGHS_STATUS, "direct.CVXPY_STATUS": direct_backends.CVXPY_STATUS,
            "direct.IPOPT_STATUS": direct_backends.IPOPT_STATUS}
    from flexopt import mpc  # the MPC family's OSQP and IPOPT maps

    maps["mpc.OSQP_STATUS"] = mpc.OSQP_STATUS
    maps["mpc.MPC_IPOPT_STATUS"] = mpc.MPC_IPOPT_STATUS
    return maps


MAPS = _maps()
ENTRIES = [(name, word) for name, m in MAPS.items() for word in m]


@pytest.mark.parametrize("name,word", ENTRIES, ids=[f"{n}:{w}" for n, w in ENTRIES])
def test_each_status_map_entry_is_a_project_status(name, word):
    status = MAPS[name][word]
    assert isinstance(status, Status)
    assert status.value in {s.value for s in Status}
    # success words are ok, limit/infeasible words are not
    low = word.lower()
    if low in ("optimal", "solved", "solve_succeeded"):
        assert status is Status.OPTIMAL
    if "inaccurate" in low or low == "solved_to_acceptable_level":
        assert status in (Status.INACCURATE, Status.INFEASIBLE, Status.SOLVER_ERROR)
    cvxpy_unproven = name.endswith("CVXPY_STATUS") and low == "infeasible_inaccurate"
    if "infeasible" in low and "unbounded" not in low and "dual" not in low and not cvxpy_unproven:
        assert status is Status.INFEASIBLE
    if cvxpy_unproven:  # Clarabel's "almost infeasible": a certificate at reduced accuracy is no proof
        assert status is Status.SOLVER_ERROR
    if "limit" in low or "maximum" in low:
        assert status is Status.ITERATION_LIMIT


def test_status_maps_have_one_home_and_are_reexported():
    """The maps checked above through the backend modules are the very objects of flexopt.status."""
    import flexopt.status as st

    assert inv_backends.CVXPY_STATUS is st.CVXPY_STATUS and direct_backends.CVXPY_STATUS is st.CVXPY_STATUS
    assert inv_backends.IPOPT_STATUS is st.IPOPT_STATUS and direct_backends.IPOPT_STATUS is st.IPOPT_STATUS
    assert direct_backends.HIGHS_STATUS is st.HIGHS_STATUS
    assert st.IPOPT_STATUS["Restoration_Failed"] is Status.SOLVER_ERROR  # the MPC overrides it, see status.py
    from flexopt import mpc
    from flexopt.mpc import qp, reference

    assert mpc.MPC_IPOPT_STATUS is reference.MPC_IPOPT_STATUS is st.MPC_IPOPT_STATUS
    assert mpc.OSQP_STATUS is qp.OSQP_STATUS is st.OSQP_STATUS
    assert mpc.DAQP_STATUS is qp.DAQP_STATUS is st.DAQP_STATUS and qp.DAQP_EXITFLAGS is st.DAQP_EXITFLAGS


def test_one_name_one_map():
    """A status-map name means the same object wherever it is found; the MPC's reading of IPOPT has
    its own name and differs from the general map only in its documented entry."""
    import importlib

    import flexopt.status as st

    homes = {}
    for modname in ("flexopt.status", "flexopt.inversion.backends", "flexopt.engine.conic", "flexopt.mpc",
                    "flexopt.mpc.qp", "flexopt.mpc.reference"):
        mod = importlib.import_module(modname)
        for name in dir(mod):
            if name.endswith("_STATUS") or name.endswith("_EXITFLAGS"):
                homes.setdefault(name, set()).add(id(getattr(mod, name)))
    assert homes and all(len(ids) == 1 for ids in homes.values()), homes
    diff = {w for w in set(st.IPOPT_STATUS) | set(st.MPC_IPOPT_STATUS)
            if st.IPOPT_STATUS.get(w) is not st.MPC_IPOPT_STATUS.get(w)}
    assert diff == {"Restoration_Failed"}
    assert st.MPC_IPOPT_STATUS["Restoration_Failed"] is Status.INFEASIBLE
    from flexopt import mpc

    with pytest.raises(AttributeError, match="MPC_IPOPT_STATUS"):  # the old name, which meant the override
        mpc.IPOPT_STATUS


def test_backend_results_share_the_solve_result_fields():
    import dataclasses

    from flexopt.status import SolveResult

    common = ["status", "backend", "backend_status", "solve_time_s", "info"]
    for cls, sol in [(direct_backends.ProgramResult, "x"), (inv_backends.BackendResult, "c")]:
        assert issubclass(cls, SolveResult)
        assert [f.name for f in dataclasses.fields(cls)] == common + [sol]


# --------------------------------------------------------------------------- completeness
def _cvxpy_words():
    from cvxpy import settings as s

    return sorted({s.OPTIMAL, s.OPTIMAL_INACCURATE, s.INFEASIBLE, s.INFEASIBLE_INACCURATE, s.UNBOUNDED,
                   s.UNBOUNDED_INACCURATE, s.USER_LIMIT, s.SOLVER_ERROR, s.INFEASIBLE_OR_UNBOUNDED})


@pytest.mark.parametrize("word", [w for w in _cvxpy_words() if w != "infeasible_or_unbounded"])
def test_every_cvxpy_status_has_an_explicit_entry(word):
    assert word in inv_backends.CVXPY_STATUS


def test_cvxpy_infeasible_or_unbounded_is_infeasible_like_highs():
    assert "infeasible_or_unbounded" in inv_backends.CVXPY_STATUS
    assert inv_backends.CVXPY_STATUS["infeasible_or_unbounded"] is \
        direct_backends.HIGHS_STATUS["Primal infeasible or unbounded"]


OSQP_WORDS = ["solved", "solved inaccurate", "primal infeasible", "primal infeasible inaccurate", "dual infeasible",
              "dual infeasible inaccurate", "maximum iterations reached", "run time limit reached",
              "problem non convex", "interrupted", "unsolved"]


def test_osqp_status_map_covers_every_osqp_status():
    import osqp

    assert len(list(osqp.SolverStatus)) == len(OSQP_WORDS)  # OSQP's own list: one word per status
    from flexopt.mpc import OSQP_STATUS

    assert set(OSQP_WORDS) <= set(OSQP_STATUS)


# IPOPT ApplicationReturnStatus as CasADi names it; words not in a map fall back to solver_error
IPOPT_WORDS = ["Solve_Succeeded", "Solved_To_Acceptable_Level", "Infeasible_Problem_Detected",
               "Search_Direction_Becomes_Too_Small", "Diverging_Iterates", "User_Requested_Stop",
               "Feasible_Point_Found", "Maximum_Iterations_Exceeded", "Restoration_Failed",
               "Error_In_Step_Computation", "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded",
               "Not_Enough_Degrees_Of_Freedom", "Invalid_Problem_Definition", "Invalid_Option",
               "Invalid_Number_Detected", "Unrecoverable_Exception", "NonIpopt_Exception_Thrown",
               "Insufficient_Memory", "Internal_Error"]


#: what each IPOPT word must read as (through a map, with the solver_error fallback): only a converged
#: solve is optimal, only Solved_To_Acceptable_Level inaccurate, only Infeasible_Problem_Detected
#: infeasible (and, in the MPC's reading, Restoration_Failed); every other exit is a failure
IPOPT_EXPECTED = {word: Status.SOLVER_ERROR for word in IPOPT_WORDS} | {
    "Solve_Succeeded": Status.OPTIMAL, "Solved_To_Acceptable_Level": Status.INACCURATE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE, "Maximum_Iterations_Exceeded": Status.ITERATION_LIMIT,
    "Maximum_CpuTime_Exceeded": Status.ITERATION_LIMIT, "Maximum_WallTime_Exceeded": Status.ITERATION_LIMIT}
MPC_OVERRIDES = {"Restoration_Failed": Status.INFEASIBLE}


@pytest.mark.parametrize("name", [n for n in MAPS if "IPOPT" in n])
def test_every_ipopt_word_maps_to_a_status_with_the_fallback(name):
    m = MAPS[name]
    expected = IPOPT_EXPECTED | (MPC_OVERRIDES if name.startswith("mpc.") else {})
    got = {word: m.get(word, Status.SOLVER_ERROR) for word in IPOPT_WORDS}
    assert got == expected, {w: (got[w], expected[w]) for w in IPOPT_WORDS if got[w] is not expected[w]}
    assert set(m) <= set(IPOPT_WORDS), set(m) - set(IPOPT_WORDS)  # no misspelt keys


# --------------------------------------------------------------------------- real non-optimal solves
def test_inversion_cvxpy_osqp_iteration_limit_raises_with_project_status():
    with pytest.raises(SolverError) as info:
        stable_inversion(PLANT, PLAN16, "cvxpy", {"solver": "OSQP", "max_iter": 1})
    assert info.value.status is Status.ITERATION_LIMIT
    assert info.value.backend_status == "user_limit" and "cvxpy[OSQP]" in info.value.backend


def test_inversion_casadi_iteration_limit_raises_with_project_status():
    with pytest.raises(SolverError) as info:
        stable_inversion(PLANT, PLAN16, "casadi", {"ipopt": {"max_iter": 0}})
    assert info.value.status is Status.ITERATION_LIMIT
    assert info.value.backend_status == "Maximum_Iterations_Exceeded"


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
def test_inversion_cvxpy_inaccurate_is_returned_flagged_and_finite():
    res = stable_inversion(PLANT, PLAN16, "cvxpy", {"solver": "SCS", "max_iters": 1})
    assert res.status is Status.INACCURATE and res.backend_status == "optimal_inaccurate"
    assert np.all(np.isfinite(res.coefficients)) and math.isfinite(res.peak_torque)


def _lp(feasible=True):
    rng = np.random.default_rng(1)
    A = rng.normal(size=(20, 30))
    if feasible:
        return direct_backends.ConicProgram(g=rng.normal(size=30), A=A, lba=-np.ones(20), uba=np.ones(20),
                                            lbx=-np.ones(30), ubx=np.ones(30))
    A = np.array([[1.0, 1.0]])
    return direct_backends.ConicProgram(g=np.ones(2), A=A, lba=np.array([2.0]), uba=np.array([np.inf]),
                                        lbx=np.zeros(2), ubx=np.full(2, 0.5))


@pytest.mark.parametrize("method", ["cvxpy", "highs", "ipopt"])
def test_direct_infeasible_program_reports_infeasible_without_x(method):
    res = direct_backends.solve_program(_lp(feasible=False), method)
    assert res.status is Status.INFEASIBLE and res.x is None


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
@pytest.mark.parametrize("method,options,word", [
    ("ipopt", {"ipopt": {"max_iter": 1}}, "Maximum_Iterations_Exceeded"),
    ("highs", {"highs": {"simplex_iteration_limit": 1}}, "Iteration limit reached"),
    ("highs", {"highs": {"time_limit": 0.0}}, "Time limit reached"),
    ("cvxpy", {"solver": "HIGHS", "simplex_iteration_limit": 1}, "user_limit"),
])
def test_direct_limits_report_iteration_limit_without_x(method, options, word):
    res = direct_backends.solve_program(_lp(), method, options)
    assert res.status is Status.ITERATION_LIMIT and res.backend_status == word and res.x is None


@pytest.mark.parametrize("settings,expected", [
    (dict(max_iter=1), Status.ITERATION_LIMIT),
    (dict(), Status.INFEASIBLE),
])
def test_osqp_real_statuses_map_through_the_mpc_map(settings, expected):
    """OSQP's own status words, from real solves, land on the project status via mpc.OSQP_STATUS."""
    import osqp
    import scipy.sparse as sp

    from flexopt.mpc import OSQP_STATUS

    A = np.array([[1.0, 1.0], [1.0, 1.0]]) if expected is Status.INFEASIBLE else np.array([[1.0, 1.0]])
    lo = np.array([2.0, -5.0]) if expected is Status.INFEASIBLE else np.array([2.0])
    hi = np.array([3.0, -4.0]) if expected is Status.INFEASIBLE else np.array([3.0])
    s = osqp.OSQP()
    s.setup(sp.csc_matrix(np.eye(2)), np.ones(2), sp.csc_matrix(A), lo, hi, verbose=False, **settings)
    res = s.solve()
    assert OSQP_STATUS[str(res.info.status)] is expected


# --------------------------------------------------------------------------- through the CLI
GOOD = PLANT_EQ17 + """[inversion]
tf = 2.7
yf = -0.35
coefficients = 16
method = "{method}"
"""


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
def test_inaccurate_solution_is_flagged_in_summary(tmp_path, monkeypatch):
    """A real inaccurate CVXPY solve (SCS stopped after one iteration) reaches summary.json as
    status "inaccurate" with the backend's own word, and nothing non-finite is written."""
    real = inv_backends.BACKENDS["cvxpy"]
    monkeypatch.setitem(inv_backends.BACKENDS, "cvxpy", lambda qp, options: real(qp, {"solver": "SCS", "max_iters": 1}))
    f = tmp_path / "p.toml"
    f.write_text(GOOD.format(method="cvxpy"))
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 0
    text = (out / "summary.json").read_text()
    s = json.loads(text)
    assert s["status"] == "inaccurate" and s["backend_status"] == "optimal_inaccurate"
    assert "NaN" not in text and "Infinity" not in text


def test_iteration_limit_through_cli_exits_4_with_one_line(tmp_path, monkeypatch, capsys):
    real = inv_backends.BACKENDS["casadi"]
    monkeypatch.setitem(inv_backends.BACKENDS, "casadi", lambda qp, options: real(qp, {"ipopt": {"max_iter": 0}}))
    f = tmp_path / "p.toml"
    f.write_text(GOOD.format(method="casadi"))
    out = tmp_path / "out"
    assert main(["solve", str(f), "--out", str(out)]) == 4  # a solver that stopped: not "no solution"
    err = capsys.readouterr().err
    assert err.startswith("flexopt: solver failed")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "iteration_limit" in err and "Maximum_Iterations_Exceeded" in err
    assert not out.exists()
