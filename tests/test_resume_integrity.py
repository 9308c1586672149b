"""What `--resume` refuses to reuse: a checkpoint of another task, a damaged one, a partial folder of another
command or format, an edited task file, and the finished runs of another code version (`compare.checkpoint`,
`compare.cli._resume_args`).  Closed-loop only and two slots, so each comparison takes a second or two."""

import dataclasses
import json
import shutil

import pandas as pd
import pytest
from interrupts import counting_runs

import compare.experiment as experiment
from compare import checkpoint, engine
from compare.checkpoint import CheckpointError, Store, task_fingerprint
from compare.cli import main
from compare.experiment import Task
from ocp import Scenario

ARGS = ["--horizon", "2", "--runs", "2", "--ocp", "none", "--no-bound", "--methods", "b1-static,b2-fixed-delta",
        "--quiet"]
CSVS = ("runs.csv", "per_slot.csv", "muavs.csv", "cuavs.csv", "constraints.csv", "summary.csv")


def _interrupted(folder, monkeypatch, capsys, extra=()):
    """An interrupted comparison in `folder`/results: run 0 finished and checkpointed, run 1 not."""
    out = folder / "results"
    counting_runs(monkeypatch, interrupt_at=2)
    assert main([*ARGS, *extra, "--out", str(out)]) == 130
    capsys.readouterr()
    monkeypatch.undo()
    assert (folder / "results.partial" / "runs" / "run-00000" / "manifest.json").is_file()
    return out


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "results"
    assert main([*ARGS, "--out", str(out)]) == 0
    return out


def _snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
            and p.name != "lock"}


@pytest.mark.comparison
def test_a_checkpoint_of_another_run_is_recomputed_not_reused(uninterrupted, tmp_path, monkeypatch, capsys):
    mine = _interrupted(tmp_path / "a", monkeypatch, capsys)
    other = _interrupted(tmp_path / "b", monkeypatch, capsys, extra=["--seed", "7"])   # another realisation
    target = mine.parent / "results.partial" / "runs" / "run-00000"
    shutil.rmtree(target)
    shutil.copytree(other.parent / "results.partial" / "runs" / "run-00000", target)
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(mine)]) == 0
    err = capsys.readouterr().err
    assert "the checkpoint of run 0" in err and "of another task" in err and "recomputing it" in err
    assert calls == [0, 1]                                   # the foreign run 0 was computed again
    for name in CSVS:
        assert (mine / name).read_bytes() == (uninterrupted / name).read_bytes(), name


@pytest.mark.comparison
def test_a_damaged_checkpoint_is_recomputed(uninterrupted, tmp_path, monkeypatch, capsys):
    out = _interrupted(tmp_path, monkeypatch, capsys)
    runs_csv = tmp_path / "results.partial" / "runs" / "run-00000" / "runs.csv"
    runs_csv.write_bytes(runs_csv.read_bytes().replace(b"b1-static", b"b1-statiC"))
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out)]) == 0
    assert "is damaged; recomputing it" in capsys.readouterr().err
    assert calls == [0, 1]
    assert (out / "runs.csv").read_bytes() == (uninterrupted / "runs.csv").read_bytes()


@pytest.mark.comparison
def test_a_checkpoint_of_another_code_version_is_refused(tmp_path, monkeypatch, capsys):
    out = _interrupted(tmp_path, monkeypatch, capsys)
    partial = tmp_path / "results.partial"
    before = _snapshot(partial)
    with Store.open(partial, "compare") as store:
        stored = checkpoint.read_task_toml(store)
    monkeypatch.setattr(engine, "code_version", lambda: stored.code_version + "0")
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "the code changed since the interrupted run" in err and str(partial) in err
    assert calls == [] and not out.exists() and _snapshot(partial) == before
    # the same code resumes
    monkeypatch.setattr(engine, "code_version", lambda: stored.code_version)
    assert main(["--resume", str(out), "--quiet"]) == 0 and calls == [1]


@pytest.mark.comparison
def test_an_edited_task_file_is_refused(tmp_path, monkeypatch, capsys):
    out = _interrupted(tmp_path, monkeypatch, capsys)
    task = tmp_path / "results.partial" / "task.toml"
    task.write_text(task.read_text().replace("horizon = 2", "horizon = 3"))
    assert main(["--resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "does not match the hash" in err and err.count("\n") == 0 and not out.exists()


# ---------------------------------------------------------------------------------------------
# The store itself
# ---------------------------------------------------------------------------------------------

FRAMES = {"t": pd.DataFrame({"a": [1.0, 0.1 + 0.2, float("nan")], "b": pd.array(["x", None, "z"], dtype="string"),
                             "c": pd.array([1, None, 3], dtype="Int64"), "d": [True, False, True]})}


def test_store_load_checks_fingerprint_format_key_and_hashes(tmp_path):
    store = Store.create(tmp_path / "p.partial", "compare", "task.toml", b"horizon = 2\n")
    store.save("run-00000", "A", FRAMES, 12.5)
    loaded, why = store.load("run-00000", "A")
    assert why == "" and loaded.elapsed == 12.5
    pd.testing.assert_frame_equal(loaded.frames["t"], FRAMES["t"])
    assert store.load("run-00000", "B") == (None, "of another task (its scenario or settings differ)")
    assert store.load("run-00001", "A") == (None, "")                       # never saved: no warning
    manifest = tmp_path / "p.partial" / "runs" / "run-00000" / "manifest.json"
    meta = json.loads(manifest.read_text())
    for change in ({"format": checkpoint.FORMAT - 1}, {"key": "run-00009"}):
        manifest.write_text(json.dumps(meta | change))
        assert store.load("run-00000", "A") == (None, "damaged"), change
    manifest.write_text(json.dumps(meta))
    assert store.load("run-00000", "A")[1] == ""
    csv = manifest.parent / "t.csv"
    csv.write_bytes(csv.read_bytes() + b"\n")
    assert store.load("run-00000", "A") == (None, "damaged")
    store.close()


def test_store_verify_refuses_another_command_format_or_task(tmp_path):
    folder = tmp_path / "p.partial"
    Store.create(folder, "compare", "task.toml", b"horizon = 2\n").close()
    assert Store.verify(folder, "compare") == "task.toml"
    with pytest.raises(CheckpointError, match="holds a comparison: resume it with 'compare --resume'"):
        Store.verify(folder, "sweep")
    manifest = folder / checkpoint.MANIFEST
    meta = json.loads(manifest.read_text())
    manifest.write_text(json.dumps(meta | {"format": 1}))
    with pytest.raises(CheckpointError, match="checkpoint format 1, this one reads"):
        Store.verify(folder, "compare")
    manifest.write_text(json.dumps(meta))
    (folder / "task.toml").write_bytes(b"horizon = 3\n")
    with pytest.raises(CheckpointError, match="does not match the hash"):
        Store.verify(folder, "compare")
    manifest.write_text("{")
    with pytest.raises(CheckpointError, match="missing or damaged"):
        Store.verify(folder, "compare")


def test_the_fingerprint_covers_every_input_of_a_task():
    sc = Scenario().replace(horizon=2)
    base = Task(sc, 0, 1, ("rhao",), "fixed", "clairvoyant", 60.0, 300, True, 4)
    assert task_fingerprint(base) == task_fingerprint(Task(sc, 0, 1, ("rhao",), "fixed", "clairvoyant", 60.0, 300,
                                                           True, 4))
    changes = [dict(scenario=sc.replace(**{"energy.b_trig": 5000.0})), dict(seed=1), dict(run=2),
               dict(methods=("rhao", "b1-static")), dict(ocp="relaxed"), dict(information="nominal"),
               dict(ocp_time_limit=5.0), dict(ocp_max_iter=7), dict(bound=False), dict(ocp_starts=2),
               dict(ocp_gap_tol=0.5)]
    # every field but the cache switch, which does not change results (tests/test_solver_cache.py)
    assert {f.name for f in dataclasses.fields(Task)} - {"cache"} == {k for c in changes for k in c}
    prints = {task_fingerprint(base)}
    for change in changes:
        fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(Task)} | change
        prints.add(task_fingerprint(Task(**fields)))
    assert len(prints) == len(changes) + 1
    assert task_fingerprint(base, point=1) != task_fingerprint(base)


def test_frames_round_trip_exactly_with_text_that_looks_missing(tmp_path):
    frame = pd.DataFrame({"s": pd.array(["NA", "", None, "nan"], dtype="string"),
                          "o": pd.Series([True, float("nan"), False, None], dtype=object),
                          "f": [0.1 + 0.2, float("nan"), -0.0, 1e-300], "i": pd.array([1, None, 3, 4], dtype="Int64")})
    spec = checkpoint.write_frame(frame, tmp_path / "t.csv")
    assert spec["columns"] == ["s", "o", "f", "i"] and spec["json"] == ["o"] and spec["missing"] == {"s": [2]}
    back = checkpoint.read_frame(tmp_path / "t.csv", spec)
    assert back["s"].tolist()[:2] == ["NA", ""] and pd.isna(back["s"][2]) and back["s"][3] == "nan"
    assert back["o"].tolist()[0] is True and back["o"].tolist()[2] is False and pd.isna(back["o"][1])
    assert list(back["o"].index) == [0, 1, 2, 3]
    pd.testing.assert_frame_equal(back.drop(columns="o"), frame.drop(columns="o"))
    assert [str(t) for t in back.dtypes] == ["string", "object", "float64", "Int64"]


def test_task_toml_and_the_runs_of_a_store(tmp_path):
    sc = Scenario().replace(horizon=2)
    settings = {"seed": 3, "methods": ("rhao", "b1-static"), "ocp": "none", "information": "clairvoyant",
                "ocp_time_limit": 5.0, "ocp_max_iter": 7, "bound": False, "ocp_starts": 2, "ocp_gap_tol": 0.5}
    store = Store.create(tmp_path / "p.partial", "compare", "task.toml",
                         checkpoint.task_toml(sc, settings, "compare --x", "abc123", "0.1.0 sha256:0123"))
    meta = json.loads((tmp_path / "p.partial" / checkpoint.MANIFEST).read_text())
    assert meta["tool"] == "rhao-bench" and meta["format"] == checkpoint.FORMAT and meta["task_file"] == "task.toml"
    store.close()
    with Store.open(tmp_path / "p.partial", "compare") as store:
        assert store.task_name == "task.toml"
        stored = checkpoint.read_task_toml(store)
        assert stored.settings == settings and stored.command == "compare --x" and stored.git_commit == "abc123"
        assert stored.code_version == "0.1.0 sha256:0123"
        assert stored.scenario == sc
        tasks = [Task(sc, 3, r, settings["methods"], "none", "clairvoyant", 5.0, 7, False, 2) for r in range(3)]
        frames = {n: pd.DataFrame({"run": [r]}) for n in checkpoint.RUN_FRAMES for r in [0]}
        for run, elapsed in ((0, 4.0), (2, 9.0)):
            result = experiment.RunResult(run, *({k: v.assign(run=run) for k, v in frames.items()}[n]
                                                 for n in checkpoint.RUN_FRAMES))
            checkpoint.save_run(store, tasks[run], result, elapsed)
        done, elapsed, rejected = checkpoint.load_runs(store, tasks)
        assert sorted(done) == [0, 2] and elapsed == 9.0 and rejected == {}
        assert done[2].runs["run"].tolist() == [2]
        other = [dataclasses.replace(t, seed=4) for t in tasks]
        done, elapsed, rejected = checkpoint.load_runs(store, other)
        assert done == {} and elapsed == 0.0 and set(rejected) == {0, 2}
