"""`compare.cluster` piece by piece, on a fake Dask client that implements only the calls the module makes: the
identity a worker must share, the first mismatch in words, the probe, the per-task check and lock, the workers'
check, `DaskBackend`'s submission, release, cancellation, lost scheduler, progress count and record, Dask's
loggers, and `open_cluster`'s one-line refusals; no scheduler is started."""

import contextlib
import logging
import platform
import threading
from concurrent.futures import CancelledError

import distributed
import pytest

from compare import cluster, executors
from compare.errors import UsageError
from compare.provenance import code_version, package_versions

CHECKED = ("rhao-bench", "casadi", "numpy", "scipy", "cvxpy", "clarabel", "pandas")
MINE = {"versions": {name: f"{i}.0" for i, name in enumerate(CHECKED)}, "code": "0.1.0 sha256:aaaa",
        "python": "3.11.0", "host": "client"}


def _theirs(**changes) -> dict:
    out = {"versions": dict(MINE["versions"]), "code": MINE["code"], "python": "3.12.1", "host": "elsewhere"}
    for k, v in changes.items():
        if k in CHECKED or k.replace("_", "-") in CHECKED:
            out["versions"][k.replace("_", "-")] = v
        else:
            out[k] = v
    return out


def test_identity_is_the_checked_versions_the_code_python_and_host():
    me = cluster.identity()
    assert cluster.CHECKED == CHECKED
    assert me == {"versions": package_versions(CHECKED), "code": code_version(),
                  "python": platform.python_version(), "host": platform.node()}
    assert list(me["versions"]) == list(CHECKED)
    assert cluster.worker_identity() == me


def test_mismatch_names_the_first_package_then_the_code():
    assert cluster.mismatch(MINE, _theirs()) == ""                     # python and host may differ
    assert cluster.mismatch(MINE, _theirs(numpy="9.9")) == "has numpy 9.9, this client 2.0"
    assert cluster.mismatch(MINE, _theirs(rhao_bench="0.0.1", pandas="1.0")) == "has rhao-bench 0.0.1, this client 0.0"
    assert cluster.mismatch(MINE, _theirs(pandas="1.0", code="x")) == "has pandas 1.0, this client 6.0"
    assert cluster.mismatch(MINE, _theirs(code="0.1.0 sha256:bbbb")) == \
        "runs other rhao-bench code (0.1.0 sha256:bbbb, this client 0.1.0 sha256:aaaa)"
    missing = _theirs()
    del missing["versions"]["scipy"]
    assert cluster.mismatch(MINE, missing) == "has scipy None, this client 3.0"
    assert cluster.mismatch(MINE, {}) == "has rhao-bench None, this client 0.0"
    assert cluster.mismatch(MINE, {"versions": MINE["versions"]}) == \
        "runs other rhao-bench code (None, this client 0.1.0 sha256:aaaa)"


def test_the_probe_reports_the_workers_identity_or_why_compare_does_not_import(monkeypatch):
    probe = cluster._make_probe()
    assert "<locals>" in probe.__qualname__                           # nested: pickled by value
    monkeypatch.setattr(cluster, "worker_identity", lambda: {"code": "fake"})
    assert probe() == {"code": "fake"}

    def broken():
        raise RuntimeError("no module named casadi")
    monkeypatch.setattr(cluster, "worker_identity", broken)
    assert probe() == {"error": "RuntimeError: no module named casadi"}


def test_a_checked_call_runs_the_task_under_the_lock_or_refuses_the_worker(monkeypatch):
    monkeypatch.setattr(cluster, "worker_identity", lambda: _theirs())
    seen = []

    def task(t):
        seen.append((t, cluster._TASK_LOCK.locked()))
        return 2 * t
    assert cluster._checked_call(task, MINE, 21) == 42 and seen == [(21, True)]
    assert not cluster._TASK_LOCK.locked()
    monkeypatch.setattr(cluster, "worker_identity", lambda: _theirs(cvxpy="0.1"))
    with pytest.raises(cluster.WorkerMismatch) as info:
        cluster._checked_call(task, MINE, 1)
    assert str(info.value) == (f"worker {platform.node()} has cvxpy 0.1, this client 4.0; start the workers from an "
                               "environment with the same versions (docs/cluster.md)")
    assert isinstance(info.value, UsageError) and seen == [(21, True)] and not cluster._TASK_LOCK.locked()


def test_the_errors():
    lost = cluster.SchedulerLost("tcp://10.0.0.5:8786")
    assert str(lost) == "lost connection to the scheduler at tcp://10.0.0.5:8786" and lost.address == "tcp://10.0.0.5:8786"
    assert not isinstance(lost, UsageError) and issubclass(cluster.WorkerMismatch, UsageError)


# ---------------------------------------------------------------------------------------------
# A fake client
# ---------------------------------------------------------------------------------------------

class Future:
    def __init__(self, key, value=None, error=None):
        self.key, self.value, self.error, self.released = key, value, error, False

    def release(self):
        self.released = True

    def result(self):
        if self.error is not None:
            raise self.error
        return self.value


class Client:
    """The calls `compare.cluster` makes, recorded."""

    def __init__(self, nthreads=None, probe=None, errors=None, status="running"):
        self._nthreads = {"tcp://w1:1": 1} if nthreads is None else nthreads
        self.probe_answers = probe or {}
        self.errors = errors or {}
        self.status = status
        self.calls = []
        self.futures = []
        self.cancelled = []
        self.closed = False
        self.busy = {}

    def nthreads(self):
        return dict(self._nthreads)

    def run(self, fn, **kwargs):
        self.calls.append(("run", kwargs))
        return dict(self.probe_answers)

    def submit(self, fn, *args, **kwargs):
        self.calls.append(("submit", fn, args, kwargs))
        task = args[-1]
        f = Future(f"key-{task}", error=self.errors.get(task))
        f.value = fn(*args)
        self.futures.append(f)
        return f

    def processing(self):
        return self.busy

    def cancel(self, futures):
        self.cancelled.extend(futures)

    def wait_for_workers(self, n, timeout):
        self.calls.append(("wait", n, timeout))
        raise TimeoutError("no workers")

    @contextlib.contextmanager
    def as_current(self):
        self.calls.append(("as_current",))
        yield

    def close(self, timeout=None):
        self.closed = True
        self.close_timeout = timeout


class AsCompleted:
    """`distributed.as_completed` over fake futures: the second first, then the others in order."""

    def __init__(self, futures):
        self.futures = list(futures)
        self.futures[:2] = self.futures[:2][::-1]        # the second task finishes first

    def __iter__(self):
        while self.futures:
            yield self.futures.pop(0)

    def clear(self):
        self.futures.clear()


@pytest.fixture
def fake_dask(monkeypatch):
    monkeypatch.setattr(cluster, "worker_identity", lambda: dict(MINE))
    monkeypatch.setattr(distributed, "as_completed", AsCompleted)


def _backend(client, identities=None):
    return cluster.DaskBackend(client, "tcp://s:8786", identities or {"tcp://w1:1": _theirs()}, MINE)


def test_check_workers_passes_identical_workers_and_returns_them():
    answers = {"tcp://w2:1": _theirs(host="b"), "tcp://w1:1": _theirs(host="a")}
    client = Client(probe=answers)
    assert cluster.check_workers(client, "tcp://s:8786", MINE) == answers
    assert client.calls == [("run", {"on_error": "return"})]


@pytest.mark.parametrize("answer, why", [
    (RuntimeError("boom\n  at line 3"), "cannot import compare (RuntimeError: boom at line 3); start the workers from "
                                        "an environment where compare imports (docs/cluster.md)"),
    ({"error": "ModuleNotFoundError: No module named 'compare'"},
     "cannot import compare (ModuleNotFoundError: No module named 'compare'); start the workers from an environment "
     "where compare imports (docs/cluster.md)"),
    ({"error": "x" * 250}, f"cannot import compare ({'x' * 200}); start the workers from an environment where compare "
                           "imports (docs/cluster.md)"),
    ({"error": "a\tb   c"}, "cannot import compare (a b c); start the workers from an environment where compare "
                             "imports (docs/cluster.md)"),
    (_theirs(clarabel="0.0"), "has clarabel 0.0, this client 5.0; start the workers from an environment with the same "
                              "versions (docs/cluster.md)"),
    (_theirs(code="other"), "runs other rhao-bench code (other, this client 0.1.0 sha256:aaaa); start the workers "
                            "from an environment with the same versions (docs/cluster.md)"),
])
def test_check_workers_refuses_the_first_bad_worker_in_one_line(answer, why):
    client = Client(probe={"tcp://w9:1": answer, "tcp://w1:1": _theirs(), "tcp://w5:1": _theirs(numpy="0")})
    with pytest.raises(cluster.WorkerMismatch) as info:
        cluster.check_workers(client, "tcp://s:8786", MINE)
    # the workers are checked in the order of their addresses: w1 passes, w5 has another numpy
    assert str(info.value) == ("--scheduler tcp://s:8786: worker tcp://w5:1 has numpy 0, this client 2.0; start the "
                               "workers from an environment with the same versions (docs/cluster.md)")
    client = Client(probe={"tcp://w9:1": answer, "tcp://w1:1": _theirs()})
    with pytest.raises(cluster.WorkerMismatch) as info:
        cluster.check_workers(client, "tcp://s:8786", MINE)
    assert str(info.value) == f"--scheduler tcp://s:8786: worker tcp://w9:1 {why}"


def test_the_backend_counts_threads_and_workers():
    client = Client(nthreads={"tcp://w1:1": 2, "tcp://w2:1": 3, "tcp://w3:1": 1})
    b = _backend(client)
    assert (b.threads, b.workers, b.submitted, b.done, b.address) == (6, 3, 0, 0, "tcp://s:8786")
    assert isinstance(b, executors.Backend)


def test_results_submit_every_task_yield_in_completion_order_and_release(fake_dask):
    client = Client()
    b = _backend(client)
    seen = []
    for res in b.results(lambda t: t * 10, [1, 2, 3]):
        seen.append((res, b.done, b.submitted, sorted(b._keys)))
        # the result just yielded is not released before the consumer has it (it checkpoints it first)
        assert not next(f for f in client.futures if f.value == res).released
    assert seen == [(20, 1, 3, ["key-1", "key-3"]), (10, 2, 3, ["key-3"]), (30, 3, 3, [])]
    submits = [c for c in client.calls if c[0] == "submit"]
    assert [c[1] for c in submits] == [cluster._checked_call] * 3
    assert [c[2][1:] for c in submits] == [(MINE, 1), (MINE, 2), (MINE, 3)]
    assert all(c[3] == {"pure": False} for c in submits)
    assert client.cancelled == []


def test_results_release_each_future_once_the_next_result_is_asked_for(fake_dask, monkeypatch):
    released = []
    monkeypatch.setattr(Future, "release", lambda self: released.append(self.key))
    client = Client()
    gen = _backend(client).results(lambda t: t, [1, 2, 3])
    assert next(gen) == 2 and released == []
    assert next(gen) == 1 and released == ["key-2"]
    assert next(gen) == 3 and released == ["key-2", "key-1"]
    with pytest.raises(StopIteration):
        next(gen)
    assert released == ["key-2", "key-1", "key-3"]


def test_stopping_early_cancels_the_rest_while_the_scheduler_runs(fake_dask, monkeypatch):
    client = Client()
    gen = _backend(client).results(lambda t: t, [1, 2, 3])
    assert next(gen) == 2
    gen.close()
    assert [f.key for f in client.cancelled] == ["key-1", "key-3"]
    client = Client()
    gen = _backend(client).results(lambda t: t, [1, 2, 3])
    next(gen)
    client.status = "closed"
    gen.close()
    assert client.cancelled == []                                   # nothing to cancel on a closed client


@pytest.mark.parametrize("error, status, raised, text", [
    (OSError("connection reset"), "running", cluster.SchedulerLost, "lost connection to the scheduler at tcp://s:8786"),
    (CancelledError("gone"), "closed", cluster.SchedulerLost, "lost connection to the scheduler at tcp://s:8786"),
    (CancelledError("by hand"), "running", RuntimeError, "the task was cancelled on the cluster at tcp://s:8786 "
                                                         "(by hand)"),
])
def test_a_lost_result_is_a_lost_scheduler_or_a_cancelled_task(error, status, raised, text, fake_dask, monkeypatch):
    client = Client(errors={2: error}, status=status)
    b = _backend(client)
    with pytest.raises(raised) as info:
        list(b.results(lambda t: t, [1, 2, 3]))
    assert str(info.value) == text and type(info.value) is raised
    assert info.value.__cause__ is None and info.value.__suppress_context__
    assert b.done == 0
    assert [f.key for f in client.cancelled] == (["key-1", "key-3"] if status == "running" else [])


def test_a_failing_task_propagates_its_own_error(fake_dask, monkeypatch):
    client = Client(errors={1: ValueError("bad plan")})
    with pytest.raises(ValueError, match="bad plan"):
        list(_backend(client).results(lambda t: t, [1, 2]))


def test_running_counts_our_tasks_being_processed_up_to_the_workers(fake_dask, monkeypatch):
    client = Client(nthreads={"tcp://w1:1": 1, "tcp://w2:1": 1})
    b = _backend(client)
    assert b.running() == 0
    gen = b.results(lambda t: t, [1, 2, 3, 4])
    next(gen)                                           # key-2 is done; key-1, key-3 and key-4 are ours
    client.busy = {"tcp://w1:1": ["key-1", "other"], "tcp://w2:1": []}
    assert b.running() == 1
    client.busy = {"tcp://w1:1": ["key-1", "key-3"], "tcp://w2:1": ["key-4", "key-2"]}
    assert b.running() == 2                             # three of ours, but two workers
    client.status = "closing"
    assert b.running() == 0
    gen.close()


def test_the_record_names_the_cluster_and_the_first_workers_versions():
    identities = {"tcp://w2:1": _theirs(host="b"), "tcp://w1:1": _theirs(host="a"), "tcp://w3:1": _theirs(host="a")}
    client = Client(nthreads={"tcp://w1:1": 1, "tcp://w2:1": 2, "tcp://w3:1": 1})
    rec = _backend(client, identities).record()
    assert rec == {"executor": "dask", "executor_address": "tcp://s:8786", "executor_workers": 3,
                   "executor_threads": 4, "executor_hosts": ["a", "b"], "executor_python": "3.12.1",
                   "executor_code_version": "0.1.0 sha256:aaaa",
                   **{f"executor_version_{k.replace('-', '_')}": v for k, v in MINE["versions"].items()},
                   "version_dask": package_versions(("dask",))["dask"],
                   "version_distributed": package_versions(("distributed",))["distributed"]}
    assert "executor_version_rhao_bench" in rec
    anonymous = {"tcp://w1:1": {k: v for k, v in _theirs().items() if k != "host"}}
    assert _backend(client, anonymous).record()["executor_hosts"] == [""]
    empty = cluster.DaskBackend(client, "tcp://s:8786", {}, MINE).record()
    assert empty["executor_workers"] == 0 and empty["executor_hosts"] == [] and empty["executor_python"] == ""
    assert empty["executor_code_version"] == "" and not any(k.startswith("executor_version_") for k in empty)


def test_dask_is_quiet_inside_and_restored_after():
    loggers = [logging.getLogger(n) for n in cluster.QUIET_LOGGERS]
    assert [lg.name for lg in loggers] == ["distributed.client", "distributed.core", "distributed.comm",
                                           "distributed.batched", "distributed.utils", "distributed.worker"]
    before = [lg.level for lg in loggers]
    loggers[0].setLevel(logging.INFO)
    with pytest.raises(KeyError), cluster._quiet_dask():
        assert all(lg.level == logging.CRITICAL for lg in loggers)
        raise KeyError
    assert loggers[0].level == logging.INFO and [lg.level for lg in loggers[1:]] == before[1:]
    loggers[0].setLevel(before[0])


# ---------------------------------------------------------------------------------------------
# open_cluster
# ---------------------------------------------------------------------------------------------

def _connect(monkeypatch, client=None, error=None):
    made = []

    def factory(address, **kwargs):
        made.append((address, kwargs))
        if error is not None:
            raise error
        return client
    monkeypatch.setattr(distributed, "Client", factory)
    monkeypatch.setattr(cluster, "probe_address", lambda address: None)     # no real socket to the fake scheduler
    monkeypatch.setattr(cluster, "worker_identity", lambda: dict(MINE))
    monkeypatch.setattr(cluster, "identity", lambda: dict(MINE))
    return made


def test_an_unreachable_scheduler_is_one_line(monkeypatch):
    made = _connect(monkeypatch, error=OSError("Timed out trying\n to connect   to tcp://s:8786 after 20 s"))
    with pytest.raises(UsageError) as info, cluster.open_cluster("tcp://s:8786", 5.0):
        pass
    assert str(info.value) == ("--scheduler tcp://s:8786: cannot connect within 20 s (Timed out trying to connect to "
                               "tcp://s:8786 after 20 s); start it with 'dask scheduler' (docs/cluster.md)")
    assert made == [("tcp://s:8786", {"timeout": "20.0s", "set_as_default": False})]
    _connect(monkeypatch, error=TimeoutError("t" * 300))
    with pytest.raises(UsageError) as info, cluster.open_cluster("tcp://s:8786", 5.0):
        pass
    assert f"({'t' * 200})" in str(info.value) and info.value.__cause__ is None


def test_no_worker_is_a_message_then_a_timeout(monkeypatch, capsys):
    client = Client(nthreads={})
    _connect(monkeypatch, client)
    with pytest.raises(UsageError) as info, cluster.open_cluster("tcp://s:8786", 2.5, prog="compare sweep"):
        pass
    assert str(info.value) == ("--scheduler tcp://s:8786: no worker connected within 2.5 s; start workers with 'dask "
                               "worker tcp://s:8786' from an environment where compare imports, or raise "
                               "--worker-timeout (docs/cluster.md)")
    assert capsys.readouterr().err == ("compare sweep: waiting up to 2.5 s for a worker to connect to the scheduler at "
                                       "tcp://s:8786 (start one with 'dask worker tcp://s:8786')\n")
    assert ("wait", 1, 2.5) in client.calls and client.closed


def test_open_cluster_checks_the_workers_and_yields_the_backend(monkeypatch, capsys):
    client = Client(nthreads={"tcp://w1:1": 1, "tcp://w2:1": 1}, probe={"tcp://w1:1": _theirs(),
                                                                        "tcp://w2:1": _theirs()})
    _connect(monkeypatch, client)
    with cluster.open_cluster("tcp://s:8786", 5.0) as b:
        assert isinstance(b, cluster.DaskBackend) and b.client is client and b.address == "tcp://s:8786"
        assert b.mine == MINE and sorted(b.identities) == ["tcp://w1:1", "tcp://w2:1"] and b.workers == 2
        assert ("as_current",) in client.calls and not client.closed
    assert client.closed and client.close_timeout == 2 and capsys.readouterr().err == ""
    bad = Client(probe={"tcp://w1:1": _theirs(numpy="0")})
    _connect(monkeypatch, bad)
    with pytest.raises(cluster.WorkerMismatch), cluster.open_cluster("tcp://s:8786", 5.0):
        pass
    assert bad.closed and ("as_current",) not in bad.calls


@pytest.mark.parametrize("nthreads, warning", [
    ({"tcp://w2:1": 4, "tcp://w1:1": 1}, "compare: warning: worker tcp://w2:1 has several threads"),
    ({"tcp://w2:1": 4, "tcp://w1:1": 2, "tcp://w3:1": 3},
     "compare: warning: worker tcp://w1:1 (and 2 more) has several threads"),
])
def test_a_worker_with_several_threads_is_a_warning(nthreads, warning, monkeypatch, capsys):
    client = Client(nthreads=nthreads, probe={w: _theirs() for w in nthreads})
    _connect(monkeypatch, client)
    with cluster.open_cluster("tcp://s:8786", 5.0):
        pass
    err = capsys.readouterr().err
    assert err == (f"{warning}, but a worker process runs one task at a time; to use more cores start more "
                   "processes: 'dask worker tcp://s:8786 --nworkers K --nthreads 1' (docs/cluster.md)\n")


def test_the_lock_is_a_lock():
    assert isinstance(cluster._TASK_LOCK, type(threading.Lock()))


def test_the_counts_add_up_over_several_batches(fake_dask):
    b = _backend(Client())
    assert list(b.results(lambda t: t, [1, 2, 3])) == [2, 1, 3]
    assert list(b.results(lambda t: t, [4, 5])) == [5, 4]
    assert (b.submitted, b.done) == (5, 5)
