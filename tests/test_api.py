"""The Python API (`compare.run_comparison` -> `Comparison`), custom policies, the data package, the intervals."""

import json
import re
import subprocess
import sys
from pathlib import Path

import frictionless
import numpy as np
import pandas as pd
import pytest

from compare import Comparison, UsageError, run_comparison
from compare.cli import main
from compare.schema import FILES, TABLES
from compare.schema import markdown as schema_markdown
from compare.statistics import mean_ci
from ocp import Scenario, load_scenario

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.fixture(scope="module")
def ring_module(tmp_path_factory):
    """The example policy of docs/custom.md, written out as the module the doc names."""
    folder = tmp_path_factory.mktemp("ring")
    code = re.search(r"```python\n# ring.py\n(.*?)```", (DOCS / "custom.md").read_text(), re.S).group(1)
    (folder / "ring.py").write_text(code)
    sys.path.insert(0, str(folder))
    yield folder
    sys.path.remove(str(folder))
    sys.modules.pop("ring", None)


@pytest.fixture(scope="module")
def comparison(ring_module) -> Comparison:
    sc = Scenario().replace(horizon=5, runs=3)
    return run_comparison(sc, methods=["rhao", "b1-static", "ring:Ring"], ocp="fixed", ocp_starts=1)


def test_the_tables_are_dataframes_with_the_schema_columns(comparison):
    assert comparison.methods == ["rhao", "b1-static", "ring", "ocp-fixed"]
    for name in FILES:
        assert list(comparison.table(name).columns) == [f.name for f in TABLES[name][1]], name
    runs = comparison.runs()
    assert set(runs["method"]) == {"rhao", "b1-static", "ring", "ocp-fixed"} and len(runs) == (3 * 4 + 1) * 3
    assert runs["lower_bound"].notna().all()
    ring = runs[runs["method"] == "ring"]
    assert (ring["mean_rho"] >= ring["lower_bound"]).all() and (ring["gap_to_bound"] >= ring["gap"]).all()
    per_slot = comparison.per_slot()
    assert len(per_slot) == 4 * 3 * 6
    runs.loc[0, "mean_rho"] = -1.0                              # a copy: the comparison is not changed
    assert comparison.runs().loc[0, "mean_rho"] > 0


def test_the_custom_policy_flies_its_ring(comparison):
    """The example's MUAVs close in on a 60 m ring around the target (they start ~150-200 m out)."""
    muavs = comparison.table("muavs").query("method == 'ring'")
    target = comparison.table("target")
    last = muavs[muavs["slot"] == 5].merge(target, on=["run", "slot"], suffixes=("", "_t"))
    first = muavs[muavs["slot"] == 0].merge(target, on=["run", "slot"], suffixes=("", "_t"))

    def off_ring(g):
        return np.abs(np.hypot(g["x"] - g["x_t"], g["y"] - g["y_t"]) - 60.0)
    assert (off_ring(last).to_numpy() < off_ring(first).to_numpy()).all()


def test_the_summary_intervals_recompute_from_the_runs(comparison):
    runs, summary = comparison.runs(), comparison.summary().set_index("method")
    for method, g in runs.groupby("method"):
        feasible = g["feasible"].astype(bool)
        for col in ("mean_rho", "gap", "gap_to_bound", "excess_to_bound"):
            values = g[col].where(feasible) if col != "mean_rho" else g[col]      # gaps: feasible plans only
            m, lo, hi = mean_ci(values, g["run"])
            row = summary.loc[method]
            assert (row[col], row[f"{col}_ci_low"], row[f"{col}_ci_high"]) == pytest.approx((m, lo, hi), nan_ok=True)
            assert m == pytest.approx(values.mean())


def test_write_gives_the_files_of_the_command_line_and_a_valid_data_package(comparison, tmp_path):
    out = comparison.write(tmp_path / "mine")
    for name in FILES:
        df = pd.read_csv(out / f"{name}.csv")
        assert len(df) == len(comparison.table(name)), name
    report = frictionless.validate(out / "datapackage.json")
    assert report.valid, report.flatten(["rowNumber", "fieldName", "type", "note"])[:5]
    package = json.loads((out / "datapackage.json").read_text())
    assert [r["path"] for r in package["resources"]] == [f"{n}.csv" for n in FILES]
    units = {f["name"]: f.get("unit") for f in package["resources"][FILES.index("runs")]["schema"]["fields"]}
    assert units["min_muav_battery"] == "J" and units["gap"] == "1" and units["mean_pos_bound"] == "m"
    assert "# rhao-bench comparison" in (out / "report.md").read_text()
    assert load_scenario(out / "scenario.toml") == comparison.scenario          # the file reruns the comparison
    assert comparison.write(out) == out                              # ours: replaced as a whole


def test_write_refuses_a_folder_it_did_not_write(comparison, tmp_path):
    mine = tmp_path / "theirs"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    with pytest.raises(UsageError, match="is not an output folder of this version of rhao-bench"):
        comparison.write(mine)
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


def test_options_are_checked_like_the_command_line():
    with pytest.raises(TypeError, match="unexpected keyword 'horizn'"):
        run_comparison(horizn=5)
    with pytest.raises(UsageError, match="--runs = 0"):
        run_comparison(runs=0)
    with pytest.raises(UsageError, match="--methods: unknown method 'b9'"):
        run_comparison(horizon=2, methods="rhao,b9")


def test_a_custom_policy_runs_through_the_command_line(ring_module, tmp_path):
    """From the shell, with the module in the current folder (as docs/custom.md says) and two workers."""
    out = tmp_path / "cli"
    proc = subprocess.run([sys.executable, "-m", "compare", "--horizon", "3", "--runs", "2", "--jobs", "2",
                           "--methods", "rhao,ring:Ring", "--ocp", "none", "--no-bound", "--out", str(out),
                           "--quiet"], cwd=ring_module, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert list(pd.read_csv(out / "runs.csv")["method"]) == ["rhao"] * 8 + ["ring"] * 8


@pytest.mark.parametrize("spec, why", [
    ("nosuchmodule:Policy", "cannot import module 'nosuchmodule'"),
    ("ring:Nope", "module 'ring' has no attribute 'Nope'"),
    ("numpy:ndarray", "is not a subclass of rhao.Policy"),
    ("rhao.policy:Policy", "set the class attribute `name`"),
    ("rhao.policy:RHAO", "its name 'rhao' is taken by a built-in method"),
])
def test_a_bad_custom_policy_is_refused_in_one_line(spec, why, ring_module, tmp_path, capsys):
    assert main(["--methods", f"b1-static,{spec}", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert why in err and "\n" not in err and not (tmp_path / "o").exists()


def test_intervals_of_positive_quantities_stay_positive_and_cover():
    """The bootstrap interval lies in [min, max] (a t-interval on [0.1, 10, 2000, 3] goes below zero) and
    covers the mean of a skewed distribution about 95 % of the time at 30 runs."""
    skewed = pd.Series([0.1, 10.0, 2000.0, 3.0])
    m, lo, hi = mean_ci(skewed)
    assert 0.1 <= lo <= m <= hi <= 2000.0
    rng = np.random.default_rng(1)
    hits = sum(lo <= 1.0 <= hi for lo, hi in (mean_ci(pd.Series(rng.exponential(1.0, 30)))[1:] for _ in range(300)))
    assert 0.90 <= hits / 300 <= 0.99
    assert mean_ci(pd.Series([4.0]))[1:] == (pytest.approx(np.nan, nan_ok=True),) * 2
    assert mean_ci(pd.Series([2.0, 2.0, 2.0])) == (2.0, 2.0, 2.0)
    assert mean_ci(skewed) == (m, lo, hi)                               # seeded: byte-reproducible CSVs


def test_docs_outputs_quotes_the_schema():
    text = (DOCS / "outputs.md").read_text()
    for name in FILES:
        assert schema_markdown(name) in text, f"docs/outputs.md: the {name}.csv table is not the schema's"
