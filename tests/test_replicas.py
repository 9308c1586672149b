"""Replicas: each closed-loop method flies R trajectories per realisation, replica k starting its estimator at
`Realisation.initial_estimate(k)`; the reference and the bound are the realisation's.  What the rows hold, what
the summary makes of them, and what the figures draw, each recomputed here from the public pieces."""

import json
import os
import platform
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from compare import plots, tables
from compare.api import run_comparison
from compare.experiment import Task, run_task
from compare.settings import Settings
from ocp import Scenario, draw_realisation, evaluate, model
from ocp.realisation import REPLICA_PERTURBATION
from rhao import Decision, Policy, make_policy, run, simulate
from rhao.simulate import POLICIES, REPLICA_OFFSET, replica_offset

SC = Scenario().replace(horizon=4, runs=2)


def test_replica_zero_is_the_unperturbed_estimate_and_the_others_move_it_by_a_relative_1e_12():
    real = draw_realisation(SC, 0, 1)
    mean = real.target[0] + real.prior_error
    np.testing.assert_array_equal(real.initial_estimate(0), mean)
    moved = [real.initial_estimate(k) for k in (1, 2)]
    for m in moved:
        rel = m / mean - 1
        assert 0 < np.abs(rel).max() < 10 * REPLICA_PERTURBATION
    assert not np.array_equal(moved[0], moved[1])
    np.testing.assert_array_equal(real.initial_estimate(2), draw_realisation(SC, 0, 1).initial_estimate(2))
    with pytest.raises(ValueError, match="replica"):
        real.initial_estimate(-1)


def test_a_replica_is_the_same_closed_loop_started_from_its_estimate():
    real = draw_realisation(SC, 0, 0)
    policy = make_policy("rhao-mm", SC)
    trace = simulate(SC, real, policy, replica=2)
    np.testing.assert_array_equal(trace.estimates[0], real.initial_estimate(2 + replica_offset()))
    again = simulate(SC, real, policy, replica=2)
    np.testing.assert_array_equal(trace.plan.muav, again.plan.muav)       # the same inputs, the same arithmetic


def test_the_environment_offset_shifts_every_replica(monkeypatch):
    real = draw_realisation(SC, 0, 0)
    monkeypatch.setenv(REPLICA_OFFSET, "3")
    assert replica_offset() == 3
    shifted = simulate(SC, real, "b1-static", replica=1)
    np.testing.assert_array_equal(shifted.estimates[0], real.initial_estimate(4))
    for bad in ("-1", "x", "1.5"):
        monkeypatch.setenv(REPLICA_OFFSET, bad)
        with pytest.raises(ValueError, match=REPLICA_OFFSET):
            replica_offset()


@pytest.fixture(scope="module")
def task_result():
    task = Task(SC, 1, Settings(methods=("rhao", "b1-static"), ocp="fixed", replicas=3))
    return task, run_task(task)


def test_every_closed_loop_method_has_a_row_per_replica_and_the_reference_one(task_result):
    task, res = task_result
    runs = res.runs
    assert sorted(runs.loc[runs["method"] == "rhao", "replica"]) == [0, 1, 2]
    assert sorted(runs.loc[runs["method"] == "b1-static", "replica"]) == [0, 1, 2]
    assert list(runs.loc[runs["method"] == "ocp-fixed", "replica"]) == [0]
    real = draw_realisation(SC, 0, 1)
    for k in range(3):
        plan = run(SC, real, make_policy("rhao", SC), replica=k)
        row = runs[(runs["method"] == "rhao") & (runs["replica"] == k)].iloc[0]
        assert row["mean_rho"] == evaluate(plan, real.target_positions, SC).mean_rho
    # one bound for the run, on every row
    assert runs["lower_bound"].nunique() == 1
    # the trajectory and per-slot tables are replica 0's; the constraint table has every replica
    assert len(res.per_slot[res.per_slot["method"] == "rhao"]) == SC.horizon + 1
    assert sorted(res.constraints.loc[res.constraints["method"] == "rhao", "replica"].unique()) == [0, 1, 2]


class FailsOnOnePrediction(Policy):
    """A user's method that raises on the trajectory whose first prediction is `failing` (set by the test)."""
    name = "fails-on-one"
    failing = None

    def step(self, obs):
        if obs.t == 1 and np.array_equal(obs.state_pred, self.failing):
            raise RuntimeError("replica two")
        return Decision(obs.muav.copy(), np.zeros(self.sc.n), obs.cuav.copy(), np.zeros((self.sc.n, self.sc.m)),
                        np.zeros((self.sc.n, self.sc.m)))


def test_a_method_failing_on_one_replica_costs_only_that_row(monkeypatch):
    F, _, _ = model.dynamics(SC)
    # replica 2 as this process flies it (pytest --replica-offset K shifts every closed loop by K)
    failing = F @ draw_realisation(SC, 0, 0).initial_estimate(2 + replica_offset())
    monkeypatch.setattr(FailsOnOnePrediction, "failing", failing)
    monkeypatch.setitem(POLICIES, "fails-on-one", FailsOnOnePrediction)
    res = run_task(Task(SC, 0, Settings(methods=("fails-on-one",), ocp="none", bound=False, replicas=3)))
    rows = res.runs.set_index("replica")
    assert rows.loc[2, "status"].startswith("error: RuntimeError: replica two")
    assert rows.loc[0, "status"] == "ok" and rows.loc[1, "status"] == "ok"
    assert np.isfinite(rows.loc[[0, 1], "mean_rho"]).all() and np.isnan(rows.loc[2, "mean_rho"])


def _runs(rows):
    return tables.add_gaps(pd.DataFrame(rows))


def _row(method, run, replica, rho, feasible=True, dry=None):
    return {"method": method, "run": run, "replica": replica, "mean_rho": rho, "mean_pos_bound": np.sqrt(rho),
            "min_muav_battery": -1.0 if dry is not None else 100.0, "feasible": feasible, "depleted_muav": dry,
            "iterations": 1, "lower_bound": 0.9}


def test_the_summary_gives_gaps_over_feasible_trajectories_and_rates_over_all():
    rows = [_row("ocp-fixed", r, 0, 1.0) for r in range(3)]
    rhos = {0: [1.1, 1.2, 5.0], 1: [1.3, 1.1, 1.1], 2: [1.2, 1.2, 1.2]}
    for r, values in rhos.items():
        for k, rho in enumerate(values):
            infeasible = (r, k) == (0, 2)
            rows.append(_row("rhao", r, k, rho, feasible=not infeasible, dry=0 if infeasible else None))
    s = tables.summary(_runs(rows), ["rhao", "ocp-fixed"]).set_index("method").loc["rhao"]
    kept = [v - 1 for r, vs in rhos.items() for k, v in enumerate(vs) if (r, k) != (0, 2)]
    assert s["gap"] == pytest.approx(np.mean(kept))
    assert s["gap_to_bound"] == pytest.approx(np.mean([(v + 1) / 0.9 - 1 for v in kept]))
    assert s["mean_rho"] == pytest.approx(np.mean([v for vs in rhos.values() for v in vs]))
    assert (s["runs"], s["trajectories"], s["feasible_trajectories"], s["infeasible_trajectories"]) == (3, 9, 8, 1)
    assert s["dry_trajectories"] == 1 and s["runs_flipping"] == 1
    assert s["feasible_rate"] == pytest.approx(8 / 9) and s["feasible_rate_ci_low"] < 8 / 9 < s["feasible_rate_ci_high"]
    spreads = [(max(v) - min(v)) / np.mean(v) for v in rhos.values()]
    assert s["replica_spread"] == pytest.approx(np.median(spreads))
    assert s["replica_spread_max"] == pytest.approx(max(spreads))


def test_ratio_to_rhao_pairs_each_replica_with_rhaos_same_replica():
    rows = [_row("ocp-fixed", 0, 0, 1.0), _row("rhao", 0, 0, 2.0), _row("rhao", 0, 1, 4.0),
            _row("b", 0, 0, 3.0), _row("b", 0, 1, 3.0)]
    runs = _runs(rows).set_index(["method", "replica"])
    assert runs.loc[("b", 0), "ratio_to_rhao"] == pytest.approx(1.5)
    assert runs.loc[("b", 1), "ratio_to_rhao"] == pytest.approx(0.75)
    assert runs.loc[("ocp-fixed", 0), "ratio_to_rhao"] == pytest.approx(0.5)


def test_gap_png_draws_infeasible_trajectories_hollow_and_without_a_bracket():
    rows = [_row("ocp-fixed", r, 0, 1.0) for r in range(2)]
    rows += [_row("rhao", r, k, 1.1 + 0.01 * k, feasible=k != 1) for r in range(2) for k in range(2)]
    runs = _runs(rows)
    fig = plots.gap_figure(runs, ["rhao", "ocp-fixed"])
    lines = {line.get_gid(): line for ax in fig.axes for line in ax.get_lines()}
    feasible = runs[(runs["method"] == "rhao") & runs["feasible"]]
    infeasible = runs[(runs["method"] == "rhao") & ~runs["feasible"]]
    np.testing.assert_allclose(np.sort(lines["rhao:gap"].get_ydata()), np.sort(100 * feasible["gap"]))
    np.testing.assert_allclose(np.sort(lines["rhao:infeasible"].get_ydata()), np.sort(100 * infeasible["gap"]))
    assert lines["rhao:infeasible"].get_markerfacecolor() == "none"
    brackets = [c for ax in fig.axes for c in ax.collections if c.get_gid() == "rhao:bracket"]
    assert sum(len(c.get_segments()) for c in brackets) == len(feasible)


def test_replicas_png_draws_each_runs_spread_and_the_perturbation():
    rows = [_row("ocp-fixed", r, 0, 1.0) for r in range(2)]
    rows += [_row("rhao", r, k, [[1.0, 1.1], [2.0, 2.0]][r][k]) for r in range(2) for k in range(2)]
    fig = plots.replica_figure(_runs(rows), ["rhao", "ocp-fixed"])
    ax = fig.axes[0]
    spread = {line.get_gid(): line.get_ydata() for line in ax.get_lines() if line.get_gid()}
    np.testing.assert_allclose(spread["rhao:spread"], [0.1 / 1.05, plots.SPREAD_FLOOR])
    assert "ocp-fixed:spread" not in spread
    assert ax.get_yscale() == "log"
    assert any(np.allclose(line.get_ydata(), REPLICA_PERTURBATION) for line in ax.get_lines() if not line.get_gid())


@pytest.mark.comparison
def test_a_comparison_records_its_replicas_and_the_arithmetic_it_ran_on(tmp_path):
    c = run_comparison(horizon=3, runs=2, methods="rhao-mm,b3-greedy", ocp="fixed", replicas=2)
    s = c.summary().set_index("method")
    assert s.loc["rhao-ls", "trajectories"] == 4 and s.loc["ocp-fixed", "trajectories"] == 2
    c.write(tmp_path / "out")
    record = tomllib.loads((tmp_path / "out" / "scenario.toml").read_text())["experiment"]
    assert record["replicas"] == 2 and record["replica_offset"] == replica_offset()
    assert "openblas" in record["blas"].lower() or record["blas"] == "none found"
    assert record["numpy_simd"]


@pytest.mark.skipif(platform.machine() != "x86_64" or "avx2" not in Path("/proc/cpuinfo").read_text(),
                    reason="the kernel set and SIMD level switched here exist on x86-64 CPUs with AVX2")
def test_the_record_names_the_blas_kernel_and_the_simd_paths_in_use():
    """Run under another OpenBLAS kernel set and with numpy's AVX2 paths off, the record says so."""
    code = "import json; from compare.provenance import numerics_record; print(json.dumps(numerics_record()))"
    env = {**os.environ, "OPENBLAS_CORETYPE": "Sandybridge", "NPY_DISABLE_CPU_FEATURES": "X86_V3"}
    out = json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                    check=True, timeout=120).stdout)
    assert "Sandybridge" in out["blas"] and "numpy: openblas" in out["blas"]
    assert "X86_V3" not in out["numpy_simd"].split(", ")
