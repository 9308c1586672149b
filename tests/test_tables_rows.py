"""The per-run rows of `compare.tables` from a hand-built plan, the tidy trajectory tables and their inverse, and
the report's remaining tables on hand-built runs; no comparison is run."""

import numpy as np
import pandas as pd

from compare import report, statistics, tables
from ocp import Scenario, draw_realisation, evaluate, static_plan

SC = Scenario().replace(horizon=2)
TRUTH = draw_realisation(SC, 0, 0).target_positions


def _plan():
    plan = static_plan(SC)
    plan.admission[1, 2, 1], plan.wpt_power[1, 2, 1] = 1.0, 100.0
    plan.admission[2, 0, 0], plan.wpt_power[2, 0, 0] = 0.4, 50.0
    return plan


def test_trajectory_rows_of_a_hand_built_plan():
    plan = _plan()
    m = evaluate(plan, TRUTH, SC)
    df = tables.trajectory_rows("b1", 7, plan, m, TRUTH)
    assert list(df.columns) == tables.TRAJECTORY_COLUMNS
    assert (df["method"] == "b1").all() and (df["run"] == 7).all()
    order = [(0, "target", 0), (0, "muav", 0), (0, "muav", 1), (0, "muav", 2), (0, "cuav", 0), (0, "cuav", 1)]
    assert list(zip(df["slot"], df["kind"], df["index"], strict=True))[:6] == order
    assert len(df) == 3 * 6
    row = df.set_index(["slot", "kind", "index"])
    np.testing.assert_array_equal(row.loc[(2, "target", 0), ["x", "y", "z"]].to_numpy(float), TRUTH[2])
    np.testing.assert_array_equal(row.loc[(1, "muav", 1), ["x", "y", "z"]].to_numpy(float), plan.muav[1, 1])
    assert row.loc[(1, "muav", 2), "wpt_from"] == 1 and row.loc[(2, "muav", 0), "wpt_from"] == 0
    assert pd.isna(row.loc[(1, "muav", 0), "wpt_from"]) and pd.isna(row.loc[(0, "muav", 2), "wpt_from"])
    assert row.loc[(1, "muav", 2), "wpt_power"] == 100.0 and row.loc[(2, "muav", 0), "wpt_power"] == 20.0
    assert row.loc[(1, "cuav", 1), "wpt_power"] == 100.0 and row.loc[(2, "cuav", 0), "wpt_power"] == 20.0
    assert row.loc[(2, "muav", 0), "battery"] == m.muav_battery[2, 0]
    assert row.loc[(2, "cuav", 1), "battery"] == m.cuav_battery[2, 1]
    assert row.loc[(1, "cuav", 0), "z"] == SC.fleet.altitude and row.loc[(1, "muav", 0), "z"] == SC.fleet.altitude
    assert row.loc[(1, "muav", 0), "delta"] == plan.delta[1, 0] and pd.isna(row.loc[(1, "cuav", 0), "delta"])


def test_split_and_join_are_inverse():
    plan = _plan()
    m = evaluate(plan, TRUTH, SC)
    traj = pd.concat([tables.trajectory_rows(meth, run, plan, m, TRUTH) for run in (1, 0) for meth in ("a", "b")],
                     ignore_index=True)
    t = tables.split_trajectories(traj)
    assert list(t["target"].columns) == ["run", "slot", "x", "y", "z"]
    assert list(zip(t["target"]["run"], t["target"]["slot"], strict=True)) == [(r, s) for r in (0, 1) for s in range(3)]
    assert list(t["muavs"].columns) == ["method", "run", "slot", "muav", "x", "y", "z", "delta", "wpt_from",
                                        "wpt_power", "battery"]
    assert list(t["cuavs"].columns) == ["method", "run", "slot", "cuav", "x", "y", "z", "wpt_power", "battery"]
    assert list(t["muavs"].index) == list(range(len(t["muavs"])))
    back = tables.join_trajectories(t)
    # one row label per row (as read from the CSVs): `loc`, `reindex` and alignment need unique labels
    assert list(back.index) == list(range(len(back))) == list(range(len(traj)))
    key = ["method", "run", "slot", "kind", "index"]
    pd.testing.assert_frame_equal(back.sort_values(key).reset_index(drop=True),
                                  traj.sort_values(key).reset_index(drop=True), check_dtype=False)


def test_per_slot_error_and_sorted_rows():
    m = evaluate(_plan(), TRUTH, SC)
    df = tables.per_slot_rows("b1", 3, m)
    assert list(df.columns) == tables.PER_SLOT_COLUMNS
    np.testing.assert_array_equal(df["rho"], m.rho)
    np.testing.assert_array_equal(df["min_cuav_battery"], m.cuav_battery.min(axis=1))
    none = Scenario().replace(horizon=2, **{"fleet.n_cuav": 0})
    m0 = evaluate(static_plan(none), TRUTH, none)
    assert tables.per_slot_rows("b1", 3, m0)["min_cuav_battery"].isna().all()
    err = tables.error_row("rhao", 2, "error: ValueError: x")
    assert err["status"] == "error: ValueError: x" and err["feasible"] is False and err["iterations"] == 0
    assert np.isnan(err["min_muav_battery"]) and err["violated_constraints"] == 0 and err["socp_failures"] == 0
    runs = pd.DataFrame({"method": ["b", "a", "b", "a"], "run": [1, 1, 0, 0], "v": range(4)})
    out = tables.sort_runs(runs, ["b", "a"])
    assert list(zip(out["method"], out["run"], strict=True)) == [("b", 0), ("b", 1), ("a", 0), ("a", 1)]
    assert list(out.index) == [0, 1, 2, 3]
    assert tables.scenario_summary(SC) == "T = 2, tau = 1 s, N = 3, M = 2, H = 100 m, B_trig = 6 kJ"


def test_run_row_status_and_socp_failures():
    plan = _plan()
    plan.info.status = "Maximum_Iterations_Exceeded"
    plan.info.slots = [{"socp_failures": 2}, {}, {"socp_failures": 1}]
    m = evaluate(plan, TRUTH, SC)
    row = tables.run_row("ocp-fixed", 0, plan, m, SC)
    assert row["socp_failures"] == 3 and row["status"] == "Maximum_Iterations_Exceeded"
    assert row["mean_pos_bound"] == m.mean_pos_bound
    m.fault = "rho not finite from slot 2"
    assert tables.run_row("ocp-fixed", 0, plan, m, SC)["status"] == \
        "error: numerical: rho not finite from slot 2 (solver: Maximum_Iterations_Exceeded)"
    plan.info.status = "ok"
    assert tables.run_row("x", 0, plan, m, SC)["status"] == "error: numerical: rho not finite from slot 2"


def test_two_values_have_an_interval_and_a_slot_one_worst_is_kept():
    m, lo, hi = statistics.mean_ci(pd.Series([1.0, 3.0]))
    assert m == 2.0 and 1.0 <= lo < 2.0 < hi <= 3.0
    plan = static_plan(SC)
    plan.delta[1, 0] = 1.5
    df = tables.constraint_rows("b1", 4, evaluate(plan, TRUTH, SC))
    assert list(df.columns[:2]) == ["method", "run"]
    assert df.set_index("constraint").loc["C8", "worst_slot"] == 1


def _runs():
    runs = pd.DataFrame({"method": ["rhao", "rhao", "ocp-fixed", "ocp-fixed"], "run": [1, 0, 1, 0],
                         "mean_rho": [9.0, 11.0, 10.0, 10.0], "mean_pos_bound": 1.0, "feasible": [False, True] * 2,
                         "lower_bound": [8.0, 9.0, 8.0, 9.0], "min_muav_battery": 1.0, "iterations": 0,
                         "status": ["odd,strange", "ok", "ok", "ok"], "socp_failures": 0,
                         "bound_status": ["Solved", "Almost", "Solved", "Almost"],
                         "depleted_muav": pd.array([None] * 4, dtype="Int64"),
                         "depletion_slot": pd.array([None] * 4, dtype="Int64")})
    runs.loc[2, "feasible"] = True
    return tables.add_gaps(runs)


def _constraints():
    return pd.DataFrame({"method": "rhao", "run": 1, "constraint": ["C1", "C7a"], "violated_slots": [2, 1],
                         "worst_residual": 0.5, "worst_slot": 3})


def test_bracket_feasibility_and_notes_on_hand_built_runs():
    runs = _runs()
    rows = [r.strip("|").split("|") for r in report.bracket_markdown(runs).splitlines()[2:]]
    rows = [[c.strip() for c in r] for r in rows]
    assert [r[0] for r in rows] == ["0", "1"]
    assert rows[1] == ["1", "8", "Solved", "10", "ocp-fixed", "25"]
    assert rows[0][2] == "Almost" and rows[0][5] == format(100 * (10 / 9 - 1), ".3g")
    feas = report.feasibility_markdown(runs, _constraints(), ["rhao"]).splitlines()[2]
    assert "C1 (uplink rate): 1; C7a (MUAV separation): 1" in feas and "odd: 1; strange: 1" in feas
    tabs = {"summary": tables.summary(runs, ["rhao", "ocp-fixed"]), "runs": runs, "constraints": _constraints(),
            "timing": pd.DataFrame({"method": ["rhao"], "run": [0], "wall_time": [1.0]})}
    runs.loc[3, "status"] = "error: ValueError: boom"
    text = report.report_markdown(SC, tabs, "compare", 2.0, {})
    raised, = [li for li in _notes(text) if "error: ValueError: boom" in li]      # the failed row, named
    assert "ocp-fixed" in raised and "run 0" in raised
    # rhao's run 1 is below the reference but infeasible: no gap to the optimum, so it beats nothing
    assert not [li for li in _notes(text) if "-10 %" in li]
    runs.loc[0, "feasible"] = True
    text = report.report_markdown(SC, tabs | {"runs": tables.add_gaps(runs)}, "compare", 2.0, {})
    beaten, = [li for li in _notes(text) if "-10 %" in li]                       # now flagged, with its data
    assert "rhao" in beaten and "run 1" in beaten and "ocp-fixed" in beaten


def _notes(text: str) -> list[str]:
    """The report's notes: the bullets under the answer other than the methods' and the reference's sentences."""
    answer = text.split("## The answer")[1].split("\n## ")[0]
    return [li for li in answer.splitlines() if li.startswith("- ") and "**: feasible on" not in li
            and not li.startswith("- **the reference**")]
