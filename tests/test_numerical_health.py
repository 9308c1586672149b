"""The numerical-health check of every scored plan (`ocp.evaluate.numerical_fault`): a score or state that is
not finite is a failure status with feasible = False, never a NaN with status ok; solvers do not flood stderr."""

import numpy as np
import pandas as pd

from compare.cli import main
from compare.experiment import Task, run_task
from compare.settings import Settings
from ocp import Scenario, draw_realisation, evaluate, static_plan

# MUAV 0 starts at (300, 450, 100); a noise-free target from (300, 300, 50) at (0, 150, 50) m/s is there at slot 1
COLLISION = {"target.sigma_q": 0.0, "target.initial_velocity": [0.0, 150.0, 50.0], "horizon": 3, "runs": 1}


def test_a_target_flying_into_a_hovering_muav_is_a_numerical_failure_not_a_score():
    sc = Scenario().replace(**COLLISION)
    real = draw_realisation(sc, 0, 0)
    np.testing.assert_array_equal(real.target_positions[1], sc.muav_initial[0])         # range 0 at slot 1
    m = evaluate(static_plan(sc), real.target_positions, sc)
    assert m.fault == "rho not finite from slot 1"
    assert not m.feasible and m.worst_violation()[1] <= m.tol       # every constraint holds; the score does not


def test_a_healthy_plan_has_no_fault():
    sc = Scenario().replace(horizon=3)
    m = evaluate(static_plan(sc), draw_realisation(sc, 0, 0).target_positions, sc)
    assert m.fault == "" and m.feasible and np.isfinite(m.mean_rho)


def test_the_run_row_of_a_numerical_failure(capsys):
    sc = Scenario().replace(**COLLISION)
    res = run_task(Task(sc, 0, Settings(methods=("b1-static", "b3-greedy"), ocp="none", bound=False, replicas=1)))
    rows = res.runs.set_index("method")
    assert rows.loc["b1-static", "status"] == "error: numerical: rho not finite from slot 1"
    assert not rows.loc["b1-static", "feasible"]
    assert rows.loc["b3-greedy", "status"] == "ok" and np.isfinite(rows.loc["b3-greedy", "mean_rho"])
    assert capsys.readouterr().err == ""                             # no RuntimeWarning per division by zero


def test_every_row_with_a_non_finite_score_has_a_failure_status(tmp_path, capsys):
    cfg = tmp_path / "hit.toml"
    cfg.write_text("[target]\nsigma_q = 0.0\ninitial_velocity = [0.0, 150.0, 50.0]\n")
    out = tmp_path / "results"
    assert main(["--config", str(cfg), "--out", str(out), "--horizon", "3", "--runs", "1", "--ocp", "none",
                 "--replicas", "1", "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    runs = pd.read_csv(out / "runs.csv")
    broken = ~np.isfinite(runs["mean_rho"])
    assert list(runs.loc[broken, "method"]) == ["b1-static"]
    assert runs.loc[broken, "status"].str.startswith("error: numerical:").all()
    assert not runs.loc[broken, "feasible"].any()
    assert "b1-static run 0: error: numerical" in (out / "report.md").read_text()
