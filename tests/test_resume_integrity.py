"""What `--resume` refuses to reuse: a checkpoint of another task, a damaged one, a partial folder of another
command or format, an edited task file, and the finished runs of another code version (`compare.checkpoint`,
`compare.command.resumed_settings`).  Closed-loop only and two slots, so each comparison takes a second or two."""

import dataclasses
import json
import shutil

import pandas as pd
import pytest
from interrupts import counting_runs

import compare.experiment as experiment
from compare import checkpoint, csvio, locks, provenance
from compare.checkpoint import CheckpointError, Store, task_fingerprint
from compare.cli import main
from compare.experiment import Task
from compare.settings import Settings, resumable
from ocp import Scenario
from rhao.simulate import replica_offset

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
        stored = checkpoint.read_task(store)
    monkeypatch.setattr(provenance, "code_version", lambda: stored.code_version + "0")
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "the code changed since the interrupted run" in err and str(partial) in err
    assert calls == [] and not out.exists() and _snapshot(partial) == before
    # the same code resumes
    monkeypatch.setattr(provenance, "code_version", lambda: stored.code_version)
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
    store = Store.create(tmp_path / "p.partial", "compare", b"horizon = 2\n")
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
    Store.create(folder, "compare", b"horizon = 2\n").close()
    Store.verify(folder, "compare")                                # no error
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
    settings = Settings(methods=("rhao",), ocp="fixed", ocp_max_iter=300)
    base = Task(sc, 1, settings)
    assert task_fingerprint(base) == task_fingerprint(Task(sc, 1, Settings(methods=("rhao",), ocp="fixed",
                                                                           ocp_max_iter=300)))
    changes = [dict(seed=1), dict(methods=("rhao", "b1-static")), dict(ocp="relaxed"), dict(information="nominal"),
               dict(ocp_time_limit=5.0), dict(ocp_max_iter=7), dict(bound=False), dict(ocp_starts=2),
               dict(ocp_gap_tol=0.5), dict(replicas=2)]
    # every setting but the resumable ones, which a resumed command may change (compare.settings.resumable)
    assert {f.name for f in dataclasses.fields(Settings)} - set(resumable()) == {k for c in changes for k in c}
    prints = {task_fingerprint(base), task_fingerprint(Task(sc.replace(**{"energy.b_trig": 5000.0}), 1, settings)),
              task_fingerprint(Task(sc, 2, settings))}
    prints |= {task_fingerprint(Task(sc, 1, settings.replace(**change))) for change in changes}
    assert len(prints) == len(changes) + 3
    assert task_fingerprint(base, point=1) != task_fingerprint(base)


def test_frames_round_trip_exactly_with_text_that_looks_missing(tmp_path):
    frame = pd.DataFrame({"s": pd.array(["NA", "", None, "nan"], dtype="string"),
                          "o": pd.Series([True, float("nan"), False, None], dtype=object),
                          "f": [0.1 + 0.2, float("nan"), -0.0, 1e-300], "i": pd.array([1, None, 3, 4], dtype="Int64")})
    spec = csvio.write_frame(frame, tmp_path / "t.csv")
    assert spec["columns"] == ["s", "o", "f", "i"] and spec["json"] == ["o"] and spec["missing"] == {"s": [2]}
    back = csvio.read_frame(tmp_path / "t.csv", spec)
    assert back["s"].tolist()[:2] == ["NA", ""] and pd.isna(back["s"][2]) and back["s"][3] == "nan"
    assert back["o"].tolist()[0] is True and back["o"].tolist()[2] is False and pd.isna(back["o"][1])
    assert list(back["o"].index) == [0, 1, 2, 3]
    pd.testing.assert_frame_equal(back.drop(columns="o"), frame.drop(columns="o"))
    assert [str(t) for t in back.dtypes] == ["string", "object", "float64", "Int64"]


def test_task_toml_and_the_runs_of_a_store(tmp_path):
    sc = Scenario().replace(horizon=2)
    settings = Settings(seed=3, methods=("rhao", "b1-static"), ocp="none", ocp_time_limit=5.0, ocp_max_iter=7,
                        bound=False, ocp_starts=2, ocp_gap_tol=0.5)
    task = checkpoint.Stored(sc, settings, "compare --x", "abc123", "0.1.0 sha256:0123")
    store = Store.create(tmp_path / "p.partial", "compare", checkpoint.task_toml(task))
    meta = json.loads((tmp_path / "p.partial" / checkpoint.MANIFEST).read_text())
    assert meta["tool"] == "rhao-bench" and meta["format"] == checkpoint.FORMAT and meta["task_file"] == "task.toml"
    store.close()
    with Store.open(tmp_path / "p.partial", "compare") as store:
        assert checkpoint.read_task(store) == task
        tasks = [Task(sc, r, settings) for r in range(3)]
        for run, elapsed in ((0, 4.0), (2, 9.0)):
            checkpoint.save_run(store, tasks[run], experiment.run_task(tasks[run]), elapsed)
        done, elapsed, rejected = checkpoint.load_runs(store, tasks)
        assert sorted(done) == [0, 2] and elapsed == 9.0 and rejected == {}
        assert set(done[2].runs["run"]) == {2}
        other = [Task(sc, t.run, settings.replace(seed=4)) for t in tasks]
        done, elapsed, rejected = checkpoint.load_runs(store, other)
        assert done == {} and elapsed == 0.0 and set(rejected) == {0, 2}


def test_a_sweeps_task_round_trips_with_its_grid_in_order(tmp_path):
    grid = {"fleet.n_muav": [2, 3], "energy.d_wpt": [40.0, 50.5], "fleet.n_cuav": [1]}
    task = checkpoint.Stored(Scenario().replace(horizon=2), Settings(seed=1), "compare sweep N=2,3", "abc", "v1",
                             ("mod=0123",), grid)
    with Store.create(tmp_path / "s.partial", "sweep", checkpoint.task_toml(task)) as store:
        back = checkpoint.read_task(store)
    assert back == task and list(back.grid) == list(grid)


# ---------------------------------------------------------------------------------------------
# The partial folder's names, its lock, and what a damaged store reports
# ---------------------------------------------------------------------------------------------

def test_the_fingerprint_is_the_sha256_of_the_documented_task_document():
    import hashlib

    from ocp.scenario import scenario_to_dict
    sc = Scenario().replace(horizon=2)
    task = Task(sc, 3, Settings(seed=5, methods=("rhao", "b1-static"), ocp="fixed", information="nominal",
                                ocp_max_iter=300, ocp_gap_tol=0.25))
    doc = {"scenario": scenario_to_dict(sc), "seed": 5, "run": 3, "methods": ["rhao", "b1-static"], "ocp": "fixed",
           "information": "nominal", "ocp_time_limit": 60.0, "ocp_max_iter": 300, "bound": True, "ocp_starts": 4,
           "ocp_gap_tol": 0.25, "replicas": task.settings.replicas, "replica_offset": replica_offset()}
    want = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()
    assert task_fingerprint(task) == want
    extra = {"point": 2, "values": ["3", "'a'"]}
    assert task_fingerprint(task, **extra) == hashlib.sha256(json.dumps(doc | extra, sort_keys=True).encode()
                                                             ).hexdigest()
    # a value JSON cannot hold is hashed by its repr, not refused
    assert task_fingerprint(task, point=(1, 2)) == task_fingerprint(task, point=[1, 2])
    assert len(task_fingerprint(task, when=Scenario)) == 64


def test_partial_and_output_folder_names(tmp_path):
    out = tmp_path / "results"
    assert checkpoint.partial_folder(out) == tmp_path / "results.partial"
    assert checkpoint.output_folder(tmp_path / "results.partial") == out
    assert checkpoint.output_folder(out) == out
    assert checkpoint.output_folder(tmp_path / "a.partial.partial") == tmp_path / "a.partial"
    assert checkpoint.run_key(7) == "run-00007" and checkpoint.run_key(12345) == "run-12345"
    assert csvio.sha256(b"abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_atomic_write_leaves_the_file_and_nothing_else(tmp_path):
    path = tmp_path / "f.json"
    checkpoint.atomic_write(path, b"one")
    checkpoint.atomic_write(path, b"two")
    assert path.read_bytes() == b"two" and [p.name for p in tmp_path.iterdir()] == ["f.json"]


def test_a_store_holds_its_lock_until_closed_and_a_refused_open_releases_it(tmp_path):
    import os
    folder = tmp_path / "p.partial"
    store = Store.create(folder, "sweep", b"{}")
    assert locks.is_locked(folder) == str(os.getpid())
    assert sorted(p.name for p in folder.iterdir()) == ["checkpoint.json", "lock", "runs", "task.toml"]
    meta = json.loads((folder / checkpoint.MANIFEST).read_text())
    assert meta == {"tool": "rhao-bench", "format": checkpoint.FORMAT, "command": "sweep", "task_file": "task.toml",
                    "task_sha256": csvio.sha256(b"{}")}
    with pytest.raises(locks.FolderInUse):
        Store.open(folder, "sweep")
    store.close()
    assert locks.is_locked(folder) is None
    with pytest.raises(FileExistsError):
        Store.create(folder, "sweep", b"{}")
    with pytest.raises(CheckpointError, match=r"holds a sweep: resume it with 'compare sweep --resume'"):
        Store.open(folder, "compare")
    assert locks.is_locked(folder) is None                     # the refusal let go of the lock
    with Store.open(folder, "sweep") as store:
        assert store.task() == b"{}"
        assert locks.is_locked(folder) == str(os.getpid())
    assert locks.is_locked(folder) is None
    store = Store.open(folder, "sweep")
    store.remove()
    assert not folder.exists()


def test_verify_reads_the_task_file_from_the_folder_only(tmp_path):
    folder = tmp_path / "p.partial"
    Store.create(folder, "compare", b"horizon = 2\n").close()
    manifest = folder / checkpoint.MANIFEST
    meta = json.loads(manifest.read_text())
    (tmp_path / "task.toml").write_bytes(b"horizon = 2\n")
    manifest.write_text(json.dumps(meta | {"task_file": "../task.toml"}))
    with pytest.raises(CheckpointError, match="names the task file '../task.toml', not task.toml"):
        Store.verify(folder, "compare")                            # a name, never a path
    manifest.write_text(json.dumps(meta))
    Store.verify(folder, "compare")                                # no error
    (folder / "task.toml").unlink()
    with pytest.raises(CheckpointError) as e:
        Store.verify(folder, "compare")
    assert str(e.value) == (f"{folder / 'task.toml'} does not match the hash in {manifest} (edited or damaged): "
                            "refusing to resume; delete the partial folder and start afresh")
    for broken in (json.dumps({k: v for k, v in meta.items() if k != "task_sha256"}), "[1]", "null"):
        manifest.write_text(broken)
        with pytest.raises(CheckpointError) as e:
            Store.verify(folder, "compare")
        assert str(e.value) == (f"{manifest} is missing or damaged (or {folder} was written by an older version); "
                                f"delete {folder} and start afresh")
    manifest.write_text(json.dumps(meta | {"format": 3}))
    with pytest.raises(CheckpointError) as e:
        Store.verify(folder, "compare")
    assert str(e.value) == (f"{folder}: written by another version of compare (checkpoint format 3, this one reads "
                            f"{checkpoint.FORMAT}); delete it and start afresh")
    manifest.unlink()
    with pytest.raises(CheckpointError, match="is missing or damaged"):
        Store.verify(folder, "compare")


def test_save_replaces_a_run_and_recreates_a_deleted_runs_folder(tmp_path):
    store = Store.create(tmp_path / "p.partial", "compare", b"")
    runs = tmp_path / "p.partial" / "runs"
    store.save("run-00000", "A", FRAMES, 1.0)
    store.save("run-00000", "B", {"u": pd.DataFrame({"v": [2.5]})}, 3.0)
    loaded, why = store.load("run-00000", "B")
    assert why == "" and list(loaded.frames) == ["u"] and loaded.elapsed == 3.0
    assert sorted(p.name for p in (runs / "run-00000").iterdir()) == ["manifest.json", "u.csv"]
    meta = json.loads((runs / "run-00000" / "manifest.json").read_text())
    assert meta["format"] == checkpoint.FORMAT and meta["key"] == "run-00000" and meta["fingerprint"] == "B"
    shutil.rmtree(runs)
    store.save("run-00001", "A", FRAMES, 2.0)
    assert [p.name for p in runs.iterdir()] == ["run-00001"]           # no temporary folder left behind
    store.close()


@pytest.mark.parametrize("damage", ["manifest", "frame", "elapsed", "columns", "unparsable"])
def test_a_damaged_run_is_reported_damaged(tmp_path, damage):
    store = Store.create(tmp_path / "p.partial", "compare", b"")
    store.save("run-00000", "A", FRAMES, 1.0)
    folder = tmp_path / "p.partial" / "runs" / "run-00000"
    meta = json.loads((folder / "manifest.json").read_text())
    if damage == "manifest":
        (folder / "manifest.json").write_text("{not json")
    elif damage == "frame":
        (folder / "t.csv").unlink()
    elif damage == "elapsed":
        (folder / "manifest.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "elapsed"}))
    elif damage == "columns":
        spec = meta["frames"]["t"]
        spec["columns"] = ["a", "b", "c", "e"]
        (folder / "manifest.json").write_text(json.dumps(meta))
    else:
        csv = folder / "t.csv"
        csv.write_bytes(b'a,b\n"1,2\n')
        meta["frames"]["t"]["sha256"] = csvio.sha256(csv.read_bytes())
        (folder / "manifest.json").write_text(json.dumps(meta))
    assert store.load("run-00000", "A") == (None, "damaged")
    store.close()


def test_read_frame_refuses_a_file_that_does_not_match(tmp_path):
    spec = csvio.write_frame(FRAMES["t"], tmp_path / "t.csv")
    assert spec["dtypes"] == ["float64", "string", "Int64", "bool"]
    assert spec["sha256"] == csvio.sha256((tmp_path / "t.csv").read_bytes())
    with pytest.raises(ValueError, match=r"^t.csv: content does not match its hash$"):
        csvio.read_frame(tmp_path / "t.csv", spec | {"sha256": "0" * 64})
    with pytest.raises(ValueError, match=r"^t.csv: columns differ from the manifest$"):
        csvio.read_frame(tmp_path / "t.csv", spec | {"columns": ["a", "b", "c", "x"]})
    back = csvio.read_frame(tmp_path / "t.csv", spec)
    assert back["a"].tolist()[1] == 0.1 + 0.2 and back["d"].dtype == bool


def test_a_task_file_that_cannot_be_read_is_a_one_line_scenario_error(tmp_path):
    from ocp import ScenarioError
    for k, text in enumerate((b"horizon = [\n", b"horizon = 2\n", b"\xff\xfe")):
        folder = tmp_path / f"p{k}.partial"
        with Store.create(folder, "compare", text) as store:
            with pytest.raises(ScenarioError) as e:
                checkpoint.read_task(store)
        msg = str(e.value)
        assert msg.startswith(f"{folder / 'task.toml'} cannot be read (") and "\n" not in msg
        assert msg.endswith("); the partial folder is damaged: delete it and start afresh")
        assert ("TOMLDecodeError", "KeyError: 'compare'", "UnicodeDecodeError")[k] in msg


def test_task_toml_writes_the_settings_under_compare(tmp_path):
    import tomllib
    sc = Scenario().replace(horizon=2)
    settings = Settings(seed=3, methods=("rhao",), ocp="none", ocp_time_limit=5.0, ocp_max_iter=7, bound=False,
                        ocp_starts=2, ocp_gap_tol=0.5, method_time_limit=9.0)
    doc = tomllib.loads(checkpoint.task_toml(checkpoint.Stored(sc, settings, "compare --x", "abc", "v1")).decode())
    assert doc["compare"] == {"command": "compare --x", "git_commit": "abc", "code_version": "v1",
                              "plugin_sources": [], **settings.record(resumable=False)}
    assert doc["compare"]["methods"] == ["rhao"] and doc["compare"]["ocp"] == "none"
    assert "method_time_limit" not in doc["compare"] and doc["horizon"] == 2


# ---------------------------------------------------------------------------------------------
# Resume reads nothing it does not check: a forged task file, forged runs, plug-ins
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def interrupted_once(tmp_path_factory):
    """One interrupted comparison (run 0 checkpointed, run 1 not), copied by `_interrupted_copy` for each test."""
    folder = tmp_path_factory.mktemp("interrupted")
    with pytest.MonkeyPatch.context() as mp:
        counting_runs(mp, interrupt_at=2)
        assert main([*ARGS, "--out", str(folder / "results")]) == 130
    return folder


def _interrupted_copy(interrupted_once, tmp_path, capsys):
    shutil.copytree(interrupted_once / "results.partial", tmp_path / "results.partial")
    (tmp_path / "results.partial" / "lock").unlink()
    capsys.readouterr()
    return tmp_path / "results"


def _forge_task(partial, old: str, new: str) -> None:
    """Edit task.toml and write its new hash into checkpoint.json, as a careful hand would."""
    task = partial / "task.toml"
    text = task.read_text()
    assert old in text, old
    task.write_text(text.replace(old, new))
    manifest = partial / checkpoint.MANIFEST
    meta = json.loads(manifest.read_text())
    manifest.write_text(json.dumps(meta | {"task_sha256": csvio.sha256(task.read_bytes())}))


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("compare: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


@pytest.mark.comparison
@pytest.mark.parametrize("old, new, says", [
    ('ocp = "none"', 'ocp = "bogus"', "--ocp = 'bogus': allowed one of both, relaxed, fixed, none"),
    ("ocp_starts = 4", "ocp_starts = -1", "--ocp-starts = -1: allowed an integer from 0 to 1000"),
    ("ocp_time_limit = 60.0", "ocp_time_limit = -1", "--ocp-time-limit = -1: allowed a number > 0"),
    ("replicas = 4", 'replicas = "4"', "--replicas = 4: allowed an integer from 1 to 1000"),
])
def test_resuming_a_task_file_edited_to_bad_settings_is_refused_like_the_command_line(old, new, says, interrupted_once,
        tmp_path, monkeypatch, capsys):
    out = _interrupted_copy(interrupted_once, tmp_path, capsys)
    _forge_task(tmp_path / "results.partial", old, new)
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out), "--quiet"]) == 2
    assert says in _one_line(capsys)
    assert calls == [] and not out.exists()


@pytest.mark.comparison
def test_resuming_never_imports_a_module_the_task_file_merely_names(interrupted_once, tmp_path, monkeypatch, capsys):
    import sys
    out = _interrupted_copy(interrupted_once, tmp_path, capsys)
    _forge_task(tmp_path / "results.partial", 'methods = ["b1-static", "b2-fixed-delta"]',
                'methods = ["b1-static", "this:X"]')
    sys.modules.pop("this", None)
    assert main(["--resume", str(out), "--quiet"]) == 2
    assert "records no source of module 'this'" in _one_line(capsys)
    assert "this" not in sys.modules and not out.exists()          # the Zen of Python was not printed


@pytest.mark.comparison
@pytest.mark.parametrize("table, edit, why", [
    ("per_slot", lambda df: df[df["slot"] < 2], "per_slot: the rows of b1-static are not slots 0-2"),
    ("per_slot", lambda df: pd.concat([df, df.iloc[-1:].assign(slot=39)], ignore_index=True),
     "per_slot: the rows of b2-fixed-delta are not slots 0-2"),
    ("runs", lambda df: pd.concat([df, df.iloc[:1].assign(method="b4-random")], ignore_index=True),
     "rows of methods the task does not run: b4-random"),
])
def test_resuming_recomputes_a_finished_run_that_does_not_match_the_task(table, edit, why, uninterrupted,
        interrupted_once, tmp_path, monkeypatch, capsys):
    """Slots cut or added, another method's rows: the run's files and their hashes agree (rewritten by hand), but
    not with the task, so the run is recomputed with a warning saying why."""
    out = _interrupted_copy(interrupted_once, tmp_path, capsys)
    folder = tmp_path / "results.partial" / "runs" / "run-00000"
    meta = json.loads((folder / "manifest.json").read_text())
    df = edit(csvio.read_frame(folder / f"{table}.csv", meta["frames"][table]))
    meta["frames"][table] = csvio.write_frame(df, folder / f"{table}.csv")
    (folder / "manifest.json").write_text(json.dumps(meta))
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "the checkpoint of run 0" in err and why in err and "recomputing it" in err
    assert calls == [0, 1]
    for name in CSVS:
        assert (out / name).read_bytes() == (uninterrupted / name).read_bytes(), name


@pytest.mark.comparison
def test_resuming_never_reads_a_table_whose_name_is_a_path(interrupted_once, tmp_path, monkeypatch, capsys):
    out = _interrupted_copy(interrupted_once, tmp_path, capsys)
    folder = tmp_path / "results.partial" / "runs" / "run-00000"
    outside = tmp_path / "outside.csv"
    outside.write_bytes((folder / "runs.csv").read_bytes())
    meta = json.loads((folder / "manifest.json").read_text())
    meta["frames"]["../../../outside"] = meta["frames"].pop("runs")
    (folder / "manifest.json").write_text(json.dumps(meta))
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out), "--quiet"]) == 0
    assert "(its manifest names other tables); recomputing it" in capsys.readouterr().err
    assert calls == [0, 1]


@pytest.fixture
def ring_folder(tmp_path, monkeypatch):
    """docs/custom.md's ring.py in a folder that is the current one (and not yet on sys.path)."""
    import re
    import sys
    from pathlib import Path
    code = re.search(r"```python\n# ring.py\n(.*?)```", (Path(__file__).parents[1] / "docs" / "custom.md").read_text(),
                     re.S).group(1)
    (tmp_path / "ring.py").write_text(code)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    sys.modules.pop("ring", None)
    yield tmp_path
    sys.modules.pop("ring", None)


def _interrupted_ring(folder, monkeypatch, capsys):
    import sys
    out = folder / "results"
    counting_runs(monkeypatch, interrupt_at=2)
    assert main([*ARGS, "--methods", "b1-static,ring:Ring", "--replicas", "1", "--out", str(out)]) == 130
    capsys.readouterr()
    monkeypatch.undo()
    monkeypatch.chdir(folder)                       # a new process: nothing of the first one's imports
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(folder))])
    sys.modules.pop("ring", None)
    return out


@pytest.mark.comparison
def test_a_comparison_with_a_plugin_resumes_from_the_folder_where_it_started(ring_folder, monkeypatch, capsys):
    out = _interrupted_ring(ring_folder, monkeypatch, capsys)
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out), "--quiet"]) == 0, capsys.readouterr().err
    assert calls == [1]
    assert set(pd.read_csv(out / "runs.csv")["method"]) == {"b1-static", "ring"}


@pytest.mark.comparison
def test_resuming_with_a_plugin_changed_since_is_refused(ring_folder, monkeypatch, capsys):
    out = _interrupted_ring(ring_folder, monkeypatch, capsys)
    ring = ring_folder / "ring.py"
    ring.write_text(ring.read_text().replace("60.0 *", "70.0 *"))
    calls = counting_runs(monkeypatch)
    assert main(["--resume", str(out), "--quiet"]) == 2
    assert "the plug-in module 'ring' of 'ring:Ring' changed since it was recorded" in _one_line(capsys)
    assert calls == [] and not out.exists()
