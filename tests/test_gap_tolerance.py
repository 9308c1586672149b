"""`--ocp-gap-tol`: the reference's multi-starts stop once a feasible plan is within the tolerance above the
run's certified lower bound (`compare.experiment`, `ocp.reference.solve_references`)."""

import numpy as np
import pytest

from compare.experiment import Task, run_task
from compare.settings import DEFAULT_GAP_TOL, Settings
from ocp import Scenario
from ocp.bound import CERTIFYING

SC = Scenario().replace(horizon=4, **{"fleet.n_muav": 2})
STARTS = 3


def _runs(tol):
    return run_task(Task(SC, 0, Settings(methods=("rhao", "rhao-mm"), ocp_starts=STARTS, ocp_gap_tol=tol))).runs


@pytest.fixture(scope="module")
def runs():
    out = {tol: _runs(tol) for tol in (0.0, DEFAULT_GAP_TOL, 1e6)}
    rows = out[0.0].set_index("method")
    slack = rows.loc["ocp-rounded", "mean_rho"] / rows["lower_bound"].iloc[0] - 1   # of the best plan found
    out[1.5 * slack] = _runs(1.5 * slack)             # a tolerance the best base meets: a stop, not a trivial one
    return out


def test_every_start_is_solved_at_zero_tolerance_and_one_at_a_huge_one(runs):
    full = runs[0.0].set_index("method").loc["ocp-relaxed"]
    assert full["starts"] == 1 + 1 + STARTS                  # pursuit, rhao-mm's schedule, the formations
    assert runs[1e6].set_index("method").loc["ocp-relaxed", "starts"] == 1


def test_a_stopped_multi_start_is_within_the_tolerance_of_the_bound(runs):
    """The certified statement behind the stop: the reference found is within (1 + tol) of the bound, so no
    start left unsolved could have lowered it by more than tol of the bound."""
    for tol, table in runs.items():
        rows = table.set_index("method")
        bound = rows["lower_bound"].iloc[0]
        assert np.isfinite(bound) and rows["bound_status"].isin([f"certified ({c})" for c in CERTIFYING]).all()
        for method in ("ocp-relaxed", "ocp-rounded"):
            row = rows.loc[method]
            assert row["feasible"] and row["mean_rho"] >= bound * (1 - 1e-7)
            if row["starts"] < 1 + 1 + STARTS:
                assert row["mean_rho"] <= bound * (1 + tol) * (1 + 1e-12), (tol, method)


def test_without_the_bound_every_start_is_solved():
    settings = Settings(methods=("rhao", "rhao-mm"), ocp="relaxed", bound=False, ocp_starts=STARTS, ocp_gap_tol=1e6)
    table = run_task(Task(SC, 0, settings)).runs.set_index("method")
    assert table.loc["ocp-relaxed", "starts"] == 1 + 1 + STARTS
