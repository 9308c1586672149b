"""`compare.schema` (columns, types, the data package) and `compare.validate`'s limits, checked against
counts and messages written out here; no comparison is run."""

import numpy as np
import pandas as pd
import pytest

from compare import schema, validate
from compare.errors import UsageError
from compare.tables import FEASIBLE_ONLY, SUMMARY_MEANS
from ocp import Scenario


def test_conform_orders_types_and_refuses_unknown_columns():
    df = pd.DataFrame({"wall_time": [0.5, 1.5], "run": [1, 0], "method": ["rhao", "b1-static"]})
    out = schema.conform("timing", df)
    assert list(out.columns) == ["method", "run", "wall_time"]
    assert [str(t) for t in out.dtypes] == ["string", "Int64", "float64"]
    assert out["run"].tolist() == [1, 0]
    with pytest.raises(ValueError, match=r"timing: columns \['extra'\] are not in compare.schema"):
        schema.conform("timing", df.assign(extra=1))
    missing = schema.conform("per_slot", pd.DataFrame({"method": ["x"], "run": [0], "slot": [1], "rho": [2.0]}))
    assert list(missing.columns) == ["method", "run", "slot", "rho", "pos_bound", "min_muav_battery",
                                     "min_cuav_battery"] and np.isnan(missing["pos_bound"].iloc[0])


def test_summary_fields_follow_the_means_with_their_intervals_and_units():
    names = [f.name for f in schema.TABLES["summary"][1]]
    rates = [f"{k}_{c}" for k in ("feasible", "dry") for c in ("trajectories", "rate", "rate_ci_low", "rate_ci_high")]
    expected = ["method", "runs", "trajectories"] \
        + [c for col in SUMMARY_MEANS for c in (col, f"{col}_ci_low", f"{col}_ci_high")] + rates \
        + ["infeasible_trajectories", "replica_spread", "replica_spread_max", "runs_flipping", "runs_with_bound",
           "min_muav_battery", "trajectories_beating_reference", "iterations"]
    assert names == expected
    units = {f.name: f.unit for f in schema.TABLES["summary"][1]}
    runs_units = {f.name: f.unit for f in schema.TABLES["runs"][1]}
    for col in SUMMARY_MEANS:
        assert units[col] == units[f"{col}_ci_low"] == units[f"{col}_ci_high"] == runs_units[col]
    assert units["gap"] == "1" and units["min_muav_battery"] == "J" and units["mean_rho"] == schema.RHO_UNIT


def test_the_data_package_describes_every_file():
    pkg = schema.datapackage()
    assert pkg["profile"] == "tabular-data-package"
    assert [r["path"] for r in pkg["resources"]] == [f"{n}.csv" for n in schema.FILES]
    per_slot = next(r for r in pkg["resources"] if r["path"] == "per_slot.csv")
    assert per_slot["name"] == "per-slot" and per_slot["schema"]["missingValues"] == [""]
    fields = {f["name"]: f for f in per_slot["schema"]["fields"]}
    assert fields["pos_bound"] == {"name": "pos_bound", "type": "number", "unit": "m",
                                   "description": schema.TABLES["per_slot"][1][4].description}
    assert "unit" not in fields["method"] and fields["slot"]["type"] == "integer"
    assert [r["path"] for r in schema.datapackage(("runs",))["resources"]] == ["runs.csv"]


def test_integer_option_names_the_flag_range_and_reason():
    validate.integer_option("--jobs", 1, 1, 4)
    validate.integer_option("--jobs", 4, 1, 4)
    with pytest.raises(UsageError) as e:
        validate.integer_option("--jobs", 5, 1, 4)
    assert str(e.value) == "--jobs = 5: allowed an integer from 1 to 4"
    with pytest.raises(UsageError) as e:
        validate.integer_option("--seed", 0, 1, 4, "a reason")
    assert str(e.value) == "--seed = 0: allowed an integer from 1 to 4 (a reason)"


def test_work_size_counts():
    w = validate.work_size([10, 20], [3, 5], [2], others=3, runs=4, methods=6, ocp=True)
    assert w.tasks == 2 * 2 * 1 * 3 * 4
    assert w.slots == 30 * 2 * 1 * 12
    assert w.agent_slots == ((3 + 5) * 1 + 2 * 2) * 30 * 12         # sum over the grid of (N + M) T
    assert w.variables == 20 * (4 * 5 + 3 * 2 + 2 * 5 * 2 + 21) and w.methods == 6
    assert validate.work_size([10], [3], [2], 1, 1, 6, ocp=False).variables == 0
    assert w.text() == (f"48 tasks x 6 methods, {w.slots:,} slots, {w.agent_slots:,} agent-slots (N + M) T; about "
                        f"{w.variables:,} variables per OCP solve")
    sc = Scenario().replace(horizon=7, runs=3)
    s = validate.scenario_work(sc, 2, False)
    assert (s.tasks, s.slots, s.agent_slots, s.variables) == (3, 21, 5 * 21, 0)
    g = validate.grid_work(sc, {"fleet.n_muav": [2, 4], "energy.b_trig": [1.0, 2.0, 3.0], "horizon": [5, "x"]},
                           1, False)
    assert g.tasks == 2 * 3 * 3 and g.slots == 5 * 2 * 9 and g.agent_slots == (2 + 4 + 2 * 2) * 5 * 9
    c = validate.grid_work(sc, {"fleet.n_cuav": [0, 1, 3]}, 1, False)
    assert c.tasks == 3 * 3 and c.agent_slots == (3 * 3 + (0 + 1 + 3)) * 7 * 3


def test_confirm_work_thresholds():
    def size(agent_slots):
        return validate.WorkSize(1, 1, agent_slots, 0, 1)
    assert validate.confirm_work(size(validate.WORK_NOTICE), False, "compare") == ""
    line = validate.confirm_work(size(validate.WORK_NOTICE + 1), False, "compare")
    assert line.startswith("compare: work: 1 tasks x 1 methods")
    assert validate.confirm_work(size(validate.WORK_CONFIRM), False, "compare")
    with pytest.raises(UsageError, match="add --yes"):
        validate.confirm_work(size(validate.WORK_CONFIRM + 1), False, "compare")
    assert validate.confirm_work(size(validate.WORK_CONFIRM + 1), True, "sweep").startswith("sweep: work:")


@pytest.mark.parametrize("address", ["tcp://10.0.0.5:8786", "10.0.0.5:8786", "localhost:8786", "tls://h:1",
                                     "inproc://x", "ws://h:80/"])
def test_scheduler_addresses_accepted(address):
    validate.scheduler_address(address)


REFUSED = [("", "empty"), ("a b", "white space"), ("ftp://h:1", "unknown protocol 'ftp'"),
           ("inproc://", "no address after inproc://"), ("tcp://h:99999", "not an address"),
           ("tcp://h:1/path", "expected HOST[:PORT]"), ("tcp://u@h:1", "HOST[:PORT]"), ("tcp://:1", "HOST[:PORT]"),
           ("tcp://h:1?x=1", "HOST[:PORT]"), ("tcp://h:1#f", "HOST[:PORT]"), ("tls://h://x", "not an address"),
           ("garbage", "no port"), ("tcp://localhost", "no port")]     # Dask would fail on it after a 40 s wait


@pytest.mark.parametrize("address, why", REFUSED)
def test_scheduler_addresses_refused(address, why):
    with pytest.raises(UsageError) as e:
        validate.scheduler_address(address)
    assert str(e.value).startswith(f"--scheduler '{address}': ") and why in str(e.value)
    assert "allowed an address such as tcp://10.0.0.5:8786" in str(e.value)


def test_output_folder_limits(tmp_path):
    assert validate.output_folder(tmp_path / "new", "--out") == (tmp_path / "new").resolve()
    with pytest.raises(UsageError, match="is the root folder"):
        validate.output_folder(type(tmp_path)("/"), "--out")
    (tmp_path / "file").write_text("x")
    with pytest.raises(UsageError, match="is a file; allowed a folder inside a folder"):
        validate.output_folder(tmp_path / "file" / "out", "--out")
    with pytest.raises(UsageError, match="bytes; allowed at most 239 for the output folder"):
        validate.output_folder(tmp_path / ("a" * 250), "--out")
    with pytest.raises(UsageError, match="allowed well below the filesystem's 4096"):
        validate.output_folder(tmp_path.joinpath(*["b" * 200] * 21), "--out")


def test_summary_fields_built_by_hand():
    """`_summary_fields` called here (not only at import): every field's type and unit; the gaps' means say they
    are over feasible trajectories."""
    runs = {f.name: f for f in schema.TABLES["runs"][1]}
    built = {f.name: f for f in schema._summary_fields()}
    assert list(built) == [f.name for f in schema.TABLES["summary"][1]]
    for col in SUMMARY_MEANS:
        for name in (col, f"{col}_ci_low", f"{col}_ci_high"):
            assert (built[name].type, built[name].unit) == ("number", runs[col].unit), name
        assert ("feasible trajectories" in built[col].description) == (col in FEASIBLE_ONLY), col
    for name in ("runs", "trajectories", "feasible_trajectories", "dry_trajectories", "infeasible_trajectories",
                 "runs_flipping", "runs_with_bound", "trajectories_beating_reference"):
        assert (built[name].type, built[name].unit) == ("integer", ""), name
    for name in ("feasible_rate", "feasible_rate_ci_low", "dry_rate_ci_high", "replica_spread", "replica_spread_max"):
        assert (built[name].type, built[name].unit) == ("number", "1"), name
    assert (built["min_muav_battery"].unit, built["iterations"].type) == ("J", "number")


def test_the_data_package_descriptor_in_full():
    pkg = schema.datapackage(("timing",))
    assert pkg == {
        "profile": "tabular-data-package", "name": "rhao-bench-comparison",
        "title": "A rhao-bench comparison: RHAO, its variants, B1-B4 and the whole-horizon reference",
        "licenses": [{"name": "MIT", "path": "https://opensource.org/licenses/MIT"}],
        "resources": [{
            "name": "timing", "path": "timing.csv", "profile": "tabular-data-resource", "format": "csv",
            "mediatype": "text/csv", "encoding": "utf-8",
            "description": ("Wall time per (method, run); machine-dependent, so apart from the byte-reproducible "
                            "tables."),
            "schema": {"missingValues": [""], "fields": [
                {"name": "method", "type": "string",
                 "description": "a method, an OCP row, or lower-bound (the certified bound's solve)"},
                {"name": "run", "type": "integer",
                 "description": "the Monte-Carlo realisation r (common to every method; seeded by [seed, r])"},
                {"name": "wall_time", "type": "number", "unit": "s",
                 "description": "wall time of the method on the run"},
            ]}}]}
    assert [r["name"] for r in schema.datapackage()["resources"]] == ["target", "muavs", "cuavs", "per-slot", "runs",
                                                                     "constraints", "summary", "timing"]


def test_markdown_quotes_every_field():
    assert schema.markdown("timing") == (
        "| column | type | unit | meaning |\n|---|---|---|---|\n"
        "| `method` | string |  | a method, an OCP row, or lower-bound (the certified bound's solve) |\n"
        "| `run` | integer |  | the Monte-Carlo realisation r (common to every method; seeded by [seed, r]) |\n"
        "| `wall_time` | number | s | wall time of the method on the run |")


def test_conform_types_booleans_and_text_with_missing_cells():
    df = pd.DataFrame({"method": ["a", None], "run": [0, 1], "feasible": [True, None], "mean_rho": [1, 2]})
    out = schema.conform("runs", df)
    assert str(out["feasible"].dtype) == "boolean" and out["feasible"].isna().tolist() == [False, True]
    assert str(out["method"].dtype) == "string" and out["method"].isna().tolist() == [False, True]
    assert str(out["mean_rho"].dtype) == "float64" and str(out["depleted_muav"].dtype) == "Int64"
    assert list(out.columns) == [f.name for f in schema.TABLES["runs"][1]]


def test_the_docs_select_only_columns_the_tables_have():
    """Every `c.summary()[[...]]`-style selection in the README and docs/ names columns of that table's schema
    (a renamed column would otherwise leave the quickstart raising KeyError)."""
    import re
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    pattern = re.compile(r"\.(summary|runs|per_slot)\(\)\[\[([^\]]*)\]\]")
    found = 0
    for page in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        for table, columns in pattern.findall(page.read_text()):
            names = {f.name for f in schema.TABLES[table][1]}
            missing = set(re.findall(r'"([^"]+)"', columns)) - names
            assert not missing, f"{page.name}: {table}() has no column {sorted(missing)}"
            found += 1
    assert found >= 2
