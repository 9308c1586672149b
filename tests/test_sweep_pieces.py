"""`compare.sweep` and `compare.grid` piece by piece, without running a comparison: the field names and their
aliases, the values' parsing per type, the grid's one-line refusals, the grid points enumerated by hand, the
checkpoint keys and fingerprints, the save/load round trip, the tables and the terminal summary on hand-built
results, and `prepare`'s argument handling and resumption (nothing is run or written)."""

import dataclasses
import hashlib
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from compare import checkpoint, locks, provenance, runner, signals, statistics, sweep, tables
from compare import grid as grids
from compare.cli import main
from compare.errors import UsageError
from compare.experiment import Task
from compare.parser import parse
from compare.report import format_number
from compare.settings import Execution, Settings
from ocp import Scenario, ScenarioError
from ocp.scenario import scenario_to_dict
from rhao.simulate import replica_offset

HINT = ("; allowed: the dotted names of the scenario table in docs/model.md (e.g. fleet.n_muav, energy.d_wpt) or "
        "N, M, T, R_th, d_wpt, B_trig")


def _usage(fn, *args) -> str:
    with pytest.raises(UsageError) as info:
        fn(*args)
    return str(info.value)


# ---------------------------------------------------------------------------------------------
# Field names and values
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, dotted", [
    ("N", "fleet.n_muav"), ("M", "fleet.n_cuav"), ("T", "horizon"), ("R_th", "radio.rate_min"),
    ("d_wpt", "energy.d_wpt"), ("B_trig", "energy.b_trig"),
    ("horizon", "horizon"), ("tau", "tau"), ("fleet.d_safe", "fleet.d_safe"), ("energy.depleted", "energy.depleted"),
    ("target.vertical_noise", "target.vertical_noise"), ("propulsion.rotor_area", "propulsion.rotor_area"),
])
def test_aliases_and_dotted_names_resolve(name, dotted):
    assert grids.resolve_field(name) == dotted


def test_every_scalar_field_of_every_section_resolves_and_the_lists_do_not():
    sc = Scenario()
    scalars, lists = [], []
    for f in dataclasses.fields(sc):
        value = getattr(sc, f.name)
        sections = [(f.name, g.name, getattr(value, g.name)) for g in dataclasses.fields(value)] \
            if dataclasses.is_dataclass(value) else [(None, f.name, value)]
        for section, name, v in sections:
            dotted = name if section is None else f"{section}.{name}"
            (lists if isinstance(v, tuple) else scalars).append(dotted)
    assert "fleet.n_muav" in scalars and "area" in lists and "fleet.cuav_initial_xy" in lists
    for dotted in scalars:
        if dotted != "runs":
            assert grids.resolve_field(dotted) == dotted
    for dotted in lists:
        assert _usage(grids.resolve_field, dotted) == \
            f"sweep field '{dotted}' is a list; allowed: fields holding one number, boolean or choice"


@pytest.mark.parametrize("name, hint", [
    ("fleet.n", " (did you mean 'fleet.n_muav'?)"),
    ("n_muav", " (did you mean 'fleet.n_muav'?)"),
    ("d_wp", " (did you mean 'd_wpt'?)"),              # an alias is suggested as an alias
    ("beta", " (did you mean 'tau'?)"),                # similarity 4/7: above the cutoff 0.5
    ("Mxx", " (did you mean 'M'?)"),                   # similarity exactly 0.5
    ("tx", ""),                                        # similarity 0.4: no suggestion
    ("zzzz", ""),
])
def test_an_unknown_field_is_refused_with_the_closest_name(name, hint):
    assert _usage(grids.resolve_field, name) == f"sweep field '{name}' is not a scenario field{hint}{HINT}"


def test_runs_cannot_be_swept():
    assert _usage(grids.resolve_field, "runs") == \
        "sweep field 'runs' cannot be swept: the number of realisations is --runs, the same at every point"


def test_type_name_reads_a_class_or_a_string_annotation():
    @dataclasses.dataclass
    class Plain:                      # this module has no `from __future__ import annotations`: real classes
        n: int
        x: float
        s: str
    assert [grids._type_name(f) for f in dataclasses.fields(Plain)] == ["int", "float", "str"]
    known = grids._scenario_fields()
    assert grids._type_name(known["fleet.n_muav"]) == "int"
    assert grids._type_name(known["energy.d_wpt"]) == "float"
    assert grids._type_name(known["energy.depleted"]) == "str"
    assert grids._type_name(known["target.vertical_noise"]) == "bool"
    assert grids._type_name(known["area"]).startswith("tuple")
    assert "runs" in known and "horizon" in known and "tau" in known
    assert not any(k in known for k in ("fleet", "energy", "radio", "target", "propulsion"))   # sections themselves


@pytest.mark.parametrize("text, kind, value", [
    (" 3 ", "int", 3), ("-2", "int", -2), ("2.5", "int", 2.5), ("1e3", "int", 1000.0), ("abc", "int", "abc"),
    ("40", "float", 40.0), (" 4.5 ", "float", 4.5), ("1e-3", "float", 0.001), ("abc", "float", "abc"),
    ("true", "bool", True), (" FALSE ", "bool", False), ("True", "bool", True), ("maybe", "bool", "maybe"),
    ("1", "bool", "1"),
    (" sense ", "str", "sense"), ("3", "str", "3"),
])
def test_values_parse_in_the_fields_type_or_pass_through(text, kind, value):
    out = grids._parse_value(text, kind)
    assert out == value and type(out) is type(value)


def test_nan_parses_as_a_float():
    out = grids._parse_value("nan", "float")
    assert isinstance(out, float) and math.isnan(out)
    out = grids._parse_value(" nan", "int")
    assert isinstance(out, float) and math.isnan(out)


# ---------------------------------------------------------------------------------------------
# The grid
# ---------------------------------------------------------------------------------------------

def test_parse_grid_keeps_the_order_and_the_types():
    grid = grids.parse_grid([" N = 3, 2", "energy.d_wpt=50,40", "energy.depleted=stop,sense",
                             "target.vertical_noise=true,false"])
    assert list(grid) == ["fleet.n_muav", "energy.d_wpt", "energy.depleted", "target.vertical_noise"]
    assert grid == {"fleet.n_muav": [3, 2], "energy.d_wpt": [50.0, 40.0], "energy.depleted": ["stop", "sense"],
                    "target.vertical_noise": [True, False]}
    assert [type(v) for vs in grid.values() for v in vs] == [int, int, float, float, str, str, bool, bool]
    assert grids.parse_grid(["T=5"]) == {"horizon": [5]}
    # 2 and 2.0 are different values (the second is refused by the scenario as not an integer)
    assert grids.parse_grid(["N=2,2.0"]) == {"fleet.n_muav": [2, 2.0]}
    assert grids.parse_grid(["energy.depleted=a=b"]) == {"energy.depleted": ["a=b"]}


@pytest.mark.parametrize("specs, message", [
    ([], "no sweep field given: allowed one or more FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)"),
    (["fleet.n_muav"], "sweep 'fleet.n_muav': expected FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)"),
    (["=2,3"], "sweep '=2,3': expected FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)"),
    ([" =2"], "sweep ' =2': expected FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)"),
    (["N=2", "fleet.n_muav=3"], "sweep field 'fleet.n_muav' is given twice: allowed once, with all its values"),
    (["N=2,,3"], "sweep field 'fleet.n_muav': empty value in '2,,3'; allowed a comma list of values"),
    (["N=2, "], "sweep field 'fleet.n_muav': empty value in '2, '; allowed a comma list of values"),
    (["N="], "sweep field 'fleet.n_muav': empty value in ''; allowed a comma list of values"),
    (["N=2,2"], "sweep field 'fleet.n_muav': a value is given twice in '2,2'; allowed distinct values"),
    (["d_wpt=40,40.0"], "sweep field 'energy.d_wpt': a value is given twice in '40,40.0'; allowed distinct values"),
    (["d_wpt=nan,nan"], "sweep field 'energy.d_wpt': a value is given twice in 'nan,nan'; allowed distinct values"),
    (["runs=2,3"], "sweep field 'runs' cannot be swept: the number of realisations is --runs, the same at every "
                   "point"),
    (["area=1,2"], "sweep field 'area' is a list; allowed: fields holding one number, boolean or choice"),
])
def test_bad_grids_are_one_line_naming_the_field(specs, message):
    text = _usage(grids.parse_grid, specs)
    assert text == message and "\n" not in text


def test_grid_points_are_the_full_product_in_field_order():
    base = Scenario().replace(horizon=2, runs=3)
    grid = {"fleet.n_muav": [3, 1], "energy.d_wpt": [40.0, 55.0, 60.0]}
    pts = grids.grid_points(base, grid)
    combos = [(3, 40.0), (3, 55.0), (3, 60.0), (1, 40.0), (1, 55.0), (1, 60.0)]
    assert [c for c, _ in pts] == combos
    for (n, d), (_, sc) in zip(combos, pts, strict=True):
        assert sc.fleet.n_muav == n and sc.energy.d_wpt == d and sc.muav_initial.shape == (n, 3)
        assert sc.horizon == 2 and sc.runs == 3 and sc.fleet.d_safe == base.fleet.d_safe
        assert sc == base.replace(**{"fleet.n_muav": n, "energy.d_wpt": d})
    assert [c for c, _ in grids.grid_points(base, {"horizon": [4]})] == [(4,)]
    assert grids.grid_points(base, {"horizon": [4]})[0][1].horizon == 4


def test_a_bad_value_is_named_alone_before_any_combination():
    base = Scenario().replace(horizon=2)
    with pytest.raises(ScenarioError) as info:
        grids.grid_points(base, {"energy.d_wpt": [40.0, 50.0], "fleet.n_muav": [2, 0]})
    assert str(info.value) == "fleet.n_muav = 0: out of range, allowed 1 <= value <= 1000"


def test_a_combination_that_breaks_a_cross_field_rule_names_its_point():
    # alone, each value is fine around a one-MUAV base; three MUAVs on a 5 m circle are 2 * 5 sin 60 deg apart
    base = Scenario().replace(horizon=2, **{"fleet.n_muav": 1})
    with pytest.raises(ScenarioError) as info:
        grids.grid_points(base, {"fleet.n_muav": [1, 3], "fleet.formation_radius": [150.0, 5.0]})
    assert str(info.value) == (
        "grid point fleet.n_muav=3, fleet.formation_radius=5.0: fleet: initial MUAVs 0 and 1 are 8.66 m apart: "
        "allowed >= fleet.d_safe (20 m) and > 0; widen fleet.formation_radius or set fleet.muav_initial_xy")
    assert info.value.__cause__ is None and info.value.__suppress_context__


# ---------------------------------------------------------------------------------------------
# Tasks, keys and fingerprints
# ---------------------------------------------------------------------------------------------

SC = Scenario().replace(horizon=2, runs=2)


def _task(run=0, sc=SC, **kw) -> Task:
    return Task(sc, run, Settings(methods=("rhao", "b1-static"), ocp="none", bound=False, **kw))


def test_keys():
    st = sweep.SweepTask(3, (2, 40.0), _task(run=5))
    assert st.key == (3, 5)
    res = sweep.SweepResult(4, 7, pd.DataFrame(), pd.DataFrame())
    assert res.key == (4, 7)
    assert sweep.sweep_key(3, 12) == "point0003-run0012"
    assert sweep.sweep_key(0, 0) == "point0000-run0000"
    assert sweep.sweep_key(12345, 7) == "point12345-run0007"


def test_the_fingerprint_is_the_task_point_and_values_hashed():
    t = _task(run=1)
    st = sweep.SweepTask(2, (3, 40.0), t)
    doc = {"scenario": scenario_to_dict(SC), "seed": 0, "run": 1, "methods": ["rhao", "b1-static"], "ocp": "none",
           "information": "clairvoyant", "ocp_time_limit": 60.0, "ocp_max_iter": t.settings.ocp_max_iter,
           "bound": False, "ocp_starts": t.settings.ocp_starts, "ocp_gap_tol": 0.02, "replicas": t.settings.replicas,
           "replica_offset": replica_offset(),
           "point": 2, "values": ["3", "40.0"]}
    expected = hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()
    assert sweep.sweep_fingerprint(st) == expected
    others = [sweep.SweepTask(1, (3, 40.0), t), sweep.SweepTask(2, (3, 40), t), sweep.SweepTask(2, (3, 41.0), t),
              sweep.SweepTask(2, (3, 40.0), _task(run=0))]
    prints = [sweep.sweep_fingerprint(o) for o in others]
    assert prints == [p for p in prints if p != expected] and len(set(prints)) == 4


# ---------------------------------------------------------------------------------------------
# The task file and the store
# ---------------------------------------------------------------------------------------------

def _store(partial: Path, task: bytes | None = None, command="sweep") -> checkpoint.Store:
    """A sweep's partial folder with the task of `ARGS` (or `task`), no finished task."""
    if task is None:
        settings = Settings(methods=("rhao", "b1-static"), ocp="none", bound=False)
        task = checkpoint.task_toml(checkpoint.Stored(SC, settings, "compare sweep N=2,3", provenance.git_commit(),
                                                      provenance.code_version(), (), {"fleet.n_muav": [2, 3]}))
    return checkpoint.Store.create(partial, command, task)


def _result(point, run, rho=(2.0, 3.0)) -> sweep.SweepResult:
    rows = pd.DataFrame({"point": point, "method": ["rhao", "b1-static"], "run": run, "replica": 0,
                         "mean_rho": list(rho),
                         "feasible": [True, False], "status": ["ok", "error: x, y"], "reference": ["", "ocp-fixed"],
                         "gap": [np.nan, 0.25]})
    timing = pd.DataFrame({"point": point, "method": ["rhao", "b1-static"], "run": run, "wall_time": [0.5, 0.25]})
    return sweep.SweepResult(point, run, rows, timing)


def test_save_and_load_round_trip(tmp_path):
    partial = tmp_path / "out.partial"
    tasks = [sweep.SweepTask(p, (v,), _task(run=r, replicas=1)) for p, v in enumerate((2, 3)) for r in range(2)]
    with _store(partial) as store:
        assert sweep.load_results(store, tasks) == ({}, 0.0, {})
        sweep.save_result(store, tasks[1], _result(0, 1), 5.0)
        sweep.save_result(store, tasks[2], _result(1, 0, (4.0, 1.5)), 3.0)
        assert sorted(p.name for p in (partial / "runs").iterdir()) == ["point0000-run0001", "point0001-run0000"]
        done, elapsed, rejected = sweep.load_results(store, tasks)
        assert sorted(done) == [(0, 1), (1, 0)] and elapsed == 5.0 and rejected == {}
        for key, res in done.items():
            assert res.key == key and (res.point, res.run) == key
            want = _result(*key) if key == (0, 1) else _result(1, 0, (4.0, 1.5))
            pd.testing.assert_frame_equal(res.rows, want.rows)
            pd.testing.assert_frame_equal(res.timing, want.timing)
        # the same keys for other grid values, or another scenario: not reused, and said why
        moved = [sweep.SweepTask(0, (5,), _task(run=1, replicas=1)),
                 sweep.SweepTask(1, (3,), _task(run=0, sc=SC.replace(tau=2.0), replicas=1))]
        done, elapsed, rejected = sweep.load_results(store, moved + [tasks[3]])
        assert done == {} and elapsed == 0.0
        assert rejected == {(0, 1): "of another task (its scenario or settings differ)",
                            (1, 0): "of another task (its scenario or settings differ)"}
        # a saved file edited afterwards: damaged
        csv = partial / "runs" / "point0001-run0000" / "rows.csv"
        csv.write_text(csv.read_text().replace("4", "5"))
        done, elapsed, rejected = sweep.load_results(store, tasks)
        assert sorted(done) == [(0, 1)] and elapsed == 5.0 and rejected == {(1, 0): "damaged"}
        # rows that do not match the task (another method's, a replica too many): recomputed, and said why
        extra = _result(1, 0)
        extra.rows.loc[2] = extra.rows.loc[1]
        extra.rows.loc[2, "method"] = "b4-random"
        sweep.save_result(store, tasks[2], extra, 3.0)
        why = "damaged (rows of methods the task does not run: b4-random)"
        assert sweep.load_results(store, tasks)[2] == {(1, 0): why}
        elsewhere = _result(1, 0)
        elsewhere.rows["point"] = 0                                          # the rows of another grid point
        sweep.save_result(store, tasks[2], elsewhere, 3.0)
        assert sweep.load_results(store, tasks)[2] == {(1, 0): "damaged (rows of another grid point)"}


# ---------------------------------------------------------------------------------------------
# Tables and the terminal summary
# ---------------------------------------------------------------------------------------------

# point -> run -> method -> (mean_rho, feasible); point 1 has no b1-static, and run 1 of point 1 has no feasible
# reference
RHO = {0: {0: {"rhao": (12.0, True), "b1-static": (30.0, True), "ocp-fixed": (10.0, True)},
           1: {"rhao": (11.0, False), "b1-static": (33.0, True), "ocp-fixed": (10.0, True)}},
       1: {0: {"rhao": (9.0, True), "ocp-fixed": (8.0, True)},
           1: {"rhao": (7.0, True), "ocp-fixed": (6.0, False)}}}
POINTS = [(2, 40.0), (3, 40.0)]
GRID = {"fleet.n_muav": [2, 3], "energy.d_wpt": [40.0]}


def _results() -> list[sweep.SweepResult]:
    out = []
    for p in (1, 0):                                   # in any order: the tables sort
        for r in (1, 0):
            runs = pd.DataFrame([{"method": m, "run": r, "mean_rho": rho, "mean_pos_bound": math.sqrt(rho),
                                  "feasible": feas, "lower_bound": 5.0, "min_muav_battery": 100.0 * rho,
                                  "iterations": 2 * r} for m, (rho, feas) in reversed(RHO[p][r].items())])
            rows = tables.add_gaps(runs)
            rows["ratio_to_best"] = rows["mean_rho"] / rows["mean_rho"].min()
            rows.insert(0, "point", p)
            timing = pd.DataFrame({"point": p, "method": list(RHO[p][r]), "run": r,
                                   "wall_time": [float(10 * p + r + i) for i in range(len(RHO[p][r]))]})
            out.append(sweep.SweepResult(p, r, rows, timing))
    return out


def test_sweep_tables_sort_label_and_summarise_by_hand():
    rows, summary, timing = sweep.sweep_tables(_results(), GRID, POINTS, Settings(methods=("rhao", "b1-static")))
    order = ["rhao", "b1-static", "ocp-fixed"]
    keys = [(p, m, r) for p in (0, 1) for m in order for r in (0, 1) if m in RHO[p][r]]
    assert list(zip(rows["point"], rows["method"], rows["run"], strict=True)) == keys
    assert list(rows.columns[:4]) == ["point", "fleet.n_muav", "energy.d_wpt", "method"]
    assert list(rows.index) == list(range(len(keys)))
    assert list(rows["fleet.n_muav"]) == [POINTS[p][0] for p, _, _ in keys]
    assert list(rows["energy.d_wpt"]) == [40.0] * len(keys)
    assert list(rows["mean_rho"]) == [RHO[p][r][m][0] for p, m, r in keys]
    assert list(zip(timing["point"], timing["method"], timing["run"], strict=True)) == keys
    assert list(timing.columns) == ["point", "fleet.n_muav", "energy.d_wpt", "method", "run", "wall_time"]
    assert list(timing["fleet.n_muav"]) == [POINTS[p][0] for p, _, _ in keys]
    assert list(timing["wall_time"]) == [float(10 * p + r + list(RHO[p][r]).index(m)) for p, m, r in keys]

    assert list(summary.columns[:4]) == ["point", "fleet.n_muav", "energy.d_wpt", "method"]
    assert list(summary.index) == list(range(5)) and list(timing.index) == list(range(len(keys)))
    assert list(zip(summary["point"], summary["method"], strict=True)) == [
        (0, "rhao"), (0, "b1-static"), (0, "ocp-fixed"), (1, "rhao"), (1, "ocp-fixed")]
    assert list(summary["fleet.n_muav"]) == [2, 2, 2, 3, 3] and list(summary["energy.d_wpt"]) == [40.0] * 5
    s = summary.set_index(["point", "method"])
    # ratio to the run's best method, and the gap over the runs with a feasible reference (point 1 run 1 has none)
    ratios = {(0, "rhao"): [12 / 10, 11 / 10], (0, "b1-static"): [3.0, 3.3], (0, "ocp-fixed"): [1.0, 1.0],
              (1, "rhao"): [9 / 8, 7 / 6], (1, "ocp-fixed"): [1.0, 1.0]}
    # the gaps over the feasible trajectories only (rhao is infeasible on point 0, run 1)
    gaps = {(0, "rhao"): [0.2], (0, "b1-static"): [2.0, 2.3], (0, "ocp-fixed"): [0.0, 0.0],
            (1, "rhao"): [9 / 8 - 1], (1, "ocp-fixed"): [0.0]}
    for key, values in ratios.items():
        row = s.loc[key]
        m, lo, hi = statistics.mean_ci(pd.Series(values))
        assert row["ratio_to_best"] == pytest.approx(np.mean(values), rel=1e-14)
        assert (row["ratio_to_best_ci_low"], row["ratio_to_best_ci_high"]) == pytest.approx((lo, hi), nan_ok=True)
        assert row["runs"] == 2
        assert row["runs_with_reference"] == (1 if key[0] == 1 else 2)
        assert row["gap"] == pytest.approx(np.mean(gaps[key]), abs=1e-14)
    assert s.loc[(0, "rhao"), "feasible_trajectories"] == 1 and s.loc[(1, "ocp-fixed"), "feasible_trajectories"] == 1
    assert s.loc[(0, "b1-static"), "ratio_to_best_ci_low"] < 3.15 < s.loc[(0, "b1-static"), "ratio_to_best_ci_high"]


def test_sweep_tables_with_two_swept_fields_label_each_point():
    grid = {"energy.d_wpt": [40.0, 50.0]}
    res = _results()
    rows, summary, timing = sweep.sweep_tables(res, grid, [(40.0,), (50.0,)], Settings(methods=("rhao", "b1-static")))
    assert list(rows.columns[:3]) == ["point", "energy.d_wpt", "method"]
    assert list(summary["energy.d_wpt"]) == [40.0, 40.0, 40.0, 50.0, 50.0]
    assert list(timing["energy.d_wpt"]) == [40.0 if p == 0 else 50.0 for p in timing["point"]]


def _summary(gap, ratio) -> pd.DataFrame:
    return pd.DataFrame({"fleet.n_muav": [2, 3], "energy.d_wpt": [40.0, 40.0], "method": ["rhao", "b1-static"],
                         "gap": gap, "gap_ci_low": [0.05, np.nan], "gap_ci_high": [0.25, np.nan],
                         "ratio_to_best": ratio, "ratio_to_best_ci_low": [1.05, 1.5], "ratio_to_best_ci_high":
                         [1.25, 3.5], "feasible_trajectories": [1, 2], "trajectories": [2, 2], "runs": [2, 2],
                         "runs_with_reference": [2, 0]})


def test_summary_text_prints_the_gap_in_percent():
    text = sweep.summary_text(_summary([0.125, np.nan], [1.125, 2.5]), GRID)
    head = "  ".join(["  fleet.n_muav", "  energy.d_wpt", "         method", " " * 21 + "gap [%]", "feasible",
                      "with reference"])
    row0 = "  ".join(["2".rjust(14), "40.0".rjust(14), "rhao".rjust(15), "12.5 [5, 25]".rjust(28), "1/2", "2/2"])
    row1 = "  ".join(["3".rjust(14), "40.0".rjust(14), "b1-static".rjust(15), "no reference".rjust(28), "2/2",
                      "0/2"])
    assert text.splitlines() == [head, row0, row1]


def test_summary_text_without_a_reference_prints_the_ratio_over_the_best():
    text = sweep.summary_text(_summary([np.nan, np.nan], [1.125, 2.5]), {"fleet.n_muav": [2, 3]})
    head = "  ".join(["  fleet.n_muav", "         method", " " * 15 + "over best [%]", "feasible", "with reference"])
    row0 = "  ".join(["2".rjust(14), "rhao".rjust(15), "12.5 [5, 25]".rjust(28), "1/2", "2/2"])
    row1 = "  ".join(["3".rjust(14), "b1-static".rjust(15), "150 [50, 250]".rjust(28), "2/2", "0/2"])
    assert text.splitlines() == [head, row0, row1]
    assert format_number(100 * (2.5 - 1)) == "150"


# ---------------------------------------------------------------------------------------------
# The command line: parsing and preparing (nothing runs)
# ---------------------------------------------------------------------------------------------

def _prepare(argv):
    """The sweep of `argv` prepared: checked, nothing run or written."""
    return sweep.prepare(parse(["sweep", *argv]))


def _main(argv):
    return main(["sweep", *argv])


def test_the_sweep_parses_its_grid_and_folders():
    assert parse(["sweep"]).given == {}
    given = parse(["sweep", "N=2", "T=3,4", "--out", "a/b", "--resume", "c"]).given
    assert given == {"grid": ["N=2", "T=3,4"], "out": Path("a/b"), "resume": Path("c")}


ARGS = ["N=2,3", "--horizon", "2", "--runs", "2", "--ocp", "none", "--methods", "rhao,b1-static", "--no-bound"]


def test_prepare_builds_every_task_and_the_settings(tmp_path):
    out = tmp_path / "o"
    prep = _prepare([*ARGS, "--quiet", "--seed", "4", "--out", str(out)])
    settings = Settings(seed=4, methods=("rhao", "b1-static"), ocp="none", bound=False)
    assert prep.job.out == out and prep.execution.quiet and prep.settings == settings
    base = Scenario().replace(horizon=2, runs=2)
    assert [st.key for st in prep.job.tasks] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert [st.values for st in prep.job.tasks] == [(2,), (2,), (3,), (3,)]
    for st in prep.job.tasks:
        assert st.task == Task(base.replace(**{"fleet.n_muav": st.values[0]}), st.task.run, settings)
    assert prep.command == "compare " + " ".join(["sweep", *ARGS, "--quiet", "--seed", "4", "--out", str(out)])
    assert prep.work == "" and prep.store is None
    assert list(tmp_path.iterdir()) == []


def test_prepare_defaults_to_results_sweep(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    prep = _prepare(ARGS)
    assert prep.job.out == (tmp_path / "results/sweep").resolve() and list(tmp_path.iterdir()) == []


def test_prepare_prints_the_work_of_a_large_sweep_and_refuses_a_huge_one(tmp_path):
    # (N + M) T summed over the tasks: (400 + 300 + 500 + 300) * 60 * 20 runs, above the 1,000,000 that needs --yes
    big = ["N=400,500", "M=300", "--horizon", "60", "--runs", "20", "--ocp", "none", "--out", str(tmp_path / "o")]
    assert _usage(_prepare, big) == ("work: 40 tasks x 8 methods, 2,400 slots, 1,800,000 agent-slots (N + M) T, "
                                          "above 1,000,000 agent-slots (docs/scenario.md): add --yes to run it")
    # (3 + 2 + 4 + 2) * 60 * 40 = 26,400 agent-slots: above the 20,000 that are announced; the OCP of N = 4, M = 2
    # has 60 (4 N + 3 M + 2 N M + 21) variables
    prep = _prepare(["N=3,4", "--horizon", "60", "--runs", "40", "--out", str(tmp_path / "o")])
    assert prep.work == ("compare sweep: work: 80 tasks x 8 methods, 4,800 slots, 26,400 agent-slots (N + M) T; "
                         "about 3,540 variables per OCP solve")
    assert len(prep.job.tasks) == 80
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, message", [
    (["T=3,4", "--horizon", "5"], "--horizon and the sweep field 'horizon': allowed one of them"),
    (["horizon=3", "--horizon", "5"], "--horizon and the sweep field 'horizon': allowed one of them"),
    (["N=2", "--horzon", "3"], "unrecognized arguments: --horzon (did you mean --horizon?)"),
    (["N=2", "--runs", "0"], "--runs = 0: allowed an integer >= 1"),
    ([], "no sweep field given: allowed one or more FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)"),
    (["N=0"], "fleet.n_muav = 0: out of range, allowed 1 <= value <= 1000"),
])
def test_prepare_refuses_bad_arguments_in_one_line(argv, message, tmp_path):
    with pytest.raises((UsageError, ScenarioError)) as info:
        _prepare([*argv, "--out", str(tmp_path / "o")])
    assert str(info.value) == message
    assert list(tmp_path.iterdir()) == []


def test_prepare_refuses_an_out_that_is_not_ours(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    text = _usage(_prepare, [*ARGS, "--out", str(out)])
    assert text.startswith(f"--out {out}: ") and "is not an output folder of this version of rhao-bench" in text
    assert (out / "notes.txt").read_text() == "keep"


def test_resume_reuses_the_stored_task_with_a_new_executor(tmp_path):
    out = tmp_path / "o"
    first = _prepare([*ARGS, "--seed", "3", "--out", str(out)])
    first.job.create().close()                                        # an interrupted sweep, no task finished
    for name in (out, checkpoint.partial_folder(out)):                # DIR or DIR.partial
        prep = _prepare(["--resume", str(name), "--jobs", "2", "--quiet", "--yes", "--worker-timeout", "9"])
        try:
            assert prep.execution == Execution(jobs=2, quiet=True, yes=True, worker_timeout=9.0)
            assert prep.job.out == out.resolve() and prep.settings == first.settings
            assert [st.task for st in prep.job.tasks] == [st.task for st in first.job.tasks]
            assert prep.store.folder == checkpoint.partial_folder(out.resolve())
        finally:
            prep.store.close()
    prep = _prepare(["--resume", str(out), "--method-time-limit", "5"])        # resumable: a new value
    prep.store.close()
    assert prep.execution == Execution() and prep.settings == first.settings.replace(method_time_limit=5.0)
    # with the grid given again, it must be the same sweep
    prep = _prepare([*ARGS, "--seed", "3", "--resume", str(out), "--out", str(out)])
    prep.store.close()
    assert prep.settings == first.settings
    text = _usage(_prepare, [*ARGS, "--resume", str(out)])
    assert text == (f"--resume: {checkpoint.partial_folder(out.resolve())} is another sweep (seed = 0, the "
                    "interrupted run's 3); use the same arguments, or delete it to start over")
    text = _usage(_prepare, ["--resume", str(out), "--seed", "4"])
    assert text.startswith("--seed = 4 conflicts with the interrupted run's 3 (")
    assert locks.is_locked(checkpoint.partial_folder(out)) is None   # every refusal released the lock


def test_resume_refuses_a_comparisons_partial_folder_and_another_code(tmp_path, monkeypatch):
    out = tmp_path / "o"
    partial = checkpoint.partial_folder(out.resolve())
    _store(partial, command="compare").close()
    assert _usage(_prepare, ["--resume", str(out)]) == (
        f"{partial} holds a comparison: resume it with 'compare --resume'")
    shutil.rmtree(partial)
    _store(partial).close()
    monkeypatch.setattr(provenance, "code_hash", lambda: "f" * 64)
    assert _usage(_prepare, ["--resume", str(out)]).startswith(
        "--resume: the code changed since the interrupted run (code ")
    assert locks.is_locked(partial) is None


def test_a_bad_resume_name_is_refused_naming_the_option(tmp_path):
    text = _usage(_prepare, ["--resume", str(tmp_path / ("x" * 250))])
    assert text.startswith(f"--resume: the name '{'x' * 40}...' is 250 bytes; allowed at most ")


def test_resume_refuses_another_out_and_a_missing_sweep(tmp_path):
    out, other = tmp_path / "o", tmp_path / "p"
    assert _usage(_prepare, [*ARGS, "--resume", str(out), "--out", str(other)]) == \
        f"--out {other} and --resume {out}: allowed the same folder or only one"
    assert _usage(_prepare, ["--resume", str(out)]) == (
        f"--resume: no sweep to resume in {checkpoint.partial_folder(out.resolve())}; give the sweep's "
        "FIELD=V1,V2,... to start one")
    assert list(tmp_path.iterdir()) == []


def test_main_exits_2_in_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "o"
    assert _main(["fleet.n=2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"compare sweep: error: sweep field 'fleet.n' is not a scenario field (did you mean " \
                  f"'fleet.n_muav'?){HINT}\n"
    assert _main(["N=0", "--out", str(out)]) == 2
    assert capsys.readouterr().err == "compare sweep: error: fleet.n_muav = 0: out of range, allowed 1 <= value " \
                                      "<= 1000\n"
    assert list(tmp_path.iterdir()) == []
    partial = checkpoint.partial_folder(out)
    _store(partial).close()
    assert _main([*ARGS, "--out", str(out)]) == 2
    assert capsys.readouterr().err == (f"compare sweep: error: --out {out}: {partial} holds an interrupted sweep; "
                                       f"add --resume {out} to continue it, or delete it to start afresh\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.partial"]


# ---------------------------------------------------------------------------------------------
# The smallest whole sweep: one slot's worth of work per task (no OCP, no bound)
# ---------------------------------------------------------------------------------------------

def test_one_task_gives_its_rows_with_the_point_and_the_ratio_to_the_best():
    settings = Settings(methods=("b1-static", "rhao"), ocp="none", bound=False, replicas=1)
    st = sweep.SweepTask(5, (1,), Task(SC.replace(**{"fleet.n_muav": 1}), 1, settings))
    res = sweep.run_sweep_task(st)
    assert res.key == (5, 1) and res.point == 5 and res.run == 1
    assert list(res.rows.columns[:3]) == ["point", "method", "run"] and list(res.rows["point"]) == [5, 5]
    assert list(res.rows["method"]) == ["b1-static", "rhao"]
    rho = res.rows["mean_rho"].to_numpy(float)
    np.testing.assert_array_equal(res.rows["ratio_to_best"], rho / rho.min())
    assert res.rows["gap"].isna().all() and (res.rows["reference"] == "").all()
    assert list(res.timing.columns) == ["point", "method", "run", "wall_time"] and list(res.timing["point"]) == [5, 5]


def test_a_tiny_sweep_writes_its_files_and_prints_its_summary(tmp_path, capsys):
    out = tmp_path / "s"
    argv = ["N=1,2", "--horizon", "2", "--runs", "1", "--ocp", "none", "--no-bound", "--methods", "b1-static,rhao",
            "--seed", "3", "--replicas", "1", "--out", str(out)]
    assert _main(argv) == 0
    captured = capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]              # the partial folder is gone
    assert sorted(p.name for p in out.iterdir()) == [".rhao-bench-output", "gap_vs_fleet.n_muav.png", "sweep.csv",
                                                     "sweep.toml", "sweep_summary.csv", "sweep_timing.csv"]
    rows = pd.read_csv(out / "sweep.csv")
    assert list(zip(rows["point"], rows["fleet.n_muav"], rows["method"], rows["run"], strict=True)) == [
        (0, 1, "b1-static", 0), (0, 1, "rhao", 0), (1, 2, "b1-static", 0), (1, 2, "rhao", 0)]
    for p in (0, 1):
        g = rows[rows["point"] == p]
        np.testing.assert_allclose(g["ratio_to_best"], g["mean_rho"] / g["mean_rho"].min(), rtol=1e-15)
    summary = pd.read_csv(out / "sweep_summary.csv")
    assert list(summary.columns[:3]) == ["point", "fleet.n_muav", "method"] and len(summary) == 4
    import tomllib
    doc = tomllib.loads((out / "sweep.toml").read_text())
    assert doc["grid"] == {"fleet": {"n_muav": [1, 2]}} and doc["horizon"] == 2 and doc["fleet"]["n_muav"] == 3
    exp = doc["experiment"]
    assert exp["swept_fields"] == ["fleet.n_muav"] and exp["points"] == 2 and exp["seed"] == 3 and exp["runs"] == 1
    assert exp["methods"] == ["b1-static", "rhao"] and exp["ocp"] == "none" and exp["bound"] is False
    assert exp["executor"] == "local" and exp["code_version"] == provenance.code_version()
    lines = captured.out.splitlines()
    assert lines[0].split() == ["fleet.n_muav", "method", "over", "best", "[%]", "feasible", "with", "reference"]
    ratio = {(n, m): r for n, m, r in zip(rows["fleet.n_muav"], rows["method"], rows["ratio_to_best"], strict=True)}
    for line, (n, m) in zip(lines[1:5], [(1, "b1-static"), (1, "rhao"), (2, "b1-static"), (2, "rhao")], strict=True):
        assert line.split() == [str(n), m, format_number(100 * (ratio[(n, m)] - 1)), "[,", "]", "1/1", "0/1"]
    assert lines[5] == "" and lines[6].startswith("2 tasks (2 points x 1 runs) in ")
    assert lines[6].endswith(f" s; results in {out.resolve()}")
    # the same sweep again replaces its own folder; --quiet prints nothing on stdout
    assert _main([*argv, "--quiet"]) == 0
    assert capsys.readouterr() == ("", "")                             # no progress, no summary
    pd.testing.assert_frame_equal(pd.read_csv(out / "sweep.csv"), rows)


def test_resume_reuses_an_intact_checkpoint_and_recomputes_a_damaged_one(tmp_path, capsys):
    argv = ["N=1,2", "--horizon", "2", "--runs", "1", "--ocp", "none", "--no-bound", "--methods", "b1-static"]
    whole, out = tmp_path / "whole", tmp_path / "cut"
    assert _main([*argv, "--out", str(whole), "--quiet"]) == 0
    prep = _prepare([*argv, "--out", str(out)])
    partial = checkpoint.partial_folder(out.resolve())
    with prep.job.create() as store:
        sweep.save_result(store, prep.job.tasks[1], sweep.run_sweep_task(prep.job.tasks[1]), 1.0)
    (partial / "runs" / "point0000-run0000").mkdir()
    (partial / "runs" / "point0000-run0000" / "manifest.json").write_text("{}")
    capsys.readouterr()
    assert _main(["--resume", str(out)]) == 0
    err = capsys.readouterr().err
    assert (f"compare sweep: warning: the checkpoint of point 0, run 0 in {partial} is damaged; recomputing it\n"
            f"compare sweep: resuming {out.resolve()}: 1 of 2 tasks already finished\n") in err
    assert "point 0, run 0 finished" in err.split("already finished")[-1]   # the progress names the task
    assert not partial.exists()
    for name in ("sweep.csv", "sweep_summary.csv"):
        assert (out / name).read_bytes() == (whole / name).read_bytes(), name


def test_main_runs_in_process_or_not_and_prints_the_work_line(tmp_path, monkeypatch, capsys):
    seen = []

    class Signals:
        def __init__(self, in_process):
            seen.append(in_process)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False
    monkeypatch.setattr(signals, "Signals", Signals)
    monkeypatch.setattr(runner, "run_job", lambda job, store, handlers: (7, None))
    out = str(tmp_path / "o")
    assert _main(["N=3,4", "--horizon", "60", "--runs", "40", "--out", out]) == 7
    assert capsys.readouterr().err == ("compare sweep: work: 80 tasks x 8 methods, 4,800 slots, 26,400 agent-slots "
                                       "(N + M) T; about 3,540 variables per OCP solve\n")
    assert _main([*ARGS, "--out", out]) == 7 and capsys.readouterr().err == ""
    assert _main([*ARGS, "--jobs", "2", "--out", out]) == 7
    assert seen == [True, True, False]
    assert list(tmp_path.iterdir()) == []


def test_a_sweep_started_in_between_is_refused(tmp_path, monkeypatch, capsys):
    """Another sweep creates the partial folder after this one checked for it: `create` refuses, exit 2."""
    out = tmp_path / "o"
    partial = checkpoint.partial_folder(out.resolve())
    real = runner.open_executor

    def and_another_starts(*args):                    # after `main`'s own check, before `create`
        _store(partial).close()
        return real(*args)
    monkeypatch.setattr(runner, "open_executor", and_another_starts)
    assert _main([*ARGS, "--out", str(out), "--quiet"]) == 2
    assert capsys.readouterr().err == (f"compare sweep: error: --out {out}: {partial} holds an interrupted sweep; "
                                       f"add --resume {out} to continue it, or delete it to start afresh\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.partial"]


def test_a_failing_task_keeps_the_finished_ones_for_resume(tmp_path, monkeypatch, capsys):
    argv = ["N=1,2", "--horizon", "2", "--runs", "1", "--ocp", "none", "--no-bound", "--methods", "b1-static",
            "--replicas", "1", "--quiet"]
    out = tmp_path / "o"
    real = sweep.run_sweep_task

    def second_fails(st):
        if st.point == 1:
            raise RuntimeError("boom\n  in the solver")
        return real(st)
    monkeypatch.setattr(sweep, "run_sweep_task", second_fails)
    assert _main([*argv, "--out", str(out)]) == 1
    partial = checkpoint.partial_folder(out.resolve())
    assert capsys.readouterr().err == (
        f"\ncompare sweep: error: a task failed (RuntimeError: boom in the solver) after 1 of 2 tasks. The finished "
        f"tasks are kept in {partial}: complete them with 'compare sweep --resume {out.resolve()}'\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.partial"]
    assert sorted(p.name for p in partial.iterdir()) == ["checkpoint.json", "lock", "runs", "task.toml"]
    assert [p.name for p in (partial / "runs").iterdir()] == ["point0000-run0000"]
    monkeypatch.setattr(sweep, "run_sweep_task", real)
    assert _main(["--resume", str(out), "--quiet"]) == 0
    assert not partial.exists() and len(pd.read_csv(out / "sweep.csv")) == 2
