"""The experiment engine shared by `compare` and `compare sweep`: output folders, executors, signals, locks.

The run loop that uses these is `compare.runner`; the checkpoint store is `compare.checkpoint`; the
options both commands share are `compare.options`.  What is guaranteed is in docs/faults.md.

* **Output folders.** Every folder we write carries the marker file ``.rhao-bench-output``; an existing
  ``--out`` folder is replaced only if it carries the marker (or is empty, or holds nothing but the
  files of an output written before markers existed).  Anything else is refused with `UsageError`:
  we never delete what we did not write.
* **Executors.** Tasks run in this process (``jobs = 1``), in a local process pool (``jobs > 1``) or on a
  Dask distributed cluster (``scheduler``), all through `concurrent.futures.Executor` (`open_executor`,
  `execute`).
* **Workers** ignore Ctrl-C (the parent terminates them), die quietly on SIGTERM, and end when their
  parent dies, even by SIGKILL (a watchdog on the parent's pidfd, and ``PR_SET_PDEATHSIG`` on Linux).
* **Signals.** `Signals` turns SIGINT, SIGTERM and SIGHUP into `KeyboardInterrupt` once, and re-raises
  it inside `execute` where CasADi swallowed it during an Ipopt solve.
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
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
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


def git_commit() -> str:
    """The commit of this checkout, ``-dirty`` if it has changes, or ``unknown``."""
    try:
        here = Path(__file__).resolve().parent
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=here, capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "") if rev.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def experiment_record(args) -> dict:
    """The settings, git commit and package versions written beside every comparison's or sweep's outputs."""
    return {"methods": list(args.methods), "ocp": args.ocp, "information": args.information,
            "ocp_time_limit": args.ocp_time_limit, "ocp_max_iter": args.ocp_max_iter, "bound": args.bound,
            "ocp_starts": args.ocp_starts, "git_commit": git_commit(),
            **{f"version_{k.replace('-', '_')}": v for k, v in package_versions().items()}}


def progress(total: int, done: int, quiet: bool, unit: str, describe: Callable[[Any], str]) -> Callable[[Any], None]:
    """A one-line progress bar on stderr, advanced by calling it with each finished task's result."""
    start = time.perf_counter()
    count = [done]

    def on_done(res) -> None:
        count[0] += 1
        if quiet:
            return
        fill = int(30 * count[0] / total)
        print(f"\r[{'#' * fill}{'.' * (30 - fill)}] {unit} {count[0]}/{total} ({time.perf_counter() - start:.0f} s)"
              f"  {describe(res)}", end="", file=sys.stderr, flush=True)
        if count[0] == total:
            print(file=sys.stderr)
    return on_done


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
    terminating sends, ends the worker quietly; and the worker ends when its parent process dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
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
def open_executor(jobs: int, scheduler: str | None = None, tasks: int | None = None) -> Iterator[Executor | None]:
    """The executor of a command: a Dask cluster's, a local process pool, or None (this process).

    On any exception (Ctrl-C included) the local workers are terminated at once, so none keeps computing.
    """
    if scheduler:
        from distributed import Client  # checked importable in `check_scheduler`
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            yield client.get_executor(pure=False)
        finally:
            client.close()
    elif jobs > 1 and (tasks is None or tasks > 1):
        pool = ProcessPoolExecutor(max_workers=min(jobs, tasks or jobs), initializer=worker_init,
                                   initargs=(os.getpid(),))
        try:
            yield pool
        except BaseException:
            terminate(pool)
            raise
        else:
            pool.shutdown(wait=True)
    else:
        yield None


def execute(fn: Callable, tasks: Iterable, executor: Executor | None) -> Iterator:
    """``fn(task)`` for every task, yielded as each finishes (in this process, in order, when `executor` is None)."""
    if executor is None:
        for task in tasks:
            yield fn(task)
        return
    futures = [executor.submit(fn, t) for t in tasks]
    try:
        for f in as_completed(futures):
            yield f.result()
    finally:
        for f in futures:
            f.cancel()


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
