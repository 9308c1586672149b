"""The Python way in: `run_comparison` runs a comparison and returns a `Comparison`.

    >>> from compare import run_comparison
    >>> c = run_comparison(horizon=10, runs=2, methods="rhao,b1-static", ocp="fixed")
    >>> c.summary()[["method", "mean_rho", "gap", "gap_to_bound"]]      # a pandas DataFrame
    >>> fig = c.figures()["gap"]                                         # a matplotlib Figure
    >>> c.write("results/mine")                                          # the files `compare` writes

The command line (`compare`, `rhao-bench`, ``python -m compare``) is a thin layer over the same objects:
it adds the checkpoints, ``--resume`` and the progress bar (`compare.cli`).  Every keyword of
`run_comparison` is a `compare` option with the same name, default and check (`compare.options`).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ocp import Scenario, load_scenario, model
from ocp.scenario import scenario_to_dict
from rhao import method_name
from rhao.mpc import parse_window

from . import engine, experiment, plots, report, schema, tables, tomlio
from .engine import UsageError, experiment_record, package_versions
from .experiment import RunResult
from .options import apply_config_settings, check, common_parser

OCP_ROWS = tuple(f"ocp-{m}" for m in ("relaxed", "fixed", "rounded"))
_CLI_ONLY = ("config", "quiet", "yes", "scheduler", "worker_timeout")   # the API takes a scenario and runs locally
_NOT_OPTIONS = (*_CLI_ONLY, "horizon", "runs")                           # recorded in the scenario instead


@dataclass
class Comparison:
    """The outcome of a comparison: its scenario, settings and every table, figure and report.

    Build one with `run_comparison` (or `Comparison.from_results`).  The tables are pandas DataFrames with
    the columns, units and meanings of docs/outputs.md (the same schema writes ``datapackage.json``).
    """
    scenario: Scenario
    settings: dict                     # the options of `run_comparison`, as `compare` records them
    command: str                       # how to reproduce it from the shell
    wall_time: float                   # s
    tables: dict[str, pd.DataFrame] = field(repr=False)
    executor: dict | None = None       # what ran the runs (`compare.engine.Backend.record`), for scenario.toml

    @classmethod
    def from_results(cls, sc: Scenario, settings: dict, results: list[RunResult], command: str,
                     wall_time: float, executor: dict | None = None) -> Comparison:
        order = [method_name(m) for m in settings["methods"]] + list(OCP_ROWS)

        def gather(name: str) -> pd.DataFrame:
            return tables.sort_runs(pd.concat([getattr(r, name) for r in results], ignore_index=True), order)

        raw = {name: gather(name) for name in ("per_slot", "runs", "constraints", "timing")}
        raw["runs"] = tables.sort_runs(tables.add_gaps(raw["runs"]), order)
        order = [m for m in order if m in set(raw["runs"]["method"])]
        raw["summary"] = tables.summary(raw["runs"], order)
        raw.update(tables.split_trajectories(gather("trajectories")))
        return cls(sc, dict(settings), command, wall_time, {n: schema.conform(n, raw[n]) for n in schema.FILES},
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
        """One row per method over runs: means with 95 % paired bootstrap intervals (docs/outputs.md)."""
        return self.table("summary")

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
        engine.check_output_folder(out, "folder")
        out.parent.mkdir(parents=True, exist_ok=True)
        output = engine.OutputFolder(out)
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
        doc["experiment"] = {"seed": self.settings["seed"], "runs": sc.runs, "horizon": sc.horizon,
                             **experiment_record(argparse.Namespace(**self.settings), self.executor)}
        (folder / "scenario.toml").write_text(tomlio.dumps(doc))
        for name in schema.FILES:
            engine.write_csv(self.tables[name], folder / f"{name}.csv")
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


def settings_of(args) -> dict:
    """The options a comparison records (`Comparison.settings`) from parsed `compare` arguments."""
    return {k: getattr(args, k) for k in _options() if k not in _NOT_OPTIONS}


def _options() -> dict:
    """Every common option's destination and default."""
    return {a.dest: a.default for a in common_parser()._actions if a.dest != "help"}


def run_comparison(scenario: Scenario | str | Path | None = None, *, jobs: int = 1, **options) -> Comparison:
    """Run a comparison and return it.

    Parameters
    ----------
    scenario : Scenario, str, Path or None
        The scenario, a TOML file of overrides (as ``compare --config``), or None for the defaults.
    jobs : int
        Worker processes (results identical to ``jobs=1``).
    **options
        Any `compare` option by its Python name, e.g. ``horizon=60, runs=10, seed=0,
        methods="rhao,rhao-mm,mypkg.mymod:MyPolicy"`` (or a list), ``ocp="both"``, ``bound=True``,
        ``ocp_starts=4``, ``ocp_gap_tol=0.02``, ``information="clairvoyant"``, ``ocp_time_limit=60.0``,
        ``ocp_max_iter=3000``.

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
    known = _options()
    unknown = sorted(set(options) - set(known) | set(options) & set(_CLI_ONLY))
    if unknown:
        allowed = sorted(set(known) - {*_CLI_ONLY, "jobs"})
        raise TypeError(f"run_comparison() got an unexpected keyword '{unknown[0]}'; allowed: {', '.join(allowed)}")
    args = argparse.Namespace(**(known | options | {"jobs": jobs}))
    if isinstance(args.methods, list | tuple):
        args.methods = ",".join(args.methods)
    plugins = None
    if isinstance(scenario, Scenario):
        base = scenario
    else:
        args.config = None if scenario is None else Path(scenario)
        base = load_scenario(args.config)
        plugins = apply_config_settings(args, set(options))   # an output's scenario.toml: its experiment's settings
    source, args.config = f"config {scenario}", None
    sc = check(args, plugins, source)            # validates every option; the defaults' scenario is replaced:
    sc = base.replace(**{k: v for k, v in (("horizon", args.horizon), ("runs", args.runs)) if v is not None})
    start = time.perf_counter()
    tasks = [experiment.task_of(args, sc, r) for r in range(sc.runs)]
    results = experiment.run_tasks(tasks, jobs=args.jobs)
    settings = settings_of(args)
    return Comparison.from_results(sc, settings, results, _command(settings, sc), time.perf_counter() - start)


def _command(settings: dict, sc: Scenario) -> str:
    """The `compare` command line with the same settings; a scenario other than the defaults is read back from
    the output folder's ``scenario.toml`` (`Comparison.write` writes it)."""
    defaults = _options()
    parts = [f"--horizon {sc.horizon}", f"--runs {sc.runs}"]
    if sc != Scenario().replace(horizon=sc.horizon, runs=sc.runs):
        parts.insert(0, "--config scenario.toml")      # the output folder's own file holds every field
    for key, value in settings.items():
        if key == "methods":
            value = ",".join(value)
            if value == defaults["methods"]:
                continue
        elif value == defaults.get(key):
            continue
        flag = "--" + key.replace("_", "-")
        parts.append((flag if value else f"--no-{flag[2:]}") if isinstance(value, bool) else f"{flag} {value}")
    return "compare " + " ".join(parts)


__all__ = ["Comparison", "UsageError", "run_comparison"]
