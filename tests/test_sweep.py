"""`compare sweep`: grid parsing and validation, outputs, common random numbers, executors, resume."""

import builtins
import tomllib

import numpy as np
import pandas as pd
import pytest

from compare import checkpoint, sweep
from compare.cli import main
from ocp import Scenario, draw_realisation

TINY = ["--horizon", "3", "--runs", "2", "--quiet"]
FILES = ("sweep.csv", "sweep_summary.csv", "sweep_timing.csv", "sweep.toml")


def _sweep(out, *argv):
    return main(["sweep", *argv, *TINY, "--out", str(out)])


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    """A 2 x 2 grid with the fixed-admission OCP as the reference."""
    out = tmp_path_factory.mktemp("sweep") / "grid"
    assert _sweep(out, "N=2,3", "energy.d_wpt=40,50", "--ocp", "fixed", "--methods", "rhao,b3-greedy") == 0
    return out


def test_files_columns_and_one_row_per_point_method_run(grid_run):
    for name in (*FILES, "gap_vs_fleet.n_muav.png", "gap_vs_energy.d_wpt.png"):
        assert (grid_run / name).stat().st_size > 0, name
    rows = pd.read_csv(grid_run / "sweep.csv")
    assert list(rows.columns[:6]) == ["point", "fleet.n_muav", "energy.d_wpt", "method", "run", "replica"]
    assert {"mean_rho", "gap", "ratio_to_rhao", "ratio_to_best", "feasible", "status", "reference"} <= set(rows.columns)
    assert len(rows) == 4 * (2 * 4 + 1) * 2                 # points x (rhao, b3: 4 replicas each; ocp-fixed) x runs
    sizes = rows.groupby(["fleet.n_muav", "energy.d_wpt", "method"]).size()
    assert sizes.eq(np.where(sizes.index.get_level_values("method") == "ocp-fixed", 2, 8)).all()
    for _, g in rows.groupby(["point", "run"]):
        ref = g[g["method"].str.startswith("ocp-") & g["feasible"]]["mean_rho"].min()
        assert np.allclose(g["gap"], g["mean_rho"] / ref - 1, rtol=1e-12, equal_nan=True)
    summary = pd.read_csv(grid_run / "sweep_summary.csv")
    assert len(summary) == 4 * 3
    assert {"gap", "gap_ci_low", "gap_ci_high", "feasible_trajectories", "runs_with_reference"} <= set(summary.columns)
    with_ref = rows[np.isfinite(rows["gap"])].groupby(["point", "method"], sort=False)["run"].nunique()
    assert (summary.set_index(["point", "method"])["runs_with_reference"] == with_ref).all()
    doc = tomllib.loads((grid_run / "sweep.toml").read_text())
    assert doc["grid"] == {"fleet": {"n_muav": [2, 3]}, "energy": {"d_wpt": [40.0, 50.0]}}
    assert doc["experiment"]["swept_fields"] == ["fleet.n_muav", "energy.d_wpt"]
    assert doc["fleet"]["n_muav"] == 3                     # the base scenario
    assert not list(grid_run.parent.glob("*.partial")) and not list(grid_run.parent.glob(".*tmp*"))


def test_every_point_is_the_single_comparison_with_the_same_seeds(grid_run, tmp_path):
    """Common random numbers across points: point (N=3, d_wpt=50) is `compare` of the default scenario."""
    single = tmp_path / "single"
    assert main(["--ocp", "fixed", "--methods", "rhao,b3-greedy", *TINY, "--out", str(single)]) == 0
    runs = pd.read_csv(single / "runs.csv").set_index(["method", "run", "replica"])
    rows = pd.read_csv(grid_run / "sweep.csv")
    point = rows[(rows["fleet.n_muav"] == 3) & (rows["energy.d_wpt"] == 50)].set_index(["method", "run", "replica"])
    assert sorted(point.index) == sorted(runs.index)
    for col in ("mean_rho", "gap", "min_muav_battery", "status"):
        pd.testing.assert_series_equal(point[col].sort_index(), runs.loc[point.index, col].sort_index(),
                                       check_names=False)


@pytest.mark.slow                          # suite time: make test-all runs it
def test_process_pool_gives_the_same_bytes(tmp_path):
    args = ("fleet.n_muav=2,3", "--ocp", "none", "--methods", "rhao,b4-random")
    assert _sweep(tmp_path / "one", *args) == 0
    assert _sweep(tmp_path / "two", *args, "--jobs", "2") == 0
    for name in ("sweep.csv", "sweep_summary.csv"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), name
    # without a reference there is no gap; the ratio to each run's best method stands in
    rows = pd.read_csv(tmp_path / "one" / "sweep.csv")
    assert rows["gap"].isna().all() and (rows.groupby(["point", "run"])["ratio_to_best"].min() == 1).all()


@pytest.mark.parametrize("n", range(1, 9))
def test_changing_n_or_m_rebuilds_a_consistent_layout(n):
    sc = Scenario().replace(**{"fleet.n_muav": n, "fleet.n_cuav": max(n - 1, 0)})
    assert sc.muav_initial.shape == (n, 3) and sc.cuav_initial.shape == (max(n - 1, 0), 3)
    d = np.linalg.norm(sc.muav_initial[:, None] - sc.muav_initial[None], axis=2)
    assert (d[~np.eye(n, dtype=bool)] >= sc.fleet.d_safe).all()


@pytest.mark.parametrize("grid, field", [
    (["fleet.n=2,3"], "fleet.n"),                         # unknown, with a suggestion
    (["fleet.n_muav=0,2"], "fleet.n_muav"),               # out of range
    (["N=2,2.5"], "fleet.n_muav"),                        # not an integer
    (["energy.d_wpt=40,abc"], "energy.d_wpt"),            # not a number
    (["energy.d_wpt=40,nan"], "energy.d_wpt"),
    (["energy.b_trig=5000,30000"], "energy.b_trig"),      # cross-field rule (< muav_battery_max)
    (["target.vertical_noise=maybe"], "target.vertical_noise"),
    (["area=1,2"], "area"),                               # a list field
    (["runs=2,3"], "runs"),
    (["fleet.n_muav"], "FIELD=V1,V2"),
    (["fleet.n_muav=2,,3"], "fleet.n_muav"),
    (["fleet.n_muav=2,2"], "fleet.n_muav"),
    (["N=2", "fleet.n_muav=3"], "fleet.n_muav"),
    ([], "no sweep field"),
    (["horizon=3,4", "--horizon", "5"], "--horizon"),
    (["N=2", "--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
    (["N=2,3", "fleet.formation_radius=150,5"], "fleet.formation_radius"),  # N-gon too tight for d_safe
    (["N=2", "--runs", "0"], "--runs"),
])
def test_bad_grid_exits_2_in_one_line_and_writes_nothing(grid, field, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", *grid, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and "\n" not in err and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []


def test_scheduler_without_the_extra_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    real_import = builtins.__import__

    def no_distributed(name, *args, **kwargs):
        if name == "distributed" or name.startswith("distributed."):
            raise ImportError("No module named 'distributed'")
        return real_import(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", no_distributed)
    assert main(["sweep", "N=2", "--scheduler", "tcp://127.0.0.1:8786", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install 'rhao-bench[cluster]'" in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_resume_continues_an_interrupted_sweep_to_the_same_bytes(tmp_path, monkeypatch, capsys):
    args = ("N=2,3", "--ocp", "none", "--methods", "rhao,b1-static")
    assert _sweep(tmp_path / "whole", *args) == 0
    out = tmp_path / "cut"
    calls = []
    real = sweep.run_sweep_task

    def failing(st):
        calls.append(st)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(st)
    monkeypatch.setattr(sweep, "run_sweep_task", failing)
    assert _sweep(out, *args) == 130
    partial = checkpoint.partial_folder(out)
    assert not out.exists() and len(list((partial / "runs").glob("point*"))) == 2
    assert "--resume" in capsys.readouterr().err
    assert _sweep(out, *args) == 2                        # a partial sweep is never silently overwritten
    assert _sweep(out, "N=2,4", *args[1:], "--resume", str(out)) == 2      # another grid
    assert "fleet.n_muav" in capsys.readouterr().err
    calls.clear()
    assert main(["sweep", "--resume", str(out), "--quiet"]) == 0           # the sweep's own arguments
    assert len(calls) == 2 and not partial.exists()
    for name in ("sweep.csv", "sweep_summary.csv", "sweep.toml"):
        assert (out / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name


def test_the_streams_common_across_n():
    """Target path and prior error do not depend on N; MUAV n's range draws are the same for every N > n."""
    small, big = (Scenario(horizon=5).replace(**{"fleet.n_muav": n}) for n in (2, 4))
    a, b = draw_realisation(small, 0, 1), draw_realisation(big, 0, 1)
    assert np.array_equal(a.target, b.target) and np.array_equal(a.prior_error, b.prior_error)
    assert np.array_equal(a.range_noise[1:], b.range_noise[1:, :2])
