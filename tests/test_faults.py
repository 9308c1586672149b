"""Injected solver faults: a failed SOCP inside RHAO's SCA, Ipopt stopping early; neither stops a comparison."""

import cvxpy as cp
import numpy as np
import pandas as pd
import pytest

from compare.cli import main
from ocp import Scenario, draw_realisation, evaluate
from rhao import RHAO, RHAOSettings, simulate
from rhao.blocks import ClarabelTrajectorySOCP, delta_star

SC = Scenario(horizon=6)


def _raise(*args, **kwargs):
    raise RuntimeError("injected solver fault")


@pytest.mark.parametrize("socp", ["clarabel", "cvxpy"])
def test_a_socp_that_raises_falls_back_to_hovering_with_delta_star(socp, monkeypatch):
    """Every SOCP fails at once: the safe action is to hover at q[t-1] with delta* there, in every slot."""
    if socp == "clarabel":
        monkeypatch.setattr(ClarabelTrajectorySOCP, "solve", _raise)
    else:                                          # inside cvxpy: its SolverError, caught by TrajectorySOCP
        monkeypatch.setattr(cp.Problem, "solve", lambda *a, **k: (_ for _ in ()).throw(cp.error.SolverError("x")))
    real = draw_realisation(SC, 0, 0)
    plan = simulate(SC, real, RHAO(SC, RHAOSettings(socp=socp))).plan
    np.testing.assert_array_equal(plan.muav, np.repeat(SC.muav_initial[None], SC.horizon + 1, axis=0))
    np.testing.assert_array_equal(plan.delta[1:], np.tile(delta_star(SC.muav_initial, SC), (SC.horizon, 1)))
    assert [s["socp_failures"] for s in plan.info.slots] == [1] * SC.horizon
    expect = "socp_failed: RuntimeError" if socp == "clarabel" else "socp_failed: solver_error: x"
    assert plan.info.status == expect
    table = evaluate(plan, real.target_positions, SC).constraint_table().set_index("constraint")
    assert table.loc[["C1", "C6a", "C7a", "C8"], "violated_slots"].sum() == 0


def test_a_failed_status_mid_sca_keeps_the_last_solution(monkeypatch):
    """Clarabel reports a failure on every third SOCP: the slot keeps its last SOCP solution."""
    calls = [0]
    solve = ClarabelTrajectorySOCP.solve

    def flaky(self, w, start, iterate):
        calls[0] += 1
        return (None, "NumericalError") if calls[0] % 3 == 0 else solve(self, w, start, iterate)

    monkeypatch.setattr(ClarabelTrajectorySOCP, "solve", flaky)
    real = draw_realisation(SC, 0, 0)
    plan = simulate(SC, real, RHAO(SC)).plan
    failed = [s for s in plan.info.slots if s["socp_failures"]]
    assert failed and all(s["status"] == "socp_failed: NumericalError" for s in failed)
    assert all(s["sca_iterations"] == 3 for s in failed[1:])      # two solutions, then the failure
    t = failed[1]["slot"]
    assert not np.allclose(plan.muav[t], plan.muav[t - 1])        # it moved: the last solution, not a hover
    table = evaluate(plan, real.target_positions, SC).constraint_table().set_index("constraint")
    assert table.loc[["C1", "C6a", "C7a", "C8"], "violated_slots"].sum() == 0


def test_socp_failures_are_counted_in_runs_csv_and_the_report(monkeypatch, tmp_path):
    monkeypatch.setattr(ClarabelTrajectorySOCP, "solve", _raise)
    out = tmp_path / "r"
    assert main(["--horizon", "4", "--runs", "2", "--ocp", "none", "--methods", "rhao,b1-static", "--out", str(out),
                 "--quiet"]) == 0
    runs = pd.read_csv(out / "runs.csv").set_index(["method", "run"])
    assert list(runs.loc["rhao", "socp_failures"]) == [4, 4]
    assert list(runs.loc["b1-static", "socp_failures"]) == [0, 0]
    assert set(runs.loc["rhao", "status"]) == {"socp_failed: RuntimeError"}
    assert "**SOCP failures**" in (out / "report.md").read_text()
