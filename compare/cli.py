"""`compare`: RHAO, B1-B4 and the whole-horizon OCP side by side -> CSV tables, figures, report.

Results are written to a temporary sibling folder and moved into place only when complete, so an
interrupted or failed run never leaves a folder that looks finished, and an existing output folder is
replaced as a whole.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import pandas as pd

from ocp import Scenario, ScenarioError, load_scenario, model
from ocp.scenario import scenario_to_dict
from rhao import POLICIES
from rhao.mpc import parse_window
from rhao.simulate import METHOD_NAMES

from . import plots, report, tables, tomlio
from .experiment import BASELINES, OCP_CHOICES, RunResult, Task, run_tasks

INFORMATION = ("clairvoyant", "nominal")
VERSIONED = ("rhao-bench", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "pandas", "matplotlib")


class UsageError(Exception):
    """Bad command-line input: reported in one line with exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):                 # one line, no usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="compare", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                description="Run RHAO, the baselines B1-B4 and the whole-horizon OCP on the same Monte-Carlo "
                            "realisations and report every method's optimality gap.")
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
    p.add_argument("--config", type=Path, default=None, help="TOML file of scenario overrides")
    p.add_argument("--out", type=Path, default=Path("results"), help="output folder (replaced when complete)")
    p.add_argument("--jobs", type=int, default=1, help="parallel worker processes (results identical to --jobs 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary table")
    return p


def _check(args) -> Scenario:
    if args.horizon is not None and args.horizon < 1:
        raise UsageError(f"--horizon = {args.horizon}: allowed an integer >= 1")
    if args.runs is not None and args.runs < 1:
        raise UsageError(f"--runs = {args.runs}: allowed an integer >= 1")
    if args.seed < 0:
        raise UsageError(f"--seed = {args.seed}: allowed an integer >= 0")
    if not args.ocp_time_limit > 0:
        raise UsageError(f"--ocp-time-limit = {args.ocp_time_limit}: allowed a number > 0 (seconds)")
    if args.ocp_max_iter < 1:
        raise UsageError(f"--ocp-max-iter = {args.ocp_max_iter}: allowed an integer >= 1")
    if args.jobs < 1:
        raise UsageError(f"--jobs = {args.jobs}: allowed an integer >= 1")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in POLICIES]
    if unknown or not methods:
        raise UsageError(f"--methods: unknown method '{unknown[0] if unknown else ''}'; allowed a comma list of "
                         f"{METHOD_NAMES}")
    args.methods = tuple(dict.fromkeys(methods))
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


def _progress(total: int, quiet: bool):
    start = time.perf_counter()
    count = [0]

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
    doc["experiment"] = {"seed": args.seed, "runs": sc.runs, "horizon": sc.horizon, "methods": list(args.methods),
                         "ocp": args.ocp, "information": args.information,
                         "ocp_time_limit": args.ocp_time_limit, "ocp_max_iter": args.ocp_max_iter,
                         "git_commit": _git_commit(),
                         **{f"version_{k.replace('-', '_')}": v for k, v in versions.items()}}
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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    start = time.perf_counter()
    try:
        args = build_parser().parse_args(argv)
        sc = _check(args)
    except (UsageError, ScenarioError) as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    tasks = [Task(sc, args.seed, r, args.methods, args.ocp, args.information, args.ocp_time_limit, args.ocp_max_iter)
             for r in range(sc.runs)]
    out = args.out.resolve()
    tmp = None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        results = run_tasks(tasks, args.jobs, on_done=_progress(len(tasks), args.quiet))
        wall = time.perf_counter() - start
        command = "compare " + " ".join(argv) if argv else "compare"
        summary, timing = write_outputs(tmp, sc, args, results, command, wall)
        _replace_folder(tmp, out)
        tmp = None
    except KeyboardInterrupt:
        print(f"\ncompare: interrupted; {out} was left as it was", file=sys.stderr)
        return 130
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if not args.quiet:
        print(report.terminal_summary(summary, timing))
        print(f"\n{len(tasks)} runs in {time.perf_counter() - start:.1f} s; results in {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
