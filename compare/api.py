"""The Python way in: `run_comparison` runs a comparison and returns a `Comparison`.

    >>> from compare import run_comparison
    >>> c = run_comparison(horizon=10, runs=2, methods="rhao,b1-static", ocp="fixed")
    >>> c.summary()[["method", "mean_rho", "gap", "gap_to_bound"]]      # a pandas DataFrame
    >>> fig = c.figures()["gap"]                                         # a matplotlib Figure
    >>> c.write("results/mine")                                          # the files `compare` writes

The command line (`compare`, `rhao-bench`, ``python -m compare``) is a thin layer over the same objects:
it adds the checkpoints, ``--resume`` and the progress line (`compare.cli`).  Both are built on the same
settings object, `compare.settings.Settings`: every keyword of `run_comparison` is one of its fields, and so a
`compare` option with the same name, default and check.

Units: the tables hold fractions where docs/outputs.md says so (``gap``, ``gap_to_bound``, ``feasible_rate``:
0.05 is 5 %); the terminal summary of `compare` prints the same numbers in %, and its header says so.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ocp import Scenario, model
from ocp.scenario import scenario_to_dict
from rhao.mpc import parse_window

from . import experiment, plots, report, schema, tables, tomlio
from .csvio import write_csv
from .errors import UsageError
from .experiment import RunResult
from .outputs import OutputFolder, check_output_folder
from .provenance import experiment_record, package_versions
from .settings import ALL_REFERENCE_ROWS, Execution, Selection, Settings, check_environment


@dataclass
class Comparison:
    """The outcome of a comparison: its scenario, settings and every table, figure and report.

    Build one with `run_comparison` (or `Comparison.from_results`).  The tables are pandas DataFrames with
    the columns, units and meanings of docs/outputs.md (the same schema writes ``datapackage.json``).
    """
    scenario: Scenario
    settings: Settings                 # what the results depend on (`compare.settings.Settings`)
    command: str                       # how to reproduce it from the shell
    wall_time: float                   # s
    tables: dict[str, pd.DataFrame] = field(repr=False)
    executor: dict | None = None       # what ran the runs (`compare.executors.Backend.record`), for scenario.toml

    @classmethod
    def from_results(cls, sc: Scenario, settings: Settings, results: list[RunResult], command: str,
                     wall_time: float, executor: dict | None = None) -> Comparison:
        order = settings.method_rows() + list(ALL_REFERENCE_ROWS)

        def gather(name: str) -> pd.DataFrame:
            return tables.sort_runs(pd.concat([getattr(r, name) for r in results], ignore_index=True), order)

        raw = {name: gather(name) for name in ("per_slot", "runs", "constraints", "timing")}
        raw["runs"] = tables.sort_runs(tables.add_gaps(raw["runs"]), order)
        order = [m for m in order if m in set(raw["runs"]["method"])]
        raw["summary"] = tables.summary(raw["runs"], order)
        raw.update(tables.split_trajectories(gather("trajectories")))
        return cls(sc, settings, command, wall_time, {n: schema.conform(n, raw[n]) for n in schema.FILES},
                   executor)

    # -- tables ---------------------------------------------------------------------------------------------
    @property
    def methods(self) -> list[str]:
        """The methods in table order: the closed-loop ones as given, then the OCP rows."""
        return list(self.tables["summary"]["method"])

    def table(self, name: str) -> pd.DataFrame:
        """A copy of the table written as ``name.csv``: one of `compare.schema.FILES` (columns, units and
        meanings in docs/outputs.md)."""
        return self.tables[name].copy()

    def summary(self) -> pd.DataFrame:
        """One row per method over runs: means with 95 % paired bootstrap intervals (docs/outputs.md).  Gaps and
        rates are fractions (0.05 is 5 %), as `units` says; the terminal summary prints them in %."""
        return self.table("summary")

    @staticmethod
    def units(name: str) -> dict[str, str]:
        """Each column's unit in the table `name` (`compare.schema`; "1" for a fraction, "" for a name or a
        count), the same for every comparison."""
        return {f.name: f.unit for f in schema.TABLES[name][1]}

    def runs(self) -> pd.DataFrame:
        """One row per (method, run): scores, gaps, the bracket, feasibility, solver status."""
        return self.table("runs")

    def per_slot(self) -> pd.DataFrame:
        """One row per (method, run, slot): rho_t, the position bound, the lowest battery of each tier."""
        return self.table("per_slot")

    # -- figures and report ----------------------------------------------------------------------------------
    def figures(self) -> dict:
        """The figures by name (``"rho"``, ``"gap"``, ``"battery"``, ``"paths"``, ...) as matplotlib Figures;
        nothing is written and no backend is chosen (docs/outputs.md, "Figures")."""
        t = {name: _as_read(df) for name, df in self.tables.items()}
        windows = {m: w for m in self.methods if (w := parse_window(m))}
        drawn = plots.figures(t["per_slot"], t["runs"], tables.join_trajectories(t), self.scenario, self.methods,
                              windows)
        return {name.removesuffix(".png"): fig for name, fig in drawn.items()}

    def report(self) -> str:
        """The Markdown report (``report.md``)."""
        return report.report_markdown(self.scenario, self.tables, self.command, self.wall_time, package_versions())

    # -- files -----------------------------------------------------------------------------------------------
    def write(self, folder: str | Path) -> Path:
        """Write every output file into `folder`, as `compare --out folder` does, and return its path.

        `folder` must be new, empty, or an output folder of rhao-bench (replaced as a whole); anything else
        raises `UsageError` and nothing is changed.  The files are written aside and moved into place only
        when complete.
        """
        out = Path(folder)
        check_output_folder(out, "folder")
        out.parent.mkdir(parents=True, exist_ok=True)
        output = OutputFolder(out)
        try:
            self.write_files(output.folder)
            output.commit()
        finally:
            output.discard()
        return out.resolve()

    def write_files(self, folder: Path) -> None:
        """Write the files into an existing folder (the caller owns the folder's safety: `write`, `compare`)."""
        sc = self.scenario
        F, Q, J0 = model.dynamics(sc)
        doc = scenario_to_dict(sc)
        doc["derived"] = {"state_order": "x, y, z, vx, vy, vz", "F": F.tolist(), "Q": Q.tolist(), "J0": J0.tolist()}
        doc["experiment"] = {"runs": sc.runs, "horizon": sc.horizon, **experiment_record(self.settings, self.executor)}
        (folder / "scenario.toml").write_text(tomlio.dumps(doc))
        for name in schema.FILES:
            write_csv(self.tables[name], folder / f"{name}.csv")
        (folder / "datapackage.json").write_text(json.dumps(schema.datapackage(), indent=2) + "\n")
        for name, fig in self.figures().items():
            plots.save(fig, folder / f"{name}.png", plots.DPI.get(f"{name}.png", 120))
        (folder / "report.md").write_text(self.report())


def _as_read(df: pd.DataFrame) -> pd.DataFrame:
    """`df` with the numpy dtypes `pandas.read_csv` gives its CSV (the figures are drawn from the files' tables:
    NaN, not NA, for an empty cell)."""
    out = df.copy()
    for col in out.columns:
        kind = out[col].dtype
        if isinstance(kind, pd.StringDtype):
            out[col] = out[col].astype(object).where(out[col].notna(), np.nan)
        elif isinstance(kind, pd.BooleanDtype | pd.Int64Dtype):
            out[col] = out[col].to_numpy(float if out[col].isna().any() else
                                         (bool if isinstance(kind, pd.BooleanDtype) else "int64"), na_value=np.nan)
    return out


def run_comparison(scenario: Scenario | str | Path | None = None, *, settings: Settings | None = None, jobs: int = 1,
                   horizon: int | None = None, runs: int | None = None, **changes) -> Comparison:
    """Run a comparison and return it.

    Parameters
    ----------
    scenario : Scenario, str, Path or None
        The scenario, a TOML file of overrides (as ``compare --config``), or None for the defaults.
    settings : Settings, optional
        What the results depend on (`compare.settings.Settings`; default: the defaults, as `compare`'s).
    jobs : int
        Worker processes (results identical to ``jobs=1``).
    horizon, runs : int, optional
        The scenario's horizon and number of runs, as ``compare --horizon --runs``.
    **changes
        Fields of `Settings` to change, by name, e.g. ``seed=0, methods="rhao,rhao-ls,mypkg.mymod:MyPolicy"``
        (or a list), ``ocp="both"`` (or ``OCPChoice.BOTH``), ``bound=True``, ``ocp_starts=4``,
        ``ocp_gap_tol=0.02``, ``information="clairvoyant"``, ``ocp_time_limit=60.0``, ``ocp_max_iter=3000``.

    A `scenario` file that is an output's ``scenario.toml`` also gives the settings of its ``[experiment]``
    table that are not passed here (as ``compare --config``), so the comparison is rerun.

    Raises
    ------
    TypeError
        An unknown keyword.
    UsageError
        A value of the wrong type or outside its range, e.g. ``ocp="bogus"``, ``ocp_starts=2.5``,
        ``bound="no"``: the command line's one-line message.  It is a `ValueError`, raised before any work.
    ScenarioError
        A scenario file that cannot be read or a field out of range (also a `ValueError`).
    """
    from .command import fresh_settings
    from .parser import Parsed

    names = {f.name for f in dataclasses.fields(Settings)}
    unknown = sorted(set(changes) - names)
    if unknown:
        raise TypeError(f"run_comparison() got an unexpected keyword '{unknown[0]}'; allowed: "
                        f"{', '.join(sorted(names | {'settings', 'jobs', 'horizon', 'runs'}))}")
    if settings is not None and not isinstance(settings, Settings):
        raise TypeError(f"run_comparison(settings=...): a compare.settings.Settings, not {type(settings).__name__}")
    base = settings or Settings()
    config = None if scenario is None or isinstance(scenario, Scenario) else Path(scenario)
    selection = Selection(config=config, horizon=horizon, runs=runs)
    if settings is None:                          # an output's scenario.toml: its experiment's settings
        settings = fresh_settings(Parsed("compare", changes, []), config)
    else:
        settings = base.replace(**changes)
        settings.resolve_methods()
    Execution(jobs=jobs)                           # the same check as --jobs
    check_environment()
    sc = selection.scenario(scenario if isinstance(scenario, Scenario) else None)
    start = time.perf_counter()
    tasks = [experiment.Task(sc, r, settings) for r in range(sc.runs)]
    results = experiment.run_tasks(tasks, jobs=jobs)
    return Comparison.from_results(sc, settings, results, command_line(settings, sc), time.perf_counter() - start)


def command_line(settings: Settings, sc: Scenario) -> str:
    """The `compare` command line with the same settings; a scenario other than the defaults is read back from
    the output folder's ``scenario.toml`` (`Comparison.write` writes it)."""
    from .settings import flag

    defaults = Settings().record()
    parts = [f"--horizon {sc.horizon}", f"--runs {sc.runs}"]
    if sc != Scenario().replace(horizon=sc.horizon, runs=sc.runs):
        parts.insert(0, "--config scenario.toml")      # the output folder's own file holds every field
    for key, value in settings.record().items():
        if value == defaults[key]:
            continue
        if key == "methods":
            value = ",".join(value)
        name = flag(key)
        parts.append((name if value else f"--no-{name[2:]}") if isinstance(value, bool) else f"{name} {value}")
    return "compare " + " ".join(parts)


__all__ = ["Comparison", "Settings", "UsageError", "run_comparison"]
