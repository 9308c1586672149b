"""`compare`: RHAO, B1-B4 and the whole-horizon OCP side by side -> CSV tables, figures, report.

Results are written to a temporary sibling folder and moved into place only when complete, so an
interrupted or failed run never leaves a folder that looks finished.  An existing output folder is
replaced as a whole, and only if it is one of ours; its name is checked before any work
(`compare.validate.output_folder`), and anything else is refused with exit status 2.  Meanwhile every
finished run is checkpointed in ``DIR.partial/`` (`compare.checkpoint`, data only); after Ctrl-C (or SIGTERM,
SIGHUP) that folder is kept and ``compare --resume DIR`` completes the comparison without recomputing the
finished runs.  ``compare sweep ...`` is the same engine over a grid of scenarios (`compare.sweep`).

`main` parses the command line once (`compare.parser`; ``sweep`` is a subcommand), prepares the command
(`prepare` here, `compare.sweep.prepare`), and runs it with one run loop (`compare.runner`).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from .errors import UsageError
from .parser import Parsed, parse

__all__ = ["UsageError", "main", "prepare"]

DEFAULT_OUT = Path("results/compare")


def prepare(parsed: Parsed):
    """`compare`'s run, checked and ready (`compare.command.Prepared`); nothing is run or written."""
    from . import checkpoint, command, experiment, report, validate
    from .provenance import code_version, git_commit, plugin_sources
    from .runner import Job

    selection, execution = command.common(parsed)
    given = parsed.given
    store = None
    if "resume" in given:
        resume = given["resume"]
        out = validate.output_folder(checkpoint.output_folder(resume), "--resume")
        partial = checkpoint.partial_folder(out)
        if not partial.is_dir():
            state = f"{out} is complete" if out.is_dir() else f"{partial} does not exist"
            raise UsageError(f"--resume {resume}: no interrupted comparison to resume ({state})")
        if "out" in given and given["out"].resolve() != out:
            raise UsageError(f"--out {given['out']} conflicts with --resume {resume}: the results go to {out}")
        store = command.open_store(partial, "compare", f"--resume {resume}")
        try:
            stored = checkpoint.read_task(store)
            where = str(partial / checkpoint.TASK_FILE)
            command.check_scenario(selection, stored.scenario, where)
            settings = command.resumed_settings(parsed, stored, where, f"--resume {resume} ({where})")
        except BaseException:
            store.close()
            raise
        sc, line = stored.scenario, stored.command
    else:
        settings = command.fresh_settings(parsed, selection.config)
        sc = selection.scenario()
        out_given = given.get("out", DEFAULT_OUT)
        validate.output_folder(out_given, "--out")
        if selection.config is not None and out_given.is_dir() and \
                out_given.resolve() in selection.config.resolve().parents:
            raise UsageError(f"--config {selection.config} is inside --out {out_given}, which is replaced when "
                             "complete; move the config or choose another --out")
        out = out_given.resolve()
        partial = checkpoint.partial_folder(out)
        command.refuse_partial(partial, out_given, "comparison", f"complete it with 'compare --resume {out_given}'")
        line = "compare " + " ".join(parsed.argv) if parsed.argv else "compare"
    try:
        size = validate.scenario_work(sc, len(settings.methods), bool(settings.ocp.modes))
        work = validate.confirm_work(size, execution.yes, "compare")
    except BaseException:
        if store is not None:
            store.close()
        raise
    tasks = [experiment.Task(sc, r, settings) for r in range(sc.runs)]

    def create() -> checkpoint.Store:
        task = checkpoint.Stored(sc, settings, line, git_commit(), code_version(),
                                 tuple(plugin_sources(settings.methods)))
        try:
            return checkpoint.Store.create(partial, "compare", checkpoint.task_toml(task))
        except FileExistsError:                    # another compare started in between
            command.refuse_partial(partial, out, "comparison", f"complete it with 'compare --resume {out}'")
            raise

    def write(folder, results, wall, executor):
        from .api import Comparison

        c = Comparison.from_results(sc, settings, results, line, wall, executor)
        c.write_files(folder)
        return c.tables["summary"], c.tables["timing"], c.tables["runs"]

    def done(written, wall) -> None:
        print(report.terminal_summary(*written))
        print(f"\n{len(tasks)} runs in {wall:.1f} s; results in {out}")

    unreachable = report.rate_unreachable(sc)
    if unreachable:
        print(f"compare: warning: {unreachable}; running anyway", file=sys.stderr)
    job = Job(prog="compare", unit="run", out=out, tasks=tasks, key=lambda t: t.run,
              function=lambda: experiment.run_task, create=create, save=checkpoint.save_run,
              load=checkpoint.load_runs, write=write, describe=lambda res: f"run {res.run}",
              name=lambda r: f"run {r}", jobs=execution.jobs, scheduler=execution.scheduler,
              worker_timeout=execution.worker_timeout, quiet=execution.quiet)
    return command.Prepared(job, store, execution, settings, line, work, done)


def main(argv: list[str] | None = None) -> int:
    """Run `compare` or `compare sweep` with `argv` (default: the process's); the exit status."""
    start = time.perf_counter()
    prog = "compare"
    try:
        parsed = parse(argv)
        if parsed.command == "sweep":
            from . import sweep

            prog = "compare sweep"
            prepared = sweep.prepare(parsed)
        else:
            prepared = prepare(parsed)
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted before any work started; nothing was written", file=sys.stderr)
        return 130
    except ValueError as exc:                      # UsageError, ScenarioError: bad input, one line
        if not _is_input_error(exc):
            raise
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return run(prepared, start)


def _is_input_error(exc: ValueError) -> bool:
    from ocp import ScenarioError

    return isinstance(exc, UsageError | ScenarioError)


def run(prepared, start: float) -> int:
    """Run a prepared command (the one dispatcher of both): the work line, the signal handlers, the run loop
    (`compare.runner.run_job`), and on success the summary."""
    from .runner import run_job
    from .signals import Signals

    job, execution = prepared.job, prepared.execution
    if prepared.work:
        print(prepared.work, file=sys.stderr)
    with Signals(in_process=execution.jobs <= 1 and execution.scheduler is None) as signals:
        code, written = run_job(job, prepared.store, signals)
    if code == 0 and not execution.quiet:
        prepared.done(written, time.perf_counter() - start)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
