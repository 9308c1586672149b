"""`compare sweep`: the comparison over a grid of scenario fields -> sweep.csv, summaries, gap figures.

``compare sweep fleet.n_muav=2,3,4,6 --horizon 60 --runs 5 --jobs 2`` runs every (grid point, run) pair
as one task: RHAO, B1-B4 and the OCP on realisation ``SeedSequence([seed, run])`` of that point's
scenario, so every point sees the same seeds (common random numbers across points as well as across
methods).  Tasks go through the `concurrent.futures.Executor` interface: in this process (``--jobs 1``),
a local process pool (``--jobs J``) or a Dask distributed cluster (``--scheduler ADDRESS``, optional extra
``[cluster]``).  A task returns its own rows; the rows are sorted and written the same way whatever ran
them, so the CSVs are identical byte for byte across executors.

Every grid point's `Scenario` is built and validated before anything runs or is written.  Finished tasks
are checkpointed one file each in ``OUT.partial/``; ``--resume OUT`` continues an interrupted sweep.  The
final folder is written to a temporary sibling and moved into place only when complete, as `compare` does.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ocp import Scenario
from ocp.scenario import scenario_to_dict

from . import checkpoint, command, plots, runner, statistics, tables, tomlio, validate
from .command import Prepared
from .csvio import write_csv
from .errors import UsageError
from .experiment import Task, run_task
from .grid import grid_points, parse_grid
from .parser import Parsed
from .provenance import code_version, experiment_record, git_commit, plugin_sources
from .report import format_number
from .settings import ALL_REFERENCE_ROWS, Settings, first_difference

DEFAULT_OUT = Path("results/sweep")


# ---------------------------------------------------------------------------------------------
# Tasks: one (point, run) pair each
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepTask:
    """One (grid point, run) pair; picklable, so any executor can run it."""
    point: int
    values: tuple
    task: Task

    @property
    def key(self) -> tuple[int, int]:
        return self.point, self.task.run


@dataclass
class SweepResult:
    """The rows of one (point, run): one per method, with gaps to that run's reference (`tables.add_gaps`)."""
    point: int
    run: int
    rows: pd.DataFrame
    timing: pd.DataFrame

    @property
    def key(self) -> tuple[int, int]:
        return self.point, self.run


def run_sweep_task(st: SweepTask) -> SweepResult:
    """Run one (point, run) pair: `compare`'s task on that point's scenario, reduced to its per-method rows."""
    res = run_task(st.task)
    rows = tables.add_gaps(res.runs)
    # Without an OCP there is no reference: the ratio to the best method of the run stands in for the gap.
    rows["ratio_to_best"] = rows["mean_rho"] / rows["mean_rho"].min()
    rows.insert(0, "point", st.point)
    res.timing.insert(0, "point", st.point)
    return SweepResult(st.point, st.task.run, rows, res.timing)


# ---------------------------------------------------------------------------------------------
# Checkpoints: `compare.checkpoint`'s store, one entry per finished (point, run) task
# ---------------------------------------------------------------------------------------------

def sweep_key(point: int, run: int) -> str:
    return f"point{point:04d}-run{run:04d}"


def sweep_fingerprint(st: SweepTask) -> str:
    """What a checkpointed task must match to be reused: its scenario, settings, run and grid point."""
    return checkpoint.task_fingerprint(st.task, point=st.point, values=[repr(v) for v in st.values])


def save_result(store: checkpoint.Store, st: SweepTask, res: SweepResult, elapsed: float) -> None:
    """Checkpoint one finished (point, run) task with the wall time spent so far, s."""
    store.save(sweep_key(*res.key), sweep_fingerprint(st), {"rows": res.rows, "timing": res.timing}, elapsed)


def load_results(store: checkpoint.Store, tasks: list[SweepTask]) -> tuple[dict, float, dict]:
    """The reusable finished tasks {(point, run): result}, the wall time spent on them so far (s), and why
    others were not reused {(point, run): why}."""
    done, elapsed, rejected = {}, 0.0, {}
    for st in tasks:
        loaded, why = store.load(sweep_key(*st.key), sweep_fingerprint(st), ("rows", "timing"))
        if loaded is not None:
            rows = loaded.frames["rows"]
            why = checkpoint.rows_mismatch(st.task, rows) or \
                ("damaged (rows of another grid point)" if "point" not in rows or (rows["point"] != st.point).any()
                 else "")
            loaded = None if why else loaded
        if loaded is not None:
            done[st.key] = SweepResult(st.point, st.task.run, loaded.frames["rows"], loaded.frames["timing"])
            elapsed = max(elapsed, loaded.elapsed)
        elif why:
            rejected[st.key] = why
    return done, elapsed, rejected

# ---------------------------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------------------------

def sweep_tables(results: list[SweepResult], grid: dict[str, list], points: list[tuple],
                 settings: Settings) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """sweep.csv (one row per point, method, run), sweep_summary.csv (per point and method), timing."""
    order = settings.method_rows() + list(ALL_REFERENCE_ROWS)
    rank = {m: i for i, m in enumerate(order)}
    rows = pd.concat([r.rows for r in results], ignore_index=True)
    timing = pd.concat([r.timing for r in results], ignore_index=True)
    rows = rows.sort_values(["point", "method", "run", *(["replica"] if "replica" in rows else [])],
                            key=lambda c: c.map(rank) if c.name == "method" else c,
                            kind="stable").reset_index(drop=True)
    timing = timing.sort_values(["point", "method", "run"], key=lambda c: c.map(rank) if c.name == "method" else c,
                                kind="stable").reset_index(drop=True)
    for i, field in enumerate(grid):
        values = [p[i] for p in points]
        rows.insert(1 + i, field, rows["point"].map(dict(enumerate(values))))
        timing.insert(1 + i, field, timing["point"].map(dict(enumerate(values))))
    summaries = []
    for p, values in enumerate(points):
        g = rows[rows["point"] == p]
        s = tables.summary(g, [m for m in order if m in set(g["method"])])
        ratio = [statistics.mean_ci(g.loc[g["method"] == m, "ratio_to_best"], g.loc[g["method"] == m, "run"])
                 for m in s["method"]]
        s["ratio_to_best"], s["ratio_to_best_ci_low"], s["ratio_to_best_ci_high"] = (
            [r[k] for r in ratio] for k in range(3))
        # the gap's mean and interval are over the runs with a feasible reference only
        s["runs_with_reference"] = [int(g.loc[(g["method"] == m) & (g["reference"] != ""), "run"].nunique())
                                    for m in s["method"]]
        for i, field in enumerate(reversed(list(grid))):
            s.insert(0, field, values[len(grid) - 1 - i])
        s.insert(0, "point", p)
        summaries.append(s)
    return rows, pd.concat(summaries, ignore_index=True), timing


def _figure_name(field: str) -> str:
    return f"gap_vs_{field}.png"


def write_sweep_outputs(folder: Path, base: Scenario, grid: dict[str, list], points: list[tuple], settings: Settings,
                        results: list[SweepResult], executor: dict | None = None) -> pd.DataFrame:
    rows, summary, timing = sweep_tables(results, grid, points, settings)
    doc = scenario_to_dict(base)
    doc["grid"] = dict(grid)                         # dotted keys: reads back as [grid] tables of the scenario
    doc["experiment"] = {"swept_fields": list(grid), "points": len(points), "runs": base.runs,
                         **experiment_record(settings, executor)}
    (folder / "sweep.toml").write_text(tomlio.dumps(doc))
    write_csv(rows, folder / "sweep.csv")
    write_csv(summary, folder / "sweep_summary.csv")
    write_csv(timing, folder / "sweep_timing.csv")
    for field in grid:
        # the closed-loop methods: the reference's candidates have their own gaps in the CSVs only
        plots.save(plots.sweep_gap_figure(summary, field, [f for f in grid if f != field], settings.method_rows()),
                   folder / _figure_name(field))
    return summary


def summary_text(summary: pd.DataFrame, grid: dict[str, list]) -> str:
    """A plain table for the terminal: gap (or ratio to the best method) per point and method."""
    use_gap = np.isfinite(summary["gap"]).any()
    col, head = ("gap", "gap [%]") if use_gap else ("ratio_to_best", "over best [%]")
    lines = ["  ".join([*(f"{f:>14}" for f in grid), f"{'method':>15}", f"{head:>28}", "feasible", "with reference"])]
    for _, r in summary.iterrows():
        shift = 0.0 if use_gap else 1.0
        ci = [100 * (r[c] - shift) for c in (col, f"{col}_ci_low", f"{col}_ci_high")]
        fmt = format_number
        text = f"{fmt(ci[0])} [{fmt(ci[1])}, {fmt(ci[2])}]" if np.isfinite(ci[0]) else "no reference"
        lines.append("  ".join([*(f"{r[f]!s:>14}" for f in grid), f"{r['method']:>15}", f"{text:>28}",
                                f"{r['feasible_trajectories']}/{r['trajectories']}",
                                f"{r['runs_with_reference']}/{r['runs']}"]))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------

def prepare(parsed: Parsed) -> Prepared:
    """The sweep checked and ready (every grid point's Scenario built); nothing is run or written.

    ``--resume DIR`` without FIELD=... continues the interrupted sweep of DIR with its own grid, scenario and
    settings (only the resumable options may be given anew); with FIELD=... it continues that sweep only if the
    command line describes the same one, and starts it in DIR if there is none."""
    selection, execution = command.common(parsed)
    given = parsed.given
    specs = given.get("grid", [])
    out_given = given.get("out")
    store, stored = None, None
    if "resume" in given:
        resume = checkpoint.output_folder(given["resume"])
        validate.output_folder(resume, "--resume")
        if out_given is not None and out_given.resolve() != resume.resolve():
            raise UsageError(f"--out {out_given} and --resume {resume}: allowed the same folder or only one")
        out_given = resume
        partial = checkpoint.partial_folder(resume.resolve())
        if not partial.is_dir() and not specs:
            raise UsageError(f"--resume: no sweep to resume in {partial}; give the sweep's FIELD=V1,V2,... "
                             "to start one")
        if partial.is_dir():
            store = command.open_store(partial, "sweep", "--resume")
    out_given = out_given if out_given is not None else DEFAULT_OUT
    try:
        if store is not None:
            stored = checkpoint.read_task(store)
            where = str(store.folder / checkpoint.TASK_FILE)
        if stored is not None and not specs:
            command.check_scenario(selection, stored.scenario, where)
            settings = command.resumed_settings(parsed, stored, where, f"--resume {given['resume']} ({where})")
            base, grid, line = stored.scenario, stored.grid or {}, stored.command
        else:
            grid = parse_grid(specs)
            if "horizon" in grid and selection.horizon is not None:
                raise UsageError("--horizon and the sweep field 'horizon': allowed one of them")
            settings = command.fresh_settings(parsed, selection.config)
            base = selection.scenario()
            line = "compare " + " ".join(parsed.argv)
            if stored is not None:
                mine = {"base": scenario_to_dict(base), "grid": grid, **settings.record(resumable=False)}
                theirs = {"base": scenario_to_dict(stored.scenario), "grid": stored.grid,
                          **stored.settings.record(resumable=False)}
                if mine != theirs:
                    raise UsageError(f"--resume: {store.folder} is another sweep ({first_difference(mine, theirs)}); "
                                     "use the same arguments, or delete it to start over")
                line = stored.command
        validate.output_folder(out_given, "--out")
        out = out_given.resolve()
        partial = checkpoint.partial_folder(out)
        if store is None:
            command.refuse_partial(partial, out_given, "sweep", f"add --resume {out_given} to continue it")
        # the size of the work before its million scenarios are built (the grid is a full product)
        size = validate.grid_work(base, grid, len(settings.methods), bool(settings.ocp.modes))
        work = validate.confirm_work(size, execution.yes, "compare sweep")
        pts = grid_points(base, grid)
    except BaseException:
        if store is not None:
            store.close()
        raise
    points = [combo for combo, _ in pts]
    tasks = [SweepTask(p, combo, Task(sc, r, settings)) for p, (combo, sc) in enumerate(pts) for r in range(base.runs)]

    def create() -> checkpoint.Store:
        task = checkpoint.Stored(base, settings, line, git_commit(), code_version(),
                                 tuple(plugin_sources(settings.methods)), grid)
        try:
            return checkpoint.Store.create(partial, "sweep", checkpoint.task_toml(task))
        except FileExistsError:                    # another sweep started in between
            command.refuse_partial(partial, out_given, "sweep", f"add --resume {out_given} to continue it")
            raise

    def done(summary, wall) -> None:
        print(summary_text(summary, grid))
        print(f"\n{len(tasks)} tasks ({len(points)} points x {base.runs} runs) in {wall:.1f} s; results in {out}")

    job = runner.Job(
        prog="compare sweep", unit="task", out=out, tasks=tasks, key=lambda x: x.key,
        function=lambda: run_sweep_task, create=create, save=save_result, load=load_results,
        write=lambda folder, results, wall, executor: write_sweep_outputs(folder, base, grid, points, settings,
                                                                          results, executor),
        describe=lambda res: f"point {res.point}, run {res.run}", name=lambda k: f"point {k[0]}, run {k[1]}",
        jobs=execution.jobs, scheduler=execution.scheduler, worker_timeout=execution.worker_timeout,
        quiet=execution.quiet)
    return command.Prepared(job, store, execution, settings, line, work, done)
