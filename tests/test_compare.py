"""`compare` end to end: files, columns, recomputation from the CSVs, determinism, bad input."""

import subprocess
import sys
import tomllib

import numpy as np
import pandas as pd
import pytest

from compare.cli import main
from compare.schema import FILES as TABLES
from compare.schema import TABLES as SCHEMA
from ocp.bound import CERTIFYING

FILES = ("scenario.toml", "datapackage.json", "report.md", "rho.png", "pos_bound.png", "battery.png", "gap.png",
         "paths.png", *(f"{t}.csv" for t in TABLES))
CSVS = tuple(f"{t}.csv" for t in TABLES if t != "timing")


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "results"
    assert main(["--horizon", "8", "--runs", "2", "--out", str(out), "--quiet"]) == 0
    return out


def test_every_file_exists_with_the_stated_columns(short_run):
    for name in FILES:
        assert (short_run / name).stat().st_size > 0, name
    for table in TABLES:                                  # exactly the schema's columns, in its order
        assert list(pd.read_csv(short_run / f"{table}.csv").columns) == [f.name for f in SCHEMA[table][1]], table
    muavs, cuavs = pd.read_csv(short_run / "muavs.csv"), pd.read_csv(short_run / "cuavs.csv")
    assert sorted(muavs["muav"].unique()) == [0, 1, 2] and sorted(cuavs["cuav"].unique()) == [0, 1]
    target = pd.read_csv(short_run / "target.csv")
    assert len(target) == 2 * 9 and not target.duplicated(["run", "slot"]).any()
    runs = pd.read_csv(short_run / "runs.csv")
    assert {"method", "run", "mean_rho", "mean_pos_bound", "min_muav_battery", "gap", "worst_residual",
            "worst_constraint", "status", "iterations"} <= set(runs.columns)
    assert {"rhao", "b1-static", "b2-fixed-delta", "b3-greedy", "b4-random", "ocp-relaxed", "ocp-fixed",
            "ocp-rounded"} <= set(runs["method"])
    assert set(pd.read_csv(short_run / "timing.csv")["method"]) == set(runs["method"]) | {"lower-bound"}


def test_every_gap_is_a_bracket_with_a_certified_end(short_run):
    """The run's lower bound is one value on every row, below every feasible plan, so each method's gap to
    the bound is at least its gap to the reference; the summary carries both with CIs."""
    runs = pd.read_csv(short_run / "runs.csv")
    for _, g in runs.groupby("run"):
        # certified at either of Clarabel's certifying statuses: which one a CPU's last bits reach is not pinned
        assert g["lower_bound"].nunique() == 1 and g["bound_status"].nunique() == 1
        assert g["bound_status"].iloc[0] in {f"certified ({status})" for status in CERTIFYING}
        bound = g["lower_bound"].iloc[0]
        assert np.isfinite(bound)
        assert (g.loc[g["feasible"], "mean_rho"] >= bound).all()
        np.testing.assert_allclose(g["gap_to_bound"], g["mean_rho"] / bound - 1, rtol=1e-12)
        np.testing.assert_allclose(g["excess_to_bound"], g["mean_rho"] - bound, rtol=1e-12)
        ref = g.loc[g["method"] == g["reference"].iloc[0], "mean_rho"].iloc[0]
        np.testing.assert_allclose(g["excess"], g["mean_rho"] - ref, rtol=1e-12, atol=1e-15)
        assert g["reference_slack"].iloc[0] == pytest.approx(ref / bound - 1, rel=1e-12)
        assert (g["gap_to_bound"] >= g["gap"]).all() and g["reference_slack"].iloc[0] >= 0
    summary = pd.read_csv(short_run / "summary.csv")
    for col in ("gap_to_bound", "excess", "excess_to_bound", "reference_slack"):
        assert {col, f"{col}_ci_low", f"{col}_ci_high"} <= set(summary.columns)
    rhao = summary.set_index("method").loc["rhao"]
    assert rhao["gap_to_bound"] == pytest.approx(runs.loc[runs["method"] == "rhao", "gap_to_bound"].mean(), rel=1e-12)
    assert rhao["runs_with_bound"] == 2
    report = (short_run / "report.md").read_text()
    assert "gap to bound [%]" in report and "reference slack" in report


def test_no_bound_leaves_the_bound_columns_empty(tmp_path):
    out = tmp_path / "nb"
    assert main(["--horizon", "3", "--runs", "1", "--ocp", "none", "--no-bound", "--methods", "rhao", "--out",
                 str(out), "--quiet"]) == 0
    runs = pd.read_csv(out / "runs.csv")
    assert runs["lower_bound"].isna().all() and runs["gap_to_bound"].isna().all()
    assert set(runs["bound_status"]) == {"not computed (--no-bound)"}
    assert "lower-bound" not in set(pd.read_csv(out / "timing.csv")["method"])


def test_gaps_recompute_from_per_slot(short_run):
    per_slot = pd.read_csv(short_run / "per_slot.csv")
    runs = pd.read_csv(short_run / "runs.csv")
    mean = per_slot[per_slot["slot"] >= 1].groupby(["method", "run"])["rho"].mean()
    for r in runs.itertuples():
        if r.replica == 0:                       # per_slot.csv holds replica 0's trajectories
            assert mean[(r.method, r.run)] == pytest.approx(r.mean_rho, rel=1e-12)
        ref = runs[(runs["run"] == r.run) & runs["method"].str.startswith("ocp-") & runs["feasible"]]
        if len(ref):
            assert r.gap == pytest.approx(r.mean_rho / ref["mean_rho"].min() - 1, rel=1e-9, abs=1e-12)


def test_rho_recomputes_from_trajectories_and_scenario(short_run):
    """An outsider's check: a few lines of numpy, nothing from our packages."""
    sc = tomllib.loads((short_run / "scenario.toml").read_text())
    F, Q, J0 = (np.array(sc["derived"][k]) for k in ("F", "Q", "J0"))
    kappa, ptx = sc["radio"]["kappa_s"], sc["radio"]["p_tx"]
    muavs = pd.read_csv(short_run / "muavs.csv")
    target = pd.read_csv(short_run / "target.csv").set_index(["run", "slot"])
    per_slot = pd.read_csv(short_run / "per_slot.csv").set_index(["method", "run", "slot"])
    for (method, run), g in muavs.groupby(["method", "run"]):
        J = J0
        for t in range(1, g["slot"].max() + 1):
            xi = target.loc[(run, t), ["x", "y", "z"]].to_numpy(float)
            J = np.linalg.inv(F @ np.linalg.inv(J) @ F.T + Q)
            for _, u in g[g["slot"] == t].iterrows():
                e = np.array([u.x, u.y, u.z]) - xi
                h = np.concatenate([e / np.linalg.norm(e), np.zeros(3)])
                J = J + np.outer(h, h) * np.clip(u.delta, 0, 1) * ptx / (kappa * np.linalg.norm(e) ** 4)
            assert np.trace(np.linalg.inv(J)) == pytest.approx(per_slot.loc[(method, run, t), "rho"], rel=1e-9)


def test_same_seed_and_jobs_give_identical_csvs(short_run, tmp_path):
    again = tmp_path / "again"
    assert main(["--horizon", "8", "--runs", "2", "--out", str(again), "--quiet", "--jobs", "2"]) == 0
    for name in CSVS:
        assert (again / name).read_bytes() == (short_run / name).read_bytes(), name


@pytest.mark.parametrize("argv, field", [
    (["--horizon", "0"], "--horizon"),
    (["--runs", "-1"], "--runs"),
    (["--jobs", "0"], "--jobs"),
    (["--seed", "-3"], "--seed"),
    (["--methods", "rhao,b9"], "--methods"),
    (["--ocp", "sometimes"], "--ocp"),
    (["--horizon", "ten"], "--horizon"),
    (["--config", "/nonexistent/x.toml"], "does not exist"),
    (["--bogus"], "unrecognized"),
])
def test_bad_arguments_exit_2_in_one_line_and_write_nothing(argv, field, tmp_path, capsys):
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and "\n" not in err and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_malformed_config_from_the_shell(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[energy]\nb_trig = 30000\n")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "compare", "--config", str(cfg), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "energy.b_trig" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_help_explains_every_option():
    proc = subprocess.run([sys.executable, "-m", "compare", "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    for opt in ("--horizon", "--runs", "--seed", "--methods", "--ocp", "--config", "--out", "--jobs", "--quiet",
                "--resume"):
        assert opt in proc.stdout
    assert "default" in proc.stdout
