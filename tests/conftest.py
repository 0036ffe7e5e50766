import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session", autouse=True)
def _single_threaded_blas():
    """One BLAS thread for the whole run: reductions then round the same way on every run (the
    property tests' accept/reject decisions depend on computed condition numbers), and two
    cores shared by workers are not oversubscribed."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


@pytest.fixture(scope="session")
def arm():
    from flexopt import FlexibleArm

    return FlexibleArm()


@pytest.fixture(scope="session")
def paper_stable_inversion_run(tmp_path_factory):
    """``flexopt solve problems/paper_stable_inversion.toml`` once per session (its two 4 s closed
    loops are the slow part): the output directory, to be read only. The CLI tests of the file and
    the determinism test (its first run) share it."""
    from pathlib import Path

    from flexopt.cli import main

    problem = Path(__file__).resolve().parents[1] / "problems" / "paper_stable_inversion.toml"
    out = tmp_path_factory.mktemp("paper_stable_inversion") / "run"
    assert main(["solve", str(problem), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def min_time_fast_rows():
    """``flexopt.studies.min_time.min_time_table(fast=True)`` once per session (~1 min): the study's test
    and the reproduce test (which writes and indexes these rows) share it; read only."""
    from flexopt.studies.min_time import min_time_table

    return min_time_table(fast=True)


@pytest.fixture(scope="session")
def analytic_vs_optimized_fast():
    """``flexopt.studies.analytic_vs_optimized.analytic_vs_optimized(fast=True)`` once per session: the
    study's test and the reproduce test share it; read only."""
    from flexopt.studies.analytic_vs_optimized import analytic_vs_optimized

    return analytic_vs_optimized(fast=True)
