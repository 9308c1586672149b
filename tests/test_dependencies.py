"""The test extra is complete: every third-party module a test imports is a dependency of the project or of
its ``test`` extra, so a missing one is an ImportError at collection (an error), never a silent skip; and no
test skips on an import of the project's own packages (a broken import must fail)."""

import ast
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OURS = {"ocp", "rhao", "compare", "tests"} | {p.stem for p in (ROOT / "tests").glob("*.py")}   # and test helpers
# import name -> distribution name, where they differ
DISTRIBUTION = {"distributed": "dask"}


def _requirement_names(specs):
    names = set()
    for spec in specs:
        name = spec.split(";")[0]
        for sep in "<>=![ ~":
            name = name.split(sep)[0]
        names.add(name.strip().lower())
    return names


def _guarded(tree) -> set[int]:
    """Imports inside ``try: ... except ImportError`` (an optional module whose absence the test exercises)."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(isinstance(h.type, ast.Name) and h.type.id in (
                "ImportError", "ModuleNotFoundError") for h in node.handlers):
            ids |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return ids


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    guarded = _guarded(tree)
    found = set()
    for node in ast.walk(tree):
        if id(node) in guarded:
            continue
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found


def _importorskips(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    return [node.args[0].value for node in ast.walk(tree)
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "importorskip"
            and node.args and isinstance(node.args[0], ast.Constant)]


def test_every_module_the_tests_import_is_declared():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = _requirement_names(project["dependencies"]) | _requirement_names(
        project["optional-dependencies"]["test"])
    missing = {}
    for path in sorted((ROOT / "tests").glob("*.py")):
        for module in _imports(path) - OURS - set(sys.stdlib_module_names):
            if DISTRIBUTION.get(module, module).lower() not in declared:
                missing.setdefault(module, []).append(path.name)
    assert not missing, f"imported by tests but in neither the dependencies nor the test extra: {missing}"


def test_no_test_skips_on_the_projects_own_modules():
    own = {path.name: [m for m in _importorskips(path) if m.split(".")[0] in OURS]
           for path in sorted((ROOT / "tests").glob("*.py"))}
    assert not {k: v for k, v in own.items() if v}
