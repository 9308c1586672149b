"""Interrupted comparisons: Ctrl-C / SIGTERM stop cleanly, keep the finished runs, and `--resume` completes
them without recomputing a finished (method, run) pair, byte for byte as an uninterrupted run, for any --jobs."""

import os
import signal
import subprocess
import sys
import time

import pytest
from interrupts import counting_runs

import compare.experiment as experiment
from compare.cli import main
from compare.schema import FILES

ARGS = ["--horizon", "4", "--runs", "3", "--ocp", "fixed", "--quiet"]
CSVS = (*(f"{t}.csv" for t in FILES if t != "timing"), "scenario.toml", "datapackage.json")


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The reference OCP included: its rows must resume byte for byte too."""
    out = tmp_path_factory.mktemp("whole") / "results"
    assert main([*ARGS, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def uninterrupted_closed_loop(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole-cl") / "results"
    assert main([*ARGS, "--ocp", "none", "--out", str(out)]) == 0
    return out


def _interrupt_after_one_run(tmp_path, monkeypatch, capsys, extra=()):
    out = tmp_path / "results"
    calls = counting_runs(monkeypatch, interrupt_at=2)
    assert main([*ARGS, *extra, "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted after 1 of 3 runs" in err and f"compare --resume {out}" in err and "Traceback" not in err
    assert calls == [0, 1]
    assert not out.exists()                                   # no half-written output folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.partial"]
    assert sorted(p.name for p in (tmp_path / "results.partial" / "runs").iterdir()) == ["run-00000"]
    monkeypatch.undo()
    return out


def _same_bytes(a, b):
    """The same bytes, except the [experiment] keys naming the executor of the invocation that finished."""
    for name in CSVS:
        mine, theirs = ((f / name).read_bytes() for f in (a, b))
        if name.endswith(".toml"):
            mine, theirs = (b"".join(line for line in x.splitlines(keepends=True) if not line.startswith(b"executor"))
                            for x in (mine, theirs))
        assert mine == theirs, name


def test_ctrl_c_then_resume_gives_the_same_bytes_without_recomputing(uninterrupted, tmp_path, monkeypatch, capsys):
    out = _interrupt_after_one_run(tmp_path, monkeypatch, capsys)
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out), "--quiet"]) == 0
    assert calls == [1, 2]                                    # run 0 (all its methods and the OCP) was not redone
    _same_bytes(out, uninterrupted)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]      # the partial folder is gone
    assert "--horizon 4 --runs 3" in (out / "report.md").read_text()       # the original command


@pytest.mark.slow                          # suite time: make test-all runs it
def test_resume_with_two_jobs_and_from_the_partial_name(uninterrupted, tmp_path, monkeypatch, capsys):
    out = _interrupt_after_one_run(tmp_path, monkeypatch, capsys)
    assert main(["--resume", str(out) + ".partial", "--jobs", "2", "--quiet"]) == 0
    _same_bytes(out, uninterrupted)


CONFLICTS = [
    (["--runs", "5"], "runs = 5"),
    (["--seed", "1"], "--seed = 1"),
    (["--methods", "rhao"], "--methods"),
    (["--ocp", "fixed"], "--ocp = 'fixed'"),
    (["--information", "nominal"], "--information = 'nominal'"),
    (["--ocp-time-limit", "5"], "--ocp-time-limit = 5.0"),
    (["--ocp-max-iter", "7"], "--ocp-max-iter = 7"),
    (["--horizon", "6"], "horizon = 6"),
    (["--out", "elsewhere"], "--out elsewhere"),
    (["--config", "CFG"], "energy.b_trig = 5000.0"),
]


@pytest.mark.slow                          # suite time: make test-all runs it
def test_resume_refuses_conflicting_settings(tmp_path, monkeypatch, capsys):
    out = _interrupt_after_one_run(tmp_path, monkeypatch, capsys, extra=["--ocp", "none"])
    cfg = tmp_path.parent / f"{tmp_path.name}-cfg.toml"
    cfg.write_text("[energy]\nb_trig = 5000\n")
    before = sorted(p.name for p in (out.parent / "results.partial" / "runs").iterdir())
    for extra, field in CONFLICTS:
        extra = [str(cfg) if a == "CFG" else a for a in extra]
        assert main(["--resume", str(out), *extra, "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and field in err and "Traceback" not in err, err
    assert sorted(p.name for p in (out.parent / "results.partial" / "runs").iterdir()) == before
    assert not out.exists()
    # the same settings, given again, are accepted
    assert main(["--resume", str(out), "--runs", "3", "--ocp", "none", "--quiet"]) == 0
    assert out.is_dir()


def test_a_fresh_run_does_not_overwrite_an_interrupted_one(tmp_path, monkeypatch, capsys):
    out = _interrupt_after_one_run(tmp_path, monkeypatch, capsys, extra=["--ocp", "none"])
    assert main([*ARGS, "--ocp", "none", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds an interrupted comparison" in err and "--resume" in err
    assert (tmp_path / "results.partial" / "runs" / "run-00000").exists()


def test_resume_errors(tmp_path, capsys):
    assert main(["--resume", str(tmp_path / "nothing"), "--quiet"]) == 2
    assert "no interrupted comparison" in capsys.readouterr().err
    damaged = tmp_path / "bad.partial"
    damaged.mkdir()
    (damaged / "task.toml").write_text("horizon = = 2\n")
    assert main(["--resume", str(tmp_path / "bad"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "damaged" in err and err.count("\n") == 0


def test_ctrl_c_before_any_run_keeps_nothing(tmp_path, monkeypatch, capsys):
    counting_runs(monkeypatch, interrupt_at=1)
    assert main([*ARGS, "--ocp", "none", "--out", str(tmp_path / "results")]) == 130
    assert "before any run finished" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


SLOW_AFTER_RUN_0 = """
import sys, time
import compare.experiment as e
real = e.run_task
def run_task(task):
    if task.run > 0:
        time.sleep(60)
    return real(task)
e.run_task = run_task
from compare.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_sigterm_stops_like_ctrl_c(tmp_path, monkeypatch, capsys):
    real = experiment.run_task

    def run_task(task):
        if task.run == 1:
            signal.raise_signal(signal.SIGTERM)
        return real(task)

    monkeypatch.setattr(experiment, "run_task", run_task)
    assert main([*ARGS, "--ocp", "none", "--out", str(tmp_path / "results")]) == 130
    err = capsys.readouterr().err
    assert "terminated after 1 of 3 runs" in err and "compare --resume" in err
    assert sorted(p.name for p in (tmp_path / "results.partial" / "runs").iterdir()) == ["run-00000"]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


@pytest.mark.parametrize("sig, jobs", [(signal.SIGINT, "2")])
def test_a_real_signal_from_outside_stops_cleanly_and_resumes(sig, jobs, uninterrupted_closed_loop, tmp_path):
    """The shell's Ctrl-C: SIGINT to the process group, workers included."""
    out = tmp_path / "results"
    proc = subprocess.Popen([sys.executable, "-c", SLOW_AFTER_RUN_0, *ARGS, "--ocp", "none", "--jobs", jobs,
                             "--out", str(out)],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    first = tmp_path / "results.partial" / "runs" / "run-00000"
    deadline = time.monotonic() + 120
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert first.exists(), proc.stderr.read() if proc.poll() is not None else "no checkpoint"
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    try:
        err = proc.communicate(timeout=30)[1]            # not after the 60 s sleeps: the pool is terminated
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    assert proc.returncode == 130, err
    word = "interrupted" if sig == signal.SIGINT else "terminated"
    assert f"{word} after 1 of 3 runs" in err and "Traceback" not in err, err
    assert not out.exists()
    assert main(["--resume", str(out), "--quiet"]) == 0
    _same_bytes(out, uninterrupted_closed_loop)


def test_an_interrupt_swallowed_inside_a_solver_still_stops_the_run(tmp_path, monkeypatch, capsys):
    """CasADi catches a KeyboardInterrupt raised during an Ipopt solve and returns normally.  That run must
    not be checkpointed, and the rest of it must not go on solving: the signal is raised again."""
    real = experiment.run_task
    log = []

    def run_task(task):
        if task.run == 1:
            try:                                   # what CasADi does with Ctrl-C inside Ipopt
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:
                log.append("swallowed")
            try:                                   # the next long solve of the run: stopped by the re-raise
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline:
                    time.sleep(0.01)
                log.append("not stopped")
            except KeyboardInterrupt:
                log.append("stopped again")        # and swallowed again
            return real(task)
        return real(task)

    monkeypatch.setattr(experiment, "run_task", run_task)
    out = tmp_path / "results"
    assert main([*ARGS, "--ocp", "none", "--out", str(out)]) == 130
    assert log == ["swallowed", "stopped again"]
    assert "interrupted after 1 of 3 runs" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "results.partial" / "runs").iterdir()) == ["run-00000"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler       # handlers restored


KILL_A_WORKER = """
import os, signal, sys, time
from pathlib import Path
import compare.experiment as e
real = e.run_task
def run_task(task):
    if task.run == 1:                              # die like an out-of-memory kill, once run 0 is checkpointed
        first = Path(sys.argv[-1] + ".partial") / "runs" / "run-00000"
        while not first.exists():
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGKILL)
    return real(task)
e.run_task = run_task
from compare.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_worker_killed_outright_keeps_the_finished_runs(uninterrupted_closed_loop, tmp_path):
    out = tmp_path / "results"
    proc = subprocess.run([sys.executable, "-c", KILL_A_WORKER, *ARGS, "--ocp", "none", "--jobs", "2", "--out",
                           str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "a worker process died" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not out.exists() and (tmp_path / "results.partial" / "runs" / "run-00000").exists()
    assert main(["--resume", str(out), "--quiet"]) == 0
    _same_bytes(out, uninterrupted_closed_loop)
