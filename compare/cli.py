"""`compare`: RHAO, B1-B4 and the whole-horizon OCP side by side -> CSV tables, figures, report.

Results are written to a temporary sibling folder and moved into place only when complete, so an
interrupted or failed run never leaves a folder that looks finished.  An existing output folder is
replaced as a whole, and only if it is one of ours; its name is checked before any work
(`compare.validate.output_folder`), and anything else is refused with exit status 2.  Meanwhile every
finished run is checkpointed in ``DIR.partial/``
(`compare.checkpoint`, data only); after Ctrl-C (or SIGTERM, SIGHUP) that folder is kept and
``compare --resume DIR`` completes the comparison without recomputing the finished runs.
``compare sweep ...`` is the same engine over a grid of scenarios (`compare.sweep`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ocp import Scenario, ScenarioError, load_scenario
from ocp.scenario import scenario_to_dict

from . import checkpoint, engine, experiment, report, runner, sweep, validate
from .api import Comparison, settings_of
from .engine import Parser, UsageError, experiment_record, git_commit, package_versions
from .experiment import RunResult, ocp_modes, task_of
from .options import (
    RESUMABLE,
    HelpFormatter,
    apply_config_settings,
    check,
    check_executor,
    check_settings,
    common_parser,
    first_difference,
    parse_methods,
    resumable_flags,
)

__all__ = ["UsageError", "build_parser", "experiment_record", "main", "package_versions", "write_outputs"]


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="compare", formatter_class=HelpFormatter, parents=[common_parser()],
               description="Run RHAO, the baselines B1-B4 and the whole-horizon OCP on the same Monte-Carlo "
                           "realisations and report every method's optimality gap.",
               epilog="compare sweep FIELD=V1,V2,... runs the comparison over a grid of scenario fields "
                      "(compare sweep --help).")
    p.add_argument("--out", type=Path, default=Path("results/compare"),
                   help="output folder: a new one, or an output folder of rhao-bench, replaced as a whole when "
                        "complete; any other existing folder is refused")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="complete the interrupted comparison whose output folder is DIR, from the finished runs "
                        f"kept in DIR.partial/ (its settings are reused; only {resumable_flags()} may differ)")
    p.add_argument("--version", action="version", version=f"%(prog)s (rhao-bench) {package_versions()['rhao-bench']}")
    commands = p.add_subparsers(dest="command", title="commands", metavar="COMMAND", parser_class=Parser)
    sweep.configure_parser(commands.add_parser(
        "sweep", parents=[common_parser()], formatter_class=HelpFormatter, help="the comparison over a grid of "
        "scenario fields, e.g. compare sweep fleet.n_muav=2,3,4 (compare sweep --help)",
        description=sweep.DESCRIPTION))
    return p


_UNSET = object()


def _parse(argv: list[str]) -> tuple[argparse.Namespace, set[str]]:
    """Parse `argv`; also return the options the user gave explicitly (argparse fills in the others)."""
    parser = build_parser()
    ns = argparse.Namespace(**{a.dest: _UNSET for a in parser._actions if a.dest not in ("help", "version")})
    parser.parse_args(argv, namespace=ns)
    given = {k for k, v in vars(ns).items() if v is not _UNSET}
    for a in parser._actions:
        if getattr(ns, a.dest, None) is _UNSET:
            setattr(ns, a.dest, a.default)
    if ns.command is not None:
        raise UsageError(f"'{ns.command}' must come first: compare {ns.command} [options]")
    return ns, given


def _check_out(args) -> None:
    """The output folder must be a usable name, new or ours (`compare.validate.output_folder`), and must not
    hold the --config file (replacing deletes it)."""
    validate.output_folder(args.out, "--out")
    if args.config is not None and args.out.is_dir() and args.out.resolve() in args.config.resolve().parents:
        raise UsageError(f"--config {args.config} is inside --out {args.out}, which is replaced when complete; "
                         "move the config or choose another --out")


def write_outputs(folder: Path, sc: Scenario, args, results: list[RunResult], command: str, wall: float,
                  executor: dict | None = None):
    """Write every file of the output folder (`compare.api.Comparison.write_files`; `executor`: what ran the
    runs, `engine.Backend.record`); returns the summary, timing and runs tables."""
    c = Comparison.from_results(sc, settings_of(args), results, command, wall, executor)
    c.write_files(folder)
    return c.tables["summary"], c.tables["timing"], c.tables["runs"]


def _settings(args) -> dict:
    return {k: getattr(args, k) for k in checkpoint.SETTINGS}


def _resume_args(args, given: set[str]) -> tuple[Scenario, str, checkpoint.Store]:
    """The scenario, command and opened (locked) store of the interrupted run named by ``--resume``;
    conflicting options, an edited task file or a folder in use exit 2."""
    check_executor(args)
    out = validate.output_folder(checkpoint.output_folder(args.resume), "--resume")
    partial = checkpoint.partial_folder(out)
    if not partial.is_dir():
        state = f"{out} is complete" if out.is_dir() else f"{partial} does not exist"
        raise UsageError(f"--resume {args.resume}: no interrupted comparison to resume ({state})")
    store = checkpoint.Store.open(partial, "compare")
    try:
        stored = checkpoint.read_task_toml(store)
        sc = stored.scenario
        if "out" in given and args.out.resolve() != out:
            raise UsageError(f"--out {args.out} conflicts with --resume {args.resume}: the results go to {out}")
        for key in sorted(given - set(RESUMABLE) - {"out"}):
            if key in ("config", "horizon", "runs"):
                continue
            value = parse_methods(args.methods) if key == "methods" else getattr(args, key)
            if value != stored.settings[key]:
                raise UsageError(f"--{key.replace('_', '-')} = {value!r} conflicts with the interrupted run's "
                                 f"{stored.settings[key]!r} ({partial / 'task.toml'}); drop it to resume, or start "
                                 "afresh")
        if given & {"config", "horizon", "runs"}:
            base = load_scenario(args.config) if "config" in given else sc     # --horizon / --runs alone
            mine = base.replace(horizon=args.horizon if "horizon" in given else sc.horizon,
                                runs=args.runs if "runs" in given else sc.runs)
            diff = first_difference(scenario_to_dict(mine), scenario_to_dict(sc))
            if diff:
                raise UsageError(f"{diff} ({partial / 'task.toml'}): conflicting settings; drop them to resume, "
                                 "or start afresh")
        engine.check_code_version(stored.code_version, f"--resume {args.resume}", partial)
        for key, value in stored.settings.items():
            setattr(args, key, value)
        # the same checks as the command line's; a plug-in is imported only if its source is the recorded one
        check_settings(args, stored.plugin_sources, f"--resume {args.resume} ({partial / 'task.toml'})")
    except BaseException:
        store.close()
        raise
    args.out = out
    return sc, stored.command, store


def _refuse_partial(partial: Path, out: Path) -> None:
    """A fresh run into `out` while `partial` exists: refused, naming the live process if there is one."""
    if not partial.exists():
        return
    pid = engine.is_locked(partial) if partial.is_dir() else None
    if pid is not None:
        raise UsageError(f"--out {out}: another compare process (PID {pid}) is writing to it; wait for it to "
                         "finish, or stop it first")
    raise UsageError(f"--out {out}: {partial} holds an interrupted comparison; complete it with "
                     f"'compare --resume {out}', or delete it to start afresh")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["sweep"]:                 # `compare sweep FIELD=V1,V2,...`: see compare/sweep.py
        return sweep.main(argv[1:])
    start = time.perf_counter()
    store = None
    try:
        args, given = _parse(argv)
        if args.resume is not None:
            sc, command, store = _resume_args(args, given)
        else:
            plugins = apply_config_settings(args, given)          # --config OUT/scenario.toml: its experiment
            sc = check(args, plugins, f"--config {args.config}")
            _check_out(args)
            command = "compare " + " ".join(argv) if argv else "compare"
            _refuse_partial(checkpoint.partial_folder(args.out.resolve()), args.out)
        size = validate.scenario_work(sc, len(args.methods), bool(ocp_modes(args.ocp)))
        work = validate.confirm_work(size, args.yes, "compare")
    except (KeyboardInterrupt, UsageError, ScenarioError) as exc:
        if store is not None:
            store.close()
        if isinstance(exc, KeyboardInterrupt):
            print("\ncompare: interrupted before any work started; nothing was written", file=sys.stderr)
            return 130
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    if work:
        print(work, file=sys.stderr)
    with engine.Signals(in_process=args.jobs <= 1 and args.scheduler is None) as signals:
        return _run(args, sc, command, store, start, signals)


def _run(args, sc: Scenario, command: str, store: checkpoint.Store | None, start: float,
         signals: engine.Signals) -> int:
    unreachable = report.rate_unreachable(sc)
    if unreachable:
        print(f"compare: warning: {unreachable}; running anyway", file=sys.stderr)
    tasks = [task_of(args, sc, r) for r in range(sc.runs)]
    out = args.out.resolve()
    partial = checkpoint.partial_folder(out)

    def create() -> checkpoint.Store:
        try:
            return checkpoint.Store.create(partial, "compare", "task.toml",
                                           checkpoint.task_toml(sc, _settings(args), command, git_commit(),
                                                                 engine.code_version()))
        except FileExistsError:                    # another compare started in between
            _refuse_partial(partial, args.out)
            raise

    job = runner.Job(
        prog="compare", unit="run", out=out, tasks=tasks, key=lambda t: t.run,
        function=lambda: experiment.run_task, create=create, save=checkpoint.save_run, load=checkpoint.load_runs,
        write=lambda folder, results, wall, executor: write_outputs(folder, sc, args, results, command, wall, executor),
        describe=lambda res: f"run {res.run}", name=lambda r: f"run {r}",
        jobs=args.jobs, scheduler=args.scheduler, worker_timeout=args.worker_timeout, quiet=args.quiet)
    code, written = runner.run_job(job, store, signals)
    if code == 0 and not args.quiet:
        print(report.terminal_summary(*written))
        print(f"\n{len(tasks)} runs in {time.perf_counter() - start:.1f} s; results in {out}")
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
