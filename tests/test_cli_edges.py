"""Command-line edges through the real `compare.cli.main`: every case exits 2 with one line on stderr, no
traceback, and nothing written (`compare.validate`), before any work starts."""

import os

import pytest

from compare import validate
from compare.cli import main
from compare.settings import BASELINES

SMALL = ["--horizon", "2", "--runs", "1", "--ocp", "none", "--no-bound", "--methods", "b1-static", "--quiet"]


def _one_line_error(capsys, prog="compare") -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.startswith(f"{prog}: error: ") and "\n" not in err and "Traceback" not in err, err
    assert captured.out == ""
    return err


def _snapshot(*folders):
    return {f: sorted(os.listdir(f)) for f in folders}


@pytest.mark.parametrize("args, says", [
    (["--out", "/"], "--out /: is the root folder"),
    (["--resume", "/"], "--resume /: is the root folder"),
    (["--ocp-max-iter", str(2 ** 31)], "--ocp-max-iter = 2147483648: allowed an integer from 1 to 2147483647"),
    (["--ocp-max-iter", str(2 ** 32 + 1)], "allowed an integer from 1 to 2147483647 (Ipopt's int)"),
    (["--seed", str(2 ** 64)], "--seed = 18446744073709551616: allowed an integer from 0 to 9223372036854775807"),
    (["--jobs", str(10 ** 9)], "--jobs = 1000000000: allowed an integer from 1 to 1024"),
    (["--ocp-gap-tol", "-0.01"], "--ocp-gap-tol = -0.01: allowed a finite number >= 0 (a fraction of the bound)"),
    (["--ocp-gap-tol", "inf"], "--ocp-gap-tol = inf: allowed a finite number >= 0"),
    (["--ocp-gap-tol", "nan"], "--ocp-gap-tol = nan: allowed a finite number >= 0"),
    (["--config", "/dev/zero"], "config file '/dev/zero' cannot be read: not a regular file"),
])
def test_bad_option_exits_2_in_one_line(args, says, tmp_path, capsys):
    before = _snapshot(tmp_path, "/")
    out = [] if "--out" in args or "--resume" in args else ["--out", str(tmp_path / "results")]
    assert main([*SMALL, *out, *args]) == 2
    assert says in _one_line_error(capsys)
    assert _snapshot(tmp_path, "/") == before


@pytest.mark.parametrize("flag", ["--out", "--resume"])
def test_an_output_name_the_filesystem_cannot_hold(flag, tmp_path, capsys):
    long = tmp_path / ("r" * 250)                      # <= 255 bytes, but DIR.partial and .DIR.tmp-* are not
    assert main([*SMALL, flag, str(long)]) == 2
    assert "is 250 bytes; allowed at most 239" in _one_line_error(capsys)
    assert not any(tmp_path.iterdir())
    assert main([*SMALL, flag, str(tmp_path / ("r" * 300) / "results")]) == 2
    assert "is 300 bytes" in _one_line_error(capsys)


def test_an_output_folder_inside_a_file_or_around_the_current_folder(tmp_path, capsys, monkeypatch):
    (tmp_path / "plain").write_text("x")
    assert main([*SMALL, "--out", str(tmp_path / "plain" / "results")]) == 2
    assert "plain is a file" in _one_line_error(capsys)
    monkeypatch.chdir(tmp_path)
    assert main([*SMALL, "--out", "."]) == 2
    assert "contains the current folder" in _one_line_error(capsys)
    assert sorted(os.listdir(tmp_path)) == ["plain"]


@pytest.mark.parametrize("address, says", [
    ("", "--scheduler '': empty"),
    ("not an address", "contains white space"),
    ("bogus://x", "unknown protocol 'bogus'"),
    ("tcp://[::1", "not an address (Invalid IPv6 URL)"),
    ("tcp://host:99999", "not an address (Port out of range"),
    ("tcp://", "not an address (expected HOST[:PORT])"),
])
def test_a_malformed_scheduler_address(address, says, tmp_path, capsys):
    assert main(["sweep", "fleet.n_muav=2,3", *SMALL, "--out", str(tmp_path / "sweep"), "--scheduler", address]) == 2
    assert says in _one_line_error(capsys, "compare sweep")
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("address", ["tcp://10.0.0.5:8786", "10.0.0.5:8786", "tls://[::1]:8786", "inproc://x/1/2",
                                     "scheduler.example.org:8786"])
def test_well_formed_scheduler_addresses(address):
    validate.scheduler_address(address)                # no UsageError


def test_sweep_output_checks(tmp_path, capsys):
    assert main(["sweep", "fleet.n_muav=2,3", *SMALL, "--out", "/"]) == 2
    assert "--out /: is the root folder" in _one_line_error(capsys, "compare sweep")
    assert main(["sweep", "fleet.n_muav=2,3", *SMALL, "--resume", "/"]) == 2
    assert "--resume /: is the root folder" in _one_line_error(capsys, "compare sweep")
    big = ["--ocp-max-iter", str(2 ** 31)]
    assert main(["sweep", "fleet.n_muav=2,3", *SMALL, *big, "--out", str(tmp_path / "s")]) == 2
    assert "Ipopt's int" in _one_line_error(capsys, "compare sweep")
    assert not any(tmp_path.iterdir())


def test_huge_work_needs_yes(tmp_path, capsys):
    cfg = tmp_path / "big.toml"
    cfg.write_text("horizon = 100000\n[fleet]\nn_muav = 1000\nformation_radius = 10000.0\n")
    out = tmp_path / "results"
    assert main(["--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = _one_line_error(capsys)
    assert f"work: 10 tasks x {len(BASELINES)} methods, 1,000,000 slots, 1,002,000,000 agent-slots" in err
    assert "variables per OCP solve" in err and "add --yes to run it" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.toml"]


def test_a_huge_sweep_grid_is_refused_before_its_scenarios_are_built(tmp_path, capsys):
    values = ",".join(str(v) for v in range(1, 101))
    grid = [f"fleet.d_safe={values}", f"energy.d_wpt={values}", f"fleet.formation_radius={values}"]
    assert main(["sweep", *grid, "--runs", "10", "--out", str(tmp_path / "s")]) == 2
    err = _one_line_error(capsys, "compare sweep")
    assert "work: 10,000,000 tasks" in err and "3,000,000,000 agent-slots" in err and "--yes" in err
    assert not any(tmp_path.iterdir())


def test_work_sizes_and_thresholds():
    size = validate.work_size([60], [3], [2], 1, 10, 6, True)
    assert (size.tasks, size.slots, size.agent_slots) == (10, 600, 3000)
    assert size.variables == 60 * (4 * 3 + 3 * 2 + 2 * 3 * 2 + 21)
    assert validate.confirm_work(size, False, "compare") == ""            # the default: as today
    grid = validate.work_size([60, 120], [2, 3], [2], 4, 5, 6, False)
    assert grid.tasks == 2 * 2 * 4 * 5 and grid.agent_slots == (5 * 1 + 2 * 2) * 180 * 20 and grid.variables == 0
    notice = validate.work_size([3000], [3], [2], 1, 10, 6, False)         # 150,000 agent-slots
    assert validate.confirm_work(notice, False, "compare").startswith("compare: work: 10 tasks")
    huge = validate.work_size([100_000], [1000], [0], 1, 1, 6, False)
    with pytest.raises(validate.UsageError, match="add --yes"):
        validate.confirm_work(huge, False, "compare")
    assert "100,000,000 agent-slots" in validate.confirm_work(huge, True, "compare")


def test_a_sweep_value_written_as_a_float_for_an_integer_field(tmp_path, capsys):
    assert main(["sweep", "T=3,5.0", *SMALL[2:], "--runs", "1", "--out", str(tmp_path / "s")]) == 2
    assert "horizon = 5.0: expected an integer" in _one_line_error(capsys, "compare sweep")
    assert not any(tmp_path.iterdir())


def test_the_work_line_is_printed_before_a_large_run_starts(tmp_path, capsys, monkeypatch):
    started = []
    from compare import runner
    monkeypatch.setattr(runner, "run_job", lambda job, store, handlers: started.append(job.tasks[0].scenario.horizon)
                        or (0, None))
    assert main(["--horizon", "3000", "--runs", "10", "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert started == [3000]                                          # 150,000 agent-slots: no --yes needed
    assert capsys.readouterr().err == (f"compare: work: 10 tasks x {len(BASELINES)} methods, 30,000 slots, "
                                       "150,000 agent-slots (N + M) T; about 153,000 variables per OCP solve\n")
    assert main(["--horizon", "60", "--runs", "10", "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""                              # the default size: as today


def test_compare_checks_its_scheduler_address_and_refuses_a_file_as_output(tmp_path, capsys):
    # the address check is the settings' (compare.settings.Execution): compare has --scheduler too
    assert main([*SMALL, "--out", str(tmp_path / "r"), "--scheduler", "bogus://x"]) == 2
    assert "unknown protocol 'bogus'" in _one_line_error(capsys)
    (tmp_path / "plain").write_text("x")              # an existing file: one check (compare.outputs), one message
    for command in ([], ["sweep", "N=2"]):
        assert main([*command, *SMALL, "--out", str(tmp_path / "plain")]) == 2
        assert "plain: is not a folder" in _one_line_error(capsys, "compare sweep" if command else "compare")
    assert sorted(os.listdir(tmp_path)) == ["plain"]


def test_yes_may_differ_on_resume(tmp_path, capsys, monkeypatch):
    import compare.experiment as experiment
    calls, real = [], experiment.run_task

    def stop_at_second(task):
        calls.append(task)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(experiment, "run_task", stop_at_second)
    out = tmp_path / "r"
    two_runs = [*SMALL[:2], "--runs", "2", *SMALL[4:]]
    assert main([*two_runs, "--out", str(out)]) == 130
    monkeypatch.undo()
    capsys.readouterr()
    assert main(["--resume", str(out), "--yes", "--quiet"]) == 0
    assert (out / "runs.csv").is_file()


# ---------------------------------------------------------------------------------------------
# Files: the lock, folders that are not ours, the environment, a bad scheduler, Ctrl-C at start-up
# ---------------------------------------------------------------------------------------------

def _interrupted(out, monkeypatch, capsys):
    from interrupts import counting_runs
    counting_runs(monkeypatch, interrupt_at=2)
    assert main([*SMALL[:2], "--runs", "2", *SMALL[4:], "--out", str(out)]) == 130
    monkeypatch.undo()
    capsys.readouterr()


def test_a_symlink_planted_as_the_lock_never_touches_its_target(tmp_path, monkeypatch, capsys):
    """`compare --out OUT` (refused: OUT.partial exists) and `--resume OUT` neither follow nor write the link."""
    out = tmp_path / "r"
    _interrupted(out, monkeypatch, capsys)
    precious = tmp_path / "precious.txt"
    precious.write_text("keep me")
    lock = tmp_path / "r.partial" / "lock"
    lock.unlink()
    lock.symlink_to(precious)
    assert main([*SMALL, "--out", str(out)]) == 2
    assert "holds an interrupted comparison" in _one_line_error(capsys)
    assert main(["--resume", str(out), "--quiet"]) == 2
    assert "is a symbolic link" in _one_line_error(capsys)
    assert precious.read_text() == "keep me" and lock.is_symlink() and not out.exists()


def test_an_unmarked_folder_holding_a_report_and_a_scenario_is_not_replaced(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.md").write_text("my report")
    (mine / "scenario.toml").write_text("horizon = 5\n")
    assert main([*SMALL, "--out", str(mine)]) == 2
    assert "is not an output folder of this version of rhao-bench" in _one_line_error(capsys)
    assert (mine / "report.md").read_text() == "my report" and sorted(os.listdir(tmp_path)) == ["mine"]


def test_an_output_into_which_the_user_put_a_thesis_is_not_replaced(tmp_path, capsys):
    out = tmp_path / "r"
    assert main([*SMALL, "--out", str(out)]) == 0
    (out / "thesis.tex").write_text("\\documentclass{article}")
    assert main([*SMALL, "--out", str(out)]) == 2
    err = _one_line_error(capsys)
    assert "thesis.tex" in err and "nothing was changed" in err
    assert (out / "thesis.tex").exists() and sorted(os.listdir(tmp_path)) == ["r"]


def test_a_bad_memory_limit_in_the_environment_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("RHAO_BENCH_METHOD_MEMORY_MB", "abc")
    assert main([*SMALL, "--out", str(tmp_path / "r")]) == 2
    err = _one_line_error(capsys)
    assert "RHAO_BENCH_METHOD_MEMORY_MB" in err and "'abc'" in err
    assert not any(tmp_path.iterdir())


def test_a_scheduler_address_without_a_port_is_refused_at_once(tmp_path, capsys):
    import time
    start = time.perf_counter()
    assert main([*SMALL, "--out", str(tmp_path / "r"), "--scheduler", "garbage"]) == 2
    assert "no port" in _one_line_error(capsys)
    assert time.perf_counter() - start < 5 and not any(tmp_path.iterdir())


def test_ctrl_c_while_compare_starts_is_one_line(tmp_path):
    """SIGINT a fraction of a second after start (the imports of numpy, CasADi, pandas): one line, exit 130."""
    import signal
    import subprocess
    import sys
    import time
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root)
    proc = subprocess.Popen([sys.executable, "-m", "compare", *SMALL, "--out", str(tmp_path / "r")], env=env,
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    # 130, or killed by SIGINT itself: Python ends so when the interrupt passed through code an extension ran
    # with PyRun_String during its import (CasADi's), though our handler caught it; a shell shows 130 for both
    assert proc.returncode in (130, -signal.SIGINT), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "interrupted" in err, err
    assert not (tmp_path / "r").exists()


def test_compare_config_of_an_output_scenario_reruns_that_experiment(tmp_path, capsys):
    """seed, methods, ocp, bound, replicas ... come from the [experiment] table (the defaults would run the OCP
    and the bound); an option given wins."""
    import pandas as pd
    first = tmp_path / "first"
    argv = ["--horizon", "2", "--runs", "1", "--seed", "5", "--ocp", "none", "--no-bound",
            "--methods", "b1-static,b4-random", "--replicas", "2", "--quiet"]
    assert main([*argv, "--out", str(first)]) == 0
    again = tmp_path / "again"
    assert main(["--config", str(first / "scenario.toml"), "--quiet", "--out", str(again)]) == 0
    for name in ("runs.csv", "per_slot.csv", "muavs.csv", "constraints.csv"):
        assert (again / name).read_bytes() == (first / name).read_bytes(), name
    other = tmp_path / "other"
    assert main(["--config", str(first / "scenario.toml"), "--seed", "6", "--quiet", "--out", str(other)]) == 0
    runs = pd.read_csv(other / "runs.csv")
    assert set(runs["method"]) == {"b1-static", "b4-random"} and set(runs["replica"]) == {0, 1}
    assert (other / "runs.csv").read_bytes() != (first / "runs.csv").read_bytes()     # another seed
    capsys.readouterr()


def test_compare_config_never_imports_a_plugin_the_file_merely_names(tmp_path, capsys):
    import sys
    cfg = tmp_path / "scenario.toml"
    cfg.write_text('horizon = 2\n\n[experiment]\nmethods = ["b1-static", "this:X"]\n')
    sys.modules.pop("this", None)
    assert main(["--config", str(cfg), "--quiet", "--out", str(tmp_path / "r")]) == 2
    assert "records no source of module 'this'" in _one_line_error(capsys)
    assert "this" not in sys.modules
    assert main(["--config", str(cfg), "--methods", "b1-static", "--quiet", "--out", str(tmp_path / "r"),
                 "--runs", "1", "--ocp", "none", "--no-bound", "--replicas", "1"]) == 0      # given: the user's
