"""The engine's guarantees (docs/faults.md), through the real CLI: never delete what we did not write, never
execute a checkpoint, recover or refuse a damaged resume, one lock per folder, signals and workers alike
for `compare` and `compare sweep`."""

import ast
import contextlib
import json
import os
import pickle
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import compare.experiment as experiment
from compare import checkpoint, outputs, signals, sweep, tables
from compare.cli import main
from compare.schema import FILES

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--horizon", "2", "--runs", "3", "--ocp", "none", "--no-bound", "--methods", "b1-static,b4-random", "--quiet"]
CSVS = (*(f"{t}.csv" for t in FILES if t != "timing"), "scenario.toml", "datapackage.json")
SWEEP = ["sweep", "N=2,3", *TINY]
SWEEP_CSVS = ("sweep.csv", "sweep_summary.csv", "sweep.toml")


def _one_line_error(capsys, *words):
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "results"
    assert main([*TINY, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def whole_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole-sweep") / "grid"
    assert main([*SWEEP, "--out", str(out)]) == 0
    return out


def _same_bytes(a, b, names=CSVS):
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def _interrupt_at(monkeypatch, call, module=experiment, name="run_task"):
    calls = []
    real = getattr(module, name)

    def fake(task):
        calls.append(task)
        if len(calls) == call:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(module, name, fake)
    return calls


def _interrupted(tmp_path, monkeypatch, capsys, argv=TINY, module=experiment, name="run_task"):
    """A comparison (or sweep) stopped after its first task: the partial folder holds one finished task."""
    out = tmp_path / "results"
    _interrupt_at(monkeypatch, 2, module, name)
    assert main([*argv, "--out", str(out)]) == 130
    capsys.readouterr()
    monkeypatch.undo()
    return out, checkpoint.partial_folder(out)


# ---------------------------------------------------------------------------------------------
# 1. Never delete what we did not write
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("command", [[], ["sweep", "N=2"]])
def test_an_existing_folder_of_the_user_is_refused_and_kept(command, tmp_path, capsys):
    folder = tmp_path / "thesis"
    (folder / "chapters").mkdir(parents=True)
    (folder / "thesis.tex").write_text("my thesis")
    (folder / "chapters" / "one.tex").write_text("one")
    assert main([*command, *TINY, "--out", str(folder)]) == 2
    _one_line_error(capsys, str(folder), "not an output folder")
    assert (folder / "thesis.tex").read_text() == "my thesis" and (folder / "chapters" / "one.tex").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]            # nothing written beside it


@pytest.mark.parametrize("command", [[], ["sweep", "N=2"]])
def test_out_dot_is_refused(command, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([*command, *TINY, "--out", "."]) == 2
    _one_line_error(capsys, "--out .", "current folder")
    assert list(tmp_path.iterdir()) == []


def test_a_config_inside_the_output_folder_is_refused(whole, tmp_path, capsys):
    out = tmp_path / "results"
    assert main([*TINY, "--out", str(out)]) == 0
    own = out / "scenario.toml"                    # our own file: replacing the folder would delete the config
    assert main([*TINY, "--config", str(own), "--out", str(out)]) == 2
    _one_line_error(capsys, "--config", "inside --out")
    cfg = out / "mine.toml"                        # the user's file in our folder: not ours to delete either
    cfg.write_text("[energy]\nd_wpt = 50\n")
    assert main([*TINY, "--config", str(cfg), "--out", str(out)]) == 2
    _one_line_error(capsys, "mine.toml", "did not write")
    assert cfg.exists() and own.exists()


def test_our_own_output_is_replaced_and_marked(whole, tmp_path, capsys):
    out = tmp_path / "results"
    assert main([*TINY, "--out", str(out)]) == 0
    marker = out / outputs.MARKER
    assert marker.is_file() and outputs.is_output_folder(out)
    assert main([*TINY, "--out", str(out)]) == 0              # ours (marked, as written): replaced as a whole
    _same_bytes(out, whole)
    (out / "stale.csv").write_text("from an older run")    # a file we did not write: refused, named
    assert main([*TINY, "--out", str(out)]) == 2
    _one_line_error(capsys, "stale.csv", "nothing was changed")
    assert (out / "stale.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


def test_an_empty_folder_is_replaced_and_an_unmarked_one_never(whole, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([*TINY, "--out", str(empty)]) == 0 and (empty / outputs.MARKER).exists()
    _same_bytes(empty, whole)
    mine = tmp_path / "mine"                        # our file names, but no marker: the user's, not ours
    mine.mkdir()
    for name in ("runs.csv", "report.md", "scenario.toml"):
        (mine / name).write_text("mine")
    assert main([*TINY, "--out", str(mine)]) == 2
    _one_line_error(capsys, "not an output folder of this version of rhao-bench")
    assert sorted(p.read_text() for p in mine.iterdir()) == ["mine"] * 3


def test_the_output_folder_follows_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        assert main([*TINY, "--out", str(tmp_path / "results")]) == 0
    finally:
        os.umask(old)
    assert (tmp_path / "results").stat().st_mode & 0o777 == 0o750


# ---------------------------------------------------------------------------------------------
# 2. Checkpoints are data, verified before reuse
# ---------------------------------------------------------------------------------------------

class Payload:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (Path.write_text, (Path(self.path), "executed"))


def test_a_checkpoint_holds_no_pickle_and_a_planted_one_is_never_loaded(whole, tmp_path, monkeypatch, capsys):
    out, partial = _interrupted(tmp_path, monkeypatch, capsys)
    files = [p for p in partial.rglob("*") if p.is_file()]
    assert {p.suffix for p in files} <= {".csv", ".json", ".toml", ""}, files
    assert not [p for p in files if p.read_bytes()[:1] == b"\x80"]            # no pickle protocol header
    evidence = tmp_path / "evidence"
    for name in ("runs/run-00001.pkl", "runs/run-00001/trajectories.csv", "runs/run-00001/manifest.json"):
        (partial / name).parent.mkdir(parents=True, exist_ok=True)
        (partial / name).write_bytes(pickle.dumps(Payload(evidence)))
    assert main(["--resume", str(out), "--quiet"]) == 0
    assert "run 1" in capsys.readouterr().err                   # the planted files are a damaged run: recomputed
    assert not evidence.exists()
    _same_bytes(out, whole)


def test_compare_imports_no_pickle():
    for path in (ROOT / "compare").glob("*.py"):
        names = {a.name for node in ast.walk(ast.parse(path.read_text())) if isinstance(node, ast.Import)
                 for a in node.names}
        names |= {node.module for node in ast.walk(ast.parse(path.read_text()))
                  if isinstance(node, ast.ImportFrom) and node.module}
        assert not names & {"pickle", "dill", "cloudpickle", "joblib"}, path


@pytest.mark.parametrize("damage", ["flip a byte", "truncate", "manifest", "another task's run"])
def test_a_damaged_or_foreign_run_is_recomputed_with_a_warning(damage, whole, tmp_path, monkeypatch, capsys):
    out, partial = _interrupted(tmp_path, monkeypatch, capsys)
    run = partial / "runs" / "run-00000"
    if damage == "flip a byte":
        data = bytearray((run / "per_slot.csv").read_bytes())
        data[-3] = ord("7") if data[-3] != ord("7") else ord("8")
        (run / "per_slot.csv").write_bytes(bytes(data))
    elif damage == "truncate":
        (run / "runs.csv").write_bytes((run / "runs.csv").read_bytes()[:40])
    elif damage == "manifest":
        (run / "manifest.json").write_text('{"format": 3, "key"')
    else:                                           # run 0's files offered as run 1: its fingerprint differs
        meta = json.loads((run / "manifest.json").read_text())
        meta["key"] = "run-00001"
        (run / "manifest.json").write_text(json.dumps(meta))
        run.rename(partial / "runs" / "run-00001")
    calls = []
    real = experiment.run_task
    monkeypatch.setattr(experiment, "run_task", lambda t: (calls.append(t.run), real(t))[1])
    assert main(["--resume", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning: the checkpoint of run" in err and "recomputing it" in err and "Traceback" not in err, err
    assert ("of another task" in err) == (damage == "another task's run"), err
    assert calls == [0, 1, 2]
    _same_bytes(out, whole)


def test_an_edited_task_file_is_refused(tmp_path, monkeypatch, capsys):
    out, partial = _interrupted(tmp_path, monkeypatch, capsys)
    task = partial / "task.toml"
    task.write_text(task.read_text().replace("horizon = 2", "horizon = 1"))
    assert main(["--resume", str(out), "--quiet"]) == 2
    _one_line_error(capsys, "task.toml", "does not match the hash")
    assert not out.exists() and (partial / "runs" / "run-00000").is_dir()


def test_a_deleted_runs_folder_is_recomputed_before_and_during_a_run(whole, tmp_path, monkeypatch, capsys):
    out, partial = _interrupted(tmp_path, monkeypatch, capsys)
    import shutil
    shutil.rmtree(partial / "runs")
    real = experiment.run_task

    def delete_while_running(task):
        if task.run == 1:
            shutil.rmtree(partial / "runs", ignore_errors=True)
        return real(task)

    monkeypatch.setattr(experiment, "run_task", delete_while_running)
    assert main(["--resume", str(out), "--quiet"]) == 0
    _same_bytes(out, whole)
    assert not partial.exists()


def test_tables_read_back_exactly(tmp_path):
    frames = {
        "error rows": pd.DataFrame([tables.error_row("x", 0, "error: y"),
                                    {"method": "z", "run": 1, "mean_rho": -0.0, "feasible": True, "status": ""}]),
        "mixed": pd.DataFrame({"a": [True, np.nan, "s", 1.5, None],
                               "b": pd.array([1, None, 3, 4, 5], dtype="Int64"),
                               "c": pd.Series(["x", np.nan, "", "y", "z"], dtype="str"),
                               "f": [np.inf, -np.inf, np.nan, 1 / 3, 5e-324],
                               "g": [False, True, True, False, True]}),
        "empty": pd.DataFrame(columns=["a", "b"]),
    }
    for name, df in frames.items():
        spec = checkpoint.write_frame(df, tmp_path / f"{name}.csv")
        pd.testing.assert_frame_equal(checkpoint.read_frame(tmp_path / f"{name}.csv", spec), df, check_exact=True)
    x = np.random.default_rng(0).standard_normal(2000) * 10.0 ** np.random.default_rng(1).integers(-300, 300, 2000)
    spec = checkpoint.write_frame(pd.DataFrame({"x": x}), tmp_path / "x.csv")
    back = checkpoint.read_frame(tmp_path / "x.csv", spec)["x"].to_numpy()
    assert np.array_equal(back.view(np.int64), x.view(np.int64))


def test_a_damaged_sweep_checkpoint_is_recomputed_and_an_edited_one_refused(whole_sweep, tmp_path, monkeypatch,
                                                                             capsys):
    out, partial = _interrupted(tmp_path, monkeypatch, capsys, argv=SWEEP, module=sweep, name="run_sweep_task")
    (partial / "runs" / "point0000-run0000" / "rows.csv").write_text("garbage\n")
    task = partial / "task.toml"
    original = task.read_bytes()
    assert b"\nseed = 0\n" in original
    task.write_bytes(original.replace(b"\nseed = 0\n", b"\nseed = 1\n"))
    assert main(["sweep", "--resume", str(out), "--quiet"]) == 2
    _one_line_error(capsys, "task.toml", "does not match the hash")
    task.write_bytes(original)
    assert main(["sweep", "--resume", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning: the checkpoint of point 0, run 0" in err and "Traceback" not in err, err
    _same_bytes(out, whole_sweep, SWEEP_CSVS)


# ---------------------------------------------------------------------------------------------
# 3. Signals and workers: the same policy for both commands
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("sig, word", [(signal.SIGINT, "interrupted"), (signal.SIGTERM, "terminated"),
                                       (signal.SIGHUP, "terminated")])
def test_a_sweep_stops_on_a_signal_swallowed_inside_a_solver(sig, word, whole_sweep, tmp_path, monkeypatch, capsys):
    """As `compare`: CasADi swallows the KeyboardInterrupt inside Ipopt; the sweep still stops, the
    interrupted task is not checkpointed, and the resumed sweep gives the same bytes."""
    real = sweep.run_sweep_task
    log = []

    def run_sweep_task(st):
        if (st.point, st.task.run) == (0, 1):
            try:
                signal.raise_signal(sig)
            except KeyboardInterrupt:
                log.append("swallowed")
            try:
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline:
                    time.sleep(0.01)
                log.append("not stopped")
            except KeyboardInterrupt:
                log.append("stopped again")
        return real(st)

    monkeypatch.setattr(sweep, "run_sweep_task", run_sweep_task)
    out = tmp_path / "grid"
    assert main([*SWEEP, "--out", str(out)]) == 130
    assert log == ["swallowed", "stopped again"]
    err = capsys.readouterr().err
    assert f"compare sweep: {word} after 1 of 6 tasks" in err and "Traceback" not in err, err
    assert sorted(p.name for p in (checkpoint.partial_folder(out) / "runs").iterdir()) == ["point0000-run0000"]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    monkeypatch.undo()
    assert main(["sweep", "--resume", str(out), "--quiet"]) == 0
    _same_bytes(out, whole_sweep, SWEEP_CSVS)


def test_a_second_signal_during_clean_up_is_only_recorded():
    with signals.Signals(in_process=False) as handlers:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)         # while cleaning up: no second exception, no traceback
        signal.raise_signal(signal.SIGTERM)
        assert handlers.received == [signal.SIGINT, signal.SIGINT, signal.SIGTERM]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


SLEEPING_PARENT = """
import sys, time
import compare.experiment as e
def run_task(task):
    time.sleep(120)
e.run_task = run_task
import compare.sweep as s
s.run_task = run_task
from compare.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _children(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


@contextlib.contextmanager
def _with_workers(args: list[str], preexec_fn=None) -> Iterator[tuple[subprocess.Popen, set[int]]]:
    """A parent running `args` with two workers (it sleeps in each task so that they stay busy), and their
    PIDs; whatever is still running at the end is killed, so a failed test leaves no orphans behind."""
    proc = subprocess.Popen([sys.executable, "-c", SLEEPING_PARENT, *args], cwd=ROOT, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, preexec_fn=preexec_fn)
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 60
        while len(workers) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
            workers = _children(proc.pid)
        assert len(workers) >= 2, proc.stderr.read() if proc.poll() is not None else "no workers"
        yield proc, workers
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for pid in workers:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _still_running(workers: set[int], within: float = 10.0) -> list[int]:
    """The workers alive after waiting up to `within` seconds for all of them to end."""
    deadline = time.monotonic() + within
    while any(map(_alive, workers)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p for p in workers if _alive(p)]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("command", [[], ["sweep", "N=2"]])
def test_workers_end_when_their_parent_is_killed(command, tmp_path):
    with _with_workers([*command, *TINY, "--jobs", "2", "--out", str(tmp_path / "results")]) as (proc, workers):
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert _still_running(workers) == []


# ---------------------------------------------------------------------------------------------
# 5. One process per folder
# ---------------------------------------------------------------------------------------------

HOLD_LOCK = """
import sys
from pathlib import Path
from compare.locks import FolderLock
FolderLock(Path(sys.argv[1])).acquire()
print("locked", flush=True)
sys.stdin.read()
"""


@pytest.mark.parametrize("command", [[], ["sweep"]])
def test_a_second_process_on_the_same_folder_is_refused_naming_the_first(command, tmp_path, monkeypatch, capsys):
    argv = [*SWEEP[1:]] if command else TINY
    module, name = (sweep, "run_sweep_task") if command else (experiment, "run_task")
    out, partial = _interrupted(tmp_path, monkeypatch, capsys, argv=[*command, *argv], module=module, name=name)
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(partial)], cwd=ROOT, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main([*command, "--resume", str(out), "--quiet"]) == 2
        _one_line_error(capsys, f"PID {holder.pid}")
        assert main([*command, *argv, "--out", str(out)]) == 2              # nor a fresh run into it
        _one_line_error(capsys, f"PID {holder.pid}")
    finally:
        holder.communicate("", timeout=10)
    assert main([*command, "--resume", str(out), "--quiet"]) == 0           # the lock went with its process


# ---------------------------------------------------------------------------------------------
# 6 and 7. The command line and the structure behind it
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, words", [
    (["--method", "rhao"], ["unrecognized arguments: --method", "--methods"]),
    (["sweep", "N=2", "--method", "rhao"], ["unrecognized arguments: --method"]),
    (["--hor", "3"], ["unrecognized arguments: --hor"]),
    (["--horizon", "3", "sweep", "N=2"], ["'sweep' must come first"]),
])
def test_no_abbreviations_and_one_line_errors(argv, words, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, *words)
    assert list(tmp_path.iterdir()) == []


def test_help_lists_sweep_and_version_prints_the_version():
    proc = subprocess.run([sys.executable, "-m", "compare", "--help"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "sweep" in proc.stdout and "--version" in proc.stdout
    assert proc.stdout.count("(default: None)") == 0 and proc.stdout.count("60) (default") == 0
    proc = subprocess.run([sys.executable, "-m", "compare", "--version"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith("compare (rhao-bench) ")


def test_cli_and_sweep_share_no_private_names():
    def imports(name):
        tree = ast.parse((ROOT / "compare" / f"{name}.py").read_text())
        return [(node.module, a.name) for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                for a in node.names]
    assert not [m for m, _ in imports("sweep") if m in ("cli", "compare.cli")]       # sweep does not import cli
    for module, name in imports("cli") + imports("sweep"):
        assert not name.startswith("_") or name == "__future__" or module == "__future__", (module, name)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_stops_a_sweep_and_its_workers(tmp_path):
    """A sweep with --jobs 2 on SIGTERM: the message, exit 130, and no worker left running."""
    with _with_workers([*SWEEP, "--jobs", "2", "--out", str(tmp_path / "grid")]) as (proc, workers):
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=20)[1]
        assert proc.returncode == 130, err
        assert "compare sweep: terminated before any task finished" in err and "Traceback" not in err, err
        assert _still_running(workers) == []
        assert list(tmp_path.iterdir()) == []


def _nohup():
    signal.signal(signal.SIGHUP, signal.SIG_IGN)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_under_nohup_a_hang_up_stops_neither_the_sweep_nor_its_workers(tmp_path):
    """Started with SIGHUP ignored (nohup), a sweep with --jobs 2 and its workers survive a hang-up sent to the
    whole process group; SIGTERM still stops them all."""
    with _with_workers([*SWEEP, "--jobs", "2", "--out", str(tmp_path / "grid")], _nohup) as (proc, workers):
        os.killpg(proc.pid, signal.SIGHUP)
        time.sleep(1.0)
        assert proc.poll() is None and all(map(_alive, workers))
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=20)[1]
        assert proc.returncode == 130 and "compare sweep: terminated" in err and "Traceback" not in err, err
        assert _still_running(workers) == []


@pytest.mark.parametrize("command", [[], ["sweep", "N=2"]])
def test_a_task_that_raises_keeps_the_finished_ones(command, tmp_path, monkeypatch, capsys):
    """A bug outside the per-method guard: one message, exit 1, the finished tasks kept for --resume."""
    module, name = (sweep, "run_sweep_task") if command else (experiment, "run_task")
    real = getattr(module, name)

    def fails_second(task):
        if (task.task.run if command else task.run) == 1:
            raise RuntimeError("injected\nbug")
        return real(task)

    monkeypatch.setattr(module, name, fails_second)
    out = tmp_path / "results"
    assert main([*command, *TINY, "--out", str(out)]) == 1
    err = _one_line_error(capsys, "RuntimeError: injected bug", "after 1 of 3", "--resume")
    assert "failed" in err and not out.exists()
    monkeypatch.undo()
    assert main([*command[:1], "--resume", str(out), "--quiet"]) == 0


def test_compare_takes_the_same_executors_as_the_sweep(tmp_path, capsys):
    """`--scheduler` is a common option: without Dask installed (or with --jobs) both commands say so."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        assert main([*TINY, "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")]) == 2
        _one_line_error(capsys, "pip install 'rhao-bench[cluster]'")
    assert main([*TINY, "--jobs", "2", "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "--scheduler")
    assert list(tmp_path.iterdir()) == []


def test_each_command_resumes_only_its_own_partial(tmp_path, monkeypatch, capsys):
    out, partial = _interrupted(tmp_path, monkeypatch, capsys, argv=SWEEP, module=sweep, name="run_sweep_task")
    assert main(["--resume", str(out), "--quiet"]) == 2
    _one_line_error(capsys, "holds a sweep", "compare sweep --resume")
    assert (partial / "runs" / "point0000-run0000").is_dir()


def test_an_unlockable_partial_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    out, partial = _interrupted(tmp_path, monkeypatch, capsys)
    (partial / "lock").unlink()
    (partial / "lock").mkdir()
    assert main(["--resume", str(out), "--quiet"]) == 2
    _one_line_error(capsys, "lock")
