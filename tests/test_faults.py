"""Injected solver faults: a failed SOCP inside RHAO's SCA, Ipopt stopping early; neither stops a comparison."""

import dataclasses

import cvxpy as cp
import numpy as np
import pandas as pd
import pytest

import compare.experiment as experiment
from compare.cli import main
from ocp import Scenario, draw_realisation, evaluate, static_plan
from ocp.reference import Candidate, Reference
from ocp.whole_horizon import WholeHorizonOCP
from rhao import RHAO, RHAOSettings, simulate
from rhao.baselines import B4Random
from rhao.blocks import delta_star
from rhao.compiled import CompiledTrajectorySOCP

SC = Scenario(horizon=6)


def _raise(*args, **kwargs):
    raise RuntimeError("injected solver fault")


@pytest.mark.parametrize("socp", ["clarabel", "cvxpy"])
def test_a_socp_that_raises_falls_back_to_hovering_with_delta_star(socp, monkeypatch):
    """Every SOCP fails at once: the safe action is to hover at q[t-1] with delta* there, in every slot."""
    if socp == "clarabel":
        monkeypatch.setattr(CompiledTrajectorySOCP, "solve", _raise)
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
    solve = CompiledTrajectorySOCP.solve

    def flaky(self, w, start, iterate):
        calls[0] += 1
        return (None, "NumericalError") if calls[0] % 3 == 0 else solve(self, w, start, iterate)

    monkeypatch.setattr(CompiledTrajectorySOCP, "solve", flaky)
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
    monkeypatch.setattr(CompiledTrajectorySOCP, "solve", _raise)
    out = tmp_path / "r"
    assert main(["--horizon", "4", "--runs", "2", "--ocp", "none", "--replicas", "1", "--methods", "rhao,b1-static",
                 "--out", str(out), "--quiet"]) == 0
    runs = pd.read_csv(out / "runs.csv").set_index(["method", "run"])
    assert list(runs.loc["rhao", "socp_failures"]) == [4, 4]
    assert list(runs.loc["b1-static", "socp_failures"]) == [0, 0]
    assert set(runs.loc["rhao", "status"]) == {"socp_failed: RuntimeError"}
    assert "**SOCP failures**" in (out / "report.md").read_text()


# ---------------------------------------------------------------------------------------------
# The whole-horizon reference: Ipopt stopping early, failing, raising; a reference worse than a method
# ---------------------------------------------------------------------------------------------

def _compare(tmp_path, *extra):
    out = tmp_path / "r"
    assert main(["--horizon", "4", "--runs", "1", "--methods", "rhao", "--replicas", "1", "--out", str(out), "--quiet",
                 *extra]) == 0
    runs = pd.read_csv(out / "runs.csv", keep_default_na=False).set_index("method")
    return runs, (out / "report.md").read_text()


def test_ipopt_iteration_limit_is_a_reported_status(tmp_path):
    """Injected through the options: Ipopt's max_iter = 2 (`--ocp-max-iter`)."""
    runs, report = _compare(tmp_path, "--ocp-max-iter", "2")
    for method in ("ocp-relaxed", "ocp-fixed", "ocp-rounded"):
        assert "Maximum_Iterations_Exceeded" in runs.loc[method, "status"]
    assert "Maximum_Iterations_Exceeded" in report


def test_ipopt_wall_time_limit_is_a_reported_status(tmp_path):
    runs, _ = _compare(tmp_path, "--ocp", "fixed", "--ocp-time-limit", "1e-6")
    assert "Maximum_WallTime_Exceeded" in runs.loc["ocp-fixed", "status"]
    assert np.isfinite(runs.loc["ocp-fixed", "mean_rho"])                    # the last iterate is still scored


def test_ipopt_restoration_failure_is_a_reported_status(monkeypatch, tmp_path):
    """Ipopt's options cannot force a restoration failure on a healthy instance: the status is injected."""
    solve = WholeHorizonOCP.solve

    def failed_restoration(self, *args, **kwargs):
        sol = solve(self, *args, **kwargs)
        sol.plan.info.status, sol.success = "Restoration_Failed", False
        return sol

    monkeypatch.setattr(WholeHorizonOCP, "solve", failed_restoration)
    runs, report = _compare(tmp_path, "--ocp", "fixed")
    assert "Restoration_Failed" in runs.loc["ocp-fixed", "status"] and "Restoration_Failed: 0" in report


def test_a_reference_solver_that_raises_leaves_the_comparison_standing(monkeypatch, tmp_path):
    monkeypatch.setattr(WholeHorizonOCP, "solve", _raise)
    runs, report = _compare(tmp_path)
    for method in ("ocp-relaxed", "ocp-fixed", "ocp-rounded"):
        assert runs.loc[method, "status"] == "error: RuntimeError: injected solver fault"
        assert str(runs.loc[method, "feasible"]) == "False" and runs.loc[method, "mean_rho"] == ""
    assert np.isfinite(float(runs.loc["rhao", "mean_rho"])) and runs.loc["rhao", "gap"] == ""
    assert "**Methods that raised**" in report and "**No feasible reference** on runs [0]" in report


def test_a_method_that_raises_leaves_the_others_standing(monkeypatch, tmp_path):
    monkeypatch.setattr(B4Random, "step", _raise)
    out = tmp_path / "r"
    assert main(["--horizon", "4", "--runs", "2", "--ocp", "none", "--replicas", "1", "--out", str(out),
                 "--quiet"]) == 0
    runs = pd.read_csv(out / "runs.csv").set_index("method")
    assert list(runs.loc["b4-random", "status"]) == ["error: RuntimeError: injected solver fault"] * 2
    assert runs.drop(index="b4-random")["mean_rho"].notna().all()
    assert "b4-random" not in set(pd.read_csv(out / "per_slot.csv")["method"])


def test_a_reference_worse_than_a_method_is_flagged(monkeypatch, tmp_path):
    """The 'reference' is made to be the static formation, which RHAO beats: flagged in runs.csv and the report."""
    def static_reference(sc, *args, **kwargs):
        plan = dataclasses.replace(static_plan(sc), method="ocp-fixed")
        return Reference((Candidate("ocp-fixed", plan, "the static formation", "fixed to the zero schedule (no WPT)"),))

    monkeypatch.setattr(experiment, "solve_references", static_reference)
    runs, report = _compare(tmp_path, "--ocp", "fixed")
    assert str(runs.loc["ocp-fixed", "feasible"]) == "True" and runs.loc["rhao", "reference"] == "ocp-fixed"
    assert str(runs.loc["rhao", "beats_reference"]) == "True" and float(runs.loc["rhao", "gap"]) < 0
    assert "**Reference beaten:** rhao on run 0 (gap -" in report
    summary = pd.read_csv(tmp_path / "r" / "summary.csv").set_index("method")
    assert summary.loc["rhao", "trajectories_beating_reference"] == 1


# ---------------------------------------------------------------------------------------------
# Signals at the end: the move into place is old-or-new, and the message says which
# ---------------------------------------------------------------------------------------------

TINY = ["--horizon", "2", "--runs", "1", "--ocp", "none", "--no-bound", "--methods", "b1-static", "--replicas", "1",
        "--quiet"]


def _old_output(tmp_path):
    out = tmp_path / "r"
    assert main([*TINY, "--seed", "1", "--out", str(out)]) == 0
    return out, (out / "runs.csv").read_bytes()


def test_ctrl_c_just_after_the_move_says_the_new_results_are_in_place(tmp_path, monkeypatch, capsys):
    from compare import outputs
    out, old = _old_output(tmp_path)
    real = outputs.OutputFolder.commit

    def commit_then_ctrl_c(self):
        real(self)
        raise KeyboardInterrupt
    monkeypatch.setattr(outputs.OutputFolder, "commit", commit_then_ctrl_c)
    assert main([*TINY, "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert f"{out} holds the new results" in err and "left as it was" not in err
    assert (out / "runs.csv").read_bytes() != old                  # seed 0 now, not 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]     # no partial folder, nothing aside


@pytest.mark.parametrize("exchange", [True, False])
def test_a_signal_during_the_move_never_leaves_out_missing(exchange, tmp_path, monkeypatch, capsys):
    """SIGINT sent from inside the move, between (or during) the renames: OUT is the new folder once the signal
    is delivered, and the message says so (with renameat2's exchange, and with two renames and the signals held)."""
    import os
    import signal
    from pathlib import Path

    from compare import outputs
    out, old = _old_output(tmp_path)
    if exchange:
        real_exchange = outputs.exchange_folders

        def exchange_with_a_signal(a, b):
            os.kill(os.getpid(), signal.SIGINT)
            return real_exchange(a, b)
        monkeypatch.setattr(outputs, "exchange_folders", exchange_with_a_signal)
    else:
        monkeypatch.setattr(outputs, "exchange_folders", lambda a, b: False)
        real_rename = Path.rename

        def rename_with_a_signal(self, target):
            if self == out:                        # the first of the two renames: the old folder goes aside
                os.kill(os.getpid(), signal.SIGINT)
            return real_rename(self, target)
        monkeypatch.setattr(Path, "rename", rename_with_a_signal)
    code = main([*TINY, "--out", str(out)])
    err = capsys.readouterr().err
    assert out.is_dir() and (out / "runs.csv").is_file()
    if (out / "runs.csv").read_bytes() == old:     # the signal came first: the old folder, and it says so
        assert code == 130 and "was left as it was" in err
    else:
        assert code == 130 and f"{out} holds the new results" in err
    assert sorted(p.name for p in tmp_path.iterdir()) in (["r"], ["r", "r.partial"])


def test_casadis_interrupt_warning_is_dropped_after_a_signal_and_nothing_else(capsys):
    """What CasADi writes, piece by piece, when a Ctrl-C stops an Ipopt solve, through `Signals`' stderr."""
    import os
    import signal
    import sys
    import time

    from compare import signals
    with signals.Signals(in_process=True) as signals:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        signals.stop_nudging()
        pieces = ['CasADi - ', '2026', '-', '12', '-', '22', ' ', '11', ':', '29', ':', '56', ' WARNING("',
                  'KeyboardInterruptException', '") [', '.../casadi/interfaces/ipopt/ipopt_nlp.cpp:95', ']\n']
        for piece in pieces:
            sys.stderr.write(piece)
        sys.stderr.write("CasADi - another warning\n")
        sys.stderr.write("compare: interrupted\n")
        sys.stderr.write("Ca")                         # held, then written at the end: nothing is lost
    assert capsys.readouterr().err == "CasADi - another warning\ncompare: interrupted\nCa"
