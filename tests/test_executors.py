"""`compare.executors`: the backends (in this process, a two-process pool running a module-level function), the
worker initialiser (called in this process with its process-wide effects replaced by recorders), terminating a
pool, and the pool's bookkeeping."""

import os
import signal
import threading
from pathlib import Path

import pytest

from compare import executors
from compare.executors import InProcess, LocalPool

# ---------------------------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------------------------


def square(x):
    return x * x


def worker_state(_):
    """What `worker_init` set in a pool worker."""
    return (signal.getsignal(signal.SIGINT) == signal.SIG_IGN, signal.getsignal(signal.SIGTERM) == signal.SIG_DFL,
            signal.getsignal(signal.SIGHUP) == signal.SIG_DFL, os.getpid())


def test_backend_interface():
    b = executors.Backend()
    assert (b.submitted, b.done, b.workers, b.running()) == (0, 0, 1, 0)
    assert b.record() == {"executor": "local", "executor_workers": 1}
    with pytest.raises(NotImplementedError):
        next(iter(b.results(square, [1])))


def test_in_process_runs_in_order_and_counts():
    b = InProcess()
    assert (b.running(), b.submitted, b.done) == (0, 0, 0)
    seen = []

    def fn(t):
        seen.append((t, b.submitted, b.done, b.running()))
        return -t

    assert list(executors.execute(fn, iter([3, 1, 2]), b)) == [-3, -1, -2]
    assert seen == [(3, 1, 0, 1), (1, 2, 1, 1), (2, 3, 2, 1)]
    assert (b.submitted, b.done, b.running()) == (3, 3, 0)
    assert b.record() == {"executor": "local", "executor_workers": 1}


def test_a_local_pool_of_two_workers():
    with executors.open_executor(2, 5) as b:
        assert isinstance(b, LocalPool) and b.workers == 2
        assert b.record() == {"executor": "local", "executor_workers": 2}
        assert sorted(executors.execute(square, range(5), b)) == [0, 1, 4, 9, 16]
        assert (b.submitted, b.done, b.running()) == (5, 5, 0)
        states = list(b.results(worker_state, [0, 1, 2, 3]))
        assert (b.submitted, b.done) == (9, 9)                  # counted over both batches
    assert all(s[:3] == (True, True, True) for s in states)        # Ctrl-C ignored; SIGTERM, SIGHUP default
    assert os.getpid() not in {s[3] for s in states}


def test_open_executor_chooses_the_backend(monkeypatch):
    for jobs, tasks in ((1, None), (1, 10), (2, 1), (8, 0)):
        with executors.open_executor(jobs, tasks) as b:
            assert type(b) is InProcess, (jobs, tasks)
    pools = []
    real = LocalPool.__init__

    def spy(self, workers):
        pools.append(workers)
        real(self, workers)

    monkeypatch.setattr(LocalPool, "__init__", spy)
    for jobs, tasks in ((2, None), (4, 3), (3, 2), (2, 100)):
        with executors.open_executor(jobs, tasks) as b:
            assert type(b) is LocalPool
    assert pools == [2, 3, 2, 2]


def test_open_executor_terminates_the_workers_on_an_exception(monkeypatch):
    stopped = []
    monkeypatch.setattr(executors, "terminate", lambda pool: (stopped.append(pool), pool.shutdown(wait=True)))
    with pytest.raises(KeyboardInterrupt):
        with executors.open_executor(2, 2) as b:
            raise KeyboardInterrupt
    assert stopped == [b.pool]
    with executors.open_executor(2, 2) as b:
        list(b.results(square, [1, 2]))
    assert len(stopped) == 1
    with pytest.raises(RuntimeError):                       # shut down when the block ended
        b.pool.submit(square, 1)


def ended(pid: int) -> bool:
    """The process is gone or a zombie (the pool's own thread may reap it first, so `is_alive` is no witness)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def test_terminate_stops_every_worker():
    import time
    with executors.open_executor(2, 2) as b:
        list(b.results(square, [1, 2]))
        pids = list(b.pool._processes)
        assert len(pids) == 2 and not any(ended(p) for p in pids)
        executors.terminate(b.pool)
        deadline = time.monotonic() + 5
        while not all(ended(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert all(ended(p) for p in pids)


def test_a_pool_that_offers_terminate_workers_is_asked_to():
    calls = []

    class Pool:
        def terminate_workers(self):
            calls.append("terminate_workers")

        def shutdown(self, **kw):
            calls.append("shutdown")

    executors.terminate(Pool())
    assert calls == ["terminate_workers"]



# ---------------------------------------------------------------------------------------------
# The worker initialiser, called in this process with the process-wide effects replaced by recorders
# ---------------------------------------------------------------------------------------------


class Exited(Exception):
    pass


@pytest.fixture
def worker_world(monkeypatch):
    """`worker_init`'s outside world: prctl, pidfd_open, the watchdog thread, getppid and _exit recorded."""
    seen = {"prctl": [], "pidfd": [], "threads": [], "exit": []}

    class Libc:
        def prctl(self, option, sig):
            seen["prctl"].append((option, sig))

    class Thread:
        def __init__(self, **kw):
            seen["threads"].append(kw)

        def start(self):
            seen["threads"][-1]["started"] = True

    def exit_(code):
        seen["exit"].append(code)
        raise Exited(code)

    monkeypatch.setattr(executors.ctypes, "CDLL", lambda name, use_errno: seen.setdefault("cdll", (name, use_errno))
                        and Libc())
    monkeypatch.setattr(executors.os, "pidfd_open", lambda pid: seen["pidfd"].append(pid) or 99, raising=False)
    monkeypatch.setattr(executors.threading, "Thread", Thread)
    monkeypatch.setattr(executors.os, "getppid", lambda: 4242)
    monkeypatch.setattr(executors.os, "_exit", exit_)
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    yield seen
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_worker_init_ignores_ctrl_c_and_watches_its_parent(worker_world):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, lambda *a: None)      # the parent's handler, inherited by the fork
    executors.worker_init(1234)
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL and signal.getsignal(signal.SIGHUP) == signal.SIG_DFL
    assert worker_world["cdll"] == (None, True)
    assert worker_world["prctl"] == [(executors.PR_SET_PDEATHSIG, signal.SIGKILL)] and executors.PR_SET_PDEATHSIG == 1
    assert worker_world["pidfd"] == [1234]
    assert worker_world["threads"] == [{"target": executors._watch_parent, "args": (99,), "daemon": True,
                                        "name": "parent-watchdog", "started": True}]
    assert worker_world["exit"] == []


def test_worker_init_under_nohup_keeps_ignoring_a_hang_up_but_not_sigterm(worker_world):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    executors.worker_init(1234)
    assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL      # the parent's terminate still ends it


def test_worker_init_ends_a_worker_whose_parent_is_gone(worker_world, monkeypatch):
    def gone(pid):
        raise ProcessLookupError(pid)

    monkeypatch.setattr(executors.os, "pidfd_open", gone)
    with pytest.raises(Exited):
        executors.worker_init(1234)
    assert worker_world["exit"] == [1] and worker_world["threads"] == []


def test_worker_init_without_a_pidfd_still_checks_for_orphaning(worker_world, monkeypatch):
    def refused(pid):
        raise PermissionError(pid)

    monkeypatch.setattr(executors.os, "pidfd_open", refused)
    executors.worker_init(1234)                                   # no watchdog, parent alive: goes on
    assert worker_world["threads"] == [] and worker_world["exit"] == []
    monkeypatch.setattr(executors.os, "getppid", lambda: 1)       # adopted by init: the parent died already
    with pytest.raises(Exited):
        executors.worker_init(1234)
    assert worker_world["exit"] == [1]


def test_worker_init_where_prctl_is_missing(worker_world, monkeypatch):
    def no_libc(name, use_errno):
        raise OSError("no libc")

    monkeypatch.setattr(executors.ctypes, "CDLL", no_libc)
    executors.worker_init(1234)
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN and worker_world["pidfd"] == [1234]


def test_worker_init_where_the_c_library_has_no_prctl(worker_world, monkeypatch):
    class Bare:                                            # a C library without prctl (not Linux's)
        pass

    monkeypatch.setattr(executors.ctypes, "CDLL", lambda name, use_errno: Bare())
    executors.worker_init(1234)
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN and worker_world["pidfd"] == [1234]


def test_the_watchdog_kills_its_worker_once_the_parent_exits(monkeypatch):
    calls = []
    monkeypatch.setattr(executors.select, "select", lambda r, w, x: calls.append(("select", r, w, x)) or (r, [], []))
    monkeypatch.setattr(executors.os, "kill", lambda pid, sig: calls.append(("kill", pid, sig)))
    executors._watch_parent(7)
    assert calls == [("select", [7], [], []), ("kill", os.getpid(), signal.SIGKILL)]


# ---------------------------------------------------------------------------------------------
# The pool's bookkeeping
# ---------------------------------------------------------------------------------------------


class Future:
    def __init__(self, running):
        self._running = running

    def running(self):
        return self._running


def test_a_pool_counts_its_running_tasks_up_to_its_workers():
    b = LocalPool(2)
    try:
        assert b.running() == 0 and (b.submitted, b.done) == (0, 0)
        b._pending = {Future(True), Future(True), Future(True), Future(False)}
        assert b.running() == 2
        b.workers = 4
        assert b.running() == 3
        b._pending = {Future(False)}
        assert b.running() == 0
    finally:
        b.pool.shutdown()


def nap(x):
    import time
    time.sleep(0.15)
    return x


def test_closing_a_pool_cancels_what_was_not_consumed():
    with executors.open_executor(2, 16) as b:
        gen = b.results(nap, list(range(16)))
        first = next(gen)
        assert first in range(16) and b.submitted == 16 and b.done == 1
        pending = set(b._pending)
        assert len(pending) == 15
        gen.close()
    # two running and workers + 1 in the pool's queue run to the end; the rest are cancelled, never run
    assert all(f.done() for f in pending) and sum(f.cancelled() for f in pending) >= 8


def test_workers_dying_after_the_consumer_stopped_print_no_traceback(monkeypatch):
    """The race behind a SIGTERM'd sweep that printed "InvalidStateError: CANCELLED" from the pool's thread:
    the consumer stops (a signal inside `results`), then the workers die before the pool is shut down."""
    errors = []
    monkeypatch.setattr(threading, "excepthook", lambda a: errors.append(a.exc_value))
    b = LocalPool(2)
    gen = b.results(nap, list(range(12)))
    next(gen)
    gen.close()
    thread = b.pool._executor_manager_thread
    for proc in list(b.pool._processes.values()):
        proc.terminate()
    thread.join(20)
    b.pool.shutdown(wait=True)
    assert not thread.is_alive() and errors == []


def stubborn(marker):
    """A task that ignores SIGTERM, says so in the file `marker`, and sleeps."""
    import time
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    Path(marker).write_text(str(os.getpid()))
    time.sleep(60)


def test_terminate_returns_with_every_worker_and_the_pool_ended_even_if_a_worker_ignores_sigterm(tmp_path):
    import time
    b = LocalPool(2)
    markers = [tmp_path / f"task{i}" for i in range(2)]
    futures = [b.pool.submit(stubborn, str(m)) for m in markers]
    deadline = time.monotonic() + 30
    while not all(m.exists() for m in markers) and time.monotonic() < deadline:
        time.sleep(0.05)
    pids = list(b.pool._processes)
    assert len(pids) == 2 and {int(m.read_text()) for m in markers} == set(pids)
    t0 = time.monotonic()
    executors.terminate(b.pool)
    assert time.monotonic() - t0 < 10
    assert all(ended(p) for p in pids)
    assert all(f.done() for f in futures)
    assert not any(t.name.startswith("ExecutorManagerThread") and t.is_alive() for t in threading.enumerate())


def test_terminate_tolerates_a_pool_already_shut_down():
    calls = []

    class OldPool:                                     # Python < 3.14: no terminate_workers
        _processes = None                              # already shut down

        def shutdown(self, **kw):
            calls.append(kw)

    executors.terminate(OldPool())
    del OldPool._processes                             # an executor without the attribute at all
    executors.terminate(OldPool())
    assert calls == [{"wait": True, "cancel_futures": True}] * 2
