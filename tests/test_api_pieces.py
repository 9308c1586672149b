"""`compare.api` piece by piece: the reproducing command line (parsed back to the same settings),
`run_comparison`'s refusals (the command line's messages), `Comparison.from_results` on hand-edited run
results (order, gaps and means recomputed here), the tables' copies, `_as_read`'s dtypes, and `write` /
`write_files` read back; the only comparisons run are one-slot ones without the OCP and the bound."""

import json
import struct
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from compare import api, cli, experiment, outputs, provenance, schema, tables
from compare.api import Comparison, run_comparison
from compare.errors import UsageError
from compare.experiment import RunResult, Task, run_task
from compare.parser import parse
from compare.settings import Settings
from ocp import Scenario, ScenarioError, model

ALLOWED = ("bound, horizon, information, jobs, method_time_limit, methods, ocp, ocp_gap_tol, ocp_max_iter, "
           "ocp_starts, ocp_time_limit, replicas, runs, seed, settings")


@pytest.mark.parametrize("changes, sc", [
    ({}, Scenario()),
    ({}, Scenario().replace(horizon=2, runs=1)),
    ({}, Scenario().replace(tau=2.0)),
    ({"seed": 3, "methods": ("rhao", "b1-static")}, Scenario()),
    ({"bound": False}, Scenario()),
    ({"ocp": "none", "information": "nominal"}, Scenario()),
    ({"ocp_time_limit": 5.5, "ocp_max_iter": 7, "ocp_starts": 0, "ocp_gap_tol": 0.0}, Scenario()),
    ({"replicas": 1, "method_time_limit": 0.0}, Scenario()),
])
def test_the_command_line_reproduces_the_settings(changes, sc):
    """The recorded command, parsed as `compare` parses it, gives back the same settings, horizon and runs (and
    names the output's scenario.toml for a scenario other than the defaults)."""
    settings = Settings(**changes)
    line = api.command_line(settings, sc)
    parsed = parse(line.split()[1:])
    assert Settings(**parsed.of(Settings)) == settings
    assert (parsed.given["horizon"], parsed.given["runs"]) == (sc.horizon, sc.runs)
    assert ("config" in parsed.given) == (sc != Scenario().replace(horizon=sc.horizon, runs=sc.runs))


# ---------------------------------------------------------------------------------------------
# run_comparison's option checks: the command line's messages
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("options, name", [
    ({"horizn": 5}, "horizn"), ({"zz": 1, "aa": 2}, "aa"), ({"quiet": True}, "quiet"), ({"yes": True}, "yes"),
    ({"config": "x.toml"}, "config"), ({"scheduler": "tcp://h:1"}, "scheduler"), ({"worker_timeout": 3.0},
                                                                                  "worker_timeout"),
    ({"seed": 1, "help": True}, "help"),
])
def test_an_unknown_or_command_line_only_keyword_is_a_type_error(options, name):
    """The keywords are the fields of `Settings` and the scenario's horizon and runs; the command line's own
    (its scenario file, its executor, its prompts) are not."""
    with pytest.raises(TypeError) as info:
        run_comparison(**options)
    assert str(info.value) == f"run_comparison() got an unexpected keyword '{name}'; allowed: {ALLOWED}"


def _cli_error(argv, tmp_path, capsys) -> str:
    assert cli.main([*argv, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("compare: error: ") and err.count("\n") == 1
    return err.removeprefix("compare: error: ").strip()


@pytest.mark.parametrize("options, argv", [
    ({"runs": 0}, ["--runs", "0"]),
    ({"horizon": 0}, ["--horizon", "0"]),
    ({"seed": -1}, ["--seed", "-1"]),
    ({"ocp_time_limit": 0.0}, ["--ocp-time-limit", "0"]),
    ({"ocp_max_iter": 0}, ["--ocp-max-iter", "0"]),
    ({"ocp_starts": 1001}, ["--ocp-starts", "1001"]),
    ({"ocp_gap_tol": -0.5}, ["--ocp-gap-tol", "-0.5"]),
    ({"replicas": 0}, ["--replicas", "0"]),
    ({"replicas": 1001}, ["--replicas", "1001"]),
    ({"methods": ""}, ["--methods", ""]),
    ({"methods": "rhao,b9"}, ["--methods", "rhao,b9"]),
    ({"methods": ["rhao", "b9"]}, ["--methods", "rhao,b9"]),
    ({"methods": ("b9",)}, ["--methods", "b9"]),
    ({"jobs": 0}, ["--jobs", "0"]),
    ({"ocp": "bogus"}, ["--ocp", "bogus"]),
    ({"information": "bogus"}, ["--information", "bogus"]),
    ({"ocp_starts": -1}, ["--ocp-starts", "-1"]),
])
def test_a_bad_value_is_refused_with_the_command_lines_message(options, argv, tmp_path, capsys):
    with pytest.raises(UsageError) as info:
        run_comparison(**options)
    assert str(info.value) == _cli_error(argv, tmp_path, capsys)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("options, says", [
    ({"ocp_starts": 2.5}, "--ocp-starts = 2.5: allowed an integer from 0 to 1000"),
    ({"bound": "no"}, "--bound = 'no': allowed true or false (--bound or --no-bound)"),
    ({"replicas": True}, "--replicas = True: allowed an integer from 1 to 1000"),
    ({"ocp_time_limit": "60"}, "--ocp-time-limit = 60: allowed a number > 0 (seconds)"),
    ({"methods": 3}, "--methods = 3: allowed a comma list of"),
])
def test_a_value_of_the_wrong_type_is_refused_before_any_work(options, says, monkeypatch):
    """What only Python can pass (the command line parses types): a ValueError with the command line's wording,
    before a single task runs."""
    ran = []
    monkeypatch.setattr(experiment, "run_tasks", lambda *a, **k: ran.append(a) or [])
    with pytest.raises(ValueError) as info:
        run_comparison(horizon=2, runs=1, **options)
    assert isinstance(info.value, UsageError) and str(info.value).startswith(says) and ran == []


def test_a_missing_config_file_is_a_scenario_error(tmp_path):
    with pytest.raises(ScenarioError) as info:
        run_comparison(tmp_path / "none.toml", horizon=2)
    assert str(info.value) == f"config file '{tmp_path / 'none.toml'}' does not exist"


TINY = {"methods": "b1-static", "ocp": "none", "bound": False}


def test_every_column_says_its_unit():
    units = Comparison.units("summary")
    assert units["gap"] == units["gap_to_bound"] == "1" and units["method"] == ""     # a fraction; a name
    assert units["mean_rho"] == schema.RHO_UNIT
    c = run_comparison(horizon=1, runs=1, **TINY)
    assert set(c.units("runs")) == set(c.runs().columns) and set(c.units("summary")) == set(c.summary().columns)


def test_a_one_slot_comparison_records_its_scenario_settings_and_command():
    c = run_comparison(horizon=1, runs=1, **TINY)
    assert c.scenario == Scenario().replace(horizon=1, runs=1)
    assert c.settings == Settings(methods=("b1-static",), ocp="none", bound=False)
    assert c.command == "compare --horizon 1 --runs 1 --methods b1-static --ocp none --no-bound"
    assert c.methods == ["b1-static"] and c.executor is None and c.wall_time > 0
    assert list(c.runs()["run"]) == [0] * 4 and list(c.runs()["replica"]) == [0, 1, 2, 3]
    assert list(c.per_slot()["slot"]) == [0, 1]


def test_the_scenario_may_be_an_object_or_a_file_and_horizon_and_runs_override_it(tmp_path):
    sc = Scenario().replace(tau=2.0, horizon=5, runs=4)
    c = run_comparison(sc, horizon=1, jobs=1, methods=["b1-static"], ocp="none", bound=False, seed=7)
    assert c.scenario == sc.replace(horizon=1) and c.scenario.runs == 4 and c.scenario.tau == 2.0
    assert sorted(set(c.runs()["run"])) == [0, 1, 2, 3]
    assert c.command == "compare --config scenario.toml --horizon 1 --runs 4 --seed 7 --methods b1-static " \
                        "--ocp none --no-bound"
    path = tmp_path / "mine.toml"
    path.write_text("horizon = 1\nruns = 1\n[fleet]\nn_muav = 2\n")
    for given in (path, str(path)):
        c = run_comparison(given, **TINY)
        assert c.scenario == Scenario().replace(horizon=1, runs=1, **{"fleet.n_muav": 2})
        assert c.settings.seed == 0 and c.command.startswith("compare --config scenario.toml --horizon 1 --runs 1")
    c = run_comparison(None, horizon=1, runs=2, **TINY)
    assert c.scenario == Scenario().replace(horizon=1, runs=2)


# ---------------------------------------------------------------------------------------------
# Comparison.from_results on hand-edited run results
# ---------------------------------------------------------------------------------------------

SC = Scenario().replace(horizon=2, runs=2)
# the OCP rows are RHAO's, renamed, with mean_rho scaled: relaxed is lowest but infeasible, so the reference is
# ocp-fixed (0.9 of RHAO's)
OCP = {"ocp-rounded": (0.95, True), "ocp-relaxed": (0.8, False), "ocp-fixed": (0.9, True)}


def _results() -> list[RunResult]:
    out = []
    for run in (1, 0):
        res = run_task(Task(SC, run, Settings(methods=("b1-static", "rhao"), ocp="none", bound=False, replicas=1)))
        frames = {}
        for name in ("trajectories", "per_slot", "runs", "timing", "constraints"):
            df = getattr(res, name)
            rhao = df[df["method"] == "rhao"]
            parts = [df]
            for m, (k, feasible) in OCP.items():
                copy = rhao.copy()
                copy["method"] = m
                if name == "runs":
                    copy["mean_rho"] *= k
                    copy["feasible"] = feasible
                parts.append(copy)
            frames[name] = pd.concat(parts, ignore_index=True)
        frames["runs"]["lower_bound"] = 0.5 * frames["runs"].loc[frames["runs"]["method"] == "rhao",
                                                                 "mean_rho"].iloc[0]
        out.append(RunResult(run, **frames))
    return out


def test_from_results_orders_gaps_and_summarises_by_hand():
    results = _results()
    settings = Settings(methods=("rhao", "b1-static"))
    c = Comparison.from_results(SC, settings, results, "compare x", 1.5, {"executor": "test"})
    order = ["rhao", "b1-static", "ocp-relaxed", "ocp-fixed", "ocp-rounded"]
    assert c.methods == order
    assert (c.scenario, c.command, c.wall_time, c.executor) == (SC, "compare x", 1.5, {"executor": "test"})
    assert c.settings is settings                     # frozen: nothing can change it afterwards
    for name in schema.FILES:
        assert list(c.tables[name].columns) == [f.name for f in schema.TABLES[name][1]], name
    runs = c.runs()
    assert list(zip(runs["method"], runs["run"], strict=True)) == [(m, r) for m in order for r in (0, 1)]
    by_run = {r.run: r.runs.set_index("method") for r in results}
    for _, row in runs.iterrows():
        own = by_run[row["run"]]
        rho = own.loc[row["method"], "mean_rho"]
        ref = own.loc["ocp-fixed", "mean_rho"]
        assert row["mean_rho"] == rho and row["reference"] == "ocp-fixed"
        assert row["gap"] == pytest.approx(rho / ref - 1, rel=1e-12, abs=1e-15)
        assert row["gap_to_bound"] == pytest.approx(rho / own.loc["rhao", "lower_bound"] - 1, rel=1e-12)
    np.testing.assert_allclose(runs.loc[runs["method"] == "rhao", "gap"], 1 / 0.9 - 1, rtol=1e-12)
    s = c.summary().set_index("method")
    assert list(s.index) == order
    for m in order:
        values = [by_run[r].loc[m, "mean_rho"] for r in (0, 1)]
        assert s.loc[m, "mean_rho"] == pytest.approx(sum(values) / 2, rel=1e-14) and s.loc[m, "runs"] == 2
    assert s.loc["ocp-relaxed", "feasible_trajectories"] == 0 and s.loc["ocp-fixed", "feasible_trajectories"] == 2
    for name in ("per_slot", "timing", "constraints"):
        t = c.table(name)
        keys = list(dict.fromkeys(zip(t["method"], t["run"], strict=True)))
        assert keys == [(m, r) for m in order for r in (0, 1)], name
    per_slot = c.per_slot()
    assert list(per_slot["slot"][:3]) == [0, 1, 2] and len(per_slot) == 5 * 2 * 3
    assert list(c.table("target")["run"]) == [0, 0, 0, 1, 1, 1]
    muavs = c.table("muavs")
    assert set(muavs["method"]) == set(order) and len(muavs) == 5 * 2 * 3 * SC.n
    assert len(c.table("cuavs")) == 5 * 2 * 3 * SC.m


def test_methods_not_run_are_left_out_of_the_order():
    results = _results()
    for r in results:
        for name in ("trajectories", "per_slot", "runs", "timing", "constraints"):
            df = getattr(r, name)
            setattr(r, name, df[~df["method"].isin(["ocp-relaxed", "ocp-rounded"])].reset_index(drop=True))
    c = Comparison.from_results(SC, Settings(methods=("b1-static", "rhao", "b3-greedy")), results, "c", 0.0)
    assert c.methods == ["b1-static", "rhao", "ocp-fixed"] and c.executor is None
    assert list(c.runs()["method"]) == ["b1-static"] * 2 + ["rhao"] * 2 + ["ocp-fixed"] * 2


def test_the_tables_are_copies():
    c = Comparison.from_results(SC, Settings(methods=("rhao", "b1-static")), _results(), "c", 0.0)
    for get, name in ((c.summary, "summary"), (c.runs, "runs"), (c.per_slot, "per_slot"),
                      (lambda: c.table("timing"), "timing")):
        t = get()
        pd.testing.assert_frame_equal(t, c.tables[name])
        t.iloc[0, 0] = None
        assert c.tables[name].iloc[0, 0] is not None and not pd.isna(c.tables[name].iloc[0, 0])


def test_as_read_gives_the_dtypes_read_csv_gives():
    df = pd.DataFrame({"s": pd.array(["a", None], dtype="string"), "t": pd.array(["a", "b"], dtype="string"),
                       "b": pd.array([True, None], dtype="boolean"), "c": pd.array([True, False], dtype="boolean"),
                       "i": pd.array([1, None], dtype="Int64"), "j": pd.array([1, 2], dtype="Int64"),
                       "f": [0.5, np.nan]})
    out = api._as_read(df)
    assert out["s"].dtype == object and out["s"][0] == "a" and isinstance(out["s"][1], float) and np.isnan(out["s"][1])
    assert out["t"].dtype == object and list(out["t"]) == ["a", "b"]
    assert out["b"].dtype == np.float64 and out["b"][0] == 1.0 and np.isnan(out["b"][1])
    assert out["c"].dtype == np.bool_ and list(out["c"]) == [True, False]
    assert out["i"].dtype == np.float64 and out["i"][0] == 1.0 and np.isnan(out["i"][1])
    assert out["j"].dtype == np.int64 and list(out["j"]) == [1, 2]
    assert out["f"].dtype == np.float64 and out["f"][0] == 0.5
    assert isinstance(df["s"].dtype, pd.StringDtype) and isinstance(df["i"].dtype, pd.Int64Dtype)   # untouched


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------

def _dpi(png: Path) -> float:
    """The resolution a PNG file records (its pHYs chunk, pixels per metre), in dots per inch."""
    data = png.read_bytes()
    i = 8
    while i < len(data):
        (n,), kind = struct.unpack(">I", data[i:i + 4]), data[i + 4:i + 8]
        if kind == b"pHYs":
            return struct.unpack(">I", data[i + 8:i + 12])[0] * 0.0254           # rounded to whole pixels/m
        i += 12 + n
    raise AssertionError(f"{png.name}: no pHYs chunk")


def test_write_files_writes_every_table_the_scenario_and_the_report(tmp_path):
    results = _results()
    for r in results:                       # b1-static's rows stand for an mpc-2's: the window figure is drawn
        for name in ("trajectories", "per_slot", "runs", "timing", "constraints"):
            getattr(r, name)["method"] = getattr(r, name)["method"].replace("b1-static", "mpc-2")
    c = Comparison.from_results(SC, Settings(methods=("rhao", "mpc-2"), seed=4), results,
                                "compare --seed 4", 2.0, {"executor": "local", "executor_workers": 1})
    c.write_files(tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    figures = ["rho.png", "pos_bound.png", "battery.png", "gap.png", "replicas.png", "paths.png", "gap_vs_window.png"]
    assert names == sorted([*(f"{n}.csv" for n in schema.FILES), "scenario.toml", "datapackage.json", "report.md",
                            *figures])
    for name in figures:
        assert _dpi(tmp_path / name) == pytest.approx(110 if name == "paths.png" else 120, abs=0.05), name
    doc = tomllib.loads((tmp_path / "scenario.toml").read_text())
    F, Q, J0 = model.dynamics(SC)
    assert doc["derived"]["state_order"] == "x, y, z, vx, vy, vz"
    np.testing.assert_array_equal(doc["derived"]["F"], F)
    np.testing.assert_array_equal(doc["derived"]["F"], np.block([[np.eye(3), SC.tau * np.eye(3)],
                                                                 [np.zeros((3, 3)), np.eye(3)]]))
    np.testing.assert_array_equal(doc["derived"]["Q"], Q)
    np.testing.assert_array_equal(doc["derived"]["J0"], J0)
    exp = doc["experiment"]
    assert (exp["seed"], exp["runs"], exp["horizon"]) == (4, 2, 2)
    assert exp["methods"] == ["rhao", "mpc-2"] and exp["executor"] == "local" and exp["executor_workers"] == 1
    assert exp["code_version"] == provenance.code_version()
    assert doc["horizon"] == 2 and doc["fleet"]["n_muav"] == SC.n
    for name in schema.FILES:
        back = pd.read_csv(tmp_path / f"{name}.csv")
        assert list(back.columns) == list(c.tables[name].columns) and len(back) == len(c.tables[name]), name
    runs = pd.read_csv(tmp_path / "runs.csv")
    np.testing.assert_array_equal(runs["mean_rho"], c.runs()["mean_rho"])
    assert (tmp_path / "datapackage.json").read_text() == json.dumps(schema.datapackage(), indent=2) + "\n"
    report = (tmp_path / "report.md").read_text()
    assert report == c.report() and "compare --seed 4" in report


def test_write_replaces_only_its_own_folder_and_cleans_up_a_failure(tmp_path, monkeypatch):
    c = run_comparison(horizon=1, runs=1, **TINY)
    out = tmp_path / "deep" / "out"
    assert c.write(out) == out.resolve()
    assert (out / outputs.MARKER).is_file() and (out / "runs.csv").is_file()
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"]
    (out / "runs.csv").write_text("old")
    with pytest.raises(UsageError, match=r"runs.csv \(changed since rhao-bench wrote it\)"):
        c.write(out)                                                 # one of ours, edited since: not replaced
    assert (out / "runs.csv").read_text() == "old"
    (out / "runs.csv").unlink()
    assert c.write(str(out)) == out.resolve()                        # ours: replaced as a whole
    assert (out / "runs.csv").read_text() != "old" and sorted(p.name for p in out.parent.iterdir()) == ["out"]

    def boom(self, folder):
        (folder / "half.csv").write_text("x")
        raise RuntimeError("disk full")
    monkeypatch.setattr(Comparison, "write_files", boom)
    before = (out / "runs.csv").read_text()
    with pytest.raises(RuntimeError, match="disk full"):
        c.write(out)
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"] and (out / "runs.csv").read_text() == before

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    with pytest.raises(UsageError) as info:
        c.write(mine)
    assert str(info.value).startswith(f"folder {mine}: ") and "not an output folder of this version" in str(info.value)
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


def test_run_comparison_runs_every_task_in_run_order(monkeypatch):
    seen = {}

    def fake(tasks, jobs=1, **kw):
        seen["tasks"], seen["jobs"] = tasks, jobs
        return [run_task(t) for t in tasks]
    monkeypatch.setattr(experiment, "run_tasks", fake)
    c = run_comparison(Scenario().replace(horizon=1, runs=3), seed=2, **TINY)
    assert [t.run for t in seen["tasks"]] == [0, 1, 2] and seen["jobs"] == 1
    assert all(t == Task(c.scenario, t.run, Settings(seed=2, methods=("b1-static",), ocp="none", bound=False))
               for t in seen["tasks"])
    assert list(c.runs()["run"]) == [0] * 4 + [1] * 4 + [2] * 4 and isinstance(c.tables["summary"], pd.DataFrame)
    assert tables.summary(c.runs(), ["b1-static"])["mean_rho"].iloc[0] == pytest.approx(c.runs()["mean_rho"].mean())
    c = run_comparison(Scenario().replace(horizon=1, runs=1), jobs=2, **TINY)
    assert seen["jobs"] == 2 and c.settings == Settings(**TINY)        # the processes change no result


def test_the_figures_follow_the_methods_order():
    c = Comparison.from_results(SC, Settings(methods=("rhao", "b1-static")), _results(), "c", 0.0)
    c.tables["summary"] = c.tables["summary"].iloc[::-1].reset_index(drop=True)
    order = ["ocp-rounded", "ocp-fixed", "ocp-relaxed", "b1-static", "rhao"]
    assert c.methods == order
    figs = c.figures()
    assert sorted(figs) == ["battery", "gap", "paths", "pos_bound", "replicas", "rho"]
    drawn = ["b1-static", "rhao", "reference"]   # the methods in order, then the reference
    assert [ax.get_title() for ax in figs["paths"].axes][:3] == drawn          # one panel per method
    assert [ax.get_title().split(":")[0] for ax in figs["battery"].axes][:3] == drawn
