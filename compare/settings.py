"""The settings of a comparison or a sweep: frozen dataclasses, checked when they are built.

* `Settings`: what a result depends on (seed, methods, the reference's and the bound's options); a `Task`
  holds one, the checkpoints and ``scenario.toml`` record it (`Settings.record`), ``--resume`` and
  ``--config OUT/scenario.toml`` build it back (`Settings.from_record`).
* `Execution`: how the tasks run (``--jobs``, ``--scheduler``, ...), which a resumed command may change.
* `Selection`: which scenario (``--config``, ``--horizon``, ``--runs``).

They are the one source of truth: the command line's options are made from their fields (`compare.parser`),
and `compare.run_comparison` takes the same names.  Every mode is an enum; a value outside its range fails at
construction with `UsageError` (one line naming the option and the allowed values).  A ``module:Class`` method
is only checked for its form here: `Settings.resolve_methods` imports it (never a method a file merely names
without its recorded source hash).

This module imports nothing heavy, so that ``compare --help`` answers at once.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
from dataclasses import dataclass, field, fields
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

from ocp.modes import Information, Mode

from . import validate
from .errors import UsageError

if TYPE_CHECKING:
    from ocp import Scenario

BASELINES = ("rhao", "rhao-ls", "rhao-prox", "b1-static", "b2-fixed-delta", "b2-deflect", "b3-greedy", "b4-random")
# --ocp-gap-tol: a multi-start stops once a feasible plan is within this fraction above the run's certified
# lower bound (`ocp.reference.solve_references`); then any start left could lower it by at most that fraction
DEFAULT_GAP_TOL = 0.02
# --ocp-max-iter: Ipopt iterations per OCP solve.  At N = 3 and T = 60 every solve converges in under 70; at
# N = 2 a solve from the default starts needs 400-1700 (docs/reference.md), and one stopped before converging
# ends at an iterate that depends on the machine's last bits
DEFAULT_OCP_MAX_ITER = 3000
# --replicas: closed-loop trajectories per realisation (`Realisation.initial_estimate`); 4 keeps `make compare`
# near a minute on 2 cores and gives 40 trajectories per method for the rates' intervals (docs/outputs.md)
DEFAULT_REPLICAS = 4
DEFAULT_STARTS = 4                 # --ocp-starts: diverse formations of the reference's multi-start
DEFAULT_METHOD_TIME_LIMIT = 600.0  # s: --method-time-limit (compare.isolation)
MAX_WORKER_TIMEOUT = 7 * 86400.0   # s: a batch queue may take days; beyond, a typo
MAX_STARTS = 1000                  # a typo guard: each start is one NLP solve per run
MAX_METHOD_TIME_LIMIT = 7 * 86400.0  # s: a slot may take a day of a slow solver; beyond, a typo
MAX_REPLICAS = 1000                # a typo guard: each replica is one closed loop per method and run
CLUSTER_HINT = "pip install 'rhao-bench[cluster]'"
PLUGIN = re.compile(r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*:[A-Za-z_]\w*")   # ``package.module:Class``


class OCPChoice(StrEnum):
    """``--ocp``: which whole-horizon solves make up each run's reference."""
    BOTH = "both"
    RELAXED = "relaxed"
    FIXED = "fixed"
    NONE = "none"

    @property
    def modes(self) -> tuple[Mode, ...]:
        """The admission modes solved."""
        return {"both": (Mode.RELAXED, Mode.FIXED), "relaxed": (Mode.RELAXED,), "fixed": (Mode.FIXED,),
                "none": ()}[self.value]

    @property
    def rows(self) -> tuple[str, ...]:
        """The reference's rows in the tables: one per mode solved, and the rounded repair of the relaxed one."""
        return tuple(f"ocp-{m}" for m in (Mode.RELAXED, Mode.FIXED) if m in self.modes) + \
            ("ocp-rounded",) * (Mode.RELAXED in self.modes)


ALL_REFERENCE_ROWS = OCPChoice.BOTH.rows      # in table order
BOUND_ROW = "lower-bound"                     # the bound's row of timing.csv


class Role(StrEnum):
    """What a row of the tables is: a closed-loop method, a candidate of the reference, or the bound."""
    METHOD = "method"
    REFERENCE = "reference"
    BOUND = "bound"


def choose(kind: type[StrEnum], value, flag: str):
    """`value` as a member of the enum `kind`, else `UsageError` naming `flag` and the allowed values."""
    try:
        return kind(value)
    except ValueError:
        raise UsageError(f"{flag} = {value!r}: allowed one of {', '.join(m.value for m in kind)}") from None


def option(help: str, metavar: str | None = None, resumable: bool = False) -> dict:
    """A field's metadata: its command-line help (and metavar); `resumable`: a resumed command may change it
    (it does not change a result)."""
    return {"help": help, "metavar": metavar, "resumable": resumable}


def flag(name: str) -> str:
    """The command-line option of a field: ``ocp_gap_tol`` -> ``--ocp-gap-tol``."""
    return "--" + name.replace("_", "-")


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def integer(name: str, value, lo: int, hi: int, why: str = "") -> None:
    """`value` is an integer from `lo` to `hi` (`compare.validate.integer_option`, named by the field's option)."""
    validate.integer_option(flag(name), value, lo, hi, why)


def _frozen_set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def parse_methods(given) -> tuple[str, ...]:
    """A ``--methods`` value (a comma list, or a list of names) as a tuple: stripped, duplicates dropped, order
    kept; `UsageError` if it is none of these or empty."""
    if isinstance(given, str):
        given = given.split(",")
    if not isinstance(given, list | tuple) or not all(isinstance(m, str) for m in given):
        raise UsageError(f"--methods = {given!r}: allowed a comma list of methods (docs/methods.md)")
    methods = tuple(dict.fromkeys(m.strip() for m in given if m.strip()))
    if not methods:
        raise UsageError(f"--methods: empty; allowed a comma list of {_method_names()}")
    return methods


def _method_names() -> str:
    from rhao.simulate import METHOD_NAMES

    return METHOD_NAMES


@dataclass(frozen=True)
class Settings:
    """What a comparison's results depend on; `UsageError` at construction for any value out of range."""

    seed: int = field(default=0, metadata=option("experiment seed; run r uses SeedSequence([seed, r])"))
    methods: tuple[str, ...] = field(default=BASELINES, metadata=option(
        "comma list of closed-loop methods: the built-ins of docs/methods.md, mpc-W for a window of W slots, or "
        "mypkg.mymod:MyPolicy for any importable rhao.Policy subclass"))
    ocp: OCPChoice = field(default=OCPChoice.BOTH, metadata=option(
        "whole-horizon reference: relaxed and/or fixed admission (plus the rounded repair); none: no gaps (a "
        "sweep plots the ratio to each run's best method instead)"))
    information: Information = field(default=Information.CLAIRVOYANT, metadata=option(
        "what the OCP plans on: the realised target path (clairvoyant) or the prior-mean path"))
    ocp_time_limit: float = field(default=60.0, metadata=option(
        "Ipopt wall-time limit per OCP solve, s; a truncated solve is scored and reported as such"))
    ocp_max_iter: int = field(default=DEFAULT_OCP_MAX_ITER, metadata=option(
        "Ipopt iteration limit per OCP solve; a truncated solve is scored and reported as such"))
    ocp_starts: int = field(default=DEFAULT_STARTS, metadata=option(
        "diverse formations in the reference's multi-start of fixed-mode solves, besides the pursuit plan and the "
        "best heuristic's schedule (ocp.reference.diverse_starts)", "K"))
    ocp_gap_tol: float = field(default=DEFAULT_GAP_TOL, metadata=option(
        "stop the reference's multi-starts once a feasible plan is within this fraction above the run's certified "
        "lower bound (0: solve every start; without --bound every start is solved)", "TOL"))
    method_time_limit: float = field(default=DEFAULT_METHOD_TIME_LIMIT, metadata=option(
        "wall-time limit of a closed-loop method for its start and for each slot's decision, s (0: none); a "
        "method over it gets an error row for the run (docs/faults.md)", "S", resumable=True))
    replicas: int = field(default=DEFAULT_REPLICAS, metadata=option(
        "closed-loop trajectories per run and method: replica k >= 1 starts the estimator perturbed by a relative "
        "1e-12, so the spread says how much of a trajectory is chance; the reference and the bound are shared",
        "R"))
    bound: bool = field(default=True, metadata=option(
        "compute each run's certified lower bound on (P) (ocp.lower_bound), so every gap is a bracket"))

    def __post_init__(self):
        integer("seed", self.seed, 0, validate.TOML_INT_MAX, "a TOML integer, written to scenario.toml")
        _frozen_set(self, "methods", parse_methods(self.methods))
        _frozen_set(self, "ocp", choose(OCPChoice, self.ocp, "--ocp"))
        _frozen_set(self, "information", choose(Information, self.information, "--information"))
        if not (_is_number(self.ocp_time_limit) and self.ocp_time_limit > 0):
            raise UsageError(f"--ocp-time-limit = {self.ocp_time_limit}: allowed a number > 0 (seconds)")
        integer("ocp_max_iter", self.ocp_max_iter, 1, validate.INT_MAX, "Ipopt's int")
        if not (_is_number(self.method_time_limit) and 0 <= self.method_time_limit <= MAX_METHOD_TIME_LIMIT):
            raise UsageError(f"--method-time-limit = {self.method_time_limit}: allowed a number of seconds from 0 "
                             f"(no limit) to {MAX_METHOD_TIME_LIMIT:g}")
        integer("ocp_starts", self.ocp_starts, 0, MAX_STARTS)
        integer("replicas", self.replicas, 1, MAX_REPLICAS)
        if not isinstance(self.bound, bool):
            raise UsageError(f"--bound = {self.bound!r}: allowed true or false (--bound or --no-bound)")
        if not (_is_number(self.ocp_gap_tol) and 0 <= self.ocp_gap_tol < math.inf):
            raise UsageError(f"--ocp-gap-tol = {self.ocp_gap_tol}: allowed a finite number >= 0 (a fraction of the "
                             "bound)")
        for m in self.methods:
            if ":" not in m:
                _builtin(m)
            elif not PLUGIN.fullmatch(m):
                raise UsageError(f"--methods: '{m}' is not package.module:Class; allowed a comma list of "
                                 f"{_method_names()}")

    # -- records ---------------------------------------------------------------------------------------------
    def record(self, resumable: bool = True) -> dict:
        """The settings as plain TOML / JSON values (the methods a list, the enums their strings); without
        `resumable`, only those a result depends on (what a resume must match)."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)
                if resumable or not f.metadata["resumable"]}

    @classmethod
    def from_record(cls, doc: dict, **changes) -> Settings:
        """The settings of a record (`record`; keys it lacks take their defaults), with `changes`."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in doc.items() if k in names} | changes)

    def replace(self, **changes) -> Settings:
        """A copy with `changes`, checked again."""
        return dataclasses.replace(self, **changes)

    # -- the methods -----------------------------------------------------------------------------------------
    def resolve_methods(self, plugins: list[str] | None = None, source: str = "") -> None:
        """Check that every method can run: a built-in by name, a ``module:Class`` plug-in by importing it.

        With `plugins` (the methods come from a file named by `source`, not from the user) a plug-in is imported
        only if its module's source has the sha256 recorded there (`compare.provenance.plugin_sources`): nothing a
        file merely names is executed, and a changed plug-in is refused.  `UsageError` if any cannot run or two
        are named alike."""
        from rhao import method_name

        if any(":" in m for m in self.methods) and os.getcwd() not in sys.path:
            sys.path.insert(1, os.getcwd())   # `module:Class` may name a module in the current folder, as for -m
        if plugins is not None:
            _check_plugins(self.methods, plugins, source)
        names = {}
        for m in self.methods:
            try:
                name = method_name(m)
            except ValueError as exc:
                raise UsageError(f"--methods: {exc}; allowed a comma list of {_method_names()}") from None
            if name in names:
                raise UsageError(f"--methods: '{m}' and '{names[name]}' are both named '{name}'")
            names[name] = m

    def roles(self) -> dict[str, Role]:
        """Every row a task of these settings computes, in table order, with what it is: the closed-loop
        methods by their row names (`rhao.method_name`), the reference's candidates, the bound."""
        from rhao import method_name

        out = {method_name(m): Role.METHOD for m in self.methods}
        out.update({name: Role.REFERENCE for name in self.ocp.rows})
        if self.bound:
            out[BOUND_ROW] = Role.BOUND
        return out

    def method_rows(self) -> list[str]:
        """The closed-loop methods' row names, in the order given."""
        return [name for name, role in self.roles().items() if role is Role.METHOD]


def _builtin(m: str) -> None:
    from rhao import method_name

    try:
        method_name(m)
    except ValueError as exc:
        raise UsageError(f"--methods: {exc}; allowed a comma list of {_method_names()}") from None


def _plain(value):
    if isinstance(value, StrEnum):
        return value.value
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, Path):
        return str(value)
    return value


def _check_plugins(methods: tuple[str, ...], plugins: list[str], source: str) -> None:
    """Every ``module:Class`` of `methods` (read from `source`) must be a plug-in `source` recorded, whose source
    is the same now (`compare.provenance.plugin_sources`); checked before anything is imported."""
    from .provenance import plugin_sources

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


@dataclass(frozen=True)
class Execution:
    """How the tasks run; none of it changes a result, so a resumed command may change all of it."""

    jobs: int = field(default=1, metadata=option("parallel worker processes (results identical to --jobs 1)",
                                                 resumable=True))
    scheduler: str | None = field(default=None, metadata=option(
        "run the tasks on the Dask distributed cluster at ADDRESS (e.g. tcp://10.0.0.5:8786) instead of local "
        f"processes; needs {CLUSTER_HINT}", "ADDRESS", resumable=True))
    worker_timeout: float = field(default=120.0, metadata=option(
        "with --scheduler: how long to wait for the first worker to connect, s", "S", resumable=True))
    quiet: bool = field(default=False, metadata=option("no progress line and no summary table", resumable=True))
    yes: bool = field(default=False, metadata=option(
        f"run even above {validate.WORK_CONFIRM:,} agent-slots, sum of (N + M) T over the runs (docs/scenario.md)",
        resumable=True))

    def __post_init__(self):
        integer("jobs", self.jobs, 1, validate.MAX_JOBS)
        if not (_is_number(self.worker_timeout) and 0 < self.worker_timeout <= MAX_WORKER_TIMEOUT):
            raise UsageError(f"--worker-timeout = {self.worker_timeout}: allowed a number of seconds > 0 and "
                             f"<= {MAX_WORKER_TIMEOUT:g}")
        for name in ("quiet", "yes"):
            if not isinstance(getattr(self, name), bool):
                raise UsageError(f"{flag(name)} = {getattr(self, name)!r}: allowed true or false")
        if self.scheduler is not None:
            validate.scheduler_address(self.scheduler)
            if self.jobs != 1:
                raise UsageError("--jobs and --scheduler: allowed one of them (the cluster decides its own workers)")

    def check_cluster(self) -> None:
        """`UsageError` unless ``--scheduler`` can be used: Dask distributed is installed."""
        if self.scheduler is None:
            return
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise UsageError(f"--scheduler needs Dask distributed: {CLUSTER_HINT}") from None


@dataclass(frozen=True)
class Selection:
    """Which scenario: the defaults, or a TOML file of overrides, with the horizon and the runs given."""

    config: Path | None = field(default=None, metadata=option("TOML file of scenario overrides"))
    horizon: int | None = field(default=None, metadata=option(
        "mission horizon T in slots (default: the scenario's, 60)"))
    runs: int | None = field(default=None, metadata=option(
        "Monte-Carlo realisations (per grid point in a sweep; default: the scenario's, 10)"))

    def __post_init__(self):
        for name in ("horizon", "runs"):
            value = getattr(self, name)
            if value is not None and not (_is_int(value) and value >= 1):
                raise UsageError(f"--{name} = {value}: allowed an integer >= 1")
        if self.config is not None:
            _frozen_set(self, "config", Path(self.config))

    def overrides(self) -> dict:
        return {k: v for k, v in (("horizon", self.horizon), ("runs", self.runs)) if v is not None}

    def scenario(self, base: Scenario | None = None) -> Scenario:
        """The scenario selected: `base` (default: the config file's, or the defaults) with the horizon and the
        runs given; `ocp.ScenarioError` (one line) for a file that cannot be read or a field out of range."""
        from ocp import load_scenario

        sc = load_scenario(self.config) if base is None else base
        return sc.replace(**self.overrides()) if self.overrides() else sc


def resumable() -> tuple[str, ...]:
    """The fields a resumed command may change (they do not change a result): ``--resume`` takes them from the
    new command line."""
    return tuple(f.name for cls in (Settings, Execution) for f in fields(cls) if f.metadata["resumable"])


def check_environment() -> None:
    """The environment's settings (`rhao.simulate.replica_offset`, `compare.isolation.memory_limit`), checked
    before any work: `UsageError` with their one-line reason."""
    from rhao.simulate import replica_offset

    from .isolation import memory_limit

    try:
        replica_offset()
        memory_limit()
    except ValueError as exc:
        raise UsageError(str(exc)) from None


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
