"""`compare.provenance`: the records written beside the outputs (package versions, the git commit, the code hash of
a tiny package tree hashed by hand, the code-version check, the experiment record)."""

import hashlib
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from compare import provenance
from compare.errors import UsageError
from compare.settings import Settings

# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------


def test_package_versions():
    assert provenance.VERSIONED == ("rhao-bench", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "pandas",
                                    "matplotlib")
    found = provenance.package_versions()
    assert list(found) == list(provenance.VERSIONED)
    assert found == {n: metadata.version(n) for n in provenance.VERSIONED}
    assert provenance.package_versions(("numpy", "no-such-distribution-xyz")) == {
        "numpy": metadata.version("numpy"), "no-such-distribution-xyz": "not installed"}
    assert provenance.package_versions(()) == {}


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
    monkeypatch.setattr(provenance.subprocess, "run", git)
    assert provenance.git_commit() == expected
    here = Path(provenance.__file__).resolve().parent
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
    monkeypatch.setattr(provenance, "__file__", str(tmp_path / "compare" / "provenance.py"))
    assert provenance.git_commit() == head
    (tmp_path / "results" / "out.partial").mkdir(parents=True)
    (tmp_path / "results" / "out.partial" / "run.csv").write_text("a\n")
    (tmp_path / "docs" / "d.md").write_text("changed\n")
    (tmp_path / "tests" / "t.py").write_text("changed\n")
    assert provenance.git_commit() == head
    for rel, change in (("ocp/a.py", "x = 2\n"), ("rhao/new.py", "y = 1\n"), ("pyproject.toml", "[p]\n"),
                        ("compare/engine.py", "z = 0\n")):
        before = (tmp_path / rel).read_text() if (tmp_path / rel).exists() else None
        (tmp_path / rel).write_text(change)
        assert provenance.git_commit() == head + "-dirty", rel
        if before is None:
            (tmp_path / rel).unlink()
        else:
            (tmp_path / rel).write_text(before)
        assert provenance.git_commit() == head, rel


def test_git_commit_of_this_checkout():
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(provenance.__file__).parent, capture_output=True,
                          text=True)
    got = provenance.git_commit()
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
    monkeypatch.setattr(provenance, "CODE_PACKAGES", ("pkb", "pka", "no_such_package_xyz"))
    expected = hashlib.sha256(b"pkb/__init__.py\0C\n\0" + b"pka/__init__.py\0A = 1\n\0" + b"pka/sub/a.py\0\0"
                              + b"pka/sub/b.py\0B\n\0").hexdigest()
    assert provenance.code_hash.__wrapped__() == expected
    (tmp_path / "pka/sub/a.py").write_bytes(b" ")
    assert provenance.code_hash.__wrapped__() != expected
    (tmp_path / "pka/sub/a.py").write_bytes(b"")
    (tmp_path / "pka/sub/a.py").rename(tmp_path / "pka/sub/c.py")          # the path counts, not just the bytes
    assert provenance.code_hash.__wrapped__() != expected
    for name in ("pka", "pkb"):
        sys.modules.pop(name, None)


def test_code_hash_covers_the_three_packages():
    assert provenance.CODE_PACKAGES == ("ocp", "rhao", "compare")
    h = provenance.code_hash()
    assert h == provenance.code_hash() and len(h) == 64 and int(h, 16) >= 0
    digest = hashlib.sha256()
    for name in provenance.CODE_PACKAGES:
        root = Path(provenance.__file__).resolve().parent.parent / name
        for path in sorted(root.rglob("*.py")):
            rel = path.relative_to(root)
            if "__pycache__" in rel.parts or any(p.startswith(".") for p in rel.parts):
                continue
            digest.update(f"{name}/{rel.as_posix()}\0".encode() + path.read_bytes() + b"\0")
    assert h == digest.hexdigest()


def test_code_version_and_its_check(monkeypatch, tmp_path):
    now = provenance.code_version()
    assert now == f"{metadata.version('rhao-bench')} sha256:{provenance.code_hash()[:16]}"
    provenance.check_code_version(now, "--resume X", tmp_path)
    for stored, shown in (("0.0 sha256:0000", "0.0 sha256:0000"), (None, "unknown"), ("", "unknown")):
        with pytest.raises(UsageError) as info:
            provenance.check_code_version(stored, "--resume X", tmp_path / "X.partial")
        assert str(info.value) == (
            f"--resume X: the code changed since the interrupted run (code {shown}, now {now}); its finished runs "
            f"would mix two versions: delete {tmp_path / 'X.partial'} and start afresh")
    monkeypatch.setattr(provenance, "code_hash", lambda: "ab" * 32)
    monkeypatch.setattr(provenance, "package_versions", lambda names=provenance.VERSIONED: {n: "9.9" for n in names})
    assert provenance.code_version() == "9.9 sha256:abababababababab"


def test_experiment_record(monkeypatch):
    monkeypatch.setattr(provenance, "git_commit", lambda: "c0ffee")
    monkeypatch.setattr(provenance, "code_version", lambda: "1.2 sha256:00")
    monkeypatch.setattr(provenance, "package_versions", lambda names=provenance.VERSIONED: {n: f"v-{n}" for n in names})
    args = Settings(methods=("rhao", "b1-static"), ocp="fixed", information="nominal", ocp_time_limit=5.0,
                    ocp_max_iter=7, bound=False, ocp_starts=2, ocp_gap_tol=0.1, replicas=3, seed=4,
                    method_time_limit=9.5)
    monkeypatch.setattr(provenance, "numerics_record", lambda: {"numpy_simd": "s", "blas": "b", "machine": "m",
                                                            "replica_offset": 0})
    expected = {"seed": 4, "methods": ["rhao", "b1-static"], "ocp": "fixed", "information": "nominal",
                "ocp_time_limit": 5.0, "ocp_max_iter": 7, "ocp_starts": 2, "ocp_gap_tol": 0.1,
                "method_time_limit": 9.5, "replicas": 3, "bound": False,
                "code_version": "1.2 sha256:00", "git_commit": "c0ffee", "version_rhao_bench": "v-rhao-bench",
                "version_numpy": "v-numpy", "version_scipy": "v-scipy", "version_casadi": "v-casadi",
                "version_cvxpy": "v-cvxpy", "version_clarabel": "v-clarabel", "version_pandas": "v-pandas",
                "version_matplotlib": "v-matplotlib", "numpy_simd": "s", "blas": "b", "machine": "m",
                "replica_offset": 0}
    rec = provenance.experiment_record(args)
    assert rec == expected and list(rec) == list(expected) and type(rec["methods"]) is list
    executor = {"executor": "local", "executor_workers": 3}
    assert provenance.experiment_record(args, executor) == {**expected, **executor}
