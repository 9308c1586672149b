"""What `compare` and `compare sweep` do alike before any work: the settings objects from the parsed command line,
the settings of a ``--config OUT/scenario.toml`` rerun, and the settings of a ``--resume`` (the interrupted run's,
with only the resumable options changed).  `Prepared` is what `compare.cli` then runs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import checkpoint
from .errors import UsageError
from .parser import Parsed
from .runner import Job
from .settings import Execution, Selection, Settings, check_environment, first_difference, flag, resumable


@dataclass
class Prepared:
    """A command checked and ready: its run (`runner.Job`), the store it resumes (None: a fresh one), its settings,
    the command line it records, the work line to print first, and what to print once it succeeded
    (`done(written, wall)`)."""
    job: Job
    store: checkpoint.Store | None
    execution: Execution
    settings: Settings
    command: str
    work: str = ""
    done: Callable[[Any, float], None] = lambda written, wall: None


def common(parsed: Parsed) -> tuple[Selection, Execution]:
    """The scenario selection and the execution of the command line, checked (with the environment's settings
    and, for ``--scheduler``, Dask's presence)."""
    selection = Selection(**parsed.of(Selection))
    execution = Execution(**parsed.of(Execution))
    execution.check_cluster()
    check_environment()
    return selection, execution


def fresh_settings(parsed: Parsed, config: Path | None) -> Settings:
    """The settings of a fresh run: the options given, and, for a ``--config`` that is an output's
    ``scenario.toml``, the settings its ``[experiment]`` table records for the others, so that the run is
    repeated.  Its methods are resolved (`Settings.resolve_methods`): a plug-in named by the file is imported only
    if its source is the one recorded beside it."""
    given = parsed.of(Settings)
    recorded, plugins = _experiment(config)
    taken = {k: v for k, v in recorded.items() if k not in given}
    settings = Settings.from_record(taken, **given)
    settings.resolve_methods(plugins if "methods" in taken else None, f"--config {config}")
    return settings


def _experiment(config: Path | None) -> tuple[dict, list]:
    """The settings (those a result depends on) and the plug-in record of a config's ``[experiment]`` table."""
    if config is None:
        return {}, []
    from ocp.scenario import read_config

    experiment = read_config(config).get("experiment")
    if not isinstance(experiment, dict):
        return {}, []
    keys = set(Settings().record(resumable=False))
    return {k: v for k, v in experiment.items() if k in keys}, experiment.get("plugin_sources", [])


def resumed_settings(parsed: Parsed, stored: checkpoint.Stored, where: str, source: str) -> Settings:
    """The settings of a resumed run: the interrupted run's (`stored`, read from the file `where`), with the
    resumable options given now.  Any other option given must agree with the stored one (`UsageError` naming it
    and `where`); the methods are resolved against the plug-in sources recorded in the task (`source` names it
    in the messages)."""
    given = parsed.of(Settings)
    mine = stored.settings.replace(**given).record(resumable=False)
    theirs = stored.settings.record(resumable=False)
    for key in mine:
        if key in given and mine[key] != theirs[key]:
            raise UsageError(f"{flag(key)} = {mine[key]!r} conflicts with the interrupted run's {theirs[key]!r} "
                             f"({where}); drop it to resume, or start afresh")
    settings = stored.settings.replace(**{k: v for k, v in given.items() if k in resumable()})
    settings.resolve_methods(list(stored.plugin_sources), source)
    return settings


def check_scenario(selection: Selection, stored_scenario, where: str) -> None:
    """A resumed run's ``--config``, ``--horizon`` or ``--runs`` must select the interrupted run's scenario."""
    if selection == Selection():
        return
    from ocp.scenario import scenario_to_dict

    base = selection.scenario() if selection.config is not None else stored_scenario
    mine = base.replace(horizon=selection.horizon or stored_scenario.horizon,
                        runs=selection.runs or stored_scenario.runs)
    diff = first_difference(scenario_to_dict(mine), scenario_to_dict(stored_scenario))
    if diff:
        raise UsageError(f"{diff} ({where}): conflicting settings; drop them to resume, or start afresh")


def open_store(partial: Path, command: str, resume: str) -> checkpoint.Store:
    """The locked store of the interrupted run in `partial` (`UsageError` if there is none or it cannot be
    resumed), with its code version checked against this code's."""
    from .provenance import check_code_version

    store = checkpoint.Store.open(partial, command)
    try:
        stored = checkpoint.read_task(store)
        check_code_version(stored.code_version, resume, partial)
    except BaseException:
        store.close()
        raise
    return store


def refuse_partial(partial: Path, out: Path, what: str, how: str) -> None:
    """A fresh run into `out` while `partial` exists: refused, naming the live process if there is one, else
    saying `how` to continue the interrupted `what`."""
    from .locks import is_locked

    if not partial.exists():
        return
    pid = is_locked(partial) if partial.is_dir() else None
    if pid is not None:
        raise UsageError(f"--out {out}: another compare process (PID {pid}) is writing to it; wait for it to "
                         "finish, or stop it first")
    raise UsageError(f"--out {out}: {partial} holds an interrupted {what}; {how}, or delete it to start afresh")
