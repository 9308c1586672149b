"""The NLP cache's file handling (`ocp.solver_cache`) on tiny CasADi functions, without building an NLP: the
key's contents, the entry path, the store/load round trip, what counts as a miss, the least-recently-used
eviction, the stale temporary files, `clear`, and the switch that turns the cache off."""

import dataclasses
import hashlib
import json
import os
import time

import casadi as ca
import numpy as np
import pytest

from ocp import Scenario, solver_cache
from ocp.scenario import scenario_to_dict
from ocp.transcription import OCPOptions


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    return tmp_path / "xdg" / "rhao-bench" / "nlp"


def _functions(k=2.0):
    x = ca.SX.sym("x", 2)
    return {"f": ca.Function("f", [x], [k * ca.sumsqr(x)]), "g": ca.Function("g", [x], [ca.vertcat(x[1], k * x[0])])}


def test_the_switch_turns_the_cache_off_in_its_block_only():
    assert solver_cache.is_enabled()
    with solver_cache.enabled(False):
        assert not solver_cache.is_enabled()
        with solver_cache.enabled(True):
            assert solver_cache.is_enabled()
        assert not solver_cache.is_enabled()
    assert solver_cache.is_enabled()
    with pytest.raises(RuntimeError), solver_cache.enabled(0):
        assert solver_cache.is_enabled() is False
        raise RuntimeError
    assert solver_cache.is_enabled() is True


def test_the_folder_and_the_entry_path(folder, monkeypatch, tmp_path):
    assert solver_cache.cache_dir() == folder
    assert solver_cache.entry_path("abc") == folder / f"nlp-{hashlib.sha256(b'abc').hexdigest()}.npz"
    monkeypatch.setenv("XDG_CACHE_HOME", "")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert solver_cache.cache_dir() == tmp_path / "home" / ".cache" / "rhao-bench" / "nlp"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert solver_cache.cache_dir() == tmp_path / "home" / ".cache" / "rhao-bench" / "nlp"


def test_the_source_hash_covers_every_module_by_name_and_content(monkeypatch, tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "b.py").write_bytes(b"B = 2\n")
    (pkg / "a.py").write_bytes(b"A = 1\n")
    (pkg / "notes.txt").write_bytes(b"not a module")
    monkeypatch.setattr(solver_cache, "__file__", str(pkg / "a.py"))
    want = hashlib.sha256(b"a.py\0A = 1\n\0b.py\0B = 2\n\0").hexdigest()
    assert solver_cache._source_hash() == want
    (pkg / "notes.txt").write_bytes(b"edited")
    assert solver_cache._source_hash() == want
    (pkg / "b.py").write_bytes(b"B = 3\n")
    assert solver_cache._source_hash() != want
    (pkg / "b.py").write_bytes(b"B = 2\n")
    (pkg / "b.py").rename(pkg / "c.py")
    assert solver_cache._source_hash() not in (want, hashlib.sha256(b"").hexdigest())


def test_the_key_holds_everything_the_nlp_depends_on_and_nothing_else():
    sc, o = Scenario().replace(runs=7), OCPOptions(hover_eps=3e-8)
    text = solver_cache.key_material(sc, np.int64(5), "relaxed", o)
    doc = json.loads(text)
    assert set(doc) == {"format", "scenario", "horizon", "mode", "options", "casadi", "numpy", "source"}
    assert doc["format"] == solver_cache.FORMAT and doc["horizon"] == 5 and doc["mode"] == "relaxed"
    want = scenario_to_dict(sc)
    want.pop("runs")
    assert doc["scenario"] == json.loads(json.dumps(want, default=repr))
    fields = {f.name for f in dataclasses.fields(OCPOptions)}
    assert set(doc["options"]) == fields - solver_cache.SOLVE_ONLY_OPTIONS
    assert doc["options"]["hover_eps"] == 3e-8 and "cholesky" in doc["options"] and "tol" not in doc["options"]
    assert (doc["casadi"], doc["numpy"]) == (ca.__version__, np.__version__)
    assert doc["source"] == solver_cache._source_hash()
    assert text == json.dumps(doc, sort_keys=True)                      # canonical: sorted keys, exact floats


def test_an_entry_round_trips(folder):
    arrays = {"lbg": np.array([0.0, -np.inf]), "kinds": np.array(["pcrb", "C1"])}
    path = solver_cache.store("key one", _functions(), arrays)
    assert path == solver_cache.entry_path("key one") and path.exists() and path.parent == folder
    functions, back = solver_cache.load("key one")
    assert set(functions) == {"f", "g"}
    assert float(functions["f"]([1.0, 2.0])) == 10.0
    np.testing.assert_array_equal(np.array(functions["g"]([1.0, 2.0])).ravel(), [2.0, 2.0])
    assert set(back) == {"lbg", "kinds"}
    np.testing.assert_array_equal(back["lbg"], arrays["lbg"])
    assert back["kinds"].tolist() == ["pcrb", "C1"]
    assert [p.name for p in folder.iterdir()] == [path.name]            # no temporary file left behind


def test_what_counts_as_a_miss(folder):
    assert solver_cache.load("absent") is None
    path = solver_cache.store("key one", _functions(), {})
    os.replace(path, solver_cache.entry_path("key two"))               # an entry under another key's name
    assert solver_cache.load("key two") is None
    solver_cache.entry_path("key three").write_bytes(b"not an npz")
    assert solver_cache.load("key three") is None


def test_a_fifo_in_the_cache_is_a_miss_and_never_blocks(folder):
    folder.mkdir(parents=True)
    os.mkfifo(solver_cache.entry_path("key"))          # np.load would wait for a writer forever
    assert solver_cache.load("key") is None


def test_a_bad_size_limit_in_the_environment_is_a_one_line_value_error(monkeypatch):
    monkeypatch.setenv("RHAO_BENCH_CACHE_MAX_MB", "abc")
    with pytest.raises(ValueError, match="RHAO_BENCH_CACHE_MAX_MB = 'abc': allowed a whole number of megabytes"):
        solver_cache.max_bytes()
    monkeypatch.setenv("RHAO_BENCH_CACHE_MAX_MB", "3")
    assert solver_cache.max_bytes() == 3 * 2 ** 20


def test_loading_refreshes_the_entrys_time(folder):
    path = solver_cache.store("key", _functions(), {})
    old = time.time() - 3600
    os.utime(path, (old, old))
    assert solver_cache.load("key") is not None
    assert path.stat().st_mtime > old + 3000


def test_a_failed_write_leaves_nothing_and_returns_none(folder, monkeypatch, tmp_path):
    def refuse(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(solver_cache.os, "replace", refuse)
    assert solver_cache.store("key", _functions(), {}) is None
    assert list(folder.iterdir()) == []
    monkeypatch.undo()
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would go")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    assert solver_cache.store("key", _functions(), {}) is None


def _aged(path, seconds):
    t = time.time() - seconds
    os.utime(path, (t, t))


def test_eviction_drops_the_least_recently_used_entries_first(folder, monkeypatch):
    paths = [solver_cache.store(f"key {k}", _functions(k), {"x": np.zeros(1000)}) for k in range(4)]
    size = paths[0].stat().st_size
    for age, p in zip((400, 100, 300, 200), paths, strict=True):
        _aged(p, age)
    mine = folder / "notes.txt"
    mine.write_text("not ours")
    _aged(mine, 10 ** 6)
    monkeypatch.setattr(solver_cache, "MAX_BYTES", 2 * size + size // 2)
    solver_cache._evict(folder, keep=paths[0])                         # the oldest, but kept
    assert [p.exists() for p in paths] == [True, True, False, False]   # then the two next oldest go
    assert mine.exists()
    limit = paths[0].stat().st_size + paths[1].stat().st_size
    monkeypatch.setattr(solver_cache, "MAX_BYTES", limit)              # exactly at the limit: nothing goes
    solver_cache._evict(folder, keep=paths[1])
    assert paths[0].exists() and paths[1].exists()
    monkeypatch.setattr(solver_cache, "MAX_BYTES", 0)
    solver_cache._evict(folder, keep=paths[1])
    assert not paths[0].exists() and paths[1].exists()


def test_stale_temporary_files_go_fresh_ones_stay(folder):
    solver_cache.store("key", _functions(), {})
    stale, fresh = folder / ".tmp-nlp-dead.npz", folder / ".tmp-nlp-writing.npz"
    for p in (stale, fresh):
        p.write_bytes(b"partial")
    _aged(stale, 24 * 3600 + 60)
    _aged(fresh, 24 * 3600 - 60)
    solver_cache._evict(folder, keep=solver_cache.entry_path("key"))
    assert not stale.exists() and fresh.exists() and solver_cache.entry_path("key").exists()


def test_clear_counts_and_removes_only_cache_files(folder):
    assert solver_cache.clear() == 0                                    # no folder yet
    for k in range(3):
        solver_cache.store(f"key {k}", _functions(k), {})
    (folder / ".tmp-nlp-x.npz").write_bytes(b"partial")
    (folder / "nlp-short.npz").write_bytes(b"not an entry name")
    (folder / "notes.txt").write_text("not ours")
    assert solver_cache.clear() == 4
    assert sorted(p.name for p in folder.iterdir()) == ["nlp-short.npz", "notes.txt"]


def test_quiet_swallows_os_errors_only():
    with solver_cache._quiet():
        raise FileNotFoundError("gone")
    with pytest.raises(ValueError), solver_cache._quiet():
        raise ValueError("not an OSError")
    with solver_cache._quiet() as q:
        assert isinstance(q, solver_cache._quiet)
