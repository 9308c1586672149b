"""Where the tasks run: this process (``jobs = 1``), a local process pool (``jobs > 1``) or a Dask cluster
(`compare.cluster`), all through one interface, `Backend` (`open_executor`, `execute`).

Workers ignore Ctrl-C (the parent terminates them), die quietly on SIGTERM, and end when their parent dies, even
by SIGKILL (a watchdog on the parent's pidfd, and ``PR_SET_PDEATHSIG`` on Linux).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import select
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed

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
    """Stop every worker now (Python >= 3.14 has `terminate_workers`; before, the processes are killed).

    The pool is then shut down waiting, which is quick once its workers are dead: it joins the executor's
    manager thread, which closes its wake-up pipe.  Left running, that thread raced the interpreter's exit in
    CPython 3.11 (`concurrent.futures.process._python_exit` wrote to the pipe while the thread closed it), and a
    one-line error was followed by an ``OSError: Bad file descriptor`` traceback."""
    if hasattr(pool, "terminate_workers"):
        pool.terminate_workers()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.kill()
    pool.shutdown(wait=True, cancel_futures=True)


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
