"""The experiment engine shared by `compare` and `compare sweep`: output folders, executors, signals, locks.

The run loop that uses these is `compare.runner`; the checkpoint store is `compare.checkpoint`; the
options both commands share are `compare.options`.  What is guaranteed is in docs/faults.md.

* **Output folders.** Every folder we write carries the marker file ``.rhao-bench-output``; an existing
  ``--out`` folder is replaced only if it carries the marker (or is empty, or holds nothing but the
  files of an output written before markers existed).  Anything else is refused with `UsageError`:
  we never delete what we did not write.
* **Executors.** Tasks run in this process (``jobs = 1``), in a local process pool (``jobs > 1``) or on a
  Dask distributed cluster (``scheduler``, `compare.cluster`), all through one interface, `Backend`
  (`open_executor`, `execute`), which also feeds the progress line (`Progress`: submitted, running,
  done, ETA) and the executor's record in the outputs.
* **Code version.** `code_version` (the package version and a content hash of the source) is stored with
  every checkpoint; ``--resume`` refuses one written by other code (`check_code_version`).
* **Workers** ignore Ctrl-C (the parent terminates them), die quietly on SIGTERM, and end when their
  parent dies, even by SIGKILL (a watchdog on the parent's pidfd, and ``PR_SET_PDEATHSIG`` on Linux).
* **Signals.** `Signals` turns SIGINT, SIGTERM and SIGHUP into `KeyboardInterrupt` once (unless the
  command was started with them ignored, as by nohup), and re-raises it inside `execute` where CasADi
  swallowed it during an Ipopt solve.
* **Locks.** `FolderLock` holds an ``fcntl`` lock on the partial folder of a running command; a second
  command on the same folder is refused, naming the process that holds it.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import difflib
import fcntl
import fnmatch
import functools
import hashlib
import importlib.util
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from importlib import metadata
from pathlib import Path
from typing import Any

import pandas as pd

MARKER = ".rhao-bench-output"
MARKER_FORMAT = 1
# What an output folder written before the marker existed may hold (files only): such a folder is ours too.
LEGACY_OUTPUTS = frozenset({
    "scenario.toml", "trajectories.csv", "per_slot.csv", "runs.csv", "summary.csv", "timing.csv", "report.md",
    "rho.png", "pos_bound.png", "battery.png", "gap.png", "paths.png", "gap_vs_window.png",
    "sweep.toml", "sweep.csv", "sweep_summary.csv", "sweep_timing.csv"})
LEGACY_PATTERNS = ("gap_vs_*.png",)                 # a sweep's figure per swept field
VERSIONED = ("rhao-bench", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "pandas", "matplotlib")
CLUSTER_HINT = "pip install 'rhao-bench[cluster]'"


class UsageError(Exception):
    """Bad command-line input or a refused folder: reported in one line with exit status 2."""


class FolderInUse(UsageError):
    """The folder is locked by another live process, `pid`."""

    def __init__(self, message: str, pid: str):
        super().__init__(message)
        self.pid = pid


class Parser(argparse.ArgumentParser):
    """An argument parser that reports errors as `UsageError` (one line, no usage dump), no abbreviations."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        raise UsageError(message)

    def parse_args(self, args=None, namespace=None):
        """As argparse's, but an unknown ``--option`` is reported as such (with the closest known one)
        before a subcommand could take its value for a command name."""
        known = {s for a in self._actions for s in a.option_strings}
        for token in sys.argv[1:] if args is None else args:
            if token == "--":
                break
            name = token.split("=", 1)[0]
            if name.startswith("--") and name not in known:
                close = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
                self.error(f"unrecognized arguments: {name}" + (f" (did you mean {close[0]}?)" if close else ""))
        return super().parse_args(args, namespace)


# ---------------------------------------------------------------------------------------------
# Records written beside the outputs
# ---------------------------------------------------------------------------------------------

def package_versions(names=VERSIONED) -> dict[str, str]:
    """Installed version of each named distribution ("not installed" where absent)."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def numerics_record() -> dict[str, str]:
    """The arithmetic this process computes with, which decides the last bits of every number: numpy's SIMD
    extensions in use (its baseline and the dispatch targets this CPU enables, less any switched off with
    NPY_DISABLE_CPU_FEATURES), each loaded BLAS with its kernel set (OpenBLAS picks one per CPU, or
    OPENBLAS_CORETYPE), the machine, and the replica offset of every closed loop (`rhao.simulate.replica_offset`)."""
    import platform

    import threadpoolctl

    try:
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
        simd = ", ".join(f for f in [*__cpu_baseline__, *__cpu_dispatch__] if __cpu_features__.get(f)) or "none"
    except ImportError:                          # another numpy layout: say so rather than guess
        simd = "unknown"
    blas = "; ".join(f"{Path(i['filepath']).parent.name.removesuffix('.libs')}: {i['internal_api']} {i['version']} "
                     f"{i.get('architecture') or ''}".strip()
                     for i in threadpoolctl.threadpool_info() if i.get("user_api") == "blas") or "none found"
    from rhao.simulate import replica_offset

    return {"numpy_simd": simd, "blas": blas, "machine": f"{platform.machine()} {platform.system()}",
            "replica_offset": replica_offset()}


# what a result depends on: the packages' code and the project file (`:/` = from the top of the checkout)
_CODE_PATHS = [":/ocp", ":/rhao", ":/compare", ":/pyproject.toml"]


def git_commit() -> str:
    """The commit of this checkout, ``-dirty`` if its code (ocp, rhao, compare, pyproject.toml) has uncommitted
    changes or new files, or ``unknown``.  Outputs, docs and tests do not count: a comparison writing into a
    checkout's ``results/`` (its partial folder, its temporary output) does not make its own record dirty."""
    try:
        here = Path(__file__).resolve().parent
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--", *_CODE_PATHS], cwd=here, capture_output=True,
                               text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "") if rev.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


CODE_PACKAGES = ("ocp", "rhao", "compare")


@functools.cache
def code_hash() -> str:
    """sha256 of the Python source of the imported packages `CODE_PACKAGES` (relative paths and bytes).

    Computed once per process, so it names the code this process imported; the same on every machine
    that has the same files installed, with or without git."""
    digest = hashlib.sha256()
    for name in CODE_PACKAGES:
        spec = importlib.util.find_spec(name)
        roots = list(spec.submodule_search_locations or []) if spec is not None else []
        for root in map(Path, roots):
            for path in sorted(root.rglob("*.py")):
                rel = path.relative_to(root)
                if any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
                    continue
                digest.update(f"{name}/{rel.as_posix()}\0".encode())
                digest.update(path.read_bytes())
                digest.update(b"\0")
    return digest.hexdigest()


def code_version() -> str:
    """The code a run's results depend on: the rhao-bench version and the content hash of its source,
    e.g. ``0.1.0 sha256:3f5a...`` (16 hex digits).  ``--resume`` refuses a checkpoint of another."""
    return f"{package_versions(('rhao-bench',))['rhao-bench']} sha256:{code_hash()[:16]}"


def check_code_version(stored: str | None, resume: str, partial: Path) -> None:
    """`UsageError` unless the code that wrote the checkpoint in `partial` is the code running now."""
    now = code_version()
    if stored != now:
        raise UsageError(f"{resume}: the code changed since the interrupted run (code {stored or 'unknown'}, now "
                         f"{now}); its finished runs would mix two versions: delete {partial} and start afresh")


def experiment_record(args, executor: dict | None = None) -> dict:
    """The settings, code version, git commit and package versions written beside every comparison's or
    sweep's outputs, and the executor that ran them (`Backend.record`), if given."""
    return {"methods": list(args.methods), "ocp": args.ocp, "information": args.information,
            "ocp_time_limit": args.ocp_time_limit, "ocp_max_iter": args.ocp_max_iter, "bound": args.bound,
            "ocp_starts": args.ocp_starts, "ocp_gap_tol": args.ocp_gap_tol, "replicas": args.replicas,
            "method_time_limit": args.method_time_limit, "code_version": code_version(),
            "git_commit": git_commit(),
            **{f"version_{k.replace('-', '_')}": v for k, v in package_versions().items()}, **numerics_record(),
            **(executor or {})}


def write_csv(df: pd.DataFrame, path: Path) -> None:
    """The one CSV format of every output and checkpoint: no index, floats that read back exactly."""
    df.to_csv(path, index=False, float_format="%.17g", lineterminator="\n")


# ---------------------------------------------------------------------------------------------
# Output folders: written aside, marked, moved into place; only our own folders are ever replaced
# ---------------------------------------------------------------------------------------------

def is_output_folder(folder: Path) -> bool:
    """Does `folder` carry our output marker (or hold only the files of an output written before it)?"""
    marker = folder / MARKER
    if marker.is_file() and not marker.is_symlink():
        try:
            return json.loads(marker.read_text()).get("tool") == "rhao-bench"
        except (OSError, ValueError, AttributeError):
            return False
    entries = list(folder.iterdir())
    return bool(entries) and all(_legacy_output(p) for p in entries)


def _legacy_output(path: Path) -> bool:
    named = path.name in LEGACY_OUTPUTS or any(fnmatch.fnmatchcase(path.name, p) for p in LEGACY_PATTERNS)
    return named and path.is_file() and not path.is_symlink()


def check_output_folder(out: Path, option: str = "--out") -> None:
    """Refuse (`UsageError`) an `out` that exists and is not ours to replace; a new or empty folder is fine."""
    shown = f"{option} {out}"
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise UsageError(f"{shown}: is not a folder; allowed a new folder or an output folder of rhao-bench")
    resolved = out.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise UsageError(f"{shown}: is or contains the current folder, and the output folder is replaced as a "
                         "whole; allowed a folder outside it")
    if out.is_dir() and any(out.iterdir()) and not is_output_folder(out):
        raise UsageError(f"{shown}: {resolved} exists and is not an output folder of rhao-bench (no {MARKER} file); "
                         "nothing was changed: choose a new folder, or empty it yourself")


def new_output_folder(out: Path) -> Path:
    """A fresh temporary sibling of `out` to write the outputs into, with the marker and the umask's mode."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)                      # mkdtemp makes 0700; an output folder is an ordinary folder
    (tmp / MARKER).write_text(json.dumps({"tool": "rhao-bench", "format": MARKER_FORMAT}) + "\n")
    return tmp


def replace_folder(tmp: Path, out: Path) -> None:
    """Move the complete `tmp` into place as `out`; an existing `out` is replaced only if it is ours."""
    check_output_folder(out)
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        out.rename(old / out.name)
        tmp.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(out)


# ---------------------------------------------------------------------------------------------
# Locks
# ---------------------------------------------------------------------------------------------

class FolderLock:
    """An exclusive ``fcntl`` lock on ``folder/lock``, which holds the owner's PID; `UsageError` if held."""

    NAME = "lock"

    def __init__(self, folder: Path):
        self.path = folder / self.NAME
        self.fd: int | None = None

    def acquire(self) -> FolderLock:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise UsageError(f"{self.path} cannot be opened to lock the folder ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise FolderInUse(f"{self.path.parent} is in use by another compare process (PID {owner}); wait for "
                              "it to finish, or stop it first", owner) from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def is_locked(folder: Path) -> str | None:
    """The PID holding `folder`'s lock, or None if no live process holds it."""
    try:
        lock = FolderLock(folder).acquire()
    except FolderInUse as exc:
        return exc.pid
    except OSError:
        return None
    lock.release()
    return None


# ---------------------------------------------------------------------------------------------
# Workers and executors
# ---------------------------------------------------------------------------------------------

PR_SET_PDEATHSIG = 1


def worker_init(parent: int) -> None:
    """Worker initialiser: Ctrl-C is the parent's to handle (it terminates the workers); SIGTERM, which
    terminating sends, ends the worker quietly, and so does SIGHUP unless the parent ignores it (nohup);
    and the worker ends when its parent process dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:     # under nohup the workers ignore it too
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if hasattr(os, "pidfd_open"):
        try:
            fd = os.pidfd_open(parent)
        except ProcessLookupError:                 # the parent is already gone
            os._exit(1)
        except OSError:
            fd = None
        if fd is not None:
            threading.Thread(target=_watch_parent, args=(fd,), daemon=True, name="parent-watchdog").start()
    if os.getppid() == 1:                          # orphaned before the death signal was set
        os._exit(1)


def _watch_parent(fd: int) -> None:
    """Block until the parent's pidfd becomes readable (the parent exited), then end this worker at once."""
    select.select([fd], [], [])
    os.kill(os.getpid(), signal.SIGKILL)


def terminate(pool: ProcessPoolExecutor) -> None:
    """Stop every worker now (Python >= 3.14 has `terminate_workers`; before, the processes are terminated)."""
    if hasattr(pool, "terminate_workers"):
        pool.terminate_workers()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


class Backend:
    """Where a command's tasks run: the one executor interface of `compare` and `compare sweep`.

    `InProcess` (``--jobs 1``), `LocalPool` (``--jobs J``) and `compare.cluster.DaskBackend`
    (``--scheduler ADDRESS``) implement it; `compare.runner` uses only what is defined here.  Results come
    back from `results` as each task finishes; the backend drops its reference to a task's future (and
    Dask releases the result on the cluster) when the consumer asks for the next one, i.e. once the
    previous result has been checkpointed.
    """

    workers = 1                                    # tasks that can run at once

    def __init__(self):
        self.submitted = 0
        self.done = 0

    def results(self, fn: Callable, tasks: list) -> Iterator:
        """``fn(task)`` for every task, yielded as each finishes."""
        raise NotImplementedError

    def running(self) -> int:
        """How many submitted tasks are running now (at most `workers`)."""
        return 0

    def record(self) -> dict:
        """The executor as written to scenario.toml / sweep.toml (``executor``, ``executor_workers``, ...)."""
        return {"executor": "local", "executor_workers": self.workers}


class InProcess(Backend):
    """The tasks run one after the other in this process, in order."""

    def __init__(self):
        super().__init__()
        self._busy = False

    def results(self, fn, tasks):
        for task in tasks:
            self.submitted += 1
            self._busy = True
            res = fn(task)
            self._busy = False
            self.done += 1
            yield res

    def running(self) -> int:
        return int(self._busy)


class LocalPool(Backend):
    """A local process pool of `workers` processes (`worker_init`), all tasks submitted at once.

    The tasks a consumer did not wait for are cancelled by `open_executor` as it closes the pool, by the
    pool's own thread: on Python 3.11 a future cancelled with Future.cancel stays among the pool's work
    items, and if a worker then dies (Ctrl-C terminates them) that thread fails on it with
    InvalidStateError and prints a traceback."""

    def __init__(self, workers: int):
        super().__init__()
        self.workers = workers
        self.pool = ProcessPoolExecutor(max_workers=workers, initializer=worker_init, initargs=(os.getpid(),))
        self._pending: set = set()

    def results(self, fn, tasks):
        self._pending = {self.pool.submit(fn, t) for t in tasks}
        self.submitted += len(self._pending)
        for f in as_completed(set(self._pending)):
            self._pending.discard(f)
            res = f.result()
            self.done += 1
            del f
            yield res

    def running(self) -> int:
        return min(self.workers, sum(1 for f in list(self._pending) if f.running()))


def check_scheduler(scheduler: str | None, jobs: int) -> None:
    """`UsageError` unless ``--scheduler`` can be used (Dask distributed installed, no ``--jobs``)."""
    if scheduler is None:
        return
    if jobs != 1:
        raise UsageError("--jobs and --scheduler: allowed one of them (the cluster decides its own workers)")
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise UsageError(f"--scheduler needs Dask distributed: {CLUSTER_HINT}") from None


@contextlib.contextmanager
def open_executor(jobs: int, tasks: int | None = None) -> Iterator[Backend]:
    """The local backend of a command: a process pool for ``jobs > 1`` (and more than one task), else this
    process.  The cluster's is `compare.cluster.open_cluster`.

    On any exception (Ctrl-C included) the local workers are terminated at once, so none keeps computing.
    """
    if jobs > 1 and (tasks is None or tasks > 1):
        backend = LocalPool(min(jobs, tasks or jobs))
        try:
            yield backend
        except BaseException:
            terminate(backend.pool)
            raise
        else:
            backend.pool.shutdown(wait=True, cancel_futures=True)
    else:
        yield InProcess()


def execute(fn: Callable, tasks: Iterable, backend: Backend) -> Iterator:
    """``fn(task)`` for every task on `backend`, yielded as each finishes (`Signals` re-raises a swallowed
    signal while this generator runs)."""
    yield from backend.results(fn, list(tasks))


class Progress:
    """A one-line progress display on stderr: tasks submitted, running and done, the elapsed time and an ETA.

    `finished` redraws it as each task ends; on a terminal a thread also redraws it every `interval`
    seconds, so the line moves before the first task ends.  The ETA is the remaining tasks times the
    mean wall time per task finished in this invocation (after the first one)."""

    def __init__(self, total: int, before: int, unit: str, describe: Callable[[Any], str], quiet: bool = False,
                 stream=None, interval: float = 1.0):
        self.total, self.before, self.unit, self.describe = total, before, unit, describe
        self.quiet = quiet
        self.stream = sys.stderr if stream is None else stream
        self.interval = interval
        self.backend: Backend | None = None
        self.last = ""
        self.start = time.perf_counter()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def begin(self, backend: Backend) -> None:
        """Start showing the progress of the tasks on `backend`."""
        self.backend = backend
        self.start = time.perf_counter()
        if self.quiet:
            return
        self._draw()
        isatty = getattr(self.stream, "isatty", None)
        if isatty is not None and isatty():
            self._thread = threading.Thread(target=self._tick, daemon=True, name="progress")
            self._thread.start()

    def line(self) -> str:
        """The progress line (without the carriage return)."""
        b = self.backend
        done = self.before + (b.done if b else 0)
        fill = int(30 * done / self.total) if self.total else 30
        elapsed = time.perf_counter() - self.start
        parts = [f"[{'#' * fill}{'.' * (30 - fill)}] {self.unit}s {done}/{self.total}"]
        if b is not None:
            try:
                running = b.running()
            except Exception:  # noqa: BLE001 - a display: a cluster that does not answer shows '?'
                running = "?"
            parts.append(f"submitted {b.submitted}, running {running}")
            eta = "?" if not b.done else f"{elapsed / b.done * (self.total - done):.0f} s"
            parts.append(f"{elapsed:.0f} s, ETA {eta}")
        if self.last:
            parts.append(self.last)
        return " | ".join(parts)

    def finished(self, res) -> None:
        """A task finished (its result `res` was checkpointed)."""
        self.last = self.describe(res)
        if not self.quiet:
            self._draw()

    def stop(self) -> None:
        """End the display (the line is closed with a newline)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if not self.quiet and self.backend is not None:
            with self._lock:
                print(file=self.stream, flush=True)
            self.backend = None

    def _draw(self) -> None:
        with self._lock:
            print(f"\r{self.line()}\033[K" if self._thread else f"\r{self.line()}", end="", file=self.stream,
                  flush=True)

    def _tick(self) -> None:
        while not self._stop.wait(self.interval):
            self._draw()


# ---------------------------------------------------------------------------------------------
# Signals
# ---------------------------------------------------------------------------------------------

class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, handled like Ctrl-C."""


class Signals:
    """SIGINT, SIGTERM and SIGHUP handlers that raise once and *remember* the signal.

    CasADi catches a KeyboardInterrupt raised while Ipopt runs, stops that solve and returns its last
    iterate as if it had merely stopped early, so the exception never reaches us, and the run would go
    on with its remaining solves.  Hence, with ``in_process`` (the tasks run in this process), a received
    signal also starts a 50 ms SIGALRM timer whose handler raises again while the stack is inside
    `execute`: every later solve stops at once and the exception finally surfaces in Python code.
    Outside `execute` (clean-up, messages) the timer does nothing, and a second signal only adds to
    the record, so clean-up is never cut short by a traceback.  An interrupted task must not be
    checkpointed as finished: `raise_if_signalled` is called before each checkpoint.

    A signal the command was started with ignored stays ignored: ``nohup compare ...`` survives a
    hang-up, and a background job of a script keeps running when the script gets Ctrl-C.
    """

    NUDGE = 0.05                                   # s
    HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self, in_process: bool):
        self.in_process = in_process
        self.received: list[int] = []
        self.previous: dict[int, object] = {}

    def __enter__(self):
        try:
            for sig in self.HANDLED:
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self.previous[sig] = signal.signal(sig, self._handle)
            self.previous[signal.SIGALRM] = signal.signal(signal.SIGALRM, self._nudge)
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
        if len(self.received) > 1:                 # already stopping
            return
        if self.in_process and signal.SIGALRM in self.previous:
            signal.setitimer(signal.ITIMER_REAL, self.NUDGE, self.NUDGE)
        self.raise_if_signalled()

    def _nudge(self, signum, frame):
        while frame is not None:
            if frame.f_code is execute.__code__:
                self.raise_if_signalled()
            frame = frame.f_back

    def stop_nudging(self) -> None:
        """End the re-raise timer (the command is cleaning up)."""
        if signal.SIGALRM in self.previous:
            signal.setitimer(signal.ITIMER_REAL, 0)

    @property
    def word(self) -> str:
        """How the command was stopped: ``interrupted`` (Ctrl-C) or ``terminated`` (SIGTERM, SIGHUP)."""
        return "interrupted" if not self.received or self.received[0] == signal.SIGINT else "terminated"

    def raise_if_signalled(self):
        if self.received:
            raise KeyboardInterrupt() if self.received[0] == signal.SIGINT else Terminated()
