"""Cluster runs (docs/cluster.md) on a loopback Dask cluster: same bytes as local, checks before anything is
submitted, a lost scheduler in one line, futures released as results are checkpointed, provenance, progress,
and the code version that guards --resume.  Dask distributed is in the test extra: no skip if it is missing."""

import io
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import distributed
import pytest

import compare.experiment as experiment
from compare import checkpoint, cluster, executors, progress, provenance, sweep
from compare.cli import main
from compare.schema import FILES

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--horizon", "2", "--ocp", "none", "--no-bound", "--methods", "b1-static,b4-random", "--quiet"]
SWEEP = ["sweep", "N=2,3", "--runs", "2", *TINY]
COMPARE = ["--runs", "3", *TINY]
CSVS = tuple(f"{t}.csv" for t in FILES if t != "timing")


def _loopback(workers=1, threads=1):
    """A Dask cluster in this process (threads), on loopback TCP: a real scheduler address, fast to start."""
    return distributed.LocalCluster(n_workers=workers, threads_per_worker=threads, processes=False,
                                    protocol="tcp://", host="127.0.0.1", dashboard_address=":0")


@pytest.fixture(scope="module")
def loopback():
    with _loopback() as lc:
        yield lc


def _one_line_error(capsys, *words):
    err = capsys.readouterr().err.strip().splitlines()
    err = [line for line in err if not line.startswith("compare: waiting") and
           not line.startswith("compare sweep: waiting")]
    assert len(err) == 1 and "Traceback" not in err[0], err
    for w in words:
        assert w in err[0], err[0]
    return err[0]


def _experiment(folder, name):
    return tomllib.loads((folder / name).read_text())["experiment"]


def _without_executor(doc: dict) -> dict:
    return {k: v for k, v in doc.items() if not k.startswith("executor") and k not in ("version_dask",
                                                                                       "version_distributed")}


# ---------------------------------------------------------------------------------------------
# The same results, recorded with their executor
# ---------------------------------------------------------------------------------------------

@pytest.mark.slow                          # suite time: make test-all runs it
def test_a_sweep_and_a_comparison_on_the_cluster_give_the_local_bytes(tmp_path, capsys):
    """On a worker with two threads, whose tasks would share the process's built policies and NLPs."""
    with _loopback(threads=2) as lc:
        _same_bytes_on(lc.scheduler_address, tmp_path)
    err = capsys.readouterr().err
    assert "has several threads, but a worker process runs one task at a time" in err and "--nthreads 1" in err


def _same_bytes_on(address, tmp_path):
    assert main([*SWEEP, "--out", str(tmp_path / "local")]) == 0
    assert main([*SWEEP, "--scheduler", address, "--out", str(tmp_path / "dask")]) == 0
    for name in ("sweep.csv", "sweep_summary.csv"):
        assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "dask" / name).read_bytes(), name
    local, dask = _experiment(tmp_path / "local", "sweep.toml"), _experiment(tmp_path / "dask", "sweep.toml")
    assert _without_executor(local) == _without_executor(dask)
    assert local["executor"] == "local" and local["executor_workers"] == 1
    assert dask["executor"] == "dask" and dask["executor_address"] == address
    assert dask["executor_workers"] == 1 and dask["executor_threads"] == 2
    assert dask["executor_code_version"] == provenance.code_version() == local["code_version"]
    for name in cluster.CHECKED:
        assert dask[f"executor_version_{name.replace('-', '_')}"] == local[f"version_{name.replace('-', '_')}"]
    # a single comparison on the cluster, too
    assert main([*COMPARE, "--out", str(tmp_path / "one-local")]) == 0
    assert main([*COMPARE, "--scheduler", address, "--out", str(tmp_path / "one-dask")]) == 0
    for name in CSVS:
        assert (tmp_path / "one-local" / name).read_bytes() == (tmp_path / "one-dask" / name).read_bytes(), name
    assert _experiment(tmp_path / "one-dask", "scenario.toml")["executor_address"] == address


def test_each_future_is_released_once_its_result_is_checkpointed(loopback, tmp_path, monkeypatch):
    clients, held = [], []

    class Recording(distributed.Client):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            clients.append(self)
    monkeypatch.setattr(distributed, "Client", Recording)
    real = sweep.save_result

    def save(store, st, res, elapsed):
        held.append(len(clients[0].futures))      # the keys this client still holds on the cluster
        real(store, st, res, elapsed)
    monkeypatch.setattr(sweep, "save_result", save)
    assert main(["sweep", "N=2,3,4", "--runs", "2", *TINY, "--scheduler", loopback.scheduler_address,
                 "--out", str(tmp_path / "o")]) == 0
    total = 6
    assert len(held) == total
    # when result i is saved, at most the unfinished tasks, result i itself and (release is asynchronous)
    # result i-1 are held; kept futures would hold all six throughout
    assert all(h <= total - i + 1 for i, h in enumerate(held)), held
    assert held[-1] <= 2 and held[0] == total, held


def test_a_worker_process_runs_one_task_at_a_time(monkeypatch):
    """Tasks share the process's caches, so `_checked_call` serialises them whatever the worker's threads."""
    monkeypatch.setattr(cluster, "worker_identity", cluster.identity)
    mine = cluster.identity()
    now, most = [0], [0]
    guard = threading.Lock()

    def task(x):
        with guard:
            now[0] += 1
            most[0] = max(most[0], now[0])
        time.sleep(0.02)
        with guard:
            now[0] -= 1
        return x

    threads = [threading.Thread(target=cluster._checked_call, args=(task, mine, i)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most[0] == 1


# ---------------------------------------------------------------------------------------------
# Checks before anything is submitted
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("command", [COMPARE, SWEEP])
def test_a_worker_with_other_versions_is_refused_naming_the_package(command, loopback, tmp_path, monkeypatch, capsys):
    mine = cluster.identity()
    other = {**mine, "versions": {**mine["versions"], "numpy": "1.0.0"}}
    monkeypatch.setattr(cluster, "worker_identity", lambda: other)
    assert main([*command, "--scheduler", loopback.scheduler_address, "--out", str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys, "numpy 1.0.0", f"this client {mine['versions']['numpy']}", "docs/cluster.md")
    assert loopback.scheduler_address in err
    assert list(tmp_path.iterdir()) == []                 # nothing written, not even a partial folder


def test_a_worker_with_other_code_is_refused(loopback, tmp_path, monkeypatch, capsys):
    mine = cluster.identity()
    monkeypatch.setattr(cluster, "worker_identity", lambda: {**mine, "code": "0.1.0 sha256:0000000000000000"})
    assert main([*SWEEP, "--scheduler", loopback.scheduler_address, "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "other rhao-bench code", "sha256:0000000000000000")
    assert list(tmp_path.iterdir()) == []


def test_a_worker_where_compare_does_not_import_is_refused(loopback, tmp_path, monkeypatch, capsys):
    def broken():
        raise ModuleNotFoundError("No module named 'casadi'")
    monkeypatch.setattr(cluster, "worker_identity", broken)
    assert main([*SWEEP, "--scheduler", loopback.scheduler_address, "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "cannot import compare", "No module named 'casadi'")
    assert list(tmp_path.iterdir()) == []


def test_a_worker_that_changes_after_the_check_fails_its_tasks_in_one_line(loopback, tmp_path, monkeypatch,
                                                                           capsys):
    """Each task checks its worker again (a worker that joined later is not in the first check)."""
    real = cluster.check_workers

    def then_change(*args):
        found = real(*args)
        mine = cluster.identity()
        monkeypatch.setattr(cluster, "worker_identity",
                            lambda: {**mine, "versions": {**mine["versions"], "scipy": "0.1"}})
        return found
    monkeypatch.setattr(cluster, "check_workers", then_change)
    assert main([*SWEEP, "--scheduler", loopback.scheduler_address, "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "scipy 0.1", "same versions")
    assert not (tmp_path / "o").exists()


def test_no_worker_is_a_message_then_a_timeout(tmp_path, capsys):
    with _loopback(workers=0) as lc:
        start = time.perf_counter()
        assert main([*SWEEP, "--scheduler", lc.scheduler_address, "--worker-timeout", "1",
                     "--out", str(tmp_path / "o")]) == 2
        assert time.perf_counter() - start < 15
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2, err
    assert err[0].startswith("compare sweep: waiting up to 1 s for a worker") and lc.scheduler_address in err[0]
    assert "no worker connected within 1 s" in err[1] and "--worker-timeout" in err[1]
    assert list(tmp_path.iterdir()) == []


def test_an_unreachable_scheduler_is_one_line_at_once(tmp_path, capsys):
    """Nothing listens on port 9: refused by a plain socket before Dask's client would wait 20 s (and 40 more)."""
    start = time.perf_counter()
    assert main([*SWEEP, "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "o")]) == 2
    assert time.perf_counter() - start < cluster.PROBE_TIMEOUT + 2
    _one_line_error(capsys, "--scheduler tcp://127.0.0.1:9: cannot connect (", "dask scheduler")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("value", ["0", "-1", "nan", "1e9"])
def test_a_bad_worker_timeout_is_refused(value, tmp_path, capsys):
    assert main([*SWEEP, "--worker-timeout", value, "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "--worker-timeout", "allowed")


# ---------------------------------------------------------------------------------------------
# A lost scheduler
# ---------------------------------------------------------------------------------------------

def test_a_lost_scheduler_is_one_line_and_keeps_the_finished_tasks(tmp_path, monkeypatch, capsys):
    assert main([*SWEEP, "--out", str(tmp_path / "whole")]) == 0
    out = tmp_path / "cut"
    lc = _loopback(threads=1)
    address = lc.scheduler_address
    real = sweep.save_result
    saved = []

    def save_then_lose_the_scheduler(store, st, res, elapsed):
        real(store, st, res, elapsed)
        saved.append(res.key)
        if len(saved) == 1:
            lc.close()
    monkeypatch.setattr(sweep, "save_result", save_then_lose_the_scheduler)
    try:
        assert main([*SWEEP, "--scheduler", address, "--out", str(out)]) == 1
    finally:
        lc.close()
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert f"lost connection to the scheduler at {address}" in err[0] and "CancelledError" not in err[0]
    assert "--resume" in err[0] and "docs/cluster.md" in err[0]
    partial = checkpoint.partial_folder(out)
    assert not out.exists() and 1 <= len(list((partial / "runs").glob("point*"))) < 4
    monkeypatch.undo()
    assert main(["sweep", "--resume", str(out), "--quiet"]) == 0      # locally, or on a new cluster
    for name in ("sweep.csv", "sweep_summary.csv"):
        assert (out / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name


# ---------------------------------------------------------------------------------------------
# The code version that guards --resume
# ---------------------------------------------------------------------------------------------

def test_the_code_hash_names_the_source_and_nothing_else(tmp_path, monkeypatch):
    pkg = tmp_path / "fake_rhao_pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("x = 1\n")
    (pkg / "sub" / "mod.py").write_text("y = 2\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(provenance, "CODE_PACKAGES", ("fake_rhao_pkg",))
    fresh = provenance.code_hash.__wrapped__
    first = fresh()
    assert fresh() == first and len(first) == 64
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "mod.cpython-311.pyc").write_bytes(b"junk")
    (pkg / "notes.txt").write_text("not code")
    assert fresh() == first                                # caches and other files do not count
    (pkg / "sub" / "mod.py").write_text("y = 3\n")
    assert fresh() != first                                # one byte of source does
    (pkg / "sub" / "mod.py").write_text("y = 2\n")
    assert fresh() == first
    (pkg / "sub" / "mod.py").rename(pkg / "sub" / "other.py")
    assert fresh() != first                                # nor may a file move unnoticed


@pytest.mark.parametrize("command, module, name", [(COMPARE, experiment, "run_task"),
                                                   (SWEEP, sweep, "run_sweep_task")])
def test_resume_refuses_a_checkpoint_of_other_code(command, module, name, tmp_path, monkeypatch, capsys):
    out = tmp_path / "results"
    calls = []
    real = getattr(module, name)

    def stop_second(task):
        calls.append(task)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(task)
    monkeypatch.setattr(module, name, stop_second)
    assert main([*command, "--out", str(out)]) == 130
    monkeypatch.undo()
    capsys.readouterr()
    resume = [*command[:1]] if command[0] == "sweep" else []
    monkeypatch.setattr(provenance, "code_hash", lambda: "f" * 64)   # an edited install, git or no git
    assert main([*resume, "--resume", str(out), "--quiet"]) == 2
    _one_line_error(capsys, "the code changed", "sha256:ffffffffffffffff", str(checkpoint.partial_folder(out)))
    assert checkpoint.partial_folder(out).is_dir()
    monkeypatch.undo()
    assert main([*resume, "--resume", str(out), "--quiet"]) == 0


# ---------------------------------------------------------------------------------------------
# Progress: submitted, running, done, ETA
# ---------------------------------------------------------------------------------------------

class _Backend(executors.Backend):
    workers = 2

    def __init__(self, submitted, running, done):
        super().__init__()
        self.submitted, self._running, self.done = submitted, running, done

    def running(self):
        return self._running


def test_the_progress_line_counts_and_estimates():
    p = progress.Progress(10, 2, "task", lambda r: f"point {r}", stream=io.StringIO())
    p.begin(_Backend(submitted=8, running=2, done=0))
    assert "2/10 tasks" in p.line() and "2 running" in p.line() and "ETA ?" in p.line()
    p.backend.done = 3
    p.start = time.perf_counter() - 30.0                  # 30 s for 3 tasks: 10 s each, 5 to go
    p.finished(7)
    line = p.line()
    assert "5/10 tasks" in line and "ETA 50 s" in line and "30 s" in line and "point 7" in line
    assert line.startswith("[" + "#" * 10 + "." * 10 + "]")


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_on_a_terminal_the_line_moves_before_the_first_task_ends():
    stream = _Terminal()
    p = progress.Progress(4, 0, "run", str, stream=stream, interval=0.01)
    p.begin(_Backend(submitted=4, running=2, done=0))
    time.sleep(0.2)
    p.stop()
    text = stream.getvalue()
    assert text.count("\r") >= 5 and "2 running" in text and text.endswith("\n")


def test_quiet_prints_nothing():
    stream = _Terminal()
    p = progress.Progress(4, 0, "run", str, quiet=True, stream=stream, interval=0.01)
    p.begin(_Backend(4, 1, 0))
    p.finished(1)
    p.stop()
    assert stream.getvalue() == "" and p._thread is None


# ---------------------------------------------------------------------------------------------
# Real `dask scheduler` and `dask worker` processes
# ---------------------------------------------------------------------------------------------

def _dask(*args, log):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}          # the workers import this checkout, as the tests do
    return subprocess.Popen([str(Path(sys.executable).with_name("dask")), *args], cwd=ROOT, env=env,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _start_cluster(tmp_path, tag):
    file = tmp_path / f"scheduler-{tag}.json"
    log = open(tmp_path / f"dask-{tag}.log", "w")  # noqa: SIM115 - closed with the processes
    procs = [_dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                   "--scheduler-file", str(file), log=log)]
    deadline = time.time() + 60
    while not file.exists() and time.time() < deadline:
        time.sleep(0.2)
    assert file.exists(), (tmp_path / f"dask-{tag}.log").read_text()
    for _ in range(2):
        procs.append(_dask("worker", "--scheduler-file", str(file), "--nthreads", "1", "--no-dashboard",
                           log=log))
    with distributed.Client(scheduler_file=str(file), timeout="30s") as c:
        c.wait_for_workers(2, timeout=120)
        address = c.scheduler.address
    return procs, address, log


def _stop(procs, log):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    log.close()


@pytest.mark.slow
def test_real_scheduler_and_workers_same_bytes_lost_scheduler_and_resume(tmp_path, capsys):
    args = ["sweep", "N=2,3", "--runs", "2", "--horizon", "3", "--ocp", "fixed", "--methods", "rhao,b4-random",
            "--quiet"]
    assert main([*args, "--jobs", "2", "--out", str(tmp_path / "pool")]) == 0
    procs, address, log = _start_cluster(tmp_path, "a")
    try:
        assert main([*args, "--scheduler", address, "--out", str(tmp_path / "dask")]) == 0
        for name in ("sweep.csv", "sweep_summary.csv"):
            assert (tmp_path / "pool" / name).read_bytes() == (tmp_path / "dask" / name).read_bytes(), name
        doc = _experiment(tmp_path / "dask", "sweep.toml")
        assert doc["executor"] == "dask" and doc["executor_workers"] == 2 and doc["executor_threads"] == 2
        # the scheduler killed while the tasks run: one line, the finished tasks kept
        cut = tmp_path / "cut"

        def kill_when_one_is_saved():
            runs = checkpoint.partial_folder(cut) / "runs"
            deadline = time.time() + 300
            while time.time() < deadline and not (runs.is_dir() and any(runs.glob("point*"))):
                time.sleep(0.05)
            os.killpg(procs[0].pid, signal.SIGKILL)
        killer = threading.Thread(target=kill_when_one_is_saved, daemon=True)
        killer.start()
        capsys.readouterr()
        code = main([*args, "--scheduler", address, "--out", str(cut)])
        killer.join()
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        if code == 0:                                      # all four finished before the kill landed
            pytest.fail("the sweep finished before the scheduler was killed; make the tasks longer")
        assert code == 1 and len(err) == 1 and f"lost connection to the scheduler at {address}" in err[0], err
        for worker in procs[1:]:                           # the workers exit with their scheduler (docs/cluster.md)
            assert worker.wait(timeout=60) is not None
    finally:
        _stop(procs, log)
    # a new scheduler and new workers complete the sweep
    procs, address, log = _start_cluster(tmp_path, "b")
    try:
        assert main(["sweep", "--resume", str(cut), "--scheduler", address, "--quiet"]) == 0
    finally:
        _stop(procs, log)
    for name in ("sweep.csv", "sweep_summary.csv"):
        assert (cut / name).read_bytes() == (tmp_path / "pool" / name).read_bytes(), name
    shutil.rmtree(tmp_path / "dask")
