"""A closed-loop method that misbehaves costs only its own rows (`compare.isolation`): it exits, raises
BaseException, kills itself, blows its memory, hangs or spins, or returns NaN, inf or 1e308 positions; with
--jobs 1 and --jobs 2.  The plug-ins are in tests/misbehaving.py."""

import contextlib
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from compare import plots, tables
from compare.cli import main
from compare.isolation import MEMORY_ENV
from ocp import Scenario, draw_realisation, evaluate
from rhao import simulate

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
ENDINGS = {   # plug-in -> (row name, what its status says)
    "ExitZero": ("exit-zero", "sys.exit(0)"),
    "ExitThree": ("exit-three", "sys.exit(3)"),
    "HardExit": ("hard-exit", "exit status 0"),
    "Interrupts": ("interrupts", "KeyboardInterrupt"),
    "RaisesBase": ("raises-base", "BaseException"),
    "KillsItself": ("kills-itself", "SIGKILL"),
    "TerminatesItself": ("terminates-itself", "SIGTERM"),
    "Hogs": ("hogs", "MemoryError"),
}
NUMBERS = {"NaNPositions": "nan-positions", "InfPosition": "inf-position", "HugePosition": "huge-position",
           "NaNLog": "nan-log"}
SMALL = ["--horizon", "5", "--ocp-starts", "0"]


def _compare(out: Path, methods: list[str], *extra: str) -> tuple[int, str]:
    """`compare` in this process on the plug-ins `methods` (and b1-static): its exit status and what it printed."""
    spec = ",".join(["b1-static", *(f"misbehaving:{m}" for m in methods)])
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main([*SMALL, "--methods", spec, "--out", str(out), *extra])
    return code, printed.getvalue()


def _b1_static_rho(run: int) -> float:
    sc = Scenario().replace(horizon=5)
    real = draw_realisation(sc, 0, run)
    return evaluate(simulate(sc, real, "b1-static").plan, real.target_positions, sc).mean_rho


@pytest.fixture(scope="module", params=[1, 2], ids=["jobs1", "jobs2"])
def ended(request, tmp_path_factory):
    """Policies that end, interrupt or kill their own process or blow its memory (capped at 300 MB here), in one
    comparison of 2 runs x 2 replicas."""
    out = tmp_path_factory.mktemp("ended") / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(MEMORY_ENV, "300")
        code, printed = _compare(out, list(ENDINGS), "--runs", "2", "--replicas", "2", "--ocp", "none",
                                 "--no-bound", "--jobs", str(request.param))
    return code, printed, out


def _check_only_its_rows(ended, plugin):
    code, printed, out = ended
    name, why = ENDINGS[plugin]
    assert code == 0
    runs = pd.read_csv(out / "runs.csv")
    mine = runs[runs["method"] == name]
    assert len(mine) == 4 and mine["status"].str.startswith("error").all() and not mine["feasible"].any()
    assert why in mine["status"].iloc[0]
    line = [s for s in printed.splitlines() if s.startswith(f"{name}:")]
    assert len(line) == 1 and why in line[0]                          # its reason in the terminal summary
    b1 = runs[runs["method"] == "b1-static"]
    assert (b1["status"] == "ok").all() and len(b1) == 4
    assert b1.query("replica == 0")["mean_rho"].tolist() == [_b1_static_rho(0), _b1_static_rho(1)]
    assert {"rho.png", "paths.png", "report.md"} <= {p.name for p in out.iterdir()}


def test_a_policy_that_calls_sys_exit_costs_only_its_rows(ended):
    _check_only_its_rows(ended, "ExitZero")
    _check_only_its_rows(ended, "ExitThree")


def test_a_policy_that_calls_os_exit_costs_only_its_rows(ended):
    _check_only_its_rows(ended, "HardExit")


def test_a_policy_that_raises_keyboard_interrupt_or_base_exception_costs_only_its_rows(ended):
    _check_only_its_rows(ended, "Interrupts")
    _check_only_its_rows(ended, "RaisesBase")


def test_a_policy_that_kills_itself_costs_only_its_rows(ended):
    _check_only_its_rows(ended, "KillsItself")
    _check_only_its_rows(ended, "TerminatesItself")


def test_a_policy_that_blows_its_memory_costs_only_its_rows(ended):
    _check_only_its_rows(ended, "Hogs")


@pytest.fixture(scope="module")
def numbers(tmp_path_factory):
    """Policies whose plans hold NaN, inf or -1.7e308 positions (or a NaN in their log), with the reference and the
    bound: one run."""
    out = tmp_path_factory.mktemp("numbers") / "out"
    code, printed = _compare(out, list(NUMBERS), "--runs", "1", "--replicas", "1", "--ocp", "fixed")
    return code, printed, out


def test_a_policy_that_returns_nan_inf_or_huge_positions_costs_only_its_rows(numbers):
    code, printed, out = numbers
    assert code == 0
    runs = pd.read_csv(out / "runs.csv").set_index("method")
    for name in NUMBERS.values():
        assert runs.loc[name, "status"].startswith("error") and not runs.loc[name, "feasible"], name
        assert any(line.startswith(f"{name}:") for line in printed.splitlines())
    assert "not finite" in runs.loc["nan-positions", "status"] and "not finite" in runs.loc["inf-position", "status"]
    assert "1e+09" in runs.loc["huge-position", "status"]
    # the reference, the bound and the other methods are as without them
    assert not runs.loc["ocp-fixed", "status"].startswith("error") and runs.loc["ocp-fixed", "feasible"]
    assert np.isfinite(runs["lower_bound"]).all()
    assert np.isfinite(runs.loc["b1-static", "gap"]) and runs.loc["b1-static", "mean_rho"] == _b1_static_rho(0)
    assert {"rho.png", "pos_bound.png", "battery.png", "gap.png", "paths.png"} <= {p.name for p in out.iterdir()}


def test_the_figures_skip_what_is_not_finite(numbers):
    """Defence in depth: even a table with an infinite or huge coordinate or score is drawn."""
    _, _, out = numbers
    t = {name: pd.read_csv(out / f"{name}.csv") for name in ("per_slot", "runs", "target", "muavs", "cuavs")}
    t["muavs"].loc[0, "x"], t["muavs"].loc[1, "y"] = np.inf, -1.7e308
    t["runs"].loc[0, "mean_rho"], t["per_slot"].loc[0, "rho"] = np.inf, -1.7e308
    drawn = plots.figures(t["per_slot"], t["runs"], tables.join_trajectories(t), Scenario().replace(horizon=5))
    for fig in drawn.values():
        fig.savefig(io.BytesIO(), format="png", dpi=30)


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_policy_that_hangs_or_spins_gets_an_error_row_at_the_time_limit(jobs, tmp_path):
    start = time.perf_counter()
    code, printed = _compare(tmp_path / "out", ["Sleeps", "Spins"], "--runs", str(jobs), "--replicas", "1",
                             "--ocp", "none", "--no-bound", "--jobs", str(jobs), "--method-time-limit", "1")
    assert code == 0 and time.perf_counter() - start < 60
    runs = pd.read_csv(tmp_path / "out" / "runs.csv").set_index("method")
    for name in ("sleeps", "spins"):
        status = runs.loc[[name], "status"]
        assert status.str.contains("time limit").all() and status.str.contains("slot 2").all(), status
        assert any(line.startswith(f"{name}:") and "--method-time-limit" in line for line in printed.splitlines())
    assert (runs.loc[["b1-static"], "status"] == "ok").all()


def test_on_a_dask_worker_a_policy_that_ends_its_process_costs_only_its_rows(tmp_path):
    """The tasks run in a worker's thread: the child is forked from a process with threads."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=":0") as lc:
        code, _ = _compare(tmp_path / "out", ["HardExit", "KillsItself"], "--runs", "2", "--replicas", "1",
                           "--ocp", "none", "--no-bound", "--scheduler", lc.scheduler_address, "--quiet")
    assert code == 0
    runs = pd.read_csv(tmp_path / "out" / "runs.csv").set_index("method")
    assert runs.loc["hard-exit", "status"].str.contains("exit status 0").all()
    assert runs.loc["kills-itself", "status"].str.contains("SIGKILL").all()
    assert runs.loc["b1-static", "mean_rho"].tolist() == [_b1_static_rho(0), _b1_static_rho(1)]


@pytest.mark.parametrize("jobs", [1, 2])
def test_ctrl_c_still_stops_a_comparison_whose_policy_hangs(jobs, tmp_path):
    """A real Ctrl-C while a policy sleeps (no time limit): one message, exit 130, and the policy's process ends."""
    pids = tmp_path / "pids"
    env = {**os.environ, "PIDS": str(pids), "PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS)])}
    proc = subprocess.Popen([sys.executable, "-m", "compare", *SMALL, "--runs", "2", "--replicas", "1", "--ocp",
                             "none", "--no-bound", "--jobs", str(jobs), "--method-time-limit", "0", "--quiet",
                             "--methods", "misbehaving:Sleeps", "--out", str(tmp_path / "out")],
                            cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (pids.exists() and pids.read_text().strip()) and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    for pid in map(int, pids.read_text().split()):
        deadline = time.monotonic() + 10
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(pid)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with contextlib.suppress(OSError):                 # a zombie not yet reaped by init counts as ended
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    return True


@pytest.mark.parametrize("value", ["-1", "abc", "nan", "1e99"])
def test_a_bad_method_time_limit_is_refused_in_one_line(value, tmp_path, capsys):
    assert main(["--method-time-limit", value, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--method-time-limit" in err and "\n" not in err and not (tmp_path / "o").exists()


def test_a_plugin_module_that_calls_sys_exit_on_import_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "exits_on_import_for_test.py").write_text("import sys\nsys.exit(0)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "exits_on_import_for_test", raising=False)
    assert main(["--methods", "b1-static,exits_on_import_for_test:X", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "SystemExit" in err and "\n" not in err and not (tmp_path / "o").exists()


def test_a_forked_process_holds_no_folder_lock(tmp_path):
    """A method's process (and any other fork) closes the folder locks it inherits, so a folder its parent has
    released is free at once, even while the child still runs."""
    from compare.locks import FolderLock, is_locked

    folder = tmp_path / "out.partial"
    folder.mkdir()
    lock = FolderLock(folder).acquire(create=True)
    r, w = os.pipe()
    ready_r, ready_w = os.pipe()
    pid = os.fork()
    if pid == 0:                                              # the child: says it runs, stays until told to end
        try:
            os.write(ready_w, b"r")
            os.read(r, 1)
        finally:
            os._exit(0)
    os.close(r)
    os.close(ready_w)
    try:
        assert os.read(ready_r, 1) == b"r"                    # the child runs (its fork hooks have run)
        lock.release()
        assert is_locked(folder) is None
        FolderLock(folder).acquire().release()                # and the folder can be locked again
    finally:
        os.write(w, b"x")
        os.close(w)
        os.close(ready_r)
        os.waitpid(pid, 0)
