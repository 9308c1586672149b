"""What a result was computed with, recorded beside every output and checkpoint: the package versions, the
arithmetic (SIMD, BLAS), the git commit, the code version (a content hash of the source, which ``--resume``
checks, `check_code_version`) and the source hash of each plug-in method (`plugin_sources`)."""

from __future__ import annotations

import functools
import hashlib
import importlib.machinery
import importlib.util
import subprocess
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import UsageError

if TYPE_CHECKING:
    from .settings import Settings

VERSIONED = ("rhao-bench", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "pandas", "matplotlib")


def package_versions(names=VERSIONED) -> dict[str, str]:
    """Installed version of each named distribution ("not installed" where absent)."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def numerics_record() -> dict[str, str]:
    """The arithmetic this process computes with, which decides the last bits of every number: numpy's SIMD
    extensions in use (its baseline and the dispatch targets this CPU enables, less any switched off with
    NPY_DISABLE_CPU_FEATURES), each loaded BLAS with its kernel set (OpenBLAS picks one per CPU, or
    OPENBLAS_CORETYPE), the machine, and the replica offset of every closed loop (`rhao.simulate.replica_offset`)."""
    import platform

    import threadpoolctl

    try:
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
        simd = ", ".join(f for f in [*__cpu_baseline__, *__cpu_dispatch__] if __cpu_features__.get(f)) or "none"
    except ImportError:                          # another numpy layout: say so rather than guess
        simd = "unknown"
    blas = "; ".join(f"{Path(i['filepath']).parent.name.removesuffix('.libs')}: {i['internal_api']} {i['version']} "
                     f"{i.get('architecture') or ''}".strip()
                     for i in threadpoolctl.threadpool_info() if i.get("user_api") == "blas") or "none found"
    from rhao.simulate import replica_offset

    return {"numpy_simd": simd, "blas": blas, "machine": f"{platform.machine()} {platform.system()}",
            "replica_offset": replica_offset()}


# what a result depends on: the packages' code and the project file (`:/` = from the top of the checkout)
_CODE_PATHS = [":/ocp", ":/rhao", ":/compare", ":/pyproject.toml"]


def git_commit() -> str:
    """The commit of this checkout, ``-dirty`` if its code (ocp, rhao, compare, pyproject.toml) has uncommitted
    changes or new files, or ``unknown``.  Outputs, docs and tests do not count: a comparison writing into a
    checkout's ``results/`` (its partial folder, its temporary output) does not make its own record dirty."""
    try:
        here = Path(__file__).resolve().parent
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--", *_CODE_PATHS], cwd=here, capture_output=True,
                               text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "") if rev.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


CODE_PACKAGES = ("ocp", "rhao", "compare")


@functools.cache
def code_hash() -> str:
    """sha256 of the Python source of the imported packages `CODE_PACKAGES` (relative paths and bytes).

    Computed once per process, so it names the code this process imported; the same on every machine
    that has the same files installed, with or without git."""
    digest = hashlib.sha256()
    for name in CODE_PACKAGES:
        spec = importlib.util.find_spec(name)
        roots = list(spec.submodule_search_locations or []) if spec is not None else []
        for root in map(Path, roots):
            for path in sorted(root.rglob("*.py")):
                rel = path.relative_to(root)
                if any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
                    continue
                digest.update(f"{name}/{rel.as_posix()}\0".encode())
                digest.update(path.read_bytes())
                digest.update(b"\0")
    return digest.hexdigest()


def code_version() -> str:
    """The code a run's results depend on: the rhao-bench version and the content hash of its source,
    e.g. ``0.1.0 sha256:3f5a...`` (16 hex digits).  ``--resume`` refuses a checkpoint of another."""
    return f"{package_versions(('rhao-bench',))['rhao-bench']} sha256:{code_hash()[:16]}"


def _plugin_digest(module: str) -> str | None:
    """sha256 of the source files importing `module` executes: the ``__init__.py`` of each package above it and
    the module's own file, found without importing anything; None if it cannot be found."""
    digest = hashlib.sha256()
    path: list[str] | None = None
    parts = module.split(".")
    for i in range(len(parts)):
        name = ".".join(parts[: i + 1])
        try:
            spec = importlib.util.find_spec(name) if i == 0 else importlib.machinery.PathFinder.find_spec(name, path)
        except (ImportError, ValueError):
            return None
        if spec is None:
            return None
        origin = Path(spec.origin) if spec.origin and spec.has_location else None
        digest.update(f"{name}\0".encode())
        if origin is not None and origin.is_file():
            digest.update(origin.read_bytes())
        digest.update(b"\0")
        path = list(spec.submodule_search_locations or [])
        if i < len(parts) - 1 and not path:
            return None
    return digest.hexdigest()


def plugin_sources(methods: Iterable[str]) -> list[str]:
    """``module=sha256`` of the source of each ``module:Class`` plug-in among `methods` (`_plugin_digest`),
    found without importing it; a module that cannot be found is left out.  Recorded in the task file and in
    ``scenario.toml`` beside `code_version`: a resume (or a rerun from ``--config``) imports a plug-in only if its
    source is still the recorded one.  Modules the plug-in itself imports are not covered."""
    out = []
    for module in dict.fromkeys(m.partition(":")[0] for m in methods if ":" in m):
        digest = _plugin_digest(module)
        if digest is not None:
            out.append(f"{module}={digest}")
    return out


def check_code_version(stored: str | None, resume: str, partial: Path) -> None:
    """`UsageError` unless the code that wrote the checkpoint in `partial` is the code running now."""
    now = code_version()
    if stored != now:
        raise UsageError(f"{resume}: the code changed since the interrupted run (code {stored or 'unknown'}, now "
                         f"{now}); its finished runs would mix two versions: delete {partial} and start afresh")


def experiment_record(settings: Settings, executor: dict | None = None) -> dict:
    """The settings (`compare.settings.Settings.record`), code version, git commit and package versions written
    beside every comparison's or sweep's outputs, and the executor that ran them (`Backend.record`), if given."""
    return {**settings.record(), "code_version": code_version(),
            **({"plugin_sources": plugins} if (plugins := plugin_sources(settings.methods)) else {}),
            "git_commit": git_commit(),
            **{f"version_{k.replace('-', '_')}": v for k, v in package_versions().items()}, **numerics_record(),
            **(executor or {})}
