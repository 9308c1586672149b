"""The experiment engine shared by `compare` and `compare sweep`: output folders, executors, signals, locks.

The run loop that uses these is `compare.runner`; the checkpoint store is `compare.checkpoint`; the
options both commands share are `compare.options`.  What is guaranteed is in docs/faults.md.

* **Output folders.** Every folder we write carries the marker file ``.rhao-bench-output``, which lists
  every file written with its sha256 (`seal_output_folder`).  An existing ``--out`` folder is replaced
  only if it is empty, or carries this version's marker and holds nothing else (no file the marker does not
  list, none changed since); anything else is refused with `UsageError`, naming what is not ours: we never
  delete what we did not write.  The new folder is written aside and swapped into place in one step
  (`replace_folder`), so ``--out`` is the old folder or the new one at every moment (`OutputFolder`).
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
* **Locks.** `FolderLock` holds an exclusive lock (an open-file-description ``fcntl`` lock on Linux) on
  ``lock`` in the partial folder of a running command, opened without following links; a second command on
  the same folder is refused, naming the process that holds it.  `is_locked` only looks.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import difflib
import errno
import fcntl
import functools
import hashlib
import importlib.machinery
import importlib.util
import json
import os
import select
import shutil
import signal
import stat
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
MARKER_FORMAT = 2                                  # 2: the marker lists every file written, with its sha256
MARKER_MAX_BYTES = 1 << 20
VERSIONED = ("rhao-bench", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "pandas", "matplotlib")
CLUSTER_HINT = "pip install 'rhao-bench[cluster]'"


class UsageError(ValueError):
    """Bad command-line input (or `run_comparison` option) or a refused folder: reported in one line with exit
    status 2."""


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


def _plugin_digest(module: str) -> str | None:
    """sha256 of the source files importing `module` executes: the ``__init__.py`` of each package above it and
    the module's own file, found without importing anything; None if it cannot be found."""
    digest = hashlib.sha256()
    path: list[str] | None = None
    parts = module.split(".")
    for i in range(len(parts)):
        name = ".".join(parts[: i + 1])
        try:
            spec = importlib.util.find_spec(name) if i == 0 else importlib.machinery.PathFinder.find_spec(name, path)
        except (ImportError, ValueError):
            return None
        if spec is None:
            return None
        origin = Path(spec.origin) if spec.origin and spec.has_location else None
        digest.update(f"{name}\0".encode())
        if origin is not None and origin.is_file():
            digest.update(origin.read_bytes())
        digest.update(b"\0")
        path = list(spec.submodule_search_locations or [])
        if i < len(parts) - 1 and not path:
            return None
    return digest.hexdigest()


def plugin_sources(methods: Iterable[str]) -> list[str]:
    """``module=sha256`` of the source of each ``module:Class`` plug-in among `methods` (`_plugin_digest`),
    found without importing it; a module that cannot be found is left out.  Recorded in the task file and in
    ``scenario.toml`` beside `code_version`: a resume (or a rerun from ``--config``) imports a plug-in only if its
    source is still the recorded one.  Modules the plug-in itself imports are not covered."""
    out = []
    for module in dict.fromkeys(m.partition(":")[0] for m in methods if ":" in m):
        digest = _plugin_digest(module)
        if digest is not None:
            out.append(f"{module}={digest}")
    return out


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
            **({"plugin_sources": plugins} if (plugins := plugin_sources(args.methods)) else {}),
            "git_commit": git_commit(),
            **{f"version_{k.replace('-', '_')}": v for k, v in package_versions().items()}, **numerics_record(),
            **(executor or {})}


def write_csv(df: pd.DataFrame, path: Path) -> None:
    """The one CSV format of every output and checkpoint: no index, floats that read back exactly."""
    df.to_csv(path, index=False, float_format="%.17g", lineterminator="\n")


# ---------------------------------------------------------------------------------------------
# Output folders: written aside, sealed, swapped into place; only our own files are ever replaced
# ---------------------------------------------------------------------------------------------

def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _read_marker(folder: Path) -> dict | None:
    """The marker of `folder` as written by this version (tool, format, files), or None."""
    marker = folder / MARKER
    try:
        if not stat.S_ISREG(marker.lstat().st_mode) or marker.lstat().st_size > MARKER_MAX_BYTES:
            return None
        doc = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("tool") != "rhao-bench" or doc.get("format") != MARKER_FORMAT:
        return None
    files = doc.get("files")
    if not isinstance(files, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
        return None
    return doc


def is_output_folder(folder: Path) -> bool:
    """Does `folder` carry the output marker of this version of rhao-bench?"""
    return _read_marker(folder) is not None


def foreign_entries(folder: Path) -> list[str]:
    """The entries of our output folder `folder` that rhao-bench did not write: not named in its marker, not a
    regular file, or changed since (their sha256 differs).  The marker itself is ours."""
    files = (_read_marker(folder) or {}).get("files", {})
    foreign = []
    for entry in sorted(folder.iterdir()):
        if entry.name == MARKER:
            continue
        info = entry.lstat()
        if entry.name not in files or not stat.S_ISREG(info.st_mode):
            foreign.append(entry.name + ("/" if stat.S_ISDIR(info.st_mode) else ""))
        elif _sha256_file(entry) != files[entry.name]:
            foreign.append(f"{entry.name} (changed since rhao-bench wrote it)")
    return foreign


def check_output_folder(out: Path, option: str = "--out") -> None:
    """Refuse (`UsageError`) an `out` that exists and is not ours to replace: not a folder, around the current
    folder, unmarked (or marked by another version), or holding anything rhao-bench did not write (named).
    A new or empty folder is fine."""
    shown = f"{option} {out}"
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise UsageError(f"{shown}: is not a folder; allowed a new folder or an output folder of rhao-bench")
    resolved = out.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise UsageError(f"{shown}: is or contains the current folder, and the output folder is replaced as a "
                         "whole; allowed a folder outside it")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not is_output_folder(out):
        raise UsageError(f"{shown}: {resolved} exists and is not an output folder of this version of rhao-bench "
                         f"(no {MARKER} file of format {MARKER_FORMAT}); nothing was changed: choose a new folder, "
                         "or empty it yourself")
    foreign = foreign_entries(out)
    if foreign:
        more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        raise UsageError(f"{shown}: {resolved} holds what rhao-bench did not write ({', '.join(foreign[:5])}{more}), "
                         "and the folder is replaced as a whole; nothing was changed: move them out, or choose a new "
                         "folder")


def new_output_folder(out: Path) -> Path:
    """A fresh temporary sibling of `out` to write the outputs into, with the marker and the umask's mode."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)                      # mkdtemp makes 0700; an output folder is an ordinary folder
    _write_marker(tmp, {})
    return tmp


def _write_marker(folder: Path, files: dict[str, str]) -> None:
    (folder / MARKER).write_text(json.dumps({"tool": "rhao-bench", "format": MARKER_FORMAT, "files": files},
                                            indent=1, sort_keys=True) + "\n")


def seal_output_folder(folder: Path) -> None:
    """Record in the marker every file now in `folder` with its sha256: what a later run may replace."""
    _write_marker(folder, {p.name: _sha256_file(p) for p in sorted(folder.iterdir())
                           if p.name != MARKER and stat.S_ISREG(p.lstat().st_mode)})


RENAME_EXCHANGE = 2                                # linux/fs.h
AT_FDCWD = -100


def exchange_folders(a: Path, b: Path) -> bool:
    """Swap the folders `a` and `b` in one step (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    if renameat2(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):   # a filesystem or kernel without it
        return False
    raise OSError(err, os.strerror(err), str(b))


@contextlib.contextmanager
def _signals_held():
    """SIGINT, SIGTERM and SIGHUP wait until the block ends, then go to their handlers.  Python runs a handler
    in the main thread whichever thread the system delivers the signal to, so blocking it in one thread would
    not do: the handlers are swapped for a recorder instead (in the main thread; elsewhere nothing changes)."""
    got: list[int] = []
    previous = {}
    try:
        for sig in Signals.HANDLED:
            if signal.getsignal(sig) not in (signal.SIG_IGN, None):
                previous[sig] = signal.signal(sig, lambda signum, frame: got.append(signum))
    except ValueError:                             # not the main thread
        pass
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in got:
            handler = previous[sig]
            if callable(handler):
                handler(sig, None)
            else:
                signal.raise_signal(sig)


def replace_folder(tmp: Path, out: Path) -> None:
    """Move the complete `tmp` into place as `out`; an existing `out` is replaced only if it is ours.

    The swap is one step: `out` is the old folder or the new one at every moment, even if a signal or a crash
    comes in between.  Where renameat2's exchange is missing, the two renames run with the signals held, so
    only SIGKILL (or a power cut) between them can leave `out` missing (the old folder is then at `tmp`'s
    name, ``.OUT.old-*``).  The old folder ends at `tmp`'s path and is deleted; what cannot be deleted stays
    there.  Whether `out` is the new folder after an interruption: `OutputFolder.in_place`."""
    check_output_folder(out)
    seal_output_folder(tmp)
    if not out.exists():
        tmp.rename(out)
        return
    if not exchange_folders(tmp, out):
        aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        with _signals_held():
            try:
                out.rename(aside / out.name)
            except BaseException:
                aside.rmdir()
                raise
            try:
                tmp.rename(out)
            except BaseException:
                (aside / out.name).rename(out)
                aside.rmdir()
                raise
            aside.rename(tmp)
    shutil.rmtree(tmp, ignore_errors=True)


class OutputFolder:
    """The new output folder of `out`: written aside in `folder`, moved into place by `commit`.

    `in_place` says, from the files themselves, whether `out` is now the new folder (after an interruption at
    any moment); `discard` removes what is left aside (the unfinished new folder, or the old one)."""

    def __init__(self, out: Path):
        self.out = out
        self.folder = new_output_folder(out)
        info = self.folder.stat()
        self._id = (info.st_dev, info.st_ino)

    def commit(self) -> None:
        replace_folder(self.folder, self.out)

    @property
    def in_place(self) -> bool:
        try:
            info = self.out.lstat()
        except OSError:
            return False
        return (info.st_dev, info.st_ino) == self._id

    def discard(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# Locks
# ---------------------------------------------------------------------------------------------

class _Flock(ctypes.Structure):
    """struct flock (Linux): the whole-file record lock of `fcntl` F_OFD_SETLK / F_OFD_GETLK."""
    _fields_ = [("l_type", ctypes.c_short), ("l_whence", ctypes.c_short), ("l_start", ctypes.c_int64),
                ("l_len", ctypes.c_int64), ("l_pid", ctypes.c_int32)]


_OFD = hasattr(fcntl, "F_OFD_SETLK")              # open-file-description locks: Linux >= 3.15


def _lock(fd: int) -> bool:
    """Take the exclusive lock of the open file `fd` without waiting; False if another holds it."""
    try:
        if _OFD:
            fcntl.fcntl(fd, fcntl.F_OFD_SETLK, bytes(_Flock(fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0)))
        else:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            return False
        raise
    return True


def _held(fd: int) -> bool:
    """Does another open file hold the lock of `fd`'s file?  Asked without taking it where the system can
    (F_OFD_GETLK); elsewhere by a shared lock taken and dropped at once, which writes nothing."""
    if _OFD:
        got = _Flock.from_buffer_copy(fcntl.fcntl(fd, fcntl.F_OFD_GETLK,
                                                  bytes(_Flock(fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0))))
        return got.l_type != fcntl.F_UNLCK
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    fcntl.flock(fd, fcntl.LOCK_UN)
    return False


_LOCK_FLAGS = os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
# The open lock files of this process.  A lock belongs to its open file, which a forked process shares (a method's
# process, a pool's worker): each child closes these at once, so that no child, alive or dying, holds a folder
# that its parent has released (`os.register_at_fork`)
_HELD: set[int] = set()


def _forget_locks() -> None:
    for fd in _HELD:
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD.clear()


os.register_at_fork(after_in_child=_forget_locks)


def _owner(fd: int) -> str:
    return os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"


class FolderLock:
    """An exclusive lock on ``folder/lock``, which holds the owner's PID; `UsageError` if held.

    The file is opened without following a symbolic link and must be a plain file of its own (one link), so
    that no lock ever writes into another file; ``create`` (a new partial folder) makes it with O_EXCL."""

    NAME = "lock"

    def __init__(self, folder: Path):
        self.path = folder / self.NAME
        self.fd: int | None = None

    def acquire(self, create: bool = False) -> FolderLock:
        fd = self._open(create)
        try:
            info = os.fstat(fd)
            if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
                raise UsageError(f"{self.path} is not a plain file of its own (a device, FIFO or hard link): "
                                 "refusing to lock the folder with it; delete it if the folder is yours")
            if not _lock(fd):
                owner = _owner(fd)
                raise FolderInUse(f"{self.path.parent} is in use by another compare process (PID {owner}); wait "
                                  "for it to finish, or stop it first", owner)
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
        except BaseException:
            os.close(fd)
            raise
        self.fd = fd
        _HELD.add(fd)
        return self

    def _open(self, create: bool) -> int:
        flags = os.O_RDWR | _LOCK_FLAGS
        try:
            if not create:
                try:
                    return os.open(self.path, flags)
                except FileNotFoundError:          # a partial folder whose lock file was deleted
                    pass
            return os.open(self.path, flags | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP or self.path.is_symlink():
                raise UsageError(f"{self.path} is a symbolic link: refusing to follow it to lock the folder; delete "
                                 "it if the folder is yours") from None
            raise UsageError(f"{self.path} cannot be opened to lock the folder ({exc.strerror})") from None

    def release(self) -> None:
        if self.fd is not None:
            _HELD.discard(self.fd)
            os.close(self.fd)
            self.fd = None


def is_locked(folder: Path) -> str | None:
    """The PID holding `folder`'s lock ("unknown" if it wrote none), or None if no live process holds it.
    Only looks: the lock is not taken, nothing is created or written, and a link is not followed."""
    try:
        fd = os.open(folder / FolderLock.NAME, os.O_RDONLY | _LOCK_FLAGS)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode) or not _held(fd):
            return None
        return _owner(fd)
    except OSError:
        return None
    finally:
        os.close(fd)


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


class _DropInterruptWarnings:
    """`sys.stderr` once a signal stops the command: CasADi's line 'CasADi - ... WARNING("KeyboardInterruptException")'
    for each solve it stops is dropped (our message says it all); everything else is written as it comes."""

    PREFIX = "CasADi - "

    def __init__(self, stream):
        self.stream = stream
        self.held = ""

    def write(self, text: str) -> int:
        if not self.held and not text.startswith(self.PREFIX[: len(text)]):
            return self.stream.write(text)
        self.held += text
        if not self.held.startswith(self.PREFIX[: len(self.held)]):         # not CasADi's after all
            self.flush()
        while "\n" in self.held:
            line, self.held = self.held.split("\n", 1)
            if "KeyboardInterrupt" not in line:
                self.stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        if self.held:
            self.stream.write(self.held)
            self.held = ""
        self.stream.flush()

    def __getattr__(self, name):
        return getattr(self.stream, name)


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
        if isinstance(sys.stderr, _DropInterruptWarnings):
            sys.stderr.flush()
            sys.stderr = sys.stderr.stream

    def _handle(self, signum, frame):
        self.received.append(signum)
        if len(self.received) > 1:                 # already stopping
            return
        if self.in_process and signal.SIGALRM in self.previous:
            signal.setitimer(signal.ITIMER_REAL, self.NUDGE, self.NUDGE)
            if not isinstance(sys.stderr, _DropInterruptWarnings):
                sys.stderr = _DropInterruptWarnings(sys.stderr)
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
