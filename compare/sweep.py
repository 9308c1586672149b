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

import argparse
import dataclasses
import difflib
import itertools
import json
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ocp import Scenario, ScenarioError
from ocp.scenario import SECTIONS, scenario_to_dict
from rhao import method_name

from . import checkpoint, engine, plots, runner, statistics, tables, tomlio, validate
from .engine import Parser, UsageError, experiment_record, git_commit, write_csv
from .experiment import Task, ocp_modes, run_task, task_of
from .options import RESUMABLE, HelpFormatter, check, common_parser, first_difference, resumable_flags
from .report import format_number

# Short names a researcher types; the CSV and the figures always use the dotted scenario name.
ALIASES = {"N": "fleet.n_muav", "M": "fleet.n_cuav", "T": "horizon", "R_th": "radio.rate_min",
           "d_wpt": "energy.d_wpt", "B_trig": "energy.b_trig"}
NOT_SWEPT = {"runs": "the number of realisations is --runs, the same at every point"}
OCP_METHODS = tuple(f"ocp-{m}" for m in ("relaxed", "fixed", "rounded"))


# ---------------------------------------------------------------------------------------------
# The grid
# ---------------------------------------------------------------------------------------------

def _scenario_fields() -> dict[str, dataclasses.Field]:
    """Every scenario field by its dotted name (``horizon``, ``fleet.n_muav``, ...)."""
    out = {f.name: f for f in fields(Scenario) if f.name not in SECTIONS}
    for name, cls in SECTIONS.items():
        out.update({f"{name}.{f.name}": f for f in fields(cls)})
    return out


def _type_name(f: dataclasses.Field) -> str:
    return f.type if isinstance(f.type, str) else f.type.__name__


def resolve_field(name: str) -> str:
    """The dotted scenario name of a sweep field (aliases allowed); UsageError if it cannot be swept."""
    known = _scenario_fields()
    canonical = ALIASES.get(name, name)
    if canonical in NOT_SWEPT:
        raise UsageError(f"sweep field '{name}' cannot be swept: {NOT_SWEPT[canonical]}")
    if canonical not in known:
        close = difflib.get_close_matches(name, [*known, *ALIASES], n=1, cutoff=0.5)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise UsageError(f"sweep field '{name}' is not a scenario field{hint}; allowed: the dotted names of the "
                         f"scenario table in docs/model.md (e.g. fleet.n_muav, energy.d_wpt) or {', '.join(ALIASES)}")
    if _type_name(known[canonical]) not in ("int", "float", "bool", "str"):
        raise UsageError(f"sweep field '{canonical}' is a list; allowed: fields holding one number, boolean or "
                         "choice")
    return canonical


def _parse_value(text: str, kind: str) -> Any:
    """`text` in the field's type; text that does not parse is passed on as is, so that the scenario's
    own validation rejects it with the field's allowed range."""
    text = text.strip()
    if kind == "bool":
        return {"true": True, "false": False}.get(text.lower(), text)
    if kind == "str":
        return text
    try:
        return int(text) if kind == "int" else float(text)
    except ValueError:
        pass
    try:
        return float(text)                    # "2.5" for an integer field: "expected an integer, allowed ..."
    except ValueError:
        return text


def parse_grid(specs: list[str]) -> dict[str, list]:
    """``["fleet.n_muav=2,3", "energy.d_wpt=40,50"]`` -> {dotted field: values}, in the order given."""
    if not specs:
        raise UsageError("no sweep field given: allowed one or more FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)")
    known = _scenario_fields()
    grid: dict[str, list] = {}
    for spec in specs:
        name, eq, values = spec.partition("=")
        if not eq or not name.strip():
            raise UsageError(f"sweep '{spec}': expected FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)")
        field = resolve_field(name.strip())
        if field in grid:
            raise UsageError(f"sweep field '{field}' is given twice: allowed once, with all its values")
        items = values.split(",")
        if not all(v.strip() for v in items):
            raise UsageError(f"sweep field '{field}': empty value in '{values}'; allowed a comma list of values")
        parsed = [_parse_value(v, _type_name(known[field])) for v in items]
        if len(set(map(repr, parsed))) != len(parsed):
            raise UsageError(f"sweep field '{field}': a value is given twice in '{values}'; allowed distinct values")
        grid[field] = parsed
    return grid


def grid_points(base: Scenario, grid: dict[str, list]) -> list[tuple[tuple, Scenario]]:
    """Every grid point (values in the grid's field order) with its validated scenario.

    Each value is first checked on its own, so that the error names the one bad value; then every
    combination, for the cross-field rules (e.g. the initial layout against d_safe)."""
    for field, values in grid.items():
        for v in values:
            base.replace(**{field: v})
    out = []
    for combo in itertools.product(*grid.values()):
        point = dict(zip(grid, combo, strict=True))
        try:
            out.append((combo, base.replace(**point)))
        except ScenarioError as exc:
            where = ", ".join(f"{k}={v}" for k, v in point.items())
            raise ScenarioError(f"grid point {where}: {exc}") from None
    return out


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
# Checkpoints: `compare.checkpoint`'s store, one entry per finished (point, run) task, beside task.json
# ---------------------------------------------------------------------------------------------

partial_dir = checkpoint.partial_folder


def sweep_key(point: int, run: int) -> str:
    return f"point{point:04d}-run{run:04d}"


def sweep_fingerprint(st: SweepTask) -> str:
    """What a checkpointed task must match to be reused: its scenario, settings, run and grid point."""
    return checkpoint.task_fingerprint(st.task, point=st.point, values=[repr(v) for v in st.values])


def read_task(partial: Path) -> dict:
    """The task file of an interrupted sweep (hash verified): its settings, arguments and git commit."""
    if not partial.is_dir():
        raise UsageError(f"--resume: no sweep to resume in {partial}; give the sweep's FIELD=V1,V2,... "
                         "to start one")
    name = checkpoint.Store.verify(partial, "sweep")
    try:
        doc = json.loads((partial / name).read_text())
        if not isinstance(doc["argv"], list) or not isinstance(doc["settings"], dict):
            raise TypeError("not a sweep's task")
        return doc
    except (OSError, ValueError, KeyError, TypeError):
        raise checkpoint.CheckpointError(f"{partial / name} cannot be read; delete {partial} and start "
                                         "afresh") from None


def read_checkpoint_argv(partial: Path) -> list[str]:
    """The command-line arguments an interrupted sweep was started with."""
    return [str(a) for a in read_task(partial)["argv"]]


def open_checkpoint(partial: Path, settings: dict, resume: bool) -> checkpoint.Store | None:
    """The locked store of the interrupted sweep in `partial` if resuming the same sweep (None: none yet).

    Refuses (UsageError) to resume a sweep with other settings or code, and to overwrite a partial sweep
    without --resume (naming the process if one is writing it).  Only reads, checks and locks."""
    if not partial.exists():
        return None
    if not resume:
        pid = engine.is_locked(partial) if partial.is_dir() else None
        if pid is not None:
            raise UsageError(f"{partial} is in use by another compare process (PID {pid}); wait for it to finish, "
                             "or stop it first")
        raise UsageError(f"{partial} holds an interrupted sweep: add --resume to continue it, or delete it")
    store = checkpoint.Store.open(partial, "sweep")
    try:
        doc = read_task(partial)
        if doc["settings"] != settings:
            raise UsageError(f"--resume: {partial} is another sweep ({first_difference(settings, doc['settings'])}"
                             "); use the same arguments, or delete it to start over")
        engine.check_code_version(doc.get("code_version"), "--resume", partial)   # never mix two versions
    except BaseException:
        store.close()
        raise
    return store


def task_json(settings: dict, argv: list[str]) -> bytes:
    """A sweep's task file: the settings a resume must match and the arguments to reuse."""
    return json.dumps({"settings": settings, "argv": argv, "git_commit": git_commit(),
                       "code_version": engine.code_version(),
                       "plugin_sources": engine.plugin_sources(settings.get("methods", []))}, indent=1).encode()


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

def method_order(methods) -> list[str]:
    return [method_name(m) for m in methods] + list(OCP_METHODS)


def figure_methods(order: list[str]) -> list[str]:
    """The closed-loop methods: the figures show their gap; the OCP candidates, which make up the
    reference, have their own gaps in the CSVs only."""
    return [m for m in order if not m.startswith(tables.OCP_PREFIX)]


def sweep_tables(results: list[SweepResult], grid: dict[str, list], points: list[tuple],
                 methods) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """sweep.csv (one row per point, method, run), sweep_summary.csv (per point and method), timing."""
    order = method_order(methods)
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


def write_sweep_outputs(folder: Path, base: Scenario, grid: dict[str, list], points: list[tuple], args,
                        results: list[SweepResult], executor: dict | None = None) -> pd.DataFrame:
    rows, summary, timing = sweep_tables(results, grid, points, args.methods)
    order = [m for m in method_order(args.methods) if m in set(rows["method"])]
    doc = scenario_to_dict(base)
    doc["grid"] = dict(grid)                         # dotted keys: reads back as [grid] tables of the scenario
    doc["experiment"] = {"swept_fields": list(grid), "points": len(points), "seed": args.seed, "runs": base.runs,
                         **experiment_record(args, executor)}
    (folder / "sweep.toml").write_text(tomlio.dumps(doc))
    write_csv(rows, folder / "sweep.csv")
    write_csv(summary, folder / "sweep_summary.csv")
    write_csv(timing, folder / "sweep_timing.csv")
    for field in grid:
        plots.save(plots.sweep_gap_figure(summary, field, [f for f in grid if f != field], figure_methods(order)),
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

DESCRIPTION = ("Run the comparison at every point of a grid of scenario fields, every point with the same seeds, "
               "and plot each method's gap against each swept field.")


def configure_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the sweep's own options to `p` (a parser with `compare.options.common_parser` as parent)."""
    p.add_argument("grid", nargs="*", metavar="FIELD=V1,V2,...",
                   help="a scenario field (dotted name, e.g. fleet.n_muav, energy.d_wpt, radio.rate_min, horizon; "
                        f"aliases {', '.join(f'{k}={v}' for k, v in ALIASES.items())}) and its values; "
                        "several fields make a full grid (--config gives the base point)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default results/sweep): a new one, or an output folder of rhao-bench, "
                        "replaced when complete; any other existing folder is refused")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="continue the interrupted sweep of output folder DIR from DIR.partial; without "
                        f"FIELD=... the sweep's own arguments are reused (only {resumable_flags()} may differ)")
    return p


def build_parser() -> argparse.ArgumentParser:
    return configure_parser(Parser(prog="compare sweep", formatter_class=HelpFormatter, parents=[common_parser()],
                                   description=DESCRIPTION))


@dataclass
class Prepared:
    args: argparse.Namespace
    base: Scenario
    grid: dict[str, list]
    points: list[tuple]
    tasks: list[SweepTask]
    settings: dict
    argv: list[str]
    work: str = ""              # the work-size line to print before a large sweep starts


def prepare(argv: list[str]) -> Prepared:
    """Parse and validate everything (every grid point's Scenario included); nothing is run or written."""
    parser = build_parser()
    args = parser.parse_args(argv)
    plugins, source = None, ""
    if args.resume is not None:
        validate.output_folder(checkpoint.output_folder(args.resume), "--resume")
        partial = partial_dir(checkpoint.output_folder(args.resume).resolve())
        if partial.exists() or not args.grid:   # a plug-in is imported only if its source is the recorded one
            plugins, source = read_task(partial).get("plugin_sources", []), f"--resume {args.resume}"
    if args.resume is not None and not args.grid:
        # `compare sweep --resume DIR [--jobs J | --scheduler A]`: the sweep's own arguments, a new executor
        stored = read_checkpoint_argv(partial)
        new = args
        args = parser.parse_args(stored)
        for name in RESUMABLE:                    # the executor, the prompts: no effect on results
            setattr(args, name, getattr(new, name))
        argv = stored
    if args.resume is not None:
        args.resume = checkpoint.output_folder(args.resume)
        if args.out is not None and args.out.resolve() != args.resume.resolve():
            raise UsageError(f"--out {args.out} and --resume {args.resume}: allowed the same folder or only one")
        args.out = args.resume
    args.out = args.out if args.out is not None else Path("results/sweep")
    grid = parse_grid(args.grid)
    if "horizon" in grid and args.horizon is not None:
        raise UsageError("--horizon and the sweep field 'horizon': allowed one of them")
    base = check(args, plugins, source)
    validate.output_folder(args.out, "--out")
    # the size of the work before its million scenarios are built (the grid is a full product)
    size = validate.grid_work(base, grid, len(args.methods), bool(ocp_modes(args.ocp)))
    work = validate.confirm_work(size, args.yes, "compare sweep")
    pts = grid_points(base, grid)
    points = [combo for combo, _ in pts]
    tasks = [SweepTask(p, combo, task_of(args, sc, r))
             for p, (combo, sc) in enumerate(pts) for r in range(base.runs)]
    settings = {"base": scenario_to_dict(base), "grid": {k: [repr(v) for v in vs] for k, vs in grid.items()},
                "seed": args.seed, "methods": list(args.methods), "ocp": args.ocp, "information": args.information,
                "ocp_time_limit": args.ocp_time_limit, "ocp_max_iter": args.ocp_max_iter, "bound": args.bound,
                "ocp_starts": args.ocp_starts, "ocp_gap_tol": args.ocp_gap_tol, "replicas": args.replicas}
    resume_argv = [a for a in argv if a != "--quiet"]
    return Prepared(args, base, grid, points, tasks, settings, resume_argv, work)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    start = time.perf_counter()
    try:
        prep = prepare(argv)
        args = prep.args
        out = args.out.resolve()
        partial = partial_dir(out)
        store = open_checkpoint(partial, prep.settings, args.resume is not None)
    except KeyboardInterrupt:
        print("\ncompare sweep: interrupted before any work started; nothing was written", file=sys.stderr)
        return 130
    except (UsageError, ScenarioError) as exc:
        print(f"compare sweep: error: {exc}", file=sys.stderr)
        return 2
    if prep.work:
        print(prep.work, file=sys.stderr)
    with engine.Signals(in_process=args.jobs <= 1 and args.scheduler is None) as signals:
        return _run(prep, store, start, signals)


def _run(prep: Prepared, store: checkpoint.Store | None, start: float, signals: engine.Signals) -> int:
    args = prep.args
    out = args.out.resolve()
    partial = partial_dir(out)

    def create() -> checkpoint.Store:
        try:
            return checkpoint.Store.create(partial, "sweep", "task.json", task_json(prep.settings, prep.argv))
        except FileExistsError:                    # another sweep started in between
            open_checkpoint(partial, prep.settings, False)
            raise

    job = runner.Job(
        prog="compare sweep", unit="task", out=out, tasks=prep.tasks, key=lambda x: x.key,
        function=lambda: run_sweep_task, create=create, save=save_result, load=load_results,
        write=lambda folder, results, wall, executor: write_sweep_outputs(folder, prep.base, prep.grid, prep.points,
                                                                          args, results, executor),
        describe=lambda res: f"point {res.point}, run {res.run}", name=lambda k: f"point {k[0]}, run {k[1]}",
        jobs=args.jobs, scheduler=args.scheduler, worker_timeout=args.worker_timeout, quiet=args.quiet)
    code, summary = runner.run_job(job, store, signals)
    if code == 0 and not args.quiet:
        print(summary_text(summary, prep.grid))
        print(f"\n{len(prep.tasks)} tasks ({len(prep.points)} points x {prep.base.runs} runs) in "
              f"{time.perf_counter() - start:.1f} s; results in {out}")
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
