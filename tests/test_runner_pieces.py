"""`compare.runner.run_job` on a `Job` of a trivial task function, in this process: a fresh run and a resumed one
with a checkpoint store in a temporary folder, what is checkpointed, written, kept and removed, and every fault's
exit status and one message (a signal before or after a finished task, a refused folder, a lost scheduler, a dead
worker, an unwritable output, a failing task), with the executor chosen from the job."""

import contextlib
import json
import signal
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest

from compare import checkpoint, cluster, executors, locks, runner
from compare.errors import UsageError
from compare.executors import InProcess
from compare.outputs import MARKER
from compare.runner import Job, _kept
from compare.runner import run_job as _run_job
from compare.signals import Signals, Terminated


def run_job(job, store, signals):
    """`compare.runner.run_job`, with a KeyboardInterrupt that escapes it turned into a failure (pytest, and
    mutmut, would take it for the user's Ctrl-C)."""
    try:
        return _run_job(job, store, signals)
    except KeyboardInterrupt as exc:
        raise AssertionError(f"run_job let {type(exc).__name__} escape") from None


@dataclass(frozen=True)
class T:
    k: int


@dataclass(frozen=True)
class R:
    k: int
    v: int


def square(t: T) -> R:
    return R(t.k, t.k * t.k)


class Recorder:
    """The command's side of a job: a store of JSON-free CSV checkpoints and a writer, each call recorded."""

    def __init__(self, tmp: Path, fn=square, tasks=3, write_error=None, quiet=True, **job):
        self.out = (tmp / "res").resolve()
        self.partial = checkpoint.partial_folder(self.out)
        self.calls, self.saved, self.written = [], [], []
        self.fn, self.write_error = fn, write_error
        self.job = Job(prog="cmd", unit="item", out=self.out, tasks=[T(k) for k in range(tasks)], key=lambda x: x.k,
                       function=lambda: self.run, create=self.create, save=self.save, load=self.load,
                       write=self.write, describe=lambda r: f"item {r.k}", name=lambda k: f"item {k}", quiet=quiet,
                       **job)

    def run(self, t):
        self.calls.append(t.k)
        return self.fn(t)

    def create(self):
        return checkpoint.Store.create(self.partial, "cmd", b"{}")

    def save(self, store, task, res, elapsed):
        assert task.k == res.k
        self.saved.append((res.k, elapsed))
        store.save(f"k{res.k}", "fp", {"v": pd.DataFrame({"v": [res.v]})}, elapsed)

    def load(self, store, tasks):
        """The finished tasks among `tasks` that `store` holds (as `checkpoint.load_runs` does for `compare`)."""
        done, elapsed, rejected = {}, 0.0, {}
        for t in tasks:
            got, why = store.load(f"k{t.k}", "fp")
            if got is None:
                if why:
                    rejected[t.k] = why
                continue
            done[t.k] = R(t.k, int(got.frames["v"]["v"].iloc[0]))
            elapsed = max(elapsed, got.elapsed)
        return done, elapsed, rejected

    def write(self, folder, results, wall, executor):
        if self.write_error is not None:
            raise self.write_error
        self.written.append((folder, results, wall, executor))
        (folder / "out.txt").write_text(" ".join(str(r.v) for r in results))
        return "summary"


def signals():
    return Signals(in_process=False)


def resume(rec: Recorder) -> str:
    return f"'cmd --resume {rec.out}'"


def test_a_fresh_run_writes_the_outputs_and_removes_the_partial(tmp_path, capsys):
    rec = Recorder(tmp_path, tasks=3)
    sig = signals()
    assert run_job(rec.job, None, sig) == (0, "summary")
    assert rec.calls == [0, 1, 2] and [k for k, _ in rec.saved] == [0, 1, 2]
    # the wall time from 0: three trivial tasks take milliseconds
    assert all(0 <= e < 0.5 for _, e in rec.saved) and [e for _, e in rec.saved] == sorted(e for _, e in rec.saved)
    (folder, results, wall, executor), = rec.written
    assert results == [R(0, 0), R(1, 1), R(2, 4)] and executor == {"executor": "local", "executor_workers": 1}
    assert rec.saved[-1][1] <= wall < 0.5 and folder.parent == tmp_path and folder.name.startswith(".res.tmp-")
    assert sorted(p.name for p in rec.out.iterdir()) == [MARKER, "out.txt"]
    assert (rec.out / "out.txt").read_text() == "0 1 4"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]           # no partial, no temporary folder
    assert sig.in_process is True
    assert capsys.readouterr().err == ""                                   # quiet


def test_the_progress_line_unless_quiet(tmp_path, capsys):
    rec = Recorder(tmp_path, tasks=2, quiet=False)
    assert run_job(rec.job, None, signals())[0] == 0
    lines = capsys.readouterr().err.splitlines()                          # piped: one line per event
    assert len(lines) == 3 and lines[0].startswith("cmd: 2 items to run")
    assert lines[-1].startswith("cmd: item 1 finished: 2/2 items")


def test_the_output_folder_is_made_inside_missing_parents(tmp_path):
    rec = Recorder(tmp_path / "a" / "b", tasks=1)
    assert run_job(rec.job, None, signals())[0] == 0
    assert (tmp_path / "a" / "b" / "res" / "out.txt").read_text() == "0"


def stored(rec: Recorder, keys=(0,), elapsed=4.0):
    """An interrupted run's store holding the finished tasks `keys`, `elapsed` s spent on them."""
    rec.out.parent.mkdir(parents=True, exist_ok=True)
    store = rec.create()
    for k in keys:
        rec.save(store, T(k), square(T(k)), elapsed)
    rec.saved.clear()
    return store


def test_a_resumed_run_computes_only_what_is_left(tmp_path, capsys):
    rec = Recorder(tmp_path, tasks=3, quiet=False)
    store = stored(rec, keys=(1,))
    assert run_job(rec.job, store, signals()) == (0, "summary")
    assert rec.calls == [0, 2] and [k for k, _ in rec.saved] == [0, 2]
    assert all(4.0 <= e < 4.5 for _, e in rec.saved)                        # after the 4 s spent before
    (_, results, wall, _), = rec.written
    assert results == [R(0, 0), R(1, 1), R(2, 4)] and 4.0 <= wall < 4.5
    assert not rec.partial.exists() and (rec.out / "out.txt").read_text() == "0 1 4"
    err = capsys.readouterr().err
    assert err.startswith(f"cmd: resuming {rec.out}: 1 of 3 items already finished\n")
    assert "2 items to run (1 already finished)" in err and "3/3 items" in err


def test_a_rejected_checkpoint_is_named_and_recomputed(tmp_path, capsys):
    rec = Recorder(tmp_path, tasks=3)
    store = stored(rec, keys=(0, 1, 2))
    store.save("k0", "another fingerprint", {"v": pd.DataFrame({"v": [0]})}, 1.0)
    (rec.partial / "runs" / "k1" / "manifest.json").write_text("{")
    assert run_job(rec.job, store, signals())[0] == 0
    err = capsys.readouterr().err
    assert err == (f"cmd: warning: the checkpoint of item 0 in {rec.partial} is of another task (its scenario or "
                   f"settings differ); recomputing it\n"
                   f"cmd: warning: the checkpoint of item 1 in {rec.partial} is damaged; recomputing it\n")
    assert rec.calls == [0, 1] and (rec.out / "out.txt").read_text() == "0 1 4"


def interrupting(at, exc=KeyboardInterrupt):
    def fn(t):
        if t.k == at:
            raise exc()
        return square(t)
    return fn


def test_an_interrupt_after_a_finished_task_keeps_it(tmp_path, capsys):
    rec = Recorder(tmp_path, fn=interrupting(1), tasks=3)
    stops = []
    sig = signals()
    sig.stop_nudging = lambda: stops.append(1)
    assert run_job(rec.job, None, sig) == (130, None)
    assert stops == [1] and rec.calls == [0, 1]
    assert (rec.partial / "runs" / "k0").is_dir() and not rec.out.exists()
    assert locks.is_locked(rec.partial) is None                           # the store was closed
    assert capsys.readouterr().err == (
        f"\ncmd: interrupted after 1 of 3 items; {rec.out} was left as it was. The finished items are kept in "
        f"{rec.partial}: complete them with {resume(rec)}\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res.partial"]


def test_a_termination_before_any_task_keeps_nothing(tmp_path, capsys):
    rec = Recorder(tmp_path, fn=interrupting(0, Terminated), tasks=2)
    assert run_job(rec.job, None, signals()) == (130, None)
    assert capsys.readouterr().err == (f"\ncmd: terminated before any item finished; {rec.out} was left as it was and "
                                       "nothing was kept\n")
    assert list(tmp_path.iterdir()) == []


def test_an_interrupt_of_a_resumed_run_keeps_its_store(tmp_path, capsys):
    rec = Recorder(tmp_path, fn=interrupting(0), tasks=2)
    store = stored(rec, keys=())
    assert run_job(rec.job, store, signals()) == (130, None)
    assert rec.partial.is_dir()
    assert capsys.readouterr().err == (
        f"\ncmd: interrupted after 0 of 2 items; {rec.out} was left as it was. The finished items are kept in "
        f"{rec.partial}: complete them with {resume(rec)}\n")


def test_a_signal_received_during_a_task_is_raised_before_its_checkpoint(tmp_path, capsys):
    rec = Recorder(tmp_path, tasks=3)
    sig = signals()
    real = sig.raise_if_signalled
    checks = []

    def check():
        checks.append(1)
        if len(checks) == 2:
            sig.received.append(signal.SIGTERM)
        real()

    sig.raise_if_signalled = check
    assert run_job(rec.job, None, sig) == (130, None)
    assert [k for k, _ in rec.saved] == [0] and rec.calls == [0, 1]
    assert capsys.readouterr().err.startswith("\ncmd: terminated after 1 of 3 items;")


def test_a_refused_output_folder_exits_2_and_keeps_the_finished_tasks(tmp_path, capsys):
    rec = Recorder(tmp_path, tasks=2)
    rec.out.mkdir()
    (rec.out / "thesis.tex").write_text("mine")
    assert run_job(rec.job, None, signals()) == (2, None)
    assert (rec.out / "thesis.tex").read_text() == "mine"
    assert sorted(p.name for p in rec.out.iterdir()) == ["thesis.tex"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res", "res.partial"]       # the temporary folder removed
    assert capsys.readouterr().err == (
        f"cmd: error: --out {rec.out}: {rec.out} exists and is not an output folder of this version of rhao-bench "
        f"(no {MARKER} file of format 2); nothing was changed: choose a new folder, or empty it yourself. The "
        "finished items are kept in "
        f"{rec.partial}: complete them with {resume(rec)}\n")


def test_a_usage_error_before_any_task_keeps_nothing_to_mention(tmp_path, capsys):
    def unreachable(*a):
        raise UsageError("no scheduler at tcp://x:1")

    rec = Recorder(tmp_path, tasks=2, scheduler="tcp://x:1")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runner.cluster, "open_cluster", unreachable)
        assert run_job(rec.job, None, signals()) == (2, None)
    assert capsys.readouterr().err == "cmd: error: no scheduler at tcp://x:1\n"
    assert list(tmp_path.iterdir()) == []


def test_a_lost_scheduler(tmp_path, capsys):
    def lost(t):
        if t.k == 1:
            raise cluster.SchedulerLost("tcp://h:1")
        return square(t)

    rec = Recorder(tmp_path, fn=lost, tasks=3)
    assert run_job(rec.job, None, signals()) == (1, None)
    assert capsys.readouterr().err == (
        f"\ncmd: error: lost connection to the scheduler at tcp://h:1 after 1 of 3 items; {rec.out} was left as it "
        f"was. The finished items are kept in {rec.partial}: complete them with {resume(rec)} once the scheduler and "
        f"its workers run again (docs/cluster.md)\n")
    rec = Recorder(tmp_path / "b", fn=interrupting(0, lambda: cluster.SchedulerLost("tcp://h:1")), tasks=2)
    assert run_job(rec.job, None, signals()) == (1, None)
    assert capsys.readouterr().err == (
        f"\ncmd: error: lost connection to the scheduler at tcp://h:1 after 0 of 2 items; {rec.out} was left as it "
        "was\n")


def test_a_dead_worker(tmp_path, capsys):
    rec = Recorder(tmp_path, fn=interrupting(2, BrokenProcessPool), tasks=3)
    assert run_job(rec.job, None, signals()) == (1, None)
    assert capsys.readouterr().err == (
        f"\ncmd: error: a worker process died (killed, or out of memory) after 2 of 3 items; {rec.out} was left as "
        f"it was. The finished items are kept in {rec.partial}: complete them with {resume(rec)}\n")


def test_outputs_that_cannot_be_written(tmp_path, capsys):
    rec = Recorder(tmp_path, tasks=2, write_error=PermissionError(13, "Permission denied"))
    assert run_job(rec.job, None, signals()) == (1, None)
    assert capsys.readouterr().err == (
        f"cmd: error: cannot write the results: [Errno 13] Permission denied. The finished items are kept in "
        f"{rec.partial}: complete them with {resume(rec)}\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res.partial"]


def test_an_os_error_before_any_task_removes_the_new_store(tmp_path, capsys):
    def full(t):
        raise OSError(28, "No space left on device")

    rec = Recorder(tmp_path, fn=full, tasks=2)
    assert run_job(rec.job, None, signals()) == (1, None)
    assert capsys.readouterr().err == "cmd: error: cannot write the results: [Errno 28] No space left on device\n"
    assert list(tmp_path.iterdir()) == []
    rec = Recorder(tmp_path, fn=full, tasks=2)                  # a resumed store is not ours to remove
    store = stored(rec, keys=())
    assert run_job(rec.job, store, signals()) == (1, None)
    assert rec.partial.is_dir()
    capsys.readouterr()


def test_a_task_that_fails(tmp_path, capsys):
    def failing(t):
        if t.k == 1:
            raise ValueError("line one\n   line two " + "x" * 400)
        return square(t)

    rec = Recorder(tmp_path, fn=failing, tasks=2)
    assert run_job(rec.job, None, signals()) == (1, None)
    text = ("line one line two " + "x" * 400)[:300]
    assert capsys.readouterr().err == (
        f"\ncmd: error: a item failed (ValueError: {text}) after 1 of 2 items. The finished items are kept in "
        f"{rec.partial}: complete them with {resume(rec)}\n")
    assert (rec.partial / "runs" / "k0").is_dir() and not rec.out.exists()


def test_kept():
    assert _kept(Path("/nonexistent-partial-xyz"), {0: 1}, "run", "'r'") == ""


def test_kept_needs_the_folder_and_a_finished_task(tmp_path):
    assert _kept(tmp_path, {}, "run", "'compare --resume x'") == ""
    assert _kept(tmp_path, {3: None}, "run", "'compare --resume x'") == (
        f". The finished runs are kept in {tmp_path}: complete them with 'compare --resume x'")


class FakeBackend(InProcess):
    def record(self):
        return {"executor": "fake", "executor_workers": 7}


class Pool(executors.Backend):
    """Not `InProcess`: the tasks run elsewhere (here, in order)."""

    def results(self, fn, tasks):
        for t in tasks:
            self.submitted += 1
            res = fn(t)
            self.done += 1
            yield res


def test_the_executor_comes_from_the_job(tmp_path, monkeypatch):
    opened = []

    @contextlib.contextmanager
    def fake_cluster(address, timeout, prog):
        opened.append(("cluster", address, timeout, prog))
        yield FakeBackend()

    @contextlib.contextmanager
    def fake_local(jobs, tasks):
        opened.append(("local", jobs, tasks))
        yield Pool()

    monkeypatch.setattr(runner.cluster, "open_cluster", fake_cluster)
    monkeypatch.setattr(runner, "open_executor", fake_local)
    rec = Recorder(tmp_path / "a", tasks=2, scheduler="tcp://h:9", worker_timeout=33.0)
    sig = signals()
    assert run_job(rec.job, None, sig)[0] == 0
    assert opened == [("cluster", "tcp://h:9", 33.0, "cmd")] and sig.in_process is True
    assert rec.written[0][3] == {"executor": "fake", "executor_workers": 7}     # the backend's record
    rec = Recorder(tmp_path / "b", tasks=3, jobs=4)
    store = stored(rec, keys=(0,))
    sig = signals()
    assert run_job(rec.job, store, sig)[0] == 0
    assert opened[-1] == ("local", 4, 2) and sig.in_process is False            # two tasks left to run
    marker = json.loads((rec.out / MARKER).read_text())
    assert (marker["tool"], marker["format"], sorted(marker["files"])) == ("rhao-bench", 2, ["out.txt"])
    assert rec.written[0][3] == {"executor": "local", "executor_workers": 1}


def test_job_defaults():
    job = Job("compare", "run", Path("x"), [], id, id, id, id, id, id, id, id)
    assert (job.jobs, job.scheduler, job.worker_timeout, job.quiet) == (1, None, 120.0, False)


def test_a_temporary_folder_that_cannot_be_removed_does_not_hide_the_error(tmp_path, capsys, stuck):
    rec = Recorder(tmp_path, tasks=1)

    def write(folder, results, wall, executor):
        (folder / "stuck.csv").write_text("x")
        raise OSError(28, "No space left on device")

    rec.write = write
    rec.job.write = write
    assert run_job(rec.job, None, signals()) == (1, None)
    assert capsys.readouterr().err.startswith(
        "cmd: error: cannot write the results: [Errno 28] No space left on device")
    assert not rec.out.exists()


def test_an_interrupt_while_the_executor_starts_keeps_nothing(tmp_path, capsys, monkeypatch):
    def interrupted(*a):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "open_executor", interrupted)
    rec = Recorder(tmp_path, tasks=2)
    assert run_job(rec.job, None, signals()) == (130, None)                 # no store was made yet
    assert capsys.readouterr().err == (f"\ncmd: interrupted before any item finished; {rec.out} was left as it was "
                                       "and nothing was kept\n")
    assert list(tmp_path.iterdir()) == []
