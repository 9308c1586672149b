"""The numbers the tables and the report print, recomputed independently.

* `add_gaps` and `summary` on a hand-built runs table whose gaps, references and brackets are worked out here;
* `mean_ci` against the normal interval mean +- 1.96 s / sqrt(n) on a large sample and against a BCa interval
  written out from its definition (Efron and Tibshirani 1993, ch. 14) on the runs of a real comparison;
* the report's Markdown tables parsed back and compared with ``summary.csv`` (gaps in % there, fractions in
  the CSV; charges in kJ there, J in the CSV);
* `run_row`'s depletion rule and `constraint_rows`.
"""

import math
import re

import numpy as np
import pandas as pd
import pytest

from compare import report, run_comparison, statistics, tables
from ocp import Scenario, draw_realisation, evaluate, static_plan

# ---------------------------------------------------------------------------------------------
# Gaps and the summary on a hand-built runs table
# ---------------------------------------------------------------------------------------------

# per run r = 0..3: the OCP candidates (ocp-relaxed is infeasible on run 0 although lowest), RHAO, B1
ROWS = [
    # method, run, mean_rho, feasible
    ("ocp-fixed", 0, 10.0, True), ("ocp-fixed", 1, 12.0, True), ("ocp-fixed", 2, 11.0, True),
    ("ocp-fixed", 3, 13.0, True),
    ("ocp-relaxed", 0, 9.5, False), ("ocp-relaxed", 1, 11.5, True), ("ocp-relaxed", 2, 11.2, True),
    ("ocp-relaxed", 3, 14.0, True),
    ("rhao", 0, 11.0, True), ("rhao", 1, 12.65, True), ("rhao", 2, 12.1, True), ("rhao", 3, 12.35, True),
    ("b1-static", 0, 22.0, True), ("b1-static", 1, 23.0, False), ("b1-static", 2, 33.0, True),
    ("b1-static", 3, 26.0, True),
]
BOUND = {0: 9.0, 1: 11.0, 2: 10.0, 3: 12.0}
REFERENCE = {0: ("ocp-fixed", 10.0), 1: ("ocp-relaxed", 11.5), 2: ("ocp-fixed", 11.0), 3: ("ocp-fixed", 13.0)}
ORDER = ["rhao", "b1-static", "ocp-relaxed", "ocp-fixed"]


def _runs() -> pd.DataFrame:
    df = pd.DataFrame(ROWS, columns=["method", "run", "mean_rho", "feasible"])
    df["mean_pos_bound"] = np.sqrt(df["mean_rho"])
    df["lower_bound"] = df["run"].map(BOUND)
    df["min_muav_battery"] = 10_000.0 * (df["run"] + 1) + 100 * df["mean_rho"]     # rhao: 11.10 kJ
    df["iterations"] = df["run"] * 2
    return df


def test_gaps_are_to_the_best_feasible_ocp_plan_of_the_run():
    out = tables.add_gaps(_runs()).set_index(["method", "run"])
    for (_method, run), row in out.iterrows():
        ref_name, ref = REFERENCE[run]
        lb = BOUND[run]
        rho = row["mean_rho"]
        assert row["reference"] == ref_name
        assert row["gap"] == pytest.approx(rho / ref - 1, rel=1e-14, abs=1e-15)
        assert row["gap_to_bound"] == pytest.approx(rho / lb - 1, rel=1e-14)
        assert row["excess"] == pytest.approx(rho - ref, abs=1e-12)
        assert row["excess_to_bound"] == pytest.approx(rho - lb, abs=1e-12)
        assert row["reference_slack"] == pytest.approx(ref / lb - 1, rel=1e-14)
        assert row["pos_gap"] == pytest.approx(math.sqrt(rho) / math.sqrt(ref) - 1, rel=1e-12, abs=1e-15)
        assert row["ratio_to_rhao"] == pytest.approx(rho / out.loc[("rhao", run), "mean_rho"], rel=1e-14)
    rhao = out.loc["rhao"]
    np.testing.assert_allclose(rhao["gap"], [0.1, 0.1, 0.1, -0.05], rtol=1e-12)
    assert list(rhao["beats_reference"]) == [False, False, False, True]
    # the infeasible relaxed plan of run 0 is below the reference: its ratio is kept in the gap column, but an
    # infeasible plan has no gap to the optimum, so it beats nothing
    assert out.loc[("ocp-relaxed", 0), "gap"] == pytest.approx(-0.05)
    assert not out.loc[("ocp-relaxed", 0), "beats_reference"]
    rhao_infeasible = _runs()
    rhao_infeasible.loc[(rhao_infeasible["method"] == "rhao") & (rhao_infeasible["run"] == 3), "feasible"] = False
    assert not tables.add_gaps(rhao_infeasible).set_index(["method", "run"]).loc[("rhao", 3), "beats_reference"]


def test_no_feasible_reference_leaves_the_gaps_empty():
    runs = _runs()
    runs.loc[runs["method"].str.startswith("ocp-") & (runs["run"] == 2), "feasible"] = False
    out = tables.add_gaps(runs)
    two = out[out["run"] == 2]
    assert (two["reference"] == "").all() and two["gap"].isna().all() and two["excess"].isna().all()
    assert np.isfinite(two["gap_to_bound"]).all()                       # the bound does not need a reference


def test_summary_means_counts_and_intervals():
    runs = tables.add_gaps(_runs())
    s = tables.summary(runs, ORDER).set_index("method")
    assert list(s.index) == ORDER
    rhao = s.loc["rhao"]
    assert rhao["runs"] == 4 and rhao["runs_with_bound"] == 4
    assert rhao["gap"] == pytest.approx((0.1 + 0.1 + 0.1 - 0.05) / 4, rel=1e-12)
    assert rhao["mean_rho"] == pytest.approx((11.0 + 12.65 + 12.1 + 12.35) / 4, rel=1e-14)
    assert rhao["trajectories_beating_reference"] == 1
    assert rhao["min_muav_battery"] == pytest.approx(11_100.0)
    assert rhao["iterations"] == pytest.approx(3.0)
    assert s.loc["b1-static", "feasible_trajectories"] == 3
    assert s.loc["ocp-relaxed", "feasible_trajectories"] == 3
    for method in ORDER:
        g = runs[runs["method"] == method]
        for col in tables.SUMMARY_MEANS:
            values = g[col].where(g["feasible"]) if col in tables.FEASIBLE_ONLY else g[col]
            m, lo, hi = statistics.mean_ci(values, g["run"])
            assert (s.loc[method, col], s.loc[method, f"{col}_ci_low"], s.loc[method, f"{col}_ci_high"]) == \
                pytest.approx((m, lo, hi), nan_ok=True)
    # ratio to RHAO of RHAO itself: exactly 1 with a point interval
    assert (rhao["ratio_to_rhao"], rhao["ratio_to_rhao_ci_low"], rhao["ratio_to_rhao_ci_high"]) == (1.0, 1.0, 1.0)


# ---------------------------------------------------------------------------------------------
# mean_ci: its edge cases, the normal interval, and BCa from its definition
# ---------------------------------------------------------------------------------------------

def test_mean_ci_edge_cases():
    assert all(np.isnan(statistics.mean_ci(pd.Series([], dtype=float))))
    m, lo, hi = statistics.mean_ci(pd.Series([3.0, np.nan]))
    assert m == 3.0 and np.isnan(lo) and np.isnan(hi)
    assert statistics.mean_ci(pd.Series([2.5, 2.5, 2.5])) == (2.5, 2.5, 2.5)
    m, lo, hi = statistics.mean_ci(pd.Series([1.0, np.inf, 2.0, np.nan, 4.0]))    # non-finite values dropped
    assert m == pytest.approx(7 / 3) and 1.0 <= lo < m < hi <= 4.0


def test_mean_ci_is_the_normal_interval_on_a_large_sample():
    v = np.random.default_rng(5).normal(10.0, 2.0, 400)
    m, lo, hi = statistics.mean_ci(pd.Series(v))
    half = 1.959964 * v.std(ddof=1) / math.sqrt(len(v))                # the standard error, not the std
    assert m == pytest.approx(v.mean(), rel=1e-15)
    assert lo == pytest.approx(m - half, abs=0.1 * half) and hi == pytest.approx(m + half, abs=0.1 * half)
    # a 90 % interval is narrower by 1.645 / 1.960
    m90, lo90, hi90 = statistics.mean_ci(pd.Series(v), level=0.9)
    assert hi90 - lo90 == pytest.approx((hi - lo) * 1.644854 / 1.959964, rel=0.08)
    # reproducible: a fixed seed
    assert statistics.mean_ci(pd.Series(v)) == (m, lo, hi)


def _two_stage(v: np.ndarray, runs: np.ndarray, level: float = 0.95, resamples: int = 40_000) -> tuple[float, float]:
    """The two-stage percentile interval of the mean from its definition, with its own generator: resample the
    runs, then each drawn run's values, pool, take the quantiles."""
    rng = np.random.default_rng(11)
    groups = [v[runs == r] for r in np.unique(runs)]
    means = np.empty(resamples)
    for b in range(resamples):
        drawn = [groups[i][rng.integers(0, len(groups[i]), len(groups[i]))] for i in rng.integers(0, len(groups),
                                                                                                    len(groups))]
        means[b] = np.concatenate(drawn).mean()
    return tuple(np.quantile(means, [(1 - level) / 2, (1 + level) / 2]))


# ---------------------------------------------------------------------------------------------
# A real comparison: the report parsed back against summary.csv and runs.csv
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def written(tmp_path_factory):
    c = run_comparison(horizon=3, runs=4, methods="rhao,b1-static", ocp="fixed", bound=True, ocp_starts=1)
    return c.write(tmp_path_factory.mktemp("report") / "out")


@pytest.mark.comparison
def test_summary_intervals_recompute_from_runs_csv(written):
    runs = pd.read_csv(written / "runs.csv")
    summary = pd.read_csv(written / "summary.csv").set_index("method")
    for method, g in runs.groupby("method"):
        for col in ("mean_rho", "gap", "gap_to_bound", "excess", "ratio_to_rhao"):
            kept = g[g["feasible"]] if col in tables.FEASIBLE_ONLY else g      # gaps: over feasible plans only
            v = kept[col].to_numpy(float)
            row = summary.loc[method]
            assert row[col] == pytest.approx(v.mean(), rel=1e-12, abs=1e-15), (method, col)
            lo, hi = row[f"{col}_ci_low"], row[f"{col}_ci_high"]
            if np.all(v == v[0]):
                assert lo == hi == row[col]
            else:
                assert v.min() <= lo < row[col] < hi <= v.max(), (method, col)
            assert (row[col], lo, hi) == pytest.approx(statistics.mean_ci(kept[col], kept["run"])), (method, col)


@pytest.mark.parametrize("seed", range(3))
def test_mean_ci_is_the_two_stage_percentile_interval(seed):
    """A skewed sample, 8 runs x 3 replicas: the interval is the two-stage percentile one written out here, with
    another generator (so to about 3 % of its width)."""
    rng = np.random.default_rng(seed)
    runs = np.repeat(np.arange(8), 3)
    v = np.repeat(rng.exponential(1.0, 8), 3) + rng.exponential(0.3, 24)
    m, lo, hi = statistics.mean_ci(v, runs)
    blo, bhi = _two_stage(v, runs, resamples=8000)
    width = bhi - blo
    assert m == pytest.approx(v.mean()) and lo == pytest.approx(blo, abs=0.03 * width)
    assert hi == pytest.approx(bhi, abs=0.03 * width)


def _cells(markdown: str, first: str) -> list[list[str]]:
    """The body rows of the Markdown table whose header starts with `first`."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first}"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _fmt(x: float, spec: str = ".3g") -> float:
    return float(format(x, spec))


_CI = re.compile(r"^(\S+) \[(\S+), (\S+)\]$")


def _ci_cell(cell: str) -> tuple[float, float, float]:
    m = _CI.match(cell)
    assert m, cell
    return tuple(float(x) for x in m.groups())


@pytest.mark.comparison
def test_the_reports_summary_table_is_summary_csv_in_display_units(written):
    """The closed-loop rows are summary.csv's; the reference is one row, the summary of each run's chosen
    candidate, not one row per candidate; with 4 runs (below `MIN_INTERVAL_RUNS`) the cells are means alone."""
    summary = pd.read_csv(written / "summary.csv")
    runs = pd.read_csv(written / "runs.csv")
    runs["reference"] = runs["reference"].fillna("")
    timing = pd.read_csv(written / "timing.csv")
    text = (written / "report.md").read_text()
    rows = _cells(text, "method | mean rho")
    closed = [m for m in summary["method"] if not m.startswith("ocp-")]
    assert [r[0] for r in rows] == closed + ["reference"]
    chosen = runs[runs["method"] == runs["reference"]]
    want = summary.set_index("method").loc[closed]
    ref = tables.summary(chosen.assign(method="reference"), ["reference"]).set_index("method")
    want = pd.concat([want, ref])
    assert runs["run"].nunique() < statistics.MIN_INTERVAL_RUNS
    for r in rows:
        s = want.loc[r[0]]
        for cell, col, scale in ((r[1], "mean_rho", 1), (r[2], "gap", 100), (r[3], "gap_to_bound", 100),
                                 (r[4], "excess", 1), (r[5], "excess_to_bound", 1), (r[6], "mean_pos_bound", 1)):
            assert "[" not in cell and float(cell) == _fmt(scale * s[col]), (r[0], col, cell)
        assert float(r[7]) == _fmt(s["ratio_to_rhao"])
        assert float(r[8]) == _fmt(s["min_muav_battery"] / 1e3, ".2f")        # kJ
        assert r[9] == f"{int(s['feasible_trajectories'])}/{int(s['trajectories'])}"
        assert r[10] == f"{int(s['dry_trajectories'])}/{int(s['trajectories'])}"
        if r[0] != "reference":
            assert float(r[12]) == _fmt(timing.loc[timing["method"] == r[0], "wall_time"].mean())
    # the answer: one line per closed-loop method with its feasibility and bracket, in the table's order
    answer = text.split("## The answer")[1].split("##")[0]
    for m in closed:
        s = want.loc[m]
        line = next(li for li in answer.splitlines() if li.startswith(f"- **{m}**"))
        assert f"{int(s['feasible_trajectories'])}/{int(s['trajectories'])}" in line
        assert f"{_fmt(100 * s['gap'])} %" in line.replace("[", " ").replace(",", " ")
        assert f"{_fmt(100 * s['gap_to_bound'])} %" in line


def test_intervals_are_shown_from_min_interval_runs_on():
    row = pd.Series({"runs": statistics.MIN_INTERVAL_RUNS, "gap": 0.1, "gap_ci_low": 0.05, "gap_ci_high": 0.2,
                     "feasible_trajectories": 3, "trajectories": 5, "feasible_rate_ci_low": 0.1,
                     "feasible_rate_ci_high": 0.9})
    assert _ci_cell(report._ci(row, "gap", 100)) == (10, 5, 20)
    assert "[" in report.rate_text(row, "feasible")
    fewer = row.copy()
    fewer["runs"] = statistics.MIN_INTERVAL_RUNS - 1
    assert report._ci(fewer, "gap", 100) == "10" and report.rate_text(fewer, "feasible") == "3/5"


@pytest.mark.comparison
def test_the_bracket_table_is_runs_csv(written):
    runs = pd.read_csv(written / "runs.csv", keep_default_na=False, na_values={"lower_bound": [""]})
    rows = _cells((written / "report.md").read_text(), "run | lower bound")
    assert [int(r[0]) for r in rows] == sorted(runs["run"].unique())
    for r in rows:
        g = runs[runs["run"] == int(r[0])]
        ref = g.loc[g["method"] == g["reference"].iloc[0], "mean_rho"].iloc[0]
        lb = g["lower_bound"].iloc[0]
        assert float(r[1]) == _fmt(lb, ".5g") and float(r[3]) == _fmt(ref, ".5g")
        assert r[4] == g["reference"].iloc[0]
        assert float(r[5]) == _fmt(100 * (ref / lb - 1))


@pytest.mark.comparison
def test_the_terminal_summary_is_summary_csv_in_display_units(written):
    summary = pd.read_csv(written / "summary.csv")
    timing = pd.read_csv(written / "timing.csv")
    lines = report.terminal_summary(summary, timing).splitlines()
    assert lines[0].split()[:4] == ["method", "mean", "rho", "gap"]
    for line, (_, s) in zip(lines[2:-1], summary.iterrows(), strict=True):
        cells = line.split()
        assert cells[0] == s["method"]
        assert float(cells[1]) == _fmt(s["mean_rho"])
        assert float(cells[2]) == _fmt(100 * s["gap"]) and float(cells[3]) == _fmt(100 * s["gap_to_bound"])
        assert float(cells[4]) == _fmt(s["mean_pos_bound"])
        assert float(cells[5]) == _fmt(s["min_muav_battery"] / 1e3, ".2f")
        assert cells[6] == f"{int(s['feasible_trajectories'])}/{int(s['trajectories'])}"
        assert cells[7] == f"{int(s['dry_trajectories'])}/{int(s['trajectories'])}"


# ---------------------------------------------------------------------------------------------
# The report's other tables and notes, on the hand-built runs
# ---------------------------------------------------------------------------------------------

def _constraints(runs: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for r in runs.itertuples():
        for c in ("C1", "C2"):
            broken = (not r.feasible) and c == ("C2" if r.method == "b1-static" else "C1")
            rows.append({"method": r.method, "run": r.run, "constraint": c, "violated_slots": 2 if broken else 0,
                         "worst_residual": 0.5 if broken else -1.0, "worst_slot": 3 if broken else 1})
    return pd.DataFrame(rows)


def _full_runs() -> pd.DataFrame:
    runs = tables.add_gaps(_runs())
    runs["status"] = "ok"
    runs.loc[(runs["method"] == "ocp-fixed") & (runs["run"] == 2), "status"] = "Maximum_Iterations_Exceeded"
    runs["socp_failures"] = 0
    runs.loc[(runs["method"] == "rhao") & (runs["run"] == 1), "socp_failures"] = 3
    runs["depleted_muav"] = pd.array([None] * len(runs), dtype="Int64")
    runs["depletion_slot"] = pd.array([None] * len(runs), dtype="Int64")
    dry = (runs["method"] == "b1-static") & (runs["run"] == 1)
    runs.loc[dry, "depleted_muav"], runs.loc[dry, "depletion_slot"] = 2, 7
    runs["bound_status"] = "Solved"
    return runs


def test_the_feasibility_table_names_each_infeasible_run_and_why():
    runs = _full_runs()
    rows = {r[0]: r for r in _cells(report.feasibility_markdown(runs, _constraints(runs), ORDER), "method")}
    assert rows["b1-static"][1] == "1/4"
    assert rows["b1-static"][2] == "C2 (MUAV battery): 1"
    assert rows["b1-static"][3] == "run 1: muav 2 slot 7"
    assert rows["ocp-relaxed"][1] == "1/4" and rows["ocp-relaxed"][2] == "C1 (uplink rate): 0"
    assert rows["rhao"][1] == "0/4" and rows["rhao"][2] == "" and rows["rhao"][4] == "3"
    assert rows["ocp-fixed"][5] == "Maximum_Iterations_Exceeded: 2"


def test_the_paper_table_and_the_notes():
    runs = _full_runs()
    summary = tables.summary(runs, ORDER)
    rows = {r[0]: r for r in _cells(report.paper_markdown(summary), "method | paper")}
    assert set(rows) == {"rhao", "b1-static"}
    assert rows["b1-static"][1] == "400.6" and float(rows["b1-static"][5]) == _fmt(400.6 / 74.5)
    assert float(rows["rhao"][2]) == _fmt(summary.set_index("method").loc["rhao", "mean_rho"])
    assert rows["rhao"][3] == "4.5"
    timing = pd.DataFrame({"method": ORDER, "run": 0, "wall_time": 1.0})
    tabs = {"summary": summary, "runs": runs, "timing": timing, "constraints": _constraints(runs)}
    text = report.report_markdown(Scenario().replace(horizon=3), tabs, "compare --x", 1.0, {"numpy": "2"})
    notes = _notes(text)
    beaten, = [li for li in notes if "-5 %" in li]                    # rhao below the reference on run 3
    assert "rhao" in beaten and "run 3" in beaten and "ocp-fixed" in beaten
    assert "ocp-relaxed" not in beaten                                # infeasible: it beats nothing
    assert any(" 3 slots" in li for li in notes)                      # rhao's SOCP failures, counted
    assert len(notes) == 2                                            # nothing else to say
    runs.loc[runs["run"] == 1, "lower_bound"] = np.nan
    runs.loc[runs["run"] == 1, "bound_status"] = "infeasible"
    runs.loc[runs["run"] == 2, "reference"] = ""
    notes = _notes(report.report_markdown(Scenario().replace(horizon=3), tabs | {"runs": runs}, "c", 1.0, {}))
    assert any("[1]" in li and "infeasible" in li for li in notes)    # the run without a bound, and why
    assert any("[2]" in li for li in notes)                           # the run without a feasible reference


def _notes(text: str) -> list[str]:
    """The report's notes: the bullets under the answer other than the methods' and the reference's sentences."""
    answer = text.split("## The answer")[1].split("\n## ")[0]
    return [li for li in answer.splitlines() if li.startswith("- ") and "**: feasible on" not in li
            and not li.startswith("- **the reference**")]


def test_the_summary_table_prints_gaps_in_percent_and_charges_in_kj():
    """`summary_markdown` on the hand-built runs: each cell is the summary's value in its display unit."""
    summary = tables.summary(_full_runs(), ORDER)
    timing = pd.DataFrame({"method": ["rhao", "rhao", "b1-static"], "run": [0, 1, 0], "wall_time": [1.0, 2.0, 4.0]})
    rows = {r[0]: r for r in _cells(report.summary_markdown(summary, timing), "method | mean rho")}
    assert list(rows) == ORDER
    for method, s in summary.set_index("method").iterrows():
        r = rows[method]
        for cell, col, scale in ((r[1], "mean_rho", 1), (r[2], "gap", 100), (r[3], "gap_to_bound", 100),
                                 (r[4], "excess", 1), (r[5], "excess_to_bound", 1), (r[6], "mean_pos_bound", 1)):
            lo, hi = s[f"{col}_ci_low"], s[f"{col}_ci_high"]
            if np.isfinite(lo) and s["runs"] >= statistics.MIN_INTERVAL_RUNS:
                assert _ci_cell(cell) == tuple(_fmt(scale * v) for v in (s[col], lo, hi)), (method, col, cell)
            else:
                assert float(cell) == _fmt(scale * s[col]), (method, col, cell)
        assert float(r[7]) == _fmt(s["ratio_to_rhao"])
        assert float(r[8]) == _fmt(s["min_muav_battery"] / 1e3, ".2f")
        assert r[9].startswith(f"{int(s['feasible_trajectories'])}/{int(s['trajectories'])}")
    assert float(rows["rhao"][12]) == 1.5 and float(rows["b1-static"][12]) == 4.0 and rows["ocp-fixed"][12] == ""
    lines = report.terminal_summary(summary, timing).splitlines()
    assert set(lines[1]) == {"-"} and len(lines[1]) == len(lines[0]) and len(lines) == 3 + len(ORDER)
    cells = dict((line.split()[0], line.split()) for line in lines[2:-1])
    assert float(cells["rhao"][2]) == _fmt(100 * summary.set_index("method").loc["rhao", "gap"])
    assert float(cells["rhao"][5]) == _fmt(summary.set_index("method").loc["rhao", "min_muav_battery"] / 1e3, ".2f")
    assert cells["b1-static"][6] == "3/4" and float(cells["b1-static"][-1]) == 4.0
    rhao = summary.set_index("method").loc["rhao"]
    assert cells["rhao"][3] == format(100 * rhao["gap_to_bound"], ".3g")
    assert cells["rhao"][5] == format(rhao["min_muav_battery"] / 1e3, ".2f") and cells["rhao"][-1] == "1.5"


def test_best_uplink_capacity_and_the_unreachable_rate():
    sc = Scenario()
    capacity = 1e7 * math.log2(1 + 1e-4 / 100.0 ** 2 / 4e-13)        # right above the BS at H = 100 m
    assert report.best_uplink_capacity(sc) == pytest.approx(capacity, rel=1e-14)
    assert report.rate_unreachable(sc) == ""
    assert report.rate_unreachable(sc.replace(**{"radio.rate_min": capacity})) == ""
    text = report.rate_unreachable(sc.replace(**{"radio.rate_min": 1.01 * capacity}))
    assert text.startswith("radio.rate_min = ") and f"{capacity:.4g} bit/s" in text and "H = 100 m" in text


# ---------------------------------------------------------------------------------------------
# run_row and constraint_rows
# ---------------------------------------------------------------------------------------------

HOVER = 79.8563 + 88.6279 + 1.0                           # W: P_prop(0) + P_tx


def test_depletion_is_a_charge_below_minus_tol_times_b_max():
    sc = Scenario().replace(horizon=4, **{"energy.muav_battery_init": 2 * HOVER - 1e-3})   # B[2] = -1 mJ
    truth = draw_realisation(sc, 0, 0).target_positions
    plan = static_plan(sc)
    m = evaluate(plan, truth, sc)
    assert m.muav_battery[2, 0] == pytest.approx(-1e-3, abs=1e-9)
    row = tables.run_row("b1-static", 0, plan, m, sc)
    assert (row["depleted_muav"], row["depletion_slot"]) == (0, 3)    # -1 mJ is within tol * B^max = 20 mJ
    row = tables.run_row("b1-static", 0, plan, m)                     # without B^max any deficit counts
    assert (row["depleted_muav"], row["depletion_slot"]) == (0, 2)
    assert not row["feasible"] and row["worst_constraint"] == "C2"
    assert row["worst_residual"] == pytest.approx(-m.muav_battery[4, 0] / 20_000, rel=1e-12)
    assert row["violated_constraints"] == 1
    assert row["mean_rho"] == m.mean_rho and row["min_muav_battery"] == m.min_muav_battery


def test_run_row_fractionality_and_starts():
    sc = Scenario().replace(horizon=3)
    truth = draw_realisation(sc, 0, 0).target_positions
    plan = static_plan(sc)
    plan.admission[1, 0, 0] = 0.3
    plan.admission[2, 1, 1] = 0.9
    plan.info.local_optima = (12.0, np.nan, 15.0)
    plan.info.iterations = 7
    row = tables.run_row("ocp-relaxed", 0, plan, evaluate(plan, truth, sc), sc)
    assert row["max_fractional"] == pytest.approx(0.3) and row["fractional_admissions"] == 2
    assert (row["starts"], row["starts_feasible"]) == (3, 2)
    assert row["start_spread"] == pytest.approx(15.0 / 12.0 - 1)
    assert row["iterations"] == 7 and row["status"] == "ok"


def test_constraint_rows_carry_the_worst_slot_or_nothing():
    sc = Scenario().replace(horizon=3, **{"fleet.n_cuav": 1})
    truth = draw_realisation(sc, 0, 0).target_positions
    plan = static_plan(sc)
    plan.delta[2, 1] = 1.25
    df = tables.constraint_rows("b1-static", 5, evaluate(plan, truth, sc)).set_index("constraint")
    assert list(df.columns) == ["method", "run", "replica", "violated_slots", "worst_residual", "worst_slot"]
    assert df.loc["C8", "worst_slot"] == 2 and df.loc["C8", "violated_slots"] == 1
    assert df.loc["C8", "worst_residual"] == pytest.approx(0.25)
    assert pd.isna(df.loc["C7b", "worst_slot"]) and df.loc["C7b", "violated_slots"] == 0
    assert (df["run"] == 5).all() and (df["method"] == "b1-static").all()


def _report(runs: pd.DataFrame, sc: Scenario | None = None) -> str:
    sc = Scenario().replace(horizon=3) if sc is None else sc
    tabs = {"summary": tables.summary(runs, ORDER), "runs": runs, "constraints": _constraints(runs),
            "timing": pd.DataFrame({"method": ORDER, "run": 0, "wall_time": 1.0})}
    return report.report_markdown(sc, tabs, "c", 1.0, {})


def test_without_a_bound_there_is_no_bracket_and_no_bound_column():
    runs = _full_runs()
    runs["lower_bound"] = np.nan
    runs["bound_status"] = "not computed (--no-bound)"
    text = _report(tables.add_gaps(runs.drop(columns=["gap", "gap_to_bound", "excess", "excess_to_bound",
                                                      "reference_slack", "reference", "pos_gap"])))
    head = _cells(text, "method | mean rho")
    assert "bracket" not in text.lower() and "gap to bound" not in text and "[m^2] | lower bound" not in text
    assert len(head[0]) == 11                                          # the table without the two bound columns
    rhao = next(li for li in text.splitlines() if li.startswith("- **rhao**"))
    gap = tables.add_gaps(runs).query("method == 'rhao' and feasible")["gap"].mean()
    assert f"{_fmt(100 * gap)} %" in rhao and "at least" in rhao          # a lower end only
    assert not [li for li in _notes(text) if "bound" in li]              # --no-bound is not a failure to note


def test_the_paper_table_only_for_the_papers_scenario():
    runs = _full_runs()
    assert "| method | paper mean rho" not in _report(runs)                 # T = 3
    assert "| method | paper mean rho" in _report(runs, Scenario())      # the paper's T, tau, N, M
    assert report.paper_applies(Scenario()) and not report.paper_applies(Scenario().replace(horizon=120))


def test_slot_one_share_is_computed_from_the_references_slots():
    per_slot = pd.DataFrame([{"method": m, "run": r, "slot": t, "rho": rho}
                             for r, ref in ((0, "ocp-fixed"), (1, "ocp-relaxed"))
                             for m in ("ocp-fixed", "ocp-relaxed", "rhao")
                             for t, rho in enumerate((50.0, 6.0, 2.0, 2.0) if m == ref else (50.0, 9.0, 9.0, 9.0))])
    runs = pd.DataFrame({"run": [0, 1], "reference": ["ocp-fixed", "ocp-relaxed"], "method": "rhao"})
    assert tables.slot_one_share(per_slot, runs) == pytest.approx(0.6)    # 6 / (6 + 2 + 2) on both runs
    assert np.isnan(tables.slot_one_share(per_slot, runs.assign(reference="")))
    text = _report(_full_runs())
    assert "Slot 1 is" not in text                                       # no per_slot table: nothing computed
