"""`compare.engine`'s pieces one at a time: the parser's one-line errors, the records written beside the outputs
(package versions, the git commit, the code hash of a tiny package tree hashed by hand, the code-version check),
the CSV format, the output folders (only ours are ever replaced), the folder lock, the executors (in this process
and a two-process pool running a module-level function), the progress line on a scripted backend and clock, and
the signal handlers (called directly, no signal sent)."""

import argparse
import hashlib
import io
import json
import os
import signal
import stat
import subprocess
import sys
import threading
from importlib import metadata
from pathlib import Path

import pandas as pd
import pytest

from compare import engine
from compare.engine import (
    MARKER,
    FolderInUse,
    FolderLock,
    InProcess,
    LocalPool,
    Parser,
    Progress,
    Signals,
    Terminated,
    UsageError,
)

# ---------------------------------------------------------------------------------------------
# The parser
# ---------------------------------------------------------------------------------------------


def small_parser(**kw):
    p = Parser(prog="t", **kw)
    p.add_argument("--horizon", type=int)
    p.add_argument("--worker-timeout", type=float)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("rest", nargs="*")
    return p


def error_of(parser, argv):
    with pytest.raises(UsageError) as info:
        parser.parse_args(argv)
    return str(info.value)


def test_parser_errors_are_usage_errors_of_one_line():
    p = small_parser()
    assert p.parse_args(["--horizon", "3", "--jobs=2"]) == argparse.Namespace(horizon=3, worker_timeout=None, jobs=2,
                                                                              rest=[])
    assert error_of(p, ["--horizon", "x"]) == "argument --horizon: invalid int value: 'x'"
    assert error_of(p, ["--worker"]) == "unrecognized arguments: --worker (did you mean --worker-timeout?)"
    assert error_of(p, ["--jo=3"]) == "unrecognized arguments: --jo (did you mean --jobs?)"
    assert error_of(p, ["--jobs=1=2"]) == "argument --jobs: invalid int value: '1=2'"   # the name ends at the first =
    assert Parser("positional-prog").prog == "positional-prog"
    assert error_of(p, ["a", "--wrk", "1"]) == "unrecognized arguments: --wrk"      # nothing close enough
    # an abbreviation is an unknown option, not the option it abbreviates
    assert error_of(p, ["--hor", "3"]).startswith("unrecognized arguments: --hor")
    # after "--" every token is a value, and a single dash is argparse's to judge
    assert p.parse_args(["--", "--nope"]).rest == ["--nope"]
    assert p.parse_args(["x", "--jobs", "4"]).jobs == 4
    with pytest.raises(UsageError):
        p.parse_args(["-q"])


def test_parser_reads_sys_argv_by_default_and_abbreviations_can_be_asked_for(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["t", "--jobs", "5"])
    assert small_parser().parse_args().jobs == 5
    monkeypatch.setattr(sys, "argv", ["t", "--jbs", "5"])
    assert error_of(small_parser(), None) == "unrecognized arguments: --jbs (did you mean --jobs?)"
    assert small_parser().allow_abbrev is False
    assert small_parser(allow_abbrev=True).allow_abbrev is True


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------


def test_package_versions():
    assert engine.VERSIONED == ("rhao-bench", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "pandas", "matplotlib")
    found = engine.package_versions()
    assert list(found) == list(engine.VERSIONED)
    assert found == {n: metadata.version(n) for n in engine.VERSIONED}
    assert engine.package_versions(("numpy", "no-such-distribution-xyz")) == {
        "numpy": metadata.version("numpy"), "no-such-distribution-xyz": "not installed"}
    assert engine.package_versions(()) == {}


class Git:
    """A scripted `subprocess.run` for git_commit: the HEAD and the porcelain status it answers."""

    def __init__(self, head="0123abc\n", status="", code=0, raises=None):
        self.head, self.status, self.code, self.raises, self.calls = head, status, code, raises, []

    def __call__(self, cmd, **kw):
        self.calls.append((cmd, kw))
        if self.raises is not None:
            raise self.raises
        out = self.head if cmd[1] == "rev-parse" else self.status
        return subprocess.CompletedProcess(cmd, self.code if cmd[1] == "rev-parse" else 0, out, "")


@pytest.mark.parametrize("answers, expected", [          # the fake is built in the test: no state kept across runs
    ({}, "0123abc"),
    ({"status": " M compare/engine.py\n"}, "0123abc-dirty"),
    ({"status": "\n  \n"}, "0123abc"),
    ({"code": 128}, "unknown"),
    ({"raises": FileNotFoundError("git")}, "unknown"),
    ({"raises": subprocess.TimeoutExpired("git", 5)}, "unknown"),
])
def test_git_commit(monkeypatch, answers, expected):
    git = Git(**answers)
    monkeypatch.setattr(engine.subprocess, "run", git)
    assert engine.git_commit() == expected
    here = Path(engine.__file__).resolve().parent
    cmd, kw = git.calls[0]
    assert cmd == ["git", "rev-parse", "HEAD"]
    assert kw == {"cwd": here, "capture_output": True, "text": True, "timeout": 5}
    if git.raises is None:
        assert git.calls[1] == (["git", "status", "--porcelain", "--", ":/ocp", ":/rhao", ":/compare",
                                 ":/pyproject.toml"], kw)


def test_git_commit_is_dirty_only_for_changes_to_the_code(tmp_path, monkeypatch):
    """In a real repository: an output under results/, a doc or a test changed leave the record clean; a
    changed or new file of a code package, or a changed pyproject.toml, make it dirty."""
    def git(*args):
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path,
                              capture_output=True, text=True, check=True).stdout.strip()

    for rel in ("ocp/a.py", "rhao/b.py", "compare/engine.py", "pyproject.toml", "docs/d.md", "tests/t.py"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x = 1\n")
    git("init", "-q")
    git("add", "-A")
    git("commit", "-q", "-m", "c")
    head = git("rev-parse", "HEAD")
    monkeypatch.setattr(engine, "__file__", str(tmp_path / "compare" / "engine.py"))
    assert engine.git_commit() == head
    (tmp_path / "results" / "out.partial").mkdir(parents=True)
    (tmp_path / "results" / "out.partial" / "run.csv").write_text("a\n")
    (tmp_path / "docs" / "d.md").write_text("changed\n")
    (tmp_path / "tests" / "t.py").write_text("changed\n")
    assert engine.git_commit() == head
    for rel, change in (("ocp/a.py", "x = 2\n"), ("rhao/new.py", "y = 1\n"), ("pyproject.toml", "[p]\n"),
                        ("compare/engine.py", "z = 0\n")):
        before = (tmp_path / rel).read_text() if (tmp_path / rel).exists() else None
        (tmp_path / rel).write_text(change)
        assert engine.git_commit() == head + "-dirty", rel
        if before is None:
            (tmp_path / rel).unlink()
        else:
            (tmp_path / rel).write_text(before)
        assert engine.git_commit() == head, rel


def test_git_commit_of_this_checkout():
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(engine.__file__).parent, capture_output=True,
                          text=True)
    got = engine.git_commit()
    if head.returncode == 0:
        assert got.removesuffix("-dirty") == head.stdout.strip()
    else:
        assert got == "unknown"


def tree(root: Path, files: dict):
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)


def test_code_hash_of_a_tiny_tree_by_hand(tmp_path, monkeypatch):
    tree(tmp_path, {
        "pka/__init__.py": b"A = 1\n", "pka/sub/b.py": b"B\n", "pka/sub/a.py": b"", "pka/notes.txt": b"skip",
        "pka/__pycache__/x.py": b"skip", "pka/.hidden/y.py": b"skip", "pka/sub/.dot.py": b"skip",
        "pkb/__init__.py": b"C\n"})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(engine, "CODE_PACKAGES", ("pkb", "pka", "no_such_package_xyz"))
    expected = hashlib.sha256(b"pkb/__init__.py\0C\n\0" + b"pka/__init__.py\0A = 1\n\0" + b"pka/sub/a.py\0\0"
                              + b"pka/sub/b.py\0B\n\0").hexdigest()
    assert engine.code_hash.__wrapped__() == expected
    (tmp_path / "pka/sub/a.py").write_bytes(b" ")
    assert engine.code_hash.__wrapped__() != expected
    (tmp_path / "pka/sub/a.py").write_bytes(b"")
    (tmp_path / "pka/sub/a.py").rename(tmp_path / "pka/sub/c.py")          # the path counts, not just the bytes
    assert engine.code_hash.__wrapped__() != expected
    for name in ("pka", "pkb"):
        sys.modules.pop(name, None)


def test_code_hash_covers_the_three_packages():
    assert engine.CODE_PACKAGES == ("ocp", "rhao", "compare")
    h = engine.code_hash()
    assert h == engine.code_hash() and len(h) == 64 and int(h, 16) >= 0
    digest = hashlib.sha256()
    for name in engine.CODE_PACKAGES:
        root = Path(engine.__file__).resolve().parent.parent / name
        for path in sorted(root.rglob("*.py")):
            rel = path.relative_to(root)
            if "__pycache__" in rel.parts or any(p.startswith(".") for p in rel.parts):
                continue
            digest.update(f"{name}/{rel.as_posix()}\0".encode() + path.read_bytes() + b"\0")
    assert h == digest.hexdigest()


def test_code_version_and_its_check(monkeypatch, tmp_path):
    now = engine.code_version()
    assert now == f"{metadata.version('rhao-bench')} sha256:{engine.code_hash()[:16]}"
    engine.check_code_version(now, "--resume X", tmp_path)
    for stored, shown in (("0.0 sha256:0000", "0.0 sha256:0000"), (None, "unknown"), ("", "unknown")):
        with pytest.raises(UsageError) as info:
            engine.check_code_version(stored, "--resume X", tmp_path / "X.partial")
        assert str(info.value) == (
            f"--resume X: the code changed since the interrupted run (code {shown}, now {now}); its finished runs "
            f"would mix two versions: delete {tmp_path / 'X.partial'} and start afresh")
    monkeypatch.setattr(engine, "code_hash", lambda: "ab" * 32)
    monkeypatch.setattr(engine, "package_versions", lambda names=engine.VERSIONED: {n: "9.9" for n in names})
    assert engine.code_version() == "9.9 sha256:abababababababab"


def test_experiment_record(monkeypatch):
    monkeypatch.setattr(engine, "git_commit", lambda: "c0ffee")
    monkeypatch.setattr(engine, "code_version", lambda: "1.2 sha256:00")
    monkeypatch.setattr(engine, "package_versions", lambda names=engine.VERSIONED: {n: f"v-{n}" for n in names})
    args = argparse.Namespace(methods=("rhao", "b1-static"), ocp="fixed", information="nominal", ocp_time_limit=5.0,
                              ocp_max_iter=7, bound=False, ocp_starts=2, ocp_gap_tol=0.1, replicas=3, jobs=3, seed=4,
                              method_time_limit=9.5)
    monkeypatch.setattr(engine, "numerics_record", lambda: {"numpy_simd": "s", "blas": "b", "machine": "m",
                                                            "replica_offset": 0})
    expected = {"methods": ["rhao", "b1-static"], "ocp": "fixed", "information": "nominal", "ocp_time_limit": 5.0,
                "ocp_max_iter": 7, "bound": False, "ocp_starts": 2, "ocp_gap_tol": 0.1, "replicas": 3,
                "method_time_limit": 9.5,
                "code_version": "1.2 sha256:00", "git_commit": "c0ffee", "version_rhao_bench": "v-rhao-bench",
                "version_numpy": "v-numpy", "version_scipy": "v-scipy", "version_casadi": "v-casadi",
                "version_cvxpy": "v-cvxpy", "version_clarabel": "v-clarabel", "version_pandas": "v-pandas",
                "version_matplotlib": "v-matplotlib", "numpy_simd": "s", "blas": "b", "machine": "m",
                "replica_offset": 0}
    rec = engine.experiment_record(args)
    assert rec == expected and list(rec) == list(expected) and type(rec["methods"]) is list
    executor = {"executor": "local", "executor_workers": 3}
    assert engine.experiment_record(args, executor) == {**expected, **executor}


def test_write_csv_reads_back_exactly(tmp_path):
    df = pd.DataFrame({"a": [1, 2, 3], "x": [0.1, 1 / 3, 1e-300], "y": [2.5e20, -0.0, float("inf")],
                       "s": ["p", "q,r", ""]}, index=[5, 9, 1])
    path = tmp_path / "t.csv"
    engine.write_csv(df, path)
    assert path.read_bytes() == (b'a,x,y,s\n1,0.10000000000000001,2.5e+20,p\n2,0.33333333333333331,-0,"q,r"\n'
                                 b'3,1e-300,inf,\n')
    back = pd.read_csv(path)
    assert back["x"].tolist() == [0.1, 1 / 3, 1e-300] and back["a"].tolist() == [1, 2, 3]
    assert back["y"].tolist() == [2.5e20, 0.0, float("inf")]


# ---------------------------------------------------------------------------------------------
# Output folders
# ---------------------------------------------------------------------------------------------


def marked(folder: Path, text=None, files=None) -> Path:
    """A folder marked as our output; `files` (name -> content) are written first and listed in the marker."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, content in (files or {}).items():
        (folder / name).write_text(content)
    listed = {name: hashlib.sha256(content.encode()).hexdigest() for name, content in (files or {}).items()}
    (folder / MARKER).write_text(json.dumps({"tool": "rhao-bench", "format": 2, "files": listed}) if text is None
                                 else text)
    return folder


def test_is_output_folder_by_its_marker(tmp_path):
    assert MARKER == ".rhao-bench-output"
    assert engine.is_output_folder(marked(tmp_path / "a"))
    assert engine.is_output_folder(marked(tmp_path / "a2", '{"tool": "rhao-bench", "format": 2, "files": {}}'))
    assert not engine.is_output_folder(marked(tmp_path / "a3", '{"tool": "rhao-bench", "format": 1}'))   # older
    assert not engine.is_output_folder(marked(tmp_path / "a4", '{"tool": "rhao-bench", "format": 2}'))   # no list
    assert not engine.is_output_folder(marked(tmp_path / "b", '{"tool": "other", "format": 2, "files": {}}'))
    assert not engine.is_output_folder(marked(tmp_path / "c", "not json"))
    assert not engine.is_output_folder(marked(tmp_path / "d", '["tool", "rhao-bench"]'))    # not an object
    assert not engine.is_output_folder(marked(tmp_path / "e", ""))
    (tmp_path / "f").mkdir()
    assert not engine.is_output_folder(tmp_path / "f")                                     # empty: not ours
    real = marked(tmp_path / "g")
    (tmp_path / "h").mkdir()
    (tmp_path / "h" / MARKER).symlink_to(real / MARKER)                                    # a link is no marker
    assert not engine.is_output_folder(tmp_path / "h")
    (tmp_path / "i" / MARKER).mkdir(parents=True)                                          # nor is a folder
    assert not engine.is_output_folder(tmp_path / "i")


def test_a_folder_of_our_file_names_without_a_marker_is_not_ours(tmp_path):
    """No guessing from names: an unmarked folder holding a report.md and a scenario.toml may be the user's."""
    mine = tmp_path / "mine"
    mine.mkdir()
    for name in ("runs.csv", "report.md", "scenario.toml", "gap.png"):
        (mine / name).write_text("x")
    assert not engine.is_output_folder(mine)
    with pytest.raises(UsageError, match="is not an output folder of this version of rhao-bench"):
        engine.check_output_folder(mine)


def test_a_marked_folder_with_files_it_does_not_list_is_refused_naming_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = marked(tmp_path / "ours", files={"runs.csv": "1", "report.md": "r"})
    engine.check_output_folder(out)                                       # as written: ours to replace
    (out / "thesis.tex").write_text("mine")
    (out / "notes").mkdir()
    (out / "report.md").write_text("r, with my notes")                  # one of ours, changed since
    with pytest.raises(UsageError) as info:
        engine.check_output_folder(out)
    assert "notes/" in str(info.value) and "thesis.tex" in str(info.value) and "report.md (changed" in str(info.value)
    assert "runs.csv" not in str(info.value) and "\n" not in str(info.value)
    (out / "report.md").unlink()
    (out / "report.md").symlink_to(out / "runs.csv")                     # a link of our name is not our file
    assert "report.md" in "".join(engine.foreign_entries(out))


def test_check_output_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    engine.check_output_folder(tmp_path / "new")
    (tmp_path / "empty").mkdir()
    engine.check_output_folder(tmp_path / "empty")
    engine.check_output_folder(marked(tmp_path / "ours"))
    (tmp_path / "file").write_text("x")
    (tmp_path / "link").symlink_to(tmp_path / "ours")
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "thesis.tex").write_text("x")
    cases = [
        (tmp_path / "file", "--out", f"--out {tmp_path / 'file'}: is not a folder; allowed a new folder or an output "
                                     "folder of rhao-bench"),
        (tmp_path / "link", "--resume", f"--resume {tmp_path / 'link'}: is not a folder; allowed a new folder or an "
                                        "output folder of rhao-bench"),
        (Path("."), "--out", "--out .: is or contains the current folder, and the output folder is replaced as a "
                             "whole; allowed a folder outside it"),
        (tmp_path.parent, "--out", f"--out {tmp_path.parent}: is or contains the current folder, and the output folder "
                                   "is replaced as a whole; allowed a folder outside it"),
    ]
    for out, option, message in cases:
        with pytest.raises(UsageError) as info:
            engine.check_output_folder(out, option)
        assert str(info.value) == message
    with pytest.raises(UsageError, match=f"{MARKER} file"):
        engine.check_output_folder(theirs)
    assert (theirs / "thesis.tex").read_text() == "x"


def test_new_output_folder(tmp_path):
    out = tmp_path / "res"
    for mask, mode in ((0o022, 0o755), (0o077, 0o700), (0o002, 0o775)):
        old = os.umask(mask)
        try:
            tmp = engine.new_output_folder(out)
        finally:
            os.umask(old)
        assert tmp.parent == tmp_path and tmp.name.startswith(".res.tmp-") and tmp.is_dir()
        assert stat.S_IMODE(tmp.stat().st_mode) == mode
        assert json.loads((tmp / MARKER).read_text()) == {"tool": "rhao-bench", "format": 2, "files": {}}
        assert engine.is_output_folder(tmp) and [p.name for p in tmp.iterdir()] == [MARKER]
    assert not out.exists()


def test_replace_folder_moves_into_place_and_replaces_only_ours(tmp_path):
    out = tmp_path / "res"
    first = engine.new_output_folder(out)
    (first / "a.csv").write_text("1")
    engine.replace_folder(first, out)
    assert not first.exists() and (out / "a.csv").read_text() == "1"
    assert json.loads((out / MARKER).read_text())["files"] == {"a.csv": hashlib.sha256(b"1").hexdigest()}
    second = engine.new_output_folder(out)
    (second / "b.csv").write_text("2")
    engine.replace_folder(second, out)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]          # no .res.old-* or .res.tmp-* left
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "data").write_text("keep")
    third = engine.new_output_folder(theirs)
    with pytest.raises(UsageError, match="is not an output folder of this version of rhao-bench"):
        engine.replace_folder(third, theirs)
    assert (theirs / "data").read_text() == "keep" and third.is_dir()


@pytest.mark.parametrize("exchange", [True, False])
def test_the_move_into_place_is_old_or_new_and_says_which(exchange, tmp_path, monkeypatch):
    """With renameat2's exchange and without it (two renames with the signals held): `in_place` tells from the
    files whether OUT is the new folder; an interrupted move never leaves OUT missing."""
    if not exchange:
        monkeypatch.setattr(engine, "exchange_folders", lambda a, b: False)
    out = tmp_path / "res"
    first = engine.OutputFolder(out)
    (first.folder / "a.csv").write_text("old")
    first.commit()
    second = engine.OutputFolder(out)
    (second.folder / "a.csv").write_text("new")
    assert not second.in_place
    second.commit()
    assert second.in_place and (out / "a.csv").read_text() == "new"
    second.discard()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]
    third = engine.OutputFolder(out)
    (third.folder / "a.csv").write_text("newer")
    real = Path.rename

    def failing(self, target):                    # the second rename fails: the old folder is put back
        if self == third.folder:
            raise OSError(28, "No space left on device")
        return real(self, target)

    monkeypatch.setattr(engine, "exchange_folders", lambda a, b: False)
    monkeypatch.setattr(Path, "rename", failing)
    with pytest.raises(OSError):
        third.commit()
    monkeypatch.setattr(Path, "rename", real)
    assert not third.in_place and (out / "a.csv").read_text() == "new"
    third.discard()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


# ---------------------------------------------------------------------------------------------
# The lock
# ---------------------------------------------------------------------------------------------


def test_a_lock_never_acquired_releases_quietly(tmp_path):
    lock = FolderLock(tmp_path)
    assert lock.fd is None and not (tmp_path / "lock").exists()
    lock.release()
    assert lock.fd is None


def test_folder_lock(tmp_path):
    (tmp_path / "lock").write_text("stale 123456789")
    assert engine.is_locked(tmp_path) is None
    assert (tmp_path / "lock").read_text() == "stale 123456789"               # looking writes nothing
    lock = FolderLock(tmp_path).acquire()
    assert lock.path == tmp_path / "lock" and FolderLock.NAME == "lock"
    assert (tmp_path / "lock").read_text() == str(os.getpid())
    assert engine.is_locked(tmp_path) == str(os.getpid())
    with pytest.raises(FolderInUse) as info:
        FolderLock(tmp_path).acquire()
    assert info.value.pid == str(os.getpid()) and isinstance(info.value, UsageError)
    assert str(info.value) == (f"{tmp_path} is in use by another compare process (PID {os.getpid()}); wait for it "
                               "to finish, or stop it first")
    assert engine.is_locked(tmp_path) == str(os.getpid())                     # the refusal did not release it
    lock.release()
    assert lock.fd is None
    lock.release()                                             # twice is fine
    assert engine.is_locked(tmp_path) is None
    again = FolderLock(tmp_path).acquire()                     # free again
    assert again.fd is not None
    again.release()


def test_a_lock_held_without_a_pid_and_a_folder_that_cannot_be_locked(tmp_path):
    lock = FolderLock(tmp_path).acquire()
    os.truncate(tmp_path / "lock", 0)
    try:
        with pytest.raises(FolderInUse) as info:
            FolderLock(tmp_path).acquire()
        assert info.value.pid == "unknown" and "(PID unknown)" in str(info.value)
        assert engine.is_locked(tmp_path) == "unknown"
    finally:
        lock.release()
    with pytest.raises(UsageError) as info:
        FolderLock(tmp_path / "missing").acquire()
    assert str(info.value) == f"{tmp_path / 'missing' / 'lock'} cannot be opened to lock the folder (No such file or " \
                              "directory)"
    with pytest.raises(UsageError, match="cannot be opened"):
        FolderLock(tmp_path).acquire(create=True)                              # a new store's lock must be new


def test_a_lock_that_is_a_link_or_a_fifo_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep")
    for kind in ("symlink", "hardlink", "fifo"):
        folder = tmp_path / kind
        folder.mkdir()
        if kind == "symlink":
            (folder / "lock").symlink_to(target)
        elif kind == "hardlink":
            os.link(target, folder / "lock")
        else:
            os.mkfifo(folder / "lock")
        with pytest.raises(UsageError) as info:
            FolderLock(folder).acquire()
        assert str(folder / "lock") in str(info.value) and not isinstance(info.value, FolderInUse)
        assert engine.is_locked(folder) is None
        assert target.read_text() == "keep", kind
        if kind == "hardlink":
            os.unlink(folder / "lock")


# ---------------------------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------------------------


def square(x):
    return x * x


def worker_state(_):
    """What `worker_init` set in a pool worker."""
    return (signal.getsignal(signal.SIGINT) == signal.SIG_IGN, signal.getsignal(signal.SIGTERM) == signal.SIG_DFL,
            signal.getsignal(signal.SIGHUP) == signal.SIG_DFL, os.getpid())


def test_backend_interface():
    b = engine.Backend()
    assert (b.submitted, b.done, b.workers, b.running()) == (0, 0, 1, 0)
    assert b.record() == {"executor": "local", "executor_workers": 1}
    with pytest.raises(NotImplementedError):
        next(iter(b.results(square, [1])))


def test_in_process_runs_in_order_and_counts():
    b = InProcess()
    assert (b.running(), b.submitted, b.done) == (0, 0, 0)
    seen = []

    def fn(t):
        seen.append((t, b.submitted, b.done, b.running()))
        return -t

    assert list(engine.execute(fn, iter([3, 1, 2]), b)) == [-3, -1, -2]
    assert seen == [(3, 1, 0, 1), (1, 2, 1, 1), (2, 3, 2, 1)]
    assert (b.submitted, b.done, b.running()) == (3, 3, 0)
    assert b.record() == {"executor": "local", "executor_workers": 1}


def test_a_local_pool_of_two_workers():
    with engine.open_executor(2, 5) as b:
        assert isinstance(b, LocalPool) and b.workers == 2
        assert b.record() == {"executor": "local", "executor_workers": 2}
        assert sorted(engine.execute(square, range(5), b)) == [0, 1, 4, 9, 16]
        assert (b.submitted, b.done, b.running()) == (5, 5, 0)
        states = list(b.results(worker_state, [0, 1, 2, 3]))
        assert (b.submitted, b.done) == (9, 9)                  # counted over both batches
    assert all(s[:3] == (True, True, True) for s in states)        # Ctrl-C ignored; SIGTERM, SIGHUP default
    assert os.getpid() not in {s[3] for s in states}


def test_open_executor_chooses_the_backend(monkeypatch):
    for jobs, tasks in ((1, None), (1, 10), (2, 1), (8, 0)):
        with engine.open_executor(jobs, tasks) as b:
            assert type(b) is InProcess, (jobs, tasks)
    pools = []
    real = LocalPool.__init__

    def spy(self, workers):
        pools.append(workers)
        real(self, workers)

    monkeypatch.setattr(LocalPool, "__init__", spy)
    for jobs, tasks in ((2, None), (4, 3), (3, 2), (2, 100)):
        with engine.open_executor(jobs, tasks) as b:
            assert type(b) is LocalPool
    assert pools == [2, 3, 2, 2]


def test_open_executor_terminates_the_workers_on_an_exception(monkeypatch):
    stopped = []
    monkeypatch.setattr(engine, "terminate", lambda pool: (stopped.append(pool), pool.shutdown(wait=True)))
    with pytest.raises(KeyboardInterrupt):
        with engine.open_executor(2, 2) as b:
            raise KeyboardInterrupt
    assert stopped == [b.pool]
    with engine.open_executor(2, 2) as b:
        list(b.results(square, [1, 2]))
    assert len(stopped) == 1
    with pytest.raises(RuntimeError):                       # shut down when the block ended
        b.pool.submit(square, 1)


def ended(pid: int) -> bool:
    """The process is gone or a zombie (the pool's own thread may reap it first, so `is_alive` is no witness)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def test_terminate_stops_every_worker():
    import time
    with engine.open_executor(2, 2) as b:
        list(b.results(square, [1, 2]))
        pids = list(b.pool._processes)
        assert len(pids) == 2 and not any(ended(p) for p in pids)
        engine.terminate(b.pool)
        deadline = time.monotonic() + 5
        while not all(ended(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert all(ended(p) for p in pids)


def test_a_pool_that_offers_terminate_workers_is_asked_to():
    calls = []

    class Pool:
        def terminate_workers(self):
            calls.append("terminate_workers")

        def shutdown(self, **kw):
            calls.append("shutdown")

    engine.terminate(Pool())
    assert calls == ["terminate_workers"]


def test_check_scheduler(monkeypatch):
    engine.check_scheduler(None, 1)
    engine.check_scheduler(None, 7)
    engine.check_scheduler("tcp://h:1", 1)
    with pytest.raises(UsageError) as info:
        engine.check_scheduler("tcp://h:1", 2)
    assert str(info.value) == "--jobs and --scheduler: allowed one of them (the cluster decides its own workers)"
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(UsageError) as info:
        engine.check_scheduler("tcp://h:1", 1)
    assert str(info.value) == "--scheduler needs Dask distributed: pip install 'rhao-bench[cluster]'"
    engine.check_scheduler(None, 1)


# ---------------------------------------------------------------------------------------------
# Progress
# ---------------------------------------------------------------------------------------------


class Scripted(engine.Backend):
    def __init__(self, submitted=0, done=0, running=0, workers=1):
        super().__init__()
        self.submitted, self.done, self._running, self.workers = submitted, done, running, workers

    def running(self):
        if isinstance(self._running, Exception):
            raise self._running
        return self._running


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def test_progress_line(monkeypatch):
    clock = Clock(100.0)
    monkeypatch.setattr(engine.time, "perf_counter", clock)
    p = Progress(10, 2, "run", lambda r: f"run {r}", stream=io.StringIO())
    assert p.line() == "[######........................] runs 2/10"           # 30 * 2 / 10 = 6
    b = Scripted(submitted=8, done=0, running=2)
    p.begin(b)
    clock.t = 112.4
    assert p.line() == "[######........................] runs 2/10 | submitted 8, running 2 | 12 s, ETA ?"
    b.done = 3                                                   # 5 of 10; 12.4 s / 3 x 5 left = 20.7 s
    assert p.line() == "[###############...............] runs 5/10 | submitted 8, running 2 | 12 s, ETA 21 s"
    p.finished(4)
    assert p.line().endswith("| 12 s, ETA 21 s | run 4")
    b._running = ConnectionError("gone")
    assert " running ? " in p.line()
    b.done = 8
    assert p.line().startswith("[" + "#" * 30 + "] runs 10/10 |") and "ETA 0 s" in p.line()
    empty = Progress(0, 0, "task", str, stream=io.StringIO())
    assert empty.line() == "[" + "#" * 30 + "] tasks 0/0"
    third = Progress(3, 1, "task", str, stream=io.StringIO())
    assert third.line() == "[##########....................] tasks 1/3"              # int(30 / 3)
    assert Progress(3, 2, "task", str).line().startswith("[" + "#" * 20 + "." * 10 + "]")


def test_progress_draws_on_its_stream(monkeypatch):
    clock = Clock(0.0)
    monkeypatch.setattr(engine.time, "perf_counter", clock)
    stream = io.StringIO()
    p = Progress(2, 0, "run", lambda r: f"done {r}", stream=stream)
    b = Scripted(submitted=2)
    p.begin(b)
    first = "\r[..............................] runs 0/2 | submitted 2, running 0 | 0 s, ETA ?"
    assert stream.getvalue() == first
    b.done = 1
    p.finished("a")
    second = "\r[###############...............] runs 1/2 | submitted 2, running 0 | 0 s, ETA 0 s | done a"
    assert stream.getvalue() == first + second
    p.stop()
    assert stream.getvalue() == first + second + "\n" and p.backend is None
    p.stop()                                                     # no second newline
    assert stream.getvalue().count("\n") == 1


def test_quiet_progress_draws_nothing():
    stream = io.StringIO()
    p = Progress(2, 0, "run", lambda r: f"done {r}", quiet=True, stream=stream)
    p.begin(Scripted())
    p.finished("a")
    assert p.last == "done a"
    p.stop()
    assert stream.getvalue() == "" and p._thread is None


def test_progress_on_a_terminal_redraws_from_a_thread():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    p = Progress(1, 0, "run", str, stream=stream, interval=0.01)
    assert p.stream is stream and p.interval == 0.01
    p.begin(Scripted(submitted=1))
    assert p._thread is not None and p._thread.daemon and p._thread.name == "progress"
    import time
    deadline = time.monotonic() + 5
    while stream.getvalue().count("\r") < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    thread = p._thread
    p.stop()
    assert not thread.is_alive() and p._thread is None
    text = stream.getvalue()
    assert text.count("\r") >= 3 and text.endswith("\033[K\n")
    chunks = text[:-1].split("\r")[1:]
    assert "\033[K" not in chunks[0]                             # drawn in `begin`, before the thread starts
    assert all(chunk.endswith("\033[K") for chunk in chunks[1:])


def test_progress_writes_to_stderr_by_default(capsys):
    p = Progress(1, 0, "run", str)
    p.begin(Scripted())
    p.stop()
    err = capsys.readouterr().err
    assert err.startswith("\r[") and err.endswith("\n")


# ---------------------------------------------------------------------------------------------
# Signals
# ---------------------------------------------------------------------------------------------


@pytest.fixture
def timers(monkeypatch):
    calls = []
    monkeypatch.setattr(engine.signal, "setitimer", lambda which, *a: calls.append((which, *a)))
    return calls


def test_signals_install_and_restore_their_handlers(timers):
    before = {s: signal.getsignal(s) for s in (*Signals.HANDLED, signal.SIGALRM)}
    assert Signals.HANDLED == (signal.SIGINT, signal.SIGTERM, signal.SIGHUP) and Signals.NUDGE == 0.05
    with Signals(in_process=False) as s:
        for sig in Signals.HANDLED:
            assert signal.getsignal(sig) == s._handle
        assert signal.getsignal(signal.SIGALRM) == s._nudge
        assert set(s.previous) == {*Signals.HANDLED, signal.SIGALRM}
    assert {sig: signal.getsignal(sig) for sig in before} == before
    assert timers == [(signal.ITIMER_REAL, 0)]                    # the timer is cleared on the way out


def test_signals_leave_an_ignored_signal_ignored(timers):
    """nohup, or a background job of a script: what the command was started ignoring stays ignored."""
    before = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with Signals(in_process=False) as s:
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            assert signal.getsignal(signal.SIGINT) == s._handle and signal.getsignal(signal.SIGTERM) == s._handle
            assert set(s.previous) == {signal.SIGINT, signal.SIGTERM, signal.SIGALRM}
            signal.raise_signal(signal.SIGHUP)
            assert s.received == []
        assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, before)


def raised(call, *args):
    """The type of what `call(*args)` raised (None if nothing): a KeyboardInterrupt never escapes a test here,
    since pytest (and mutmut) would take it for the user's Ctrl-C."""
    try:
        call(*args)
    except BaseException as exc:  # noqa: BLE001
        return type(exc)
    return None


def test_a_signal_raises_once_and_is_remembered(timers):
    with Signals(in_process=False) as s:
        assert s.word == "interrupted"
        assert raised(s.raise_if_signalled) is None               # nothing received: nothing raised
        assert raised(s._handle, signal.SIGTERM, None) is Terminated
        assert s.received == [signal.SIGTERM] and s.word == "terminated"
        assert raised(s._handle, signal.SIGINT, None) is None     # already stopping: recorded, not raised
        assert raised(s._handle, signal.SIGHUP, None) is None
        assert s.received == [signal.SIGTERM, signal.SIGINT, signal.SIGHUP] and s.word == "terminated"
        assert raised(s.raise_if_signalled) is Terminated         # the first signal decides
    assert timers == [(signal.ITIMER_REAL, 0)]                    # not in process: no nudging timer
    with Signals(in_process=False) as s:
        assert raised(s._handle, signal.SIGINT, None) is KeyboardInterrupt and s.word == "interrupted"
        assert raised(s._handle, signal.SIGTERM, None) is None
        assert raised(s.raise_if_signalled) is KeyboardInterrupt and s.word == "interrupted"
    with Signals(in_process=False) as s:
        assert raised(s._handle, signal.SIGHUP, None) is Terminated and s.word == "terminated"
    assert issubclass(Terminated, KeyboardInterrupt)


def test_in_process_a_signal_starts_the_nudging_timer(timers):
    with Signals(in_process=True) as s:
        assert raised(s._handle, signal.SIGINT, None) is KeyboardInterrupt
        assert timers == [(signal.ITIMER_REAL, 0.05, 0.05)]
        assert raised(s._handle, signal.SIGINT, None) is None     # a second signal starts no second timer
        assert len(timers) == 1
        s.stop_nudging()
        assert timers[-1] == (signal.ITIMER_REAL, 0)
    plain = Signals(in_process=True)                              # not entered: no handlers, no timer
    assert raised(plain._handle, signal.SIGINT, None) is KeyboardInterrupt
    plain.stop_nudging()
    assert len(timers) == 3


def test_the_nudge_raises_only_inside_execute(timers):
    s = Signals(in_process=True)
    s.received.append(signal.SIGTERM)
    assert raised(s._nudge, signal.SIGALRM, sys._getframe()) is None      # outside execute: nothing
    assert raised(s._nudge, signal.SIGALRM, None) is None

    class Nudging(engine.Backend):
        def results(self, fn, tasks):
            s._nudge(signal.SIGALRM, sys._getframe())
            yield 1

    assert raised(lambda: list(engine.execute(square, [1], Nudging()))) is Terminated
    nothing = Signals(in_process=True)                                      # no signal: the nudge is silent
    assert raised(nothing._nudge, signal.SIGALRM, sys._getframe()) is None


def test_signals_off_the_main_thread_leave_the_handlers_alone():
    import threading
    before = signal.getsignal(signal.SIGINT)
    seen = {}

    def body():
        with Signals(in_process=True) as s:
            seen["previous"] = dict(s.previous)

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen["previous"] == {} and signal.getsignal(signal.SIGINT) == before


# ---------------------------------------------------------------------------------------------
# The worker initialiser, called in this process with the process-wide effects replaced by recorders
# ---------------------------------------------------------------------------------------------


class Exited(Exception):
    pass


@pytest.fixture
def worker_world(monkeypatch):
    """`worker_init`'s outside world: prctl, pidfd_open, the watchdog thread, getppid and _exit recorded."""
    seen = {"prctl": [], "pidfd": [], "threads": [], "exit": []}

    class Libc:
        def prctl(self, option, sig):
            seen["prctl"].append((option, sig))

    class Thread:
        def __init__(self, **kw):
            seen["threads"].append(kw)

        def start(self):
            seen["threads"][-1]["started"] = True

    def exit_(code):
        seen["exit"].append(code)
        raise Exited(code)

    monkeypatch.setattr(engine.ctypes, "CDLL", lambda name, use_errno: seen.setdefault("cdll", (name, use_errno))
                        and Libc())
    monkeypatch.setattr(engine.os, "pidfd_open", lambda pid: seen["pidfd"].append(pid) or 99, raising=False)
    monkeypatch.setattr(engine.threading, "Thread", Thread)
    monkeypatch.setattr(engine.os, "getppid", lambda: 4242)
    monkeypatch.setattr(engine.os, "_exit", exit_)
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    yield seen
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_worker_init_ignores_ctrl_c_and_watches_its_parent(worker_world):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, lambda *a: None)      # the parent's handler, inherited by the fork
    engine.worker_init(1234)
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL and signal.getsignal(signal.SIGHUP) == signal.SIG_DFL
    assert worker_world["cdll"] == (None, True)
    assert worker_world["prctl"] == [(engine.PR_SET_PDEATHSIG, signal.SIGKILL)] and engine.PR_SET_PDEATHSIG == 1
    assert worker_world["pidfd"] == [1234]
    assert worker_world["threads"] == [{"target": engine._watch_parent, "args": (99,), "daemon": True,
                                        "name": "parent-watchdog", "started": True}]
    assert worker_world["exit"] == []


def test_worker_init_under_nohup_keeps_ignoring_a_hang_up_but_not_sigterm(worker_world):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    engine.worker_init(1234)
    assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL      # the parent's terminate still ends it


def test_worker_init_ends_a_worker_whose_parent_is_gone(worker_world, monkeypatch):
    def gone(pid):
        raise ProcessLookupError(pid)

    monkeypatch.setattr(engine.os, "pidfd_open", gone)
    with pytest.raises(Exited):
        engine.worker_init(1234)
    assert worker_world["exit"] == [1] and worker_world["threads"] == []


def test_worker_init_without_a_pidfd_still_checks_for_orphaning(worker_world, monkeypatch):
    def refused(pid):
        raise PermissionError(pid)

    monkeypatch.setattr(engine.os, "pidfd_open", refused)
    engine.worker_init(1234)                                   # no watchdog, parent alive: goes on
    assert worker_world["threads"] == [] and worker_world["exit"] == []
    monkeypatch.setattr(engine.os, "getppid", lambda: 1)       # adopted by init: the parent died already
    with pytest.raises(Exited):
        engine.worker_init(1234)
    assert worker_world["exit"] == [1]


def test_worker_init_where_prctl_is_missing(worker_world, monkeypatch):
    def no_libc(name, use_errno):
        raise OSError("no libc")

    monkeypatch.setattr(engine.ctypes, "CDLL", no_libc)
    engine.worker_init(1234)
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN and worker_world["pidfd"] == [1234]


def test_worker_init_where_the_c_library_has_no_prctl(worker_world, monkeypatch):
    class Bare:                                            # a C library without prctl (not Linux's)
        pass

    monkeypatch.setattr(engine.ctypes, "CDLL", lambda name, use_errno: Bare())
    engine.worker_init(1234)
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN and worker_world["pidfd"] == [1234]


def test_the_watchdog_kills_its_worker_once_the_parent_exits(monkeypatch):
    calls = []
    monkeypatch.setattr(engine.select, "select", lambda r, w, x: calls.append(("select", r, w, x)) or (r, [], []))
    monkeypatch.setattr(engine.os, "kill", lambda pid, sig: calls.append(("kill", pid, sig)))
    engine._watch_parent(7)
    assert calls == [("select", [7], [], []), ("kill", os.getpid(), signal.SIGKILL)]


# ---------------------------------------------------------------------------------------------
# The pool's bookkeeping
# ---------------------------------------------------------------------------------------------


class Future:
    def __init__(self, running):
        self._running = running

    def running(self):
        return self._running


def test_a_pool_counts_its_running_tasks_up_to_its_workers():
    b = LocalPool(2)
    try:
        assert b.running() == 0 and (b.submitted, b.done) == (0, 0)
        b._pending = {Future(True), Future(True), Future(True), Future(False)}
        assert b.running() == 2
        b.workers = 4
        assert b.running() == 3
        b._pending = {Future(False)}
        assert b.running() == 0
    finally:
        b.pool.shutdown()


def nap(x):
    import time
    time.sleep(0.15)
    return x


def test_closing_a_pool_cancels_what_was_not_consumed():
    with engine.open_executor(2, 16) as b:
        gen = b.results(nap, list(range(16)))
        first = next(gen)
        assert first in range(16) and b.submitted == 16 and b.done == 1
        pending = set(b._pending)
        assert len(pending) == 15
        gen.close()
    # two running and workers + 1 in the pool's queue run to the end; the rest are cancelled, never run
    assert all(f.done() for f in pending) and sum(f.cancelled() for f in pending) >= 8


def test_workers_dying_after_the_consumer_stopped_print_no_traceback(monkeypatch):
    """The race behind a SIGTERM'd sweep that printed "InvalidStateError: CANCELLED" from the pool's thread:
    the consumer stops (a signal inside `results`), then the workers die before the pool is shut down."""
    errors = []
    monkeypatch.setattr(threading, "excepthook", lambda a: errors.append(a.exc_value))
    b = LocalPool(2)
    gen = b.results(nap, list(range(12)))
    next(gen)
    gen.close()
    thread = b.pool._executor_manager_thread
    for proc in list(b.pool._processes.values()):
        proc.terminate()
    thread.join(20)
    b.pool.shutdown(wait=True)
    assert not thread.is_alive() and errors == []


def test_the_lock_file_has_the_ordinary_mode(tmp_path):
    old = os.umask(0o022)
    try:
        lock = FolderLock(tmp_path).acquire()
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "lock").stat().st_mode) == 0o644
    lock.release()


def test_progress_defaults():
    p = Progress(4, 1, "run", str)
    assert (p.total, p.before, p.unit, p.quiet, p.interval, p.backend, p.last, p._thread) == (
        4, 1, "run", False, 1.0, None, "", None)
    assert p.stream is sys.stderr


def test_terminate_does_not_wait_for_the_workers():
    calls = []

    class Proc:
        def __init__(self, name):
            self.name = name

        def terminate(self):
            calls.append(("terminate", self.name))

    class OldPool:                                     # Python < 3.14: no terminate_workers
        _processes = {1: Proc("a"), 2: Proc("b")}

        def shutdown(self, **kw):
            calls.append(("shutdown", kw))

    engine.terminate(OldPool())
    assert calls == [("terminate", "a"), ("terminate", "b"), ("shutdown", {"wait": False, "cancel_futures": True})]
    calls.clear()
    OldPool._processes = None                          # already shut down
    engine.terminate(OldPool())
    assert calls == [("shutdown", {"wait": False, "cancel_futures": True})]
    calls.clear()
    del OldPool._processes                             # an executor without the attribute at all
    engine.terminate(OldPool())
    assert calls == [("shutdown", {"wait": False, "cancel_futures": True})]


def test_progress_closes_its_line_with_a_flush():
    class Stream(io.StringIO):
        def __init__(self):
            super().__init__()
            self.log = []

        def write(self, s):
            self.log.append(("write", s))
            return super().write(s)

        def flush(self):
            self.log.append(("flush",))

    stream = Stream()
    p = Progress(1, 0, "run", str, stream=stream)
    p.begin(Scripted())
    assert stream.log[-1] == ("flush",)
    p.stop()
    assert stream.log[-2:] == [("write", "\n"), ("flush",)]


def test_an_old_output_that_cannot_be_fully_removed_does_not_fail_the_replacement(tmp_path, stuck):
    out = tmp_path / "res"
    first = engine.new_output_folder(out)
    (first / "stuck.csv").write_text("old")
    engine.replace_folder(first, out)
    second = engine.new_output_folder(out)
    (second / "new.csv").write_text("new")
    engine.replace_folder(second, out)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "new.csv"]
    left = [p for p in tmp_path.iterdir() if p.name != "res"]
    assert len(left) == 1 and left[0].name.startswith(".res.")                     # beside it, not elsewhere
    assert [p.read_text() for p in left[0].rglob("stuck.csv")] == ["old"]


def test_replacing_does_not_use_the_system_temporary_folder(tmp_path, monkeypatch):
    """The old output is moved aside within its own parent (a rename never crosses filesystems), so an
    unusable $TMPDIR does not matter."""
    monkeypatch.setattr(engine.tempfile, "tempdir", str(tmp_path / "no-such-tmpdir"))
    out = tmp_path / "res"
    engine.replace_folder(engine.new_output_folder(out), out)
    tmp = engine.new_output_folder(out)
    (tmp / "b.csv").write_text("2")
    engine.replace_folder(tmp, out)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_a_lock_owner_that_is_not_text(tmp_path):
    lock = FolderLock(tmp_path).acquire()
    (tmp_path / "lock").write_bytes(b"12\xff\n")
    try:
        with pytest.raises(FolderInUse) as info:
            FolderLock(tmp_path).acquire()
        assert info.value.pid == "12\ufffd"
    finally:
        lock.release()


def test_progress_on_a_stream_without_isatty():
    class Bare:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    stream = Bare()
    p = Progress(1, 0, "run", str, stream=stream)
    p.begin(Scripted())
    assert p._thread is None and stream.text.startswith("\r[")
    p.stop()
    assert stream.text.endswith("\n")
