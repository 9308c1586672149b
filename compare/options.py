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
from rhao import method_name
from rhao.simulate import METHOD_NAMES, replica_offset

from . import validate
from .engine import CLUSTER_HINT, UsageError, check_scheduler
from .experiment import BASELINES, DEFAULT_GAP_TOL, DEFAULT_REPLICAS, OCP_CHOICES

INFORMATION = ("clairvoyant", "nominal")
MAX_WORKER_TIMEOUT = 7 * 86400.0                 # s: a batch queue may take days; beyond, a typo
MAX_STARTS = 1000                                  # a typo guard: each start is one NLP solve per run
MAX_REPLICAS = 1000                                # a typo guard: each replica is one closed loop per method and run


# options that may differ between a comparison or sweep and its resumption (none of them changes a result):
# `compare --resume` and `compare sweep --resume` take these from the new command line
RESUMABLE = ("jobs", "scheduler", "worker_timeout", "quiet", "resume", "yes")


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
    p.add_argument("--ocp", default="both", choices=OCP_CHOICES,
                   help="whole-horizon reference: relaxed and/or fixed admission (plus the rounded repair); "
                        "none: no gaps (a sweep plots the ratio to each run's best method instead)")
    p.add_argument("--information", default="clairvoyant", choices=INFORMATION,
                   help="what the OCP plans on: the realised target path (clairvoyant) or the prior-mean path")
    p.add_argument("--ocp-time-limit", type=float, default=60.0,
                   help="Ipopt wall-time limit per OCP solve, s; a truncated solve is scored and reported as such")
    p.add_argument("--ocp-max-iter", type=int, default=300,
                   help="Ipopt iteration limit per OCP solve; a truncated solve is scored and reported as such")
    p.add_argument("--ocp-starts", type=int, default=DEFAULT_STARTS, metavar="K",
                   help="diverse formations in the reference's multi-start of fixed-mode solves, besides the pursuit "
                        "plan and the best heuristic's schedule (ocp.reference.diverse_starts)")
    p.add_argument("--ocp-gap-tol", type=float, default=DEFAULT_GAP_TOL, metavar="TOL",
                   help="stop the reference's multi-starts once a feasible plan is within this fraction above the "
                        "run's certified lower bound (0: solve every start; without --bound every start is solved)")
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


def check(args) -> Scenario:
    """Validate the common options (normalising ``args.methods``); the scenario they select.  The output
    folder and the work size are each command's (`compare.validate.output_folder`, `confirm_work`)."""
    if args.horizon is not None and args.horizon < 1:
        raise UsageError(f"--horizon = {args.horizon}: allowed an integer >= 1")
    if args.runs is not None and args.runs < 1:
        raise UsageError(f"--runs = {args.runs}: allowed an integer >= 1")
    validate.integer_option("--seed", args.seed, 0, validate.TOML_INT_MAX, "a TOML integer, written to scenario.toml")
    if not args.ocp_time_limit > 0:
        raise UsageError(f"--ocp-time-limit = {args.ocp_time_limit}: allowed a number > 0 (seconds)")
    validate.integer_option("--ocp-max-iter", args.ocp_max_iter, 1, validate.INT_MAX, "Ipopt's int")
    check_executor(args)
    if not 0 <= args.ocp_starts <= MAX_STARTS:
        raise UsageError(f"--ocp-starts = {args.ocp_starts}: allowed an integer from 0 to {MAX_STARTS}")
    if not 1 <= args.replicas <= MAX_REPLICAS:
        raise UsageError(f"--replicas = {args.replicas}: allowed an integer from 1 to {MAX_REPLICAS}")
    try:
        replica_offset()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if not 0 <= args.ocp_gap_tol < math.inf:
        raise UsageError(f"--ocp-gap-tol = {args.ocp_gap_tol}: allowed a finite number >= 0 (a fraction of the bound)")
    methods = parse_methods(args.methods) if isinstance(args.methods, str) else tuple(args.methods)
    if not methods:
        raise UsageError(f"--methods: empty; allowed a comma list of {METHOD_NAMES}")
    if any(":" in m for m in methods) and os.getcwd() not in sys.path:
        sys.path.insert(1, os.getcwd())   # `module:Class` may name a module in the current folder, as for `python -m`
    names = {}
    for m in methods:
        try:
            name = method_name(m)
        except ValueError as exc:
            raise UsageError(f"--methods: {exc}; allowed a comma list of {METHOD_NAMES}") from None
        if name in names:
            raise UsageError(f"--methods: '{m}' and '{names[name]}' are both named '{name}'")
        names[name] = m
    args.methods = methods
    sc = load_scenario(args.config)
    overrides = {k: v for k, v in (("horizon", args.horizon), ("runs", args.runs)) if v is not None}
    return sc.replace(**overrides) if overrides else sc


def check_executor(args) -> None:
    """Validate the options that choose the executor (``--jobs``, ``--scheduler``, ``--worker-timeout``),
    which a resumed command may change."""
    validate.integer_option("--jobs", args.jobs, 1, validate.MAX_JOBS)
    if not 0 < args.worker_timeout <= MAX_WORKER_TIMEOUT:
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
