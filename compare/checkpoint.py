"""The checkpoint store of a running `compare` or `compare sweep`: its task and every finished run, as data.

While a command writes into ``OUT``, the sibling ``OUT.partial/`` holds

* ``checkpoint.json``: the store's format, the command (``compare`` or ``sweep``), the name of the task
  file and its sha256;
* ``task.toml`` (`Stored`, one format for both commands): the scenario (a sweep's base point and its grid), the
  settings (`compare.settings.Settings`), the command line, the git commit and the code version
  (`compare.provenance.code_version`), so ``--resume`` can continue with the same settings and the same code;
* ``lock``: the PID of the process writing the folder, ``fcntl``-locked while it runs
  (`compare.locks.FolderLock`);
* ``runs/<key>/``: one folder per finished task: a CSV per table of its result (floats written with
  ``%.17g``, read back exactly) and ``manifest.json`` with each column's dtype, the missing cells of
  its text columns, each file's sha256, the task's fingerprint (sha256 of its scenario and settings) and
  the wall time spent so far.  The folder is written under a temporary name and renamed, so one that
  exists is complete.

Nothing is pickled and nothing read back is executed: a checkpoint is CSV and JSON only.  On resume the
task file must match its hash (else `CheckpointError`, exit 2: the partial was edited), and each run is
reused only if its files match their hashes and its fingerprint matches the task about to run; a
damaged or foreign run is recomputed (the commands warn).  A run is a pure function of its task, so the
outputs of a resumed command are the same bytes as those of an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ocp import Scenario, ScenarioError
from ocp.scenario import scenario_from_dict, scenario_to_dict
from rhao.simulate import replica_offset

from . import schema, tomlio
from .csvio import read_frame, sha256, write_frame
from .errors import UsageError
from .experiment import RunResult, Task
from .locks import FolderLock
from .settings import BOUND_ROW, Role, Settings
from .tables import CONSTRAINT_COLUMNS, PER_SLOT_COLUMNS, TRAJECTORY_COLUMNS

SUFFIX = ".partial"
FORMAT = 5                                         # 5: one task file, task.toml, for both commands
MANIFEST = "checkpoint.json"
RUN_FRAMES = ("trajectories", "per_slot", "runs", "timing", "constraints")
TASK_FILE = "task.toml"
COMMANDS = {"compare": "a comparison", "sweep": "a sweep"}


class CheckpointError(UsageError):
    """A partial folder that cannot be resumed (another format or command, an edited task file): exit 2."""


def partial_folder(out: Path) -> Path:
    """Where the finished runs of a command writing `out` are kept until it completes."""
    return out.with_name(out.name + SUFFIX)


def output_folder(path: Path) -> Path:
    """The output folder a ``--resume`` argument names: DIR itself, or DIR.partial."""
    return path.with_name(path.name[: -len(SUFFIX)]) if path.name.endswith(SUFFIX) else path


def task_fingerprint(task: Task, **extra) -> str:
    """sha256 of everything a task's result depends on: its scenario, run index and settings (not those a resumed
    command may change) and `extra`."""
    doc = {"scenario": scenario_to_dict(task.scenario), "run": task.run, **task.settings.record(resumable=False),
           "replica_offset": replica_offset(), **extra}
    return sha256(json.dumps(doc, sort_keys=True, default=repr).encode())


def _regular(path: Path) -> bool:
    """Is `path` a regular file (not a link, FIFO or device, which could block or lead elsewhere)?"""
    try:
        return stat.S_ISREG(path.lstat().st_mode)
    except OSError:
        return False


def atomic_write(path: Path, data: bytes) -> None:
    """Write `data` to a temporary sibling and rename it into place: a file that exists is complete."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------------------------

@dataclass
class Loaded:
    """One finished task read back: its tables and the wall time spent when it was saved, s."""
    frames: dict[str, pd.DataFrame]
    elapsed: float


class Store:
    """The partial folder of one command; `create` or `open` it, which also takes its lock."""

    def __init__(self, folder: Path, lock: FolderLock):
        self.folder = folder
        self.lock = lock

    # --- the folder and its task ---------------------------------------------------------------
    @classmethod
    def create(cls, folder: Path, command: str, task: bytes) -> Store:
        """Make the partial folder (it must not exist), lock it and write its task file and manifest."""
        folder.mkdir()
        lock = FolderLock(folder).acquire(create=True)
        (folder / "runs").mkdir()
        atomic_write(folder / TASK_FILE, task)
        atomic_write(folder / MANIFEST, json.dumps({"tool": "rhao-bench", "format": FORMAT, "command": command,
                                                   "task_file": TASK_FILE, "task_sha256": sha256(task)},
                                                  indent=1).encode())
        return cls(folder, lock)

    @classmethod
    def open(cls, folder: Path, command: str) -> Store:
        """Lock an existing partial folder and check its manifest and task hash (`CheckpointError` if not)."""
        if folder.is_symlink():
            raise CheckpointError(f"{folder} is a symbolic link, not a partial folder of rhao-bench: refusing to "
                                  "resume through it")
        lock = FolderLock(folder).acquire()
        try:
            cls.verify(folder, command)
        except BaseException:
            lock.release()
            raise
        return cls(folder, lock)

    @staticmethod
    def verify(folder: Path, command: str) -> None:
        """Check `folder`'s manifest (format, command) and its task file's hash."""
        manifest = folder / MANIFEST
        try:
            meta = json.loads(manifest.read_text())
            fmt, kind, name, digest = meta["format"], meta["command"], meta["task_file"], meta["task_sha256"]
        except (OSError, ValueError, KeyError, TypeError):
            raise CheckpointError(f"{manifest} is missing or damaged (or {folder} was written by an older "
                                  f"version); delete {folder} and start afresh") from None
        if fmt != FORMAT:
            raise CheckpointError(f"{folder}: written by another version of compare (checkpoint format {fmt}, "
                                  f"this one reads {FORMAT}); delete it and start afresh")
        if kind != command:
            mine = "compare sweep" if kind == "sweep" else "compare"
            raise CheckpointError(f"{folder} holds {COMMANDS.get(kind, 'a comparison')}: resume it with "
                                  f"'{mine} --resume'")
        if name != TASK_FILE:
            raise CheckpointError(f"{manifest} names the task file {str(name)[:60]!r}, not {TASK_FILE}: "
                                  f"damaged; delete {folder} and start afresh")
        path = folder / TASK_FILE
        if not _regular(path) or sha256(path.read_bytes()) != digest:
            raise CheckpointError(f"{path} does not match the hash in {manifest} (edited or damaged): refusing "
                                  "to resume; delete the partial folder and start afresh")

    def task(self) -> bytes:
        """The task file's bytes (verified against the manifest when the store was opened)."""
        return (self.folder / TASK_FILE).read_bytes()

    def close(self) -> None:
        self.lock.release()

    def remove(self) -> None:
        """Delete the partial folder (the command completed, or nothing worth keeping was finished)."""
        shutil.rmtree(self.folder, ignore_errors=True)
        self.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- finished tasks ------------------------------------------------------------------------
    def save(self, key: str, fingerprint: str, frames: dict[str, pd.DataFrame], elapsed: float) -> None:
        """Checkpoint one finished task (a folder written aside and renamed into place)."""
        runs = self.folder / "runs"
        runs.mkdir(exist_ok=True)                  # deleted while running: start it again
        tmp = runs / f".{key}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        specs = {name: write_frame(df, tmp / f"{name}.csv") for name, df in frames.items()}
        (tmp / "manifest.json").write_text(json.dumps({"format": FORMAT, "key": key, "fingerprint": fingerprint,
                                                       "elapsed": elapsed, "frames": specs}))
        final = runs / key
        if final.exists():
            shutil.rmtree(final)
        tmp.rename(final)

    def load(self, key: str, fingerprint: str, names: tuple[str, ...] | None = None) -> tuple[Loaded | None, str]:
        """The finished task `key` if it is intact and of this task: (result, ""); else (None, why).

        A table is read only from a file of the run's own folder: its name must be one of `names` (all of them
        present), or at least a plain name, never a path.  `why` is "" when there is no checkpoint of the
        task, else a few words for a warning."""
        folder = self.folder / "runs" / key
        if not _regular(folder / "manifest.json"):
            return None, ""
        try:
            meta = json.loads((folder / "manifest.json").read_text())
            if meta["format"] != FORMAT or meta["key"] != key:
                return None, "damaged"
            if meta["fingerprint"] != fingerprint:
                return None, "of another task (its scenario or settings differ)"
            tables = meta["frames"]
            if not all(isinstance(n, str) and n.isidentifier() for n in tables) or \
                    (names is not None and sorted(tables) != sorted(names)):
                return None, "damaged (its manifest names other tables)"
            if not all(_regular(folder / f"{name}.csv") for name in tables):
                return None, "damaged"
            frames = {name: read_frame(folder / f"{name}.csv", spec) for name, spec in tables.items()}
            return Loaded(frames, float(meta["elapsed"])), ""
        except (OSError, ValueError, KeyError, TypeError, pd.errors.ParserError):
            return None, "damaged"


# ---------------------------------------------------------------------------------------------
# `compare`'s task file and runs
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Stored:
    """What a command's ``task.toml`` holds: everything its resumption needs."""
    scenario: Scenario      # `compare`: the resolved scenario; a sweep: its base point
    settings: Settings      # without the resumable ones (`compare.settings.resumable`): they take their defaults
    command: str            # the command line, for the messages
    git_commit: str
    code_version: str       # `compare.provenance.code_version` of the code that wrote it
    plugin_sources: tuple = ()   # `compare.provenance.plugin_sources` of its methods: ``module=sha256``
    grid: dict | None = None     # a sweep's grid: dotted field -> values, in order


def task_toml(stored: Stored) -> bytes:
    """The task file: the scenario's fields, a [compare] table of the settings and the provenance (with the
    source hash of every plug-in among the methods), and a sweep's [sweep] table of fields and values."""
    doc = scenario_to_dict(stored.scenario)
    if stored.grid is not None:
        doc["sweep"] = {"fields": list(stored.grid), "values": [list(v) for v in stored.grid.values()]}
    doc["compare"] = {"command": stored.command, "git_commit": stored.git_commit,
                      "code_version": stored.code_version, "plugin_sources": list(stored.plugin_sources),
                      **stored.settings.record(resumable=False)}
    return tomlio.dumps(doc).encode()


def read_task(store: Store) -> Stored:
    """The task of an opened store; `ScenarioError` (one line) if it cannot be read."""
    path = store.folder / TASK_FILE
    try:
        doc = tomllib.loads(store.task().decode())
        meta = doc.pop("compare")
        sweep = doc.pop("sweep", None)
        grid = None if sweep is None else dict(zip(sweep["fields"], sweep["values"], strict=True))
        keys = set(Settings().record(resumable=False))
        settings = Settings.from_record({k: meta[k] for k in keys})
        return Stored(scenario_from_dict(doc), settings, meta["command"], meta["git_commit"], meta["code_version"],
                      tuple(meta.get("plugin_sources", [])), grid)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError, AttributeError,
            ValueError) as exc:
        raise ScenarioError(f"{path} cannot be read ({type(exc).__name__}: {exc}); the partial folder is "
                            "damaged: delete it and start afresh") from None


def run_key(run: int) -> str:
    return f"run-{run:05d}"


def _task_methods(task: Task) -> tuple[list[str], list[str]]:
    """The closed-loop rows and the reference's rows `task` computes."""
    roles = task.settings.roles()
    return ([m for m, r in roles.items() if r is Role.METHOD], [m for m, r in roles.items() if r is Role.REFERENCE])


def rows_mismatch(task: Task, runs: pd.DataFrame) -> str:
    """How a checkpointed ``runs`` table differs from the one `task` computes ("" if it does not): one row per
    method and replica of the task (the OCP rows replica 0), all of the task's run."""
    shown, ocp = _task_methods(task)
    if not {"method", "run", "replica", "status"} <= set(runs.columns):
        return "damaged (runs: other columns)"
    if len(runs) and not (runs["run"] == task.run).all():
        return "damaged (rows of another run)"
    pairs = list(zip(runs["method"], runs["replica"], strict=True))
    want = {(m, k) for m in shown for k in range(task.settings.replicas)} | {(m, 0) for m in ocp}
    if len(pairs) != len(set(pairs)) or set(pairs) != want:
        extra = sorted({str(m) for m, _ in pairs} - {m for m, _ in want})
        return "damaged (" + (f"rows of methods the task does not run: {', '.join(extra)[:80]}" if extra
                              else "not one row per method and replica of the task") + ")"
    return ""


def run_mismatch(task: Task, frames: dict[str, pd.DataFrame]) -> str:
    """How a checkpointed run's tables differ from what `task` computes ("" if they match): their columns, the
    run, the methods and replicas of ``runs`` (`rows_mismatch`), and the slots of every method's per-slot and
    trajectory rows."""
    sc, T1 = task.scenario, task.scenario.horizon + 1
    shown, ocp = _task_methods(task)
    expected = {"trajectories": TRAJECTORY_COLUMNS, "per_slot": PER_SLOT_COLUMNS, "constraints": CONSTRAINT_COLUMNS,
                "timing": ["method", "run", "wall_time"]}
    for name, columns in expected.items():
        if list(frames[name].columns) != columns:
            return f"damaged ({name}: other columns)"
    runs = frames["runs"]
    if not set(runs.columns) <= {f.name for f in schema.TABLES["runs"][1]} or runs.columns.duplicated().any():
        return "damaged (runs: other columns)"
    for name, df in frames.items():
        if len(df) and not (df["run"] == task.run).all():
            return f"damaged ({name}: rows of another run)"
    why = rows_mismatch(task, runs)
    if why:
        return why
    first = set(runs.loc[runs["replica"] == 0, "method"])
    for name, rows in (("per_slot", 1), ("trajectories", 1 + sc.n + sc.m)):
        for m, slots in frames[name].groupby("method", sort=False)["slot"]:
            if m not in first or sorted(slots.tolist()) != sorted(list(range(T1)) * rows):
                return f"damaged ({name}: the rows of {str(m)[:40]} are not slots 0-{T1 - 1} of the task)"
    checks = set(zip(frames["constraints"]["method"], frames["constraints"]["replica"], strict=True))
    if set(frames["per_slot"]["method"]) != set(frames["trajectories"]["method"]) or \
            not checks <= set(zip(runs["method"], runs["replica"], strict=True)) or \
            not set(frames["timing"]["method"]) <= {*shown, *ocp, BOUND_ROW}:
        return "damaged (its tables do not agree with its methods)"
    return ""


def save_run(store: Store, task: Task, result: RunResult, elapsed: float) -> None:
    """Checkpoint one finished run of `compare` with the wall time spent so far, s."""
    store.save(run_key(result.run), task_fingerprint(task), {n: getattr(result, n) for n in RUN_FRAMES}, elapsed)


def load_runs(store: Store, tasks: list[Task]) -> tuple[dict[int, RunResult], float, dict[int, str]]:
    """The finished runs among `tasks`, the wall time spent on them so far (s), and why others were not reused."""
    done, elapsed, rejected = {}, 0.0, {}
    for task in tasks:
        loaded, why = store.load(run_key(task.run), task_fingerprint(task), RUN_FRAMES)
        if loaded is not None:
            why = run_mismatch(task, loaded.frames)
            loaded = None if why else loaded
        if loaded is None:
            if why:
                rejected[task.run] = why
            continue
        done[task.run] = RunResult(task.run, *(loaded.frames[n] for n in RUN_FRAMES))
        elapsed = max(elapsed, loaded.elapsed)
    return done, elapsed, rejected
