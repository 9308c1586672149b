"""`compare.cli` piece by piece: the parser (only the options given; they round-trip through the settings
objects), the output-folder checks, ``--resume``'s checks on hand-made partial folders, the refusal of a fresh
run over a partial one, and `main`'s exit status 2 (one line on stderr, nothing written) for bad input; the only
comparisons run are one-slot ones without the OCP and the bound."""

import os
import shutil
from pathlib import Path

import pandas as pd
import pytest

from compare import checkpoint, cli, cluster, locks, outputs, provenance, runner, signals, validate
from compare.errors import UsageError
from compare.parser import parse
from compare.settings import Execution, OCPChoice, Selection, Settings
from ocp import Scenario

SC = Scenario().replace(horizon=1, runs=2)
STORED = Settings(methods=("b1-static",), ocp="none", ocp_max_iter=300, bound=False)
COMMAND = "compare --horizon 1 --runs 2 --methods b1-static --ocp none --no-bound"


def _usage(fn, *args) -> str:
    with pytest.raises(UsageError) as info:
        fn(*args)
    return str(info.value)


def _partial(out: Path, sc=SC, settings=STORED, code=None) -> Path:
    """The partial folder of an interrupted comparison into `out`, with no finished run."""
    partial = checkpoint.partial_folder(out)
    task = checkpoint.Stored(sc, settings, COMMAND, provenance.git_commit(), code or provenance.code_version())
    checkpoint.Store.create(partial, "compare", checkpoint.task_toml(task)).close()
    return partial


def _prepare(argv):
    """`compare`'s command prepared from `argv`: checked, nothing run or written."""
    return cli.prepare(parse(argv))


def _check_out(argv):
    prepared = _prepare(argv)
    assert prepared.store is None


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------

def test_the_sweep_is_a_subcommand_with_its_grid():
    parsed = parse(["sweep", "N=2,3", "--out", "x"])
    assert parsed.command == "sweep" and parsed.given == {"grid": ["N=2,3"], "out": Path("x")}
    assert parse([]).command == "compare" and parse([]).given == {}


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as info:
        parse(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"compare (rhao-bench) {provenance.package_versions()['rhao-bench']}\n"


@pytest.mark.parametrize("argv, given", [
    ([], {}),
    (["--seed", "0"], {"seed": 0}),                                # given, although equal to the default
    (["--horizon", "3", "--no-bound", "--quiet"], {"horizon": 3, "bound": False, "quiet": True}),
    (["--out", "o", "--resume", "o", "--jobs", "2", "--methods", "rhao"],
     {"out": Path("o"), "resume": Path("o"), "jobs": 2, "methods": "rhao"}),
    (["--bound"], {"bound": True}),
])
def test_parse_reports_only_the_options_given(argv, given):
    assert parse(argv).given == given


def test_the_options_round_trip_through_the_settings_objects():
    argv = ["--seed", "3", "--ocp", "fixed", "--no-bound", "--jobs", "2", "--methods", "rhao, b1-static",
            "--information", "nominal", "--replicas", "2", "--horizon", "4", "--scheduler", "tcp://h:1",
            "--jobs", "1"]
    parsed = parse(argv)
    settings, execution = Settings(**parsed.of(Settings)), Execution(**parsed.of(Execution))
    assert settings == Settings(seed=3, ocp=OCPChoice.FIXED, bound=False, methods=("rhao", "b1-static"),
                                information="nominal", replicas=2)
    assert execution == Execution(jobs=1, scheduler="tcp://h:1")
    assert Selection(**parsed.of(Selection)) == Selection(horizon=4)
    assert Settings.from_record(settings.record()) == settings                 # as scenario.toml records it


def test_sweep_after_an_option_is_refused():
    assert _usage(parse, ["--seed", "1", "sweep", "N=2"]) == "'sweep' must come first: compare sweep [options]"


# ---------------------------------------------------------------------------------------------
# The output folder
# ---------------------------------------------------------------------------------------------

def test_check_out_refuses_a_config_inside_the_folder_it_replaces(tmp_path):
    ours = tmp_path / "x"
    written = outputs.new_output_folder(ours)               # an output folder of ours: its marker inside
    cfg = ours / "scenario.toml"
    (written / "scenario.toml").write_text("horizon = 2\n")
    outputs.seal_output_folder(written)
    written.rename(ours)
    assert _usage(_check_out, ["--out", str(ours), "--config", str(cfg)]) == (
        f"--config {cfg} is inside --out {ours}, which is replaced when complete; move the config or choose another "
        "--out")
    deeper = ours / "a" / "b.toml"
    deeper.parent.mkdir()
    deeper.write_text("")
    assert "did not write (a/)" in _usage(_check_out, ["--out", str(ours), "--config", str(deeper)])  # not ours
    shutil.rmtree(ours / "a")
    (tmp_path / "c.toml").write_text("")
    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "c.toml").write_text("")
    shutil.copy(cfg, tmp_path / "cfg.toml")
    for argv in (["--out", str(ours)], ["--out", str(tmp_path / "elsewhere"), "--config", str(cfg)],
                 ["--out", str(ours), "--config", str(tmp_path / "c.toml")],
                 ["--out", str(tmp_path / "new" / "sub"), "--config", str(tmp_path / "new" / "c.toml")]):
        _check_out(argv)                                     # no error


def test_check_out_refuses_a_folder_that_is_not_ours(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    text = _usage(_check_out, ["--out", str(mine)])
    assert text.startswith(f"--out {mine}: ") and "not an output folder of this version of rhao-bench" in text


def test_a_fresh_run_over_a_partial_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    partial = checkpoint.partial_folder(out)
    _check_out(["--out", str(out)])                          # none: fine
    partial.write_text("a file")
    assert _usage(_check_out, ["--out", str(out)]) == (
        f"--out {out}: {partial} holds an interrupted comparison; complete it with 'compare --resume {out}', or "
        "delete it to start afresh")
    partial.unlink()
    _partial(out)
    assert _usage(_check_out, ["--out", str(out)]) == (
        f"--out {out}: {partial} holds an interrupted comparison; complete it with 'compare --resume {out}', or "
        "delete it to start afresh")
    with checkpoint.Store.open(partial, "compare"):
        assert _usage(_check_out, ["--out", str(out)]) == (
            f"--out {out}: another compare process (PID {os.getpid()}) is writing to it; wait for it to finish, "
            "or stop it first")


# ---------------------------------------------------------------------------------------------
# --resume
# ---------------------------------------------------------------------------------------------

def _resume(argv):
    """The prepared resumption and its scenario, command line and (locked) store."""
    prepared = _prepare(argv)
    return prepared, (prepared.job.tasks[0].scenario, prepared.command, prepared.store)


def test_resume_restores_the_stored_settings(tmp_path):
    out = tmp_path / "out"
    _partial(out)
    for name in (out, checkpoint.partial_folder(out)):
        args, (sc, command, store) = _resume(["--resume", str(name), "--jobs", "2", "--quiet", "--yes",
                                              "--worker-timeout", "5"])
        try:
            assert sc == SC and command == COMMAND and store.folder == checkpoint.partial_folder(out)
            assert locks.is_locked(store.folder) == str(os.getpid())
        finally:
            store.close()
        assert args.settings == STORED
        assert args.job.out == out and args.execution == Execution(jobs=2, quiet=True, yes=True, worker_timeout=5.0)


@pytest.mark.parametrize("argv", [
    ["--seed", "0"], ["--methods", "b1-static"], ["--methods", " b1-static,b1-static "], ["--ocp", "none"],
    ["--no-bound"], ["--horizon", "1"], ["--runs", "2"], ["--horizon", "1", "--runs", "2"], ["--quiet"],
])
def test_resume_accepts_the_stored_values_given_again(argv, tmp_path):
    out = tmp_path / "out"
    _partial(out)
    args, (sc, _, store) = _resume(["--resume", str(out), *argv])
    store.close()
    assert sc == SC and args.settings.methods == ("b1-static",)


def test_resume_with_only_the_horizon_compares_it_with_the_stored_scenario(tmp_path):
    out = tmp_path / "out"
    stored = SC.replace(tau=2.0, **{"fleet.n_muav": 2})                # not the defaults
    _partial(out, sc=stored)
    args, (sc, _, store) = _resume(["--resume", str(out), "--horizon", "1", "--runs", "2"])
    store.close()
    assert sc == stored
    assert _usage(_resume, ["--resume", str(out), "--horizon", "2"]).startswith("horizon = 2, the interrupted run's 1 ")


def test_a_bad_resume_name_is_refused_naming_the_option(tmp_path):
    text = _usage(_resume, ["--resume", str(tmp_path / ("x" * 250))])
    assert text.startswith(f"--resume: the name '{'x' * 40}...' is 250 bytes; allowed at most ")


def test_resume_accepts_the_same_scenario_from_a_config_file(tmp_path):
    out = tmp_path / "out"
    _partial(out, sc=SC.replace(**{"fleet.n_muav": 2}))
    cfg = tmp_path / "c.toml"
    cfg.write_text("[fleet]\nn_muav = 2\n")
    args, (sc, _, store) = _resume(["--resume", str(out), "--config", str(cfg), "--horizon", "1", "--runs", "2"])
    store.close()
    assert sc.fleet.n_muav == 2
    cfg.write_text("[fleet]\nn_muav = 3\n")
    text = _usage(_resume, ["--resume", str(out), "--config", str(cfg), "--horizon", "1", "--runs", "2"])
    partial = checkpoint.partial_folder(out)
    assert text == (f"fleet.n_muav = 3, the interrupted run's 2 ({partial / 'task.toml'}): conflicting settings; "
                    "drop them to resume, or start afresh")
    assert locks.is_locked(partial) is None


@pytest.mark.parametrize("argv, key, mine, theirs", [
    (["--seed", "5"], "seed", "5", "0"),
    (["--methods", "rhao"], "methods", "['rhao']", "['b1-static']"),
    (["--ocp", "fixed"], "ocp", "'fixed'", "'none'"),
    (["--bound"], "bound", "True", "False"),
    (["--ocp-gap-tol", "0.5"], "ocp-gap-tol", "0.5", "0.02"),
    (["--information", "nominal"], "information", "'nominal'", "'clairvoyant'"),
])
def test_resume_refuses_another_setting(argv, key, mine, theirs, tmp_path):
    out = tmp_path / "out"
    partial = _partial(out)
    assert _usage(_resume, ["--resume", str(out), *argv]) == (
        f"--{key} = {mine} conflicts with the interrupted run's {theirs} ({partial / 'task.toml'}); drop it to "
        "resume, or start afresh")
    assert locks.is_locked(partial) is None                         # the refusal released the lock


@pytest.mark.parametrize("argv, diff", [
    (["--horizon", "3"], "horizon = 3, the interrupted run's 1"),
    (["--runs", "5"], "runs = 5, the interrupted run's 2"),
])
def test_resume_refuses_another_horizon_or_number_of_runs(argv, diff, tmp_path):
    out = tmp_path / "out"
    partial = _partial(out)
    assert _usage(_resume, ["--resume", str(out), *argv]) == (
        f"{diff} ({partial / 'task.toml'}): conflicting settings; drop them to resume, or start afresh")


def test_resume_refuses_another_out_another_code_and_nothing_to_resume(tmp_path):
    out = tmp_path / "out"
    assert _usage(_resume, ["--resume", str(out)]) == (
        f"--resume {out}: no interrupted comparison to resume ({checkpoint.partial_folder(out)} does not exist)")
    out.mkdir()
    assert _usage(_resume, ["--resume", str(out)]) == (
        f"--resume {out}: no interrupted comparison to resume ({out} is complete)")
    _partial(out)
    assert _usage(_resume, ["--resume", str(out), "--out", str(tmp_path / "else")]) == (
        f"--out {tmp_path / 'else'} conflicts with --resume {out}: the results go to {out}")
    args, (_, _, store) = _resume(["--resume", str(out), "--out", str(out)])
    store.close()
    assert args.job.out == out
    assert _usage(_resume, ["--resume", str(out), "--jobs", "0"]).startswith("--jobs = 0: ")
    old = tmp_path / "old"
    old_partial = _partial(old, code="0.0.1 sha256:0123456789abcdef")
    assert _usage(_resume, ["--resume", str(old)]) == (
        f"--resume {old}: the code changed since the interrupted run (code 0.0.1 sha256:0123456789abcdef, now "
        f"{provenance.code_version()}); its finished runs would mix two versions: delete {old_partial} and start "
        "afresh")
    assert locks.is_locked(old_partial) is None


# ---------------------------------------------------------------------------------------------
# main: exit 2 in one line for bad input, and the smallest comparisons
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["--runs", "0"], "--runs = 0: allowed an integer >= 1"),
    (["--horizn", "3"], "unrecognized arguments: --horizn (did you mean --horizon?)"),
    (["--seed", "1", "sweep"], "'sweep' must come first: compare sweep [options]"),
    (["--horizon", "100000", "--runs", "10"], "work: 10 tasks x 8 methods, 1,000,000 slots, 5,000,000 agent-slots "
     "(N + M) T; about 5,100,000 variables per OCP solve, above 1,000,000 agent-slots (docs/scenario.md): add --yes "
     "to run it"),
])
def test_main_refuses_bad_input_with_exit_2_and_one_line(argv, message, tmp_path, capsys):
    out = tmp_path / "o"
    assert cli.main([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err == f"compare: error: {message}\n" and captured.out == ""
    assert list(tmp_path.iterdir()) == []


def test_main_refuses_a_bad_choice_in_one_line(tmp_path, capsys):
    assert cli.main(["--ocp", "maybe", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == "compare: error: --ocp = 'maybe': allowed one of both, relaxed, fixed, none\n"
    assert list(tmp_path.iterdir()) == []


def test_main_refuses_a_missing_config_and_a_partial_folder(tmp_path, capsys):
    out = tmp_path / "o"
    assert cli.main(["--config", str(tmp_path / "none.toml"), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"compare: error: config file '{tmp_path / 'none.toml'}' does not exist\n"
    partial = _partial(out)
    assert cli.main(["--horizon", "1", "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        f"compare: error: --out {out}: {partial} holds an interrupted comparison; complete it with 'compare --resume "
        f"{out}', or delete it to start afresh\n")
    assert cli.main(["--resume", str(out), "--seed", "4"]) == 2
    assert capsys.readouterr().err.startswith("compare: error: --seed = 4 conflicts with the interrupted run's 0 ")
    assert locks.is_locked(partial) is None                         # closed on the way out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.partial"]


def test_main_routes_sweep_to_the_sweep_command(tmp_path, capsys):
    assert cli.main(["sweep", "runs=2", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == ("compare sweep: error: sweep field 'runs' cannot be swept: the number of "
                                       "realisations is --runs, the same at every point\n")


def test_main_runs_a_one_slot_comparison_and_records_its_command(tmp_path, capsys):
    out = tmp_path / "o"
    argv = ["--horizon", "1", "--runs", "2", "--methods", "b1-static", "--ocp", "none", "--no-bound", "--out",
            str(out)]
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]
    assert f"compare {' '.join(argv)}" in (out / "report.md").read_text()
    lines = captured.out.splitlines()
    assert lines[-1].startswith("2 runs in ") and lines[-1].endswith(f" s; results in {out.resolve()}")
    assert "b1-static" in captured.out and "warning" not in captured.err
    # piped (not a terminal), the progress is a line as the work starts and one per finished run
    progress = [line for line in captured.err.splitlines() if line.startswith("compare: ")]
    assert len(progress) == 3 and "run 0" in progress[1] and "run 1" in progress[2] and "2/2" in progress[2]
    runs = pd.read_csv(out / "runs.csv")
    assert list(runs["method"]) == ["b1-static"] * 8 and list(runs["run"]) == [0] * 4 + [1] * 4
    assert cli.main([*argv, "--quiet"]) == 0
    assert capsys.readouterr() == ("", "")                             # no progress, no summary


def test_main_warns_when_the_rate_is_unreachable(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[radio]\nrate_min = 1e9\n")
    out = tmp_path / "o"
    assert cli.main(["--config", str(cfg), "--horizon", "1", "--runs", "1", "--methods", "b1-static", "--ocp", "none",
                     "--no-bound", "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("compare: warning: radio.rate_min = 1e+09 bit/s exceeds the largest uplink capacity")
    assert err.endswith("; running anyway\n") and err.count("\n") == 1


def test_main_resumes_an_interrupted_comparison(tmp_path, capsys):
    whole, out = tmp_path / "whole", tmp_path / "cut"
    argv = ["--horizon", "1", "--runs", "2", "--methods", "b1-static", "--ocp", "none", "--no-bound", "--quiet"]
    assert cli.main([*argv, "--out", str(whole)]) == 0
    partial = _partial(out)
    capsys.readouterr()
    assert cli.main(["--resume", str(out), "--jobs", "1"]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"compare: resuming {out.resolve()}: 0 of 2 runs already finished\n"), err
    assert not partial.exists() and (out / "runs.csv").is_file()
    for name in ("runs.csv", "per_slot.csv", "summary.csv", "target.csv", "muavs.csv"):
        assert (out / name).read_bytes() == (whole / name).read_bytes(), name
    assert COMMAND in (out / "report.md").read_text()


class _Signals:
    seen: list = []

    def __init__(self, in_process):
        self.seen.append(in_process)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_main_records_the_command_runs_in_process_or_not_and_prints_the_work(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(_Signals, "seen", [])
    monkeypatch.setattr(signals, "Signals", _Signals)
    monkeypatch.setattr(runner, "run_job", lambda job, store, handlers: (5, None))
    real_run = cli.run
    monkeypatch.setattr(cli, "run", lambda prepared, start: calls.append(prepared) or real_run(prepared, start))
    monkeypatch.chdir(tmp_path)
    assert cli.main([]) == 5
    assert (calls[-1].command, calls[-1].job.tasks[0].scenario, calls[-1].store) == ("compare", Scenario(), None)
    assert capsys.readouterr().err == ""
    assert cli.main(["--seed", "1", "--jobs", "2"]) == 5 and calls[-1].command == "compare --seed 1 --jobs 2"
    # (3 + 2) * 1000 * 10 agent-slots, above the 20,000 that are announced; 1000 (4 N + 3 M + 2 N M + 21) variables
    assert cli.main(["--horizon", "1000"]) == 5
    assert capsys.readouterr().err == ("compare: work: 10 tasks x 8 methods, 10,000 slots, 50,000 agent-slots "
                                       "(N + M) T; about 51,000 variables per OCP solve\n")
    assert calls[-1].job.tasks[0].scenario == Scenario().replace(horizon=1000)
    assert _Signals.seen == [True, False, True]
    out = tmp_path / "o"
    _partial(out)
    assert cli.main(["--resume", str(out), "--jobs", "2"]) == 5
    prepared = calls[-1]
    assert prepared.command == COMMAND and prepared.job.tasks[0].scenario == SC
    assert prepared.store.folder == checkpoint.partial_folder(out)
    prepared.store.close()
    assert _Signals.seen[-1] is False
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.partial"]


def test_a_comparison_started_in_between_is_refused(tmp_path, monkeypatch, capsys):
    """Another compare creates the partial folder after this one checked for it: `create` refuses, exit 2."""
    out = tmp_path / "o"
    partial = checkpoint.partial_folder(out.resolve())
    real = validate.confirm_work
    stores = []

    def and_another_starts(*args):
        _partial(out.resolve())
        stores.append(checkpoint.Store.open(partial, "compare"))
        return real(*args)
    monkeypatch.setattr(validate, "confirm_work", and_another_starts)
    argv = ["--horizon", "1", "--runs", "1", "--methods", "b1-static", "--ocp", "none", "--no-bound", "--quiet"]
    assert cli.main([*argv, "--out", str(out)]) == 2
    assert capsys.readouterr().err == (f"compare: error: --out {out}: another compare process (PID {os.getpid()}) is "
                                       "writing to it; wait for it to finish, or stop it first\n")
    stores.pop().close()
    shutil.rmtree(partial)

    def and_another_stopped(*args):
        _partial(out.resolve())
        return real(*args)
    monkeypatch.setattr(validate, "confirm_work", and_another_stopped)
    assert cli.main([*argv, "--out", str(out)]) == 2
    assert capsys.readouterr().err == (f"compare: error: --out {out}: {partial} holds an interrupted comparison; "
                                       f"complete it with 'compare --resume {out}', or delete it to start afresh\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.partial"]


def test_the_scheduler_and_the_worker_timeout_reach_the_cluster(tmp_path, monkeypatch, capsys):
    seen = []

    def open_cluster(address, worker_timeout, prog):
        seen.append((address, worker_timeout, prog))
        raise UsageError(f"--scheduler {address}: not here")
    monkeypatch.setattr(cluster, "open_cluster", open_cluster)
    argv = ["--horizon", "1", "--runs", "1", "--methods", "b1-static", "--ocp", "none", "--no-bound", "--quiet",
            "--scheduler", "tcp://127.0.0.1:8786", "--worker-timeout", "7"]
    assert cli.main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == "compare: error: --scheduler tcp://127.0.0.1:8786: not here\n"
    assert cli.main(["sweep", "N=1", *argv, "--out", str(tmp_path / "s")]) == 2
    assert capsys.readouterr().err == "compare sweep: error: --scheduler tcp://127.0.0.1:8786: not here\n"
    assert seen == [("tcp://127.0.0.1:8786", 7.0, "compare"), ("tcp://127.0.0.1:8786", 7.0, "compare sweep")]
    assert list(tmp_path.iterdir()) == []
