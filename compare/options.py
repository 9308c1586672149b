"""The options `compare` and `compare sweep` share: one parent parser, one validation.

Each command adds its own options (``--out``, ``--resume``, the sweep's grid) to a parser built with
``parents=[common_parser()]``, so a shared option has one name, one default and one help text.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from ocp import Scenario, load_scenario
from ocp.reference import DEFAULT_STARTS
from ocp.scenario import read_config
from rhao import method_name
from rhao.simulate import METHOD_NAMES, replica_offset

from . import validate
from .checkpoint import SETTINGS
from .engine import CLUSTER_HINT, UsageError, check_scheduler, plugin_sources
from .experiment import BASELINES, DEFAULT_GAP_TOL, DEFAULT_OCP_MAX_ITER, DEFAULT_REPLICAS, OCP_CHOICES
from .isolation import DEFAULT_TIME_LIMIT, memory_limit

INFORMATION = ("clairvoyant", "nominal")
MAX_WORKER_TIMEOUT = 7 * 86400.0                 # s: a batch queue may take days; beyond, a typo
MAX_STARTS = 1000                                  # a typo guard: each start is one NLP solve per run
MAX_METHOD_TIME_LIMIT = 7 * 86400.0              # s: a slot may take a day of a slow solver; beyond, a typo
MAX_REPLICAS = 1000                                # a typo guard: each replica is one closed loop per method and run


# options that may differ between a comparison or sweep and its resumption (none of them changes a result; the
# time limit only the rows of a method that breaks it): `compare --resume` and `compare sweep --resume` take these
# from the new command line
RESUMABLE = ("jobs", "scheduler", "worker_timeout", "quiet", "resume", "yes", "method_time_limit")


def resumable_flags() -> str:
    """The options of `RESUMABLE` as the ``--resume`` help texts name them: ``--jobs, ... and --yes``."""
    flags = ["--" + name.replace("_", "-") for name in RESUMABLE if name != "resume"]
    return ", ".join(flags[:-1]) + " and " + flags[-1]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Prints an option's default once: not where the help text already states it, nor for None or a flag's
    False (a default of 0 is shown)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False \
                or action.default is argparse.SUPPRESS:
            return text
        return super()._get_help_string(action)


def common_parser() -> argparse.ArgumentParser:
    """The parent parser of both commands (no --help of its own)."""
    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    p.add_argument("--horizon", type=int, default=None,
                   help="mission horizon T in slots (default: the scenario's, 60)")
    p.add_argument("--runs", type=int, default=None,
                   help="Monte-Carlo realisations (per grid point in a sweep; default: the scenario's, 10)")
    p.add_argument("--seed", type=int, default=0, help="experiment seed; run r uses SeedSequence([seed, r])")
    p.add_argument("--methods", default=",".join(BASELINES),
                   help=f"comma list of closed-loop methods, of {METHOD_NAMES}: e.g. mpc-5, or mypkg.mymod:MyPolicy "
                        "for any importable rhao.Policy subclass (docs/methods.md)")
    p.add_argument("--ocp", default="both", metavar="{" + ",".join(OCP_CHOICES) + "}",
                   help="whole-horizon reference: relaxed and/or fixed admission (plus the rounded repair); "
                        "none: no gaps (a sweep plots the ratio to each run's best method instead)")
    p.add_argument("--information", default="clairvoyant", metavar="{" + ",".join(INFORMATION) + "}",
                   help="what the OCP plans on: the realised target path (clairvoyant) or the prior-mean path")
    p.add_argument("--ocp-time-limit", type=float, default=60.0,
                   help="Ipopt wall-time limit per OCP solve, s; a truncated solve is scored and reported as such")
    p.add_argument("--ocp-max-iter", type=int, default=DEFAULT_OCP_MAX_ITER,
                   help="Ipopt iteration limit per OCP solve; a truncated solve is scored and reported as such")
    p.add_argument("--ocp-starts", type=int, default=DEFAULT_STARTS, metavar="K",
                   help="diverse formations in the reference's multi-start of fixed-mode solves, besides the pursuit "
                        "plan and the best heuristic's schedule (ocp.reference.diverse_starts)")
    p.add_argument("--ocp-gap-tol", type=float, default=DEFAULT_GAP_TOL, metavar="TOL",
                   help="stop the reference's multi-starts once a feasible plan is within this fraction above the "
                        "run's certified lower bound (0: solve every start; without --bound every start is solved)")
    p.add_argument("--method-time-limit", type=float, default=DEFAULT_TIME_LIMIT, metavar="S",
                   help="wall-time limit of a closed-loop method for its start and for each slot's decision, s (0: "
                        "none); a method over it gets an error row for the run (docs/faults.md)")
    p.add_argument("--replicas", type=int, default=DEFAULT_REPLICAS, metavar="R",
                   help="closed-loop trajectories per run and method: replica k >= 1 starts the estimator perturbed "
                        "by a relative 1e-12, so the spread says how much of a trajectory is chance; the reference "
                        "and the bound are shared")
    p.add_argument("--bound", action=argparse.BooleanOptionalAction, default=True,
                   help="compute each run's certified lower bound on (P) (ocp.lower_bound), so every gap is a "
                        "bracket (default: on)")
    p.add_argument("--config", type=Path, default=None, help="TOML file of scenario overrides")
    p.add_argument("--jobs", type=int, default=1,
                   help="parallel worker processes (results identical to --jobs 1)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the tasks on the Dask distributed cluster at ADDRESS (e.g. tcp://10.0.0.5:8786) "
                        f"instead of local processes; needs {CLUSTER_HINT}")
    p.add_argument("--worker-timeout", type=float, default=120.0, metavar="S",
                   help="with --scheduler: how long to wait for the first worker to connect, s")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary table")
    p.add_argument("--yes", action="store_true",
                   help=f"run even above {validate.WORK_CONFIRM:,} agent-slots, sum of (N + M) T over the runs "
                        "(docs/scenario.md)")
    return p


def parse_methods(text: str) -> tuple[str, ...]:
    """A ``--methods`` value as the tuple the tasks hold (stripped, duplicates dropped, order kept)."""
    return tuple(dict.fromkeys(m.strip() for m in text.split(",") if m.strip()))


def check(args, plugins: list[str] | None = None, source: str = "") -> Scenario:
    """Validate the common options (`check_settings`); the scenario they select (``--config``, ``--horizon``,
    ``--runs``).  The output folder and the work size are each command's (`compare.validate.output_folder`,
    `confirm_work`)."""
    check_settings(args, plugins, source)
    sc = load_scenario(args.config)
    overrides = {k: v for k, v in (("horizon", args.horizon), ("runs", args.runs)) if v is not None}
    return sc.replace(**overrides) if overrides else sc


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def check_settings(args, plugins: list[str] | None = None, source: str = "") -> None:
    """Validate every common option's type and range (normalising ``args.methods`` to a tuple), with the same
    one-line `UsageError` whether the value comes from the command line, `run_comparison`, a resumed task file
    or a ``--config`` file's [experiment] table.

    A ``module:Class`` method is imported to check it.  With `plugins` (the methods come from a file named by
    `source`, not from the user) it is imported only if its module's source has the sha256 recorded there
    (`compare.engine.plugin_sources`): nothing a file merely names is executed, and a changed plug-in is
    refused."""
    for flag in ("horizon", "runs"):
        value = getattr(args, flag)
        if value is not None and not (_is_int(value) and value >= 1):
            raise UsageError(f"--{flag} = {value}: allowed an integer >= 1")
    validate.integer_option("--seed", args.seed, 0, validate.TOML_INT_MAX, "a TOML integer, written to scenario.toml")
    for flag, value in (("--ocp", args.ocp), ("--information", args.information)):
        choices = OCP_CHOICES if flag == "--ocp" else INFORMATION
        if not isinstance(value, str) or value not in choices:
            raise UsageError(f"{flag} = {value!r}: allowed one of {', '.join(choices)}")
    if not (_is_number(args.ocp_time_limit) and args.ocp_time_limit > 0):
        raise UsageError(f"--ocp-time-limit = {args.ocp_time_limit}: allowed a number > 0 (seconds)")
    validate.integer_option("--ocp-max-iter", args.ocp_max_iter, 1, validate.INT_MAX, "Ipopt's int")
    if not 0 <= args.method_time_limit <= MAX_METHOD_TIME_LIMIT:
        raise UsageError(f"--method-time-limit = {args.method_time_limit}: allowed a number of seconds from 0 (no "
                         f"limit) to {MAX_METHOD_TIME_LIMIT:g}")
    check_executor(args)
    validate.integer_option("--ocp-starts", args.ocp_starts, 0, MAX_STARTS)
    validate.integer_option("--replicas", args.replicas, 1, MAX_REPLICAS)
    if not isinstance(args.bound, bool):
        raise UsageError(f"--bound = {args.bound!r}: allowed true or false (--bound or --no-bound)")
    try:
        replica_offset()
        memory_limit()                             # the environment's settings, before any work
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if not (_is_number(args.ocp_gap_tol) and 0 <= args.ocp_gap_tol < math.inf):
        raise UsageError(f"--ocp-gap-tol = {args.ocp_gap_tol}: allowed a finite number >= 0 (a fraction of the bound)")
    args.methods = _methods(args.methods, plugins, source)


def _methods(given, plugins: list[str] | None, source: str) -> tuple[str, ...]:
    """The checked methods: every one known or an importable, verified ``module:Class`` plug-in."""
    if isinstance(given, str):
        methods = parse_methods(given)
    elif isinstance(given, list | tuple) and all(isinstance(m, str) for m in given):
        methods = tuple(dict.fromkeys(m.strip() for m in given if m.strip()))
    else:
        raise UsageError(f"--methods = {given!r}: allowed a comma list of {METHOD_NAMES}")
    if not methods:
        raise UsageError(f"--methods: empty; allowed a comma list of {METHOD_NAMES}")
    if any(":" in m for m in methods) and os.getcwd() not in sys.path:
        sys.path.insert(1, os.getcwd())   # `module:Class` may name a module in the current folder, as for `python -m`
    if plugins is not None:
        _check_plugins(methods, plugins, source)
    names = {}
    for m in methods:
        try:
            name = method_name(m)
        except ValueError as exc:
            raise UsageError(f"--methods: {exc}; allowed a comma list of {METHOD_NAMES}") from None
        if name in names:
            raise UsageError(f"--methods: '{m}' and '{names[name]}' are both named '{name}'")
        names[name] = m
    return methods


def _check_plugins(methods: tuple[str, ...], plugins: list[str], source: str) -> None:
    """Every ``module:Class`` of `methods` (read from `source`) must be a plug-in `source` recorded, whose source
    is the same now (`compare.engine.plugin_sources`); checked before anything is imported."""
    recorded = dict(p.split("=", 1) for p in plugins if isinstance(p, str) and "=" in p) \
        if isinstance(plugins, list | tuple) else {}
    for m in methods:
        if ":" not in m:
            continue
        module = m.partition(":")[0]
        if module not in recorded:
            raise UsageError(f"{source}: names the plug-in method '{m}' but records no source of module '{module}': "
                             "refusing to import what a file names; give it with --methods to run it")
        now = plugin_sources([m])
        if not now:
            raise UsageError(f"{source}: the plug-in module '{module}' of '{m}' cannot be found from {os.getcwd()}; "
                             "run from the folder where the run started")
        if now[0] != f"{module}={recorded[module]}":
            raise UsageError(f"{source}: the plug-in module '{module}' of '{m}' changed since it was recorded; its "
                             "results would mix two versions: start afresh")


# the settings an output's scenario.toml records in its [experiment] table and `--config` takes back from it
RERUN = SETTINGS


def apply_config_settings(args, given: set[str]) -> list[str] | None:
    """Take the settings of `RERUN` not in `given` from the ``[experiment]`` table of ``args.config`` (the
    ``scenario.toml`` of an output folder), so that ``compare --config OUT/scenario.toml`` reruns that
    comparison; a config without the table changes nothing.  Returns the plug-in record to check the methods
    against when they come from the file (`check_settings`), else None."""
    if args.config is None:
        return None
    experiment = read_config(args.config).get("experiment")
    if not isinstance(experiment, dict):
        return None
    for key in RERUN:
        if key not in given and key in experiment:
            setattr(args, key, experiment[key])
    return experiment.get("plugin_sources", []) if "methods" not in given and "methods" in experiment else None


def check_executor(args) -> None:
    """Validate the options that choose the executor (``--jobs``, ``--scheduler``, ``--worker-timeout``),
    which a resumed command may change."""
    validate.integer_option("--jobs", args.jobs, 1, validate.MAX_JOBS)
    if not (_is_number(args.worker_timeout) and 0 < args.worker_timeout <= MAX_WORKER_TIMEOUT):
        raise UsageError(f"--worker-timeout = {args.worker_timeout}: allowed a number of seconds > 0 and "
                         f"<= {MAX_WORKER_TIMEOUT:g}")
    if args.scheduler is not None:
        validate.scheduler_address(args.scheduler)
    check_scheduler(args.scheduler, args.jobs)


def first_difference(mine: dict, stored: dict, prefix: str = "") -> str:
    """The first (dotted) key where the settings given now differ from an interrupted run's ("" if none)."""
    for key in sorted(set(mine) | set(stored)):
        x, y = mine.get(key), stored.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            found = first_difference(x, y, f"{prefix}{key}.")
            if found:
                return found
        elif x != y:
            return f"{prefix}{key} = {x!r}, the interrupted run's {y!r}"
    return ""
