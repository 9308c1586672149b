"""The tasks of `compare` and `compare sweep` on a Dask distributed cluster (``--scheduler ADDRESS``).

`open_cluster` connects to the scheduler and checks the workers before anything is submitted:

1. find something listening at a tcp or tls address within `PROBE_TIMEOUT` s, then connect within
   `CONNECT_TIMEOUT` s;
2. wait (with a message) up to ``--worker-timeout`` seconds for at least one worker;
3. on every worker, import `compare` and compare the versions of `CHECKED` and the code version
   (`compare.provenance.code_version`: package version and content hash of the source) with this client's.

Any failure is one line naming the scheduler (and the worker, the package and both versions), exit status 2.
Then `DaskBackend` runs the tasks (`compare.executors.Backend`): each task checks its worker again (a worker
that joined later) and runs alone in its worker process (tasks are not thread-safe); each future is
released as soon as the run loop asks for the next result (its predecessor is checkpointed by then), so
a lost worker never recomputes a saved task; a lost scheduler ends the command with "lost connection
to the scheduler at ADDRESS" (`SchedulerLost`), the finished tasks kept for ``--resume``.  The user's guide
is docs/cluster.md.
"""

from __future__ import annotations

import contextlib
import logging
import platform
import socket
import sys
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import CancelledError
from urllib.parse import urlsplit

from .errors import UsageError
from .executors import Backend
from .provenance import code_version, package_versions

CONNECT_TIMEOUT = 20.0                             # s
PROBE_TIMEOUT = 5.0                                # s: a TCP connection to the scheduler's address
# What a worker must have in the same version as the client (matplotlib only draws, on the client).
CHECKED = ("rhao-bench", "casadi", "numpy", "scipy", "cvxpy", "clarabel", "pandas")
# Dask's client-side loggers, silenced while the tasks run: a lost scheduler is our one message, not theirs.
QUIET_LOGGERS = ("distributed.client", "distributed.core", "distributed.comm", "distributed.batched",
                 "distributed.utils", "distributed.worker")
GUIDE = "docs/cluster.md"


class SchedulerLost(Exception):
    """The connection to the scheduler was lost while the tasks ran."""

    def __init__(self, address: str):
        super().__init__(f"lost connection to the scheduler at {address}")
        self.address = address


class WorkerMismatch(UsageError):
    """A worker whose versions or code differ from the client's (found before or while running)."""


def identity() -> dict:
    """What a worker must share with the client: the `CHECKED` versions and the code version."""
    return {"versions": package_versions(CHECKED), "code": code_version(), "python": platform.python_version(),
            "host": platform.node()}


def worker_identity() -> dict:
    """`identity` as a worker reports it to the probe (a separate name, so a test can fake a worker)."""
    return identity()


def mismatch(mine: dict, theirs: dict) -> str:
    """The first difference between the client's and a worker's `identity` ("" if none), in words."""
    for name in CHECKED:
        a, b = mine["versions"].get(name), theirs.get("versions", {}).get(name)
        if a != b:
            return f"has {name} {b}, this client {a}"
    if mine["code"] != theirs.get("code"):
        return f"runs other rhao-bench code ({theirs.get('code')}, this client {mine['code']})"
    return ""


def _make_probe() -> Callable[[], dict]:
    """The function run on every worker.  It is nested, so it is pickled by value: it reaches a worker
    even where `compare` does not import there, and says why."""
    def probe() -> dict:
        try:
            from compare import cluster
            return cluster.worker_identity()
        except Exception as exc:  # noqa: BLE001 - reported to the client, one line
            return {"error": f"{type(exc).__name__}: {exc}"}
    return probe


# A task is not thread-safe: each process reuses its built policies and NLPs (`compare.experiment`,
# `ocp.reference.build_ocp`), so two tasks in two threads of one worker would share their state.
_TASK_LOCK = threading.Lock()


def _checked_call(fn: Callable, expected: dict, task):
    """Run one task on a worker, after checking that worker against the client's `identity`; one task at
    a time per worker process, whatever its number of threads."""
    with _TASK_LOCK:
        found = mismatch(expected, worker_identity())
        if found:
            raise WorkerMismatch(f"worker {platform.node()} {found}; start the workers from an environment with "
                                 f"the same versions ({GUIDE})")
        return fn(task)


def check_workers(client, address: str, mine: dict) -> dict:
    """`WorkerMismatch` unless every worker imports `compare` with this client's versions and code;
    returns the workers' identities by address."""
    found = client.run(_make_probe(), on_error="return")
    for worker, info in sorted(found.items()):
        if isinstance(info, BaseException):
            info = {"error": f"{type(info).__name__}: {info}"}
        if "error" in info:
            raise WorkerMismatch(f"--scheduler {address}: worker {worker} cannot import compare "
                                 f"({' '.join(str(info['error']).split())[:200]}); start the workers from an "
                                 f"environment where compare imports ({GUIDE})")
        why = mismatch(mine, info)
        if why:
            raise WorkerMismatch(f"--scheduler {address}: worker {worker} {why}; start the workers from an "
                                 f"environment with the same versions ({GUIDE})")
    return found


class DaskBackend(Backend):
    """The tasks on a Dask cluster, all submitted at once; see the module docstring."""

    def __init__(self, client, address: str, identities: dict, mine: dict):
        super().__init__()
        self.client = client
        self.address = address
        self.identities = identities
        self.mine = mine
        self.threads = sum(client.nthreads().values())
        self.workers = len(client.nthreads())      # one task at a time per worker process (`_checked_call`)
        self._keys: set = set()

    def results(self, fn, tasks):
        import distributed
        client = self.client
        futures = [client.submit(_checked_call, fn, self.mine, t, pure=False) for t in tasks]
        self._keys = {f.key for f in futures}
        self.submitted += len(futures)
        pending = distributed.as_completed(futures)
        del futures                                  # as_completed holds the futures not yet yielded
        try:
            for f in pending:
                try:
                    res = f.result()
                except (CancelledError, OSError) as exc:
                    raise self._lost(exc) from None
                self.done += 1
                self._keys.discard(f.key)
                yield res                            # the consumer checkpoints it; then:
                f.release()
                del f
        finally:
            rest = list(pending.futures)
            pending.clear()
            if rest and client.status == "running":
                with contextlib.suppress(Exception):
                    client.cancel(rest)

    def _lost(self, exc: BaseException) -> BaseException:
        """A cancelled or unreachable result: the scheduler is gone (SchedulerLost), or the task was
        cancelled on the cluster."""
        if self.client.status != "running" or isinstance(exc, OSError):
            return SchedulerLost(self.address)
        return RuntimeError(f"the task was cancelled on the cluster at {self.address} ({exc})")

    def running(self) -> int:
        if self.client.status != "running":
            return 0
        processing = self.client.processing()
        ours = sum(1 for keys in processing.values() for k in keys if k in self._keys)
        return min(ours, self.workers)

    def record(self) -> dict:
        hosts = sorted({str(info.get("host", "")) for info in self.identities.values()})
        first = next(iter(self.identities.values()), {})
        return {"executor": "dask", "executor_address": self.address,
                "executor_workers": len(self.identities), "executor_threads": self.threads,
                "executor_hosts": hosts, "executor_python": str(first.get("python", "")),
                "executor_code_version": str(first.get("code", "")),
                **{f"executor_version_{k.replace('-', '_')}": v for k, v in first.get("versions", {}).items()},
                **{f"version_{k}": v for k, v in package_versions(("dask", "distributed")).items()}}


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Dask's client-side loggers at CRITICAL while the tasks run (our messages say what happened)."""
    loggers = [logging.getLogger(name) for name in QUIET_LOGGERS]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def probe_address(address: str) -> None:
    """`UsageError` at once if nothing listens at a tcp/tls `address` (within `PROBE_TIMEOUT` s): a plain
    socket is tried before Dask's client, which would wait, and wait again while closing."""
    protocol, sep, rest = address.partition("://")
    if sep and protocol not in ("tcp", "tls"):
        return
    parts = urlsplit(f"tcp://{rest if sep else address}")
    try:
        socket.create_connection((parts.hostname, parts.port), timeout=PROBE_TIMEOUT).close()
    except (OSError, ValueError) as exc:
        why = " ".join(str(exc).split())[:200]
        raise UsageError(f"--scheduler {address}: cannot connect ({why}); start it with 'dask scheduler' "
                         f"({GUIDE})") from None


@contextlib.contextmanager
def open_cluster(address: str, worker_timeout: float, prog: str = "compare") -> Iterator[DaskBackend]:
    """Connect to the scheduler at `address`, wait for a worker, check the workers; the backend.

    `UsageError` (exit 2, one line, nothing submitted) if the scheduler does not answer within
    `CONNECT_TIMEOUT` s, no worker connects within `worker_timeout` s, or a worker cannot import
    `compare` or differs from this client (`check_workers`)."""
    probe_address(address)
    import distributed
    with _quiet_dask():
        try:
            client = distributed.Client(address, timeout=f"{CONNECT_TIMEOUT}s", set_as_default=False)
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, or Dask's ValueError: one line
            why = " ".join(str(exc).split())[:200]
            raise UsageError(f"--scheduler {address}: cannot connect within {CONNECT_TIMEOUT:.0f} s ({why}); "
                             f"start it with 'dask scheduler' ({GUIDE})") from None
        try:
            if not client.nthreads():
                print(f"{prog}: waiting up to {worker_timeout:g} s for a worker to connect to the scheduler at "
                      f"{address} (start one with 'dask worker {address}')", file=sys.stderr, flush=True)
                try:
                    client.wait_for_workers(1, timeout=worker_timeout)
                except (TimeoutError, OSError):
                    raise UsageError(f"--scheduler {address}: no worker connected within {worker_timeout:g} s; start "
                                     f"workers with 'dask worker {address}' from an environment where compare "
                                     f"imports, or raise --worker-timeout ({GUIDE})") from None
            mine = identity()
            identities = check_workers(client, address, mine)
            threaded = sorted(w for w, n in client.nthreads().items() if n > 1)
            if threaded:
                print(f"{prog}: warning: worker {threaded[0]}" + (f" (and {len(threaded) - 1} more)" if
                      len(threaded) > 1 else "") + " has several threads, but a worker process runs one task "
                      f"at a time; to use more cores start more processes: 'dask worker {address} --nworkers K "
                      f"--nthreads 1' ({GUIDE})", file=sys.stderr, flush=True)
            backend = DaskBackend(client, address, identities, mine)
            with client.as_current():
                yield backend
        finally:
            with contextlib.suppress(Exception):
                client.close(timeout=2)
