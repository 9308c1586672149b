"""`compare`: RHAO, B1-B4 and the whole-horizon OCP side by side -> CSV tables, figures, report.

Results are written to a temporary sibling folder and moved into place only when complete, so an
interrupted or failed run never leaves a folder that looks finished, and an existing output folder is
replaced as a whole.  Meanwhile every finished run is checkpointed in ``DIR.partial/``
(`compare.checkpoint`); after Ctrl-C (or SIGTERM) that folder is kept and ``compare --resume DIR``
completes the comparison without recomputing the finished runs.
"""

from __future__ import annotations

import argparse
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures.process import BrokenProcessPool
from importlib import metadata
from pathlib import Path

import pandas as pd

from ocp import Scenario, ScenarioError, load_scenario, model
from ocp.reference import DEFAULT_STARTS
from ocp.scenario import scenario_to_dict
from rhao import POLICIES
from rhao.mpc import parse_window
from rhao.simulate import METHOD_NAMES

from . import checkpoint, plots, report, tables, tomlio, validate
from .experiment import BASELINES, OCP_CHOICES, RunResult, Task, ocp_modes, run_tasks
from .validate import UsageError

INFORMATION = ("clairvoyant", "nominal")
MAX_STARTS = 1000                                  # a typo guard: each start is one NLP solve per run
VERSIONED = ("rhao-bench", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "pandas", "matplotlib")


class _Parser(argparse.ArgumentParser):
    def error(self, message):                 # one line, no usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="compare", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                description="Run RHAO, the baselines B1-B4 and the whole-horizon OCP on the same Monte-Carlo "
                            "realisations and report every method's optimality gap.",
                epilog="compare sweep FIELD=V1,V2,... runs the comparison over a grid of scenario fields "
                       "(compare sweep --help).")
    p.add_argument("--horizon", type=int, default=None,
                   help="mission horizon T in slots (default: the scenario's, 60)")
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo realisations (default: the scenario's, 10)")
    p.add_argument("--seed", type=int, default=0, help="experiment seed; run r uses SeedSequence([seed, r])")
    p.add_argument("--methods", default=",".join(BASELINES),
                   help=f"comma list of closed-loop methods, of {METHOD_NAMES} (e.g. mpc-5)")
    p.add_argument("--ocp", default="both", choices=OCP_CHOICES,
                   help="whole-horizon reference: relaxed and/or fixed admission (plus the rounded repair)")
    p.add_argument("--information", default="clairvoyant", choices=INFORMATION,
                   help="what the OCP plans on: the realised target path (clairvoyant) or the prior-mean path")
    p.add_argument("--ocp-time-limit", type=float, default=60.0,
                   help="Ipopt wall-time limit per OCP solve, s; a truncated solve is scored and reported as such")
    p.add_argument("--ocp-max-iter", type=int, default=300,
                   help="Ipopt iteration limit per OCP solve; a truncated solve is scored and reported as such")
    p.add_argument("--ocp-starts", type=int, default=DEFAULT_STARTS, metavar="K",
                   help="diverse formations in the reference's multi-start of fixed-mode solves, besides the pursuit "
                        "plan and the best heuristic's schedule (ocp.reference.diverse_starts)")
    p.add_argument("--bound", action=argparse.BooleanOptionalAction, default=True,
                   help="compute each run's certified lower bound on (P) (ocp.lower_bound), so every gap is a bracket")
    p.add_argument("--config", type=Path, default=None, help="TOML file of scenario overrides")
    p.add_argument("--out", type=Path, default=Path("results/compare"),
                   help="output folder (replaced as a whole when complete)")
    p.add_argument("--jobs", type=int, default=1, help="parallel worker processes (results identical to --jobs 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary table")
    p.add_argument("--yes", action="store_true",
                   help=f"run even above {validate.WORK_CONFIRM:,} agent-slots, sum of (N + M) T over runs "
                        "(docs/scenario.md)")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="complete the interrupted comparison whose output folder is DIR, from the finished runs "
                        "kept in DIR.partial/ (its settings are reused; only --jobs and --quiet may be given)")
    return p


_UNSET = object()
RESUMABLE = ("jobs", "quiet", "resume", "yes")            # options that may differ between a run and its resumption


def _parse(argv: list[str]) -> tuple[argparse.Namespace, set[str]]:
    """Parse `argv`; also return the options the user gave explicitly (argparse fills in the others)."""
    parser = build_parser()
    ns = argparse.Namespace(**{a.dest: _UNSET for a in parser._actions if a.dest != "help"})
    parser.parse_args(argv, namespace=ns)
    given = {k for k, v in vars(ns).items() if v is not _UNSET}
    for a in parser._actions:
        if getattr(ns, a.dest, None) is _UNSET:
            setattr(ns, a.dest, a.default)
    return ns, given


def _check(args) -> Scenario:
    if args.horizon is not None and args.horizon < 1:
        raise UsageError(f"--horizon = {args.horizon}: allowed an integer >= 1")
    if args.runs is not None and args.runs < 1:
        raise UsageError(f"--runs = {args.runs}: allowed an integer >= 1")
    validate.integer_option("--seed", args.seed, 0, validate.TOML_INT_MAX, "a TOML integer, written to scenario.toml")
    if not args.ocp_time_limit > 0:
        raise UsageError(f"--ocp-time-limit = {args.ocp_time_limit}: allowed a number > 0 (seconds)")
    validate.integer_option("--ocp-max-iter", args.ocp_max_iter, 1, validate.INT_MAX, "Ipopt's int")
    validate.integer_option("--jobs", args.jobs, 1, validate.MAX_JOBS)
    if not 0 <= args.ocp_starts <= MAX_STARTS:
        raise UsageError(f"--ocp-starts = {args.ocp_starts}: allowed an integer from 0 to {MAX_STARTS}")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in POLICIES]
    if unknown or not methods:
        raise UsageError(f"--methods: unknown method '{unknown[0] if unknown else ''}'; allowed a comma list of "
                         f"{METHOD_NAMES}")
    args.methods = tuple(dict.fromkeys(methods))
    validate.output_folder(args.out, "--out")
    sc = load_scenario(args.config)
    overrides = {k: v for k, v in (("horizon", args.horizon), ("runs", args.runs)) if v is not None}
    return sc.replace(**overrides) if overrides else sc


def package_versions(names=VERSIONED) -> dict[str, str]:
    """Installed version of each named distribution ("not installed" where absent)."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _git_commit() -> str:
    try:
        here = Path(__file__).resolve().parent
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=here, capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "") if rev.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _progress(total: int, quiet: bool, done: int = 0):
    start = time.perf_counter()
    count = [done]

    def on_done(res: RunResult):
        count[0] += 1
        if quiet:
            return
        width = 30
        fill = int(width * count[0] / total)
        methods = ", ".join(res.runs["method"])
        print(f"\r[{'#' * fill}{'.' * (width - fill)}] run {count[0]}/{total} "
              f"({time.perf_counter() - start:.0f} s)  run {res.run}: {methods}", end="", file=sys.stderr, flush=True)
        if count[0] == total:
            print(file=sys.stderr)
    return on_done


def _csv(df: pd.DataFrame, path: Path) -> None:
    df.to_csv(path, index=False, float_format="%.17g", lineterminator="\n")


def experiment_record(args) -> dict:
    """The settings, git commit and package versions written beside every comparison's or sweep's outputs."""
    return {"methods": list(args.methods), "ocp": args.ocp, "information": args.information,
            "ocp_time_limit": args.ocp_time_limit, "ocp_max_iter": args.ocp_max_iter, "bound": args.bound,
            "ocp_starts": args.ocp_starts, "git_commit": _git_commit(),
            **{f"version_{k.replace('-', '_')}": v for k, v in package_versions().items()}}


def write_outputs(folder: Path, sc: Scenario, args, results: list[RunResult], command: str, wall: float):
    """Write every file of the output folder; returns the summary table."""
    order = list(args.methods) + [f"ocp-{m}" for m in ("relaxed", "fixed", "rounded")]
    traj = tables.sort_runs(pd.concat([r.trajectories for r in results], ignore_index=True), order)
    per_slot = tables.sort_runs(pd.concat([r.per_slot for r in results], ignore_index=True), order)
    runs = tables.sort_runs(tables.add_gaps(pd.concat([r.runs for r in results], ignore_index=True)), order)
    timing = tables.sort_runs(pd.concat([r.timing for r in results], ignore_index=True), order)
    order = [m for m in order if m in set(runs["method"])]
    summary = tables.summary(runs, order)

    F, Q, J0 = model.dynamics(sc)
    versions = package_versions()
    doc = scenario_to_dict(sc)
    doc["derived"] = {"state_order": "x, y, z, vx, vy, vz", "F": F.tolist(), "Q": Q.tolist(), "J0": J0.tolist()}
    doc["experiment"] = {"seed": args.seed, "runs": sc.runs, "horizon": sc.horizon, **experiment_record(args)}
    (folder / "scenario.toml").write_text(tomlio.dumps(doc))
    _csv(traj, folder / "trajectories.csv")
    _csv(per_slot, folder / "per_slot.csv")
    _csv(runs, folder / "runs.csv")
    _csv(summary, folder / "summary.csv")
    _csv(timing, folder / "timing.csv")
    plots.rho_figure(per_slot, folder / "rho.png", order)
    plots.pos_bound_figure(per_slot, folder / "pos_bound.png", order)
    plots.battery_figure(per_slot, folder / "battery.png", order, sc)
    plots.gap_figure(runs, folder / "gap.png", order)
    plots.paths_figure(traj, folder / "paths.png", sc, int(runs["run"].min()), order)
    if windows := {m: w for m in args.methods if (w := parse_window(m))}:
        plots.window_figure(runs, folder / "gap_vs_window.png", windows)
    (folder / "report.md").write_text(report.report_markdown(sc, summary, runs, timing, command, wall, versions))
    return summary, timing


def _replace_folder(tmp: Path, out: Path) -> None:
    """Move the complete `tmp` into place as `out`, replacing an existing `out` as a whole."""
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        out.rename(old / out.name)
        tmp.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(out)


def _settings(args) -> dict:
    return {k: getattr(args, k) for k in checkpoint.SETTINGS}


def _first_difference(a: dict, b: dict, prefix: str = "") -> str:
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            found = _first_difference(x, y, f"{prefix}{key}.")
            if found:
                return found
        elif x != y:
            return f"{prefix}{key} = {x!r}, the interrupted run's {y!r}"
    return ""


def _resume_args(args, given: set[str]):
    """The scenario and settings of the interrupted run named by ``--resume``; conflicting options exit 2."""
    out = checkpoint.output_folder(args.resume).resolve()
    partial = checkpoint.partial_folder(out)
    if not partial.is_dir():
        state = f"{out} is complete" if out.is_dir() else f"{partial} does not exist"
        raise UsageError(f"--resume {args.resume}: no interrupted comparison to resume ({state})")
    stored = checkpoint.load(partial)
    sc = stored.scenario
    if "out" in given and args.out.resolve() != out:
        raise UsageError(f"--out {args.out} conflicts with --resume {args.resume}: the results go to {out}")
    for key in sorted(given - set(RESUMABLE) - {"out"}):
        if key in ("config", "horizon", "runs"):
            continue
        value = _check_value(key, getattr(args, key))
        if value != stored.settings[key]:
            raise UsageError(f"--{key.replace('_', '-')} = {value!r} conflicts with the interrupted run's "
                             f"{stored.settings[key]!r} ({partial / 'task.toml'}); drop it to resume, or start afresh")
    if given & {"config", "horizon", "runs"}:
        base = load_scenario(args.config) if "config" in given else sc     # --horizon / --runs alone
        mine = base.replace(horizon=args.horizon if "horizon" in given else sc.horizon,
                            runs=args.runs if "runs" in given else sc.runs)
        diff = _first_difference(scenario_to_dict(mine), scenario_to_dict(sc))
        if diff:
            raise UsageError(f"{diff} ({partial / 'task.toml'}): conflicting settings; drop them to resume, "
                             "or start afresh")
    commit = _git_commit()
    if commit != stored.git_commit:
        raise UsageError(f"--resume {args.resume}: the code changed since the interrupted run (commit "
                         f"{stored.git_commit}, now {commit}); its finished runs would mix two versions: "
                         f"delete {partial} and start afresh")
    for key, value in stored.settings.items():
        setattr(args, key, value)
    args.out = out
    return sc, stored.command


def _check_value(key: str, value):
    """A setting as the stored task holds it (methods normalised like `_check` does)."""
    if key == "methods":
        return tuple(dict.fromkeys(m.strip() for m in value.split(",") if m.strip()))
    return value


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C."""


class _Signals:
    """SIGINT and SIGTERM handlers that also *remember* the signal.

    CasADi catches a KeyboardInterrupt raised while Ipopt runs, stops that solve and returns its last
    iterate as if it had merely stopped early, so the exception never reaches us, and the run would go
    on with its remaining solves.  Hence, with ``jobs = 1`` (the runs in this process), a received
    signal also starts a 50 ms SIGALRM timer whose handler raises again while the stack is inside
    `run_tasks`: every later solve stops at once and the exception finally surfaces in Python code.
    Outside `run_tasks` (clean-up, messages) the timer does nothing.  And the interrupted run must not
    be checkpointed as finished: `raise_if_signalled` is called before each checkpoint.
    With ``jobs > 1`` the workers ignore SIGINT and the pool is terminated, so no timer is needed.
    """

    NUDGE = 0.05                                   # s

    def __init__(self, in_process: bool):
        self.in_process = in_process
        self.received: list[int] = []
        self.previous: dict[int, object] = {}

    def __enter__(self):
        try:
            for sig, handler in ((signal.SIGINT, self._handle), (signal.SIGTERM, self._handle),
                                 (signal.SIGALRM, self._nudge)):
                self.previous[sig] = signal.signal(sig, handler)
        except ValueError:                         # not the main thread: leave the signals alone
            pass
        return self

    def __exit__(self, *exc):
        if signal.SIGALRM in self.previous:
            signal.setitimer(signal.ITIMER_REAL, 0)
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum, frame):
        self.received.append(signum)
        if self.in_process and len(self.received) == 1 and signal.SIGALRM in self.previous:
            signal.setitimer(signal.ITIMER_REAL, self.NUDGE, self.NUDGE)
        self.raise_if_signalled()

    def _nudge(self, signum, frame):
        while frame is not None:
            if frame.f_code is run_tasks.__code__:
                self.raise_if_signalled()
            frame = frame.f_back

    def raise_if_signalled(self):
        if self.received:
            raise _Terminated() if self.received[0] == signal.SIGTERM else KeyboardInterrupt()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["sweep"]:                 # `compare sweep FIELD=V1,V2,...`: see compare/sweep.py
        from .sweep import main as sweep_main
        return sweep_main(argv[1:])
    start = time.perf_counter()
    try:
        args, given = _parse(argv)
        if args.resume is not None:
            validate.integer_option("--jobs", args.jobs, 1, validate.MAX_JOBS)
            validate.output_folder(checkpoint.output_folder(args.resume), "--resume")
            sc, command = _resume_args(args, given)
        else:
            sc = _check(args)
            command = "compare " + " ".join(argv) if argv else "compare"
            partial = checkpoint.partial_folder(args.out.resolve())
            if partial.exists():
                raise UsageError(f"--out {args.out}: {partial} holds an interrupted comparison; complete it with "
                                 f"'compare --resume {args.out}', or delete it to start afresh")
        size = validate.scenario_work(sc, len(args.methods), bool(ocp_modes(args.ocp)))
        work = validate.confirm_work(size, args.yes, "compare")
    except (UsageError, ScenarioError) as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    if work:
        print(work, file=sys.stderr)
    with _Signals(in_process=args.jobs <= 1) as signals:
        return _run(args, sc, command, start, signals)


def _run(args, sc: Scenario, command: str, start: float, signals: _Signals) -> int:
    unreachable = report.rate_unreachable(sc)
    if unreachable:
        print(f"compare: warning: {unreachable}; running anyway", file=sys.stderr)
    tasks = [Task(sc, args.seed, r, args.methods, args.ocp, args.information, args.ocp_time_limit, args.ocp_max_iter,
                  args.bound, args.ocp_starts) for r in range(sc.runs)]
    out = args.out.resolve()
    partial = checkpoint.partial_folder(out)
    tmp = None
    finished: dict[int, RunResult] = {}
    created = False                                # did this session make the partial folder?
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        before = 0.0
        if args.resume is None:
            checkpoint.create(partial, sc, _settings(args), command, _git_commit())
            created = True
        else:
            finished, before, damaged = checkpoint.load_runs(partial, range(sc.runs))
            for r in damaged:
                print(f"compare: warning: the checkpoint of run {r} in {partial} is damaged; recomputing it",
                      file=sys.stderr)
            if not args.quiet:
                print(f"compare: resuming {out}: {len(finished)} of {len(tasks)} runs already finished",
                      file=sys.stderr)
        progress = _progress(len(tasks), args.quiet, len(finished))
        clock = time.perf_counter()

        def on_done(res: RunResult):
            signals.raise_if_signalled()           # a run interrupted inside Ipopt is not finished
            checkpoint.save_run(partial, res, before + time.perf_counter() - clock)
            finished[res.run] = res
            progress(res)

        run_tasks([t for t in tasks if t.run not in finished], args.jobs, on_done=on_done)
        results = [finished[t.run] for t in tasks]
        wall = before + time.perf_counter() - clock
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        summary, timing = write_outputs(tmp, sc, args, results, command, wall)
        _replace_folder(tmp, out)
        tmp = None
        shutil.rmtree(partial, ignore_errors=True)
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, _Terminated) else "interrupted"
        if partial.is_dir() and (finished or not created):
            print(f"\ncompare: {what} after {len(finished)} of {len(tasks)} runs; {out} was left as it was. "
                  f"The finished runs are kept in {partial}: complete them with 'compare --resume {out}'",
                  file=sys.stderr)
        else:
            if created:
                shutil.rmtree(partial, ignore_errors=True)
            print(f"\ncompare: {what} before any run finished; {out} was left as it was and nothing was kept",
                  file=sys.stderr)
        return 130
    except BrokenProcessPool:
        print(f"\ncompare: error: a worker process died (killed, or out of memory) after {len(finished)} of "
              f"{len(tasks)} runs; {out} was left as it was. The finished runs are kept in {partial}: complete "
              f"them with 'compare --resume {out}'", file=sys.stderr)
        return 1
    except OSError as exc:
        if created and not finished:
            shutil.rmtree(partial, ignore_errors=True)
        kept = f"; the finished runs are kept in {partial}" if partial.is_dir() and finished else ""
        print(f"compare: error: cannot write the results: {exc}{kept}", file=sys.stderr)
        return 1
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if not args.quiet:
        print(report.terminal_summary(summary, timing))
        print(f"\n{len(tasks)} runs in {time.perf_counter() - start:.1f} s; results in {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
