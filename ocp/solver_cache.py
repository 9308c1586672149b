"""Disk cache of built whole-horizon NLPs (`ocp.transcription.WholeHorizonOCP`).

Building the NLP is mostly CasADi generating the exact Hessian of the Lagrangian (3.8 s at T = 60, 17 s
at T = 240, see docs/benchmarks.md), and it used to be repeated in every process and for every mode.
An entry holds what the build produces: the NLP function (x, p) -> (f, g), its gradient, constraint
Jacobian and Hessian-of-the-Lagrangian functions exactly as `casadi.nlpsol` generated them, the scored
objective, and the constraint bounds and kinds.  `WholeHorizonOCP` then creates its Ipopt solver from
them (with its own Ipopt options and iteration callback), which takes a fraction of a second, and the
solves are bit for bit those of a fresh build (tested).

Where: ``$XDG_CACHE_HOME/rhao-bench/nlp`` (``~/.cache/rhao-bench/nlp`` when XDG_CACHE_HOME is unset or
not an absolute path), one file ``nlp-<sha256>.npz`` per entry.  Clearing it is deleting that folder
(`clear` does it, removing only files of this cache).

The key (`key_material`) is everything the built functions depend on:

* every scenario field but ``runs`` (the number of Monte-Carlo realisations, which no NLP reads).  The
  scenario's numbers are folded into the NLP as constants (only the target path, a fixed admission
  schedule, and optionally the initial state and covariance scale are parameters), so two scenarios
  that differ in any number get different entries;
* the horizon T and the admission mode;
* every `OCPOptions` field that shapes the functions or the bounds (all but the Ipopt settings of
  `SOLVE_ONLY_OPTIONS`, which are applied when the solver is created from the entry);
* the CasADi and numpy versions, and a SHA-256 of the source of every module of the ``ocp`` package,
  so that a code change invalidates every entry.

The stored key text is compared on load as well, so a hash collision cannot return another NLP.
Writers are safe against each other: each writes a temporary file in the cache folder and renames it
into place (`os.replace`, atomic on one file system).  An entry that cannot be read (truncated,
corrupt, from another format) counts as a miss and is rebuilt and overwritten; a cache folder that
cannot be written is skipped.  The folder is kept under `MAX_BYTES` by deleting the least recently
used entries after each write.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import re
import tempfile
import time
import zlib
from pathlib import Path

import casadi as ca
import numpy as np

FORMAT = 1
MAX_BYTES = int(os.environ.get("RHAO_BENCH_CACHE_MAX_MB", "2000")) * 2 ** 20
# `OCPOptions` fields that only set Ipopt or the solve loop, never the NLP's functions or bounds
SOLVE_ONLY_OPTIONS = frozenset({"tol", "constr_viol_tol", "acceptable_constr_viol_tol", "max_iter", "max_wall_time",
                                "trust_radius", "mu_init", "bound_push", "admission_snap", "jit", "print_level",
                                "linear_solver", "ipopt"})
_ENTRY = re.compile(r"nlp-[0-9a-f]{64}\.npz")
_TEMP_PREFIX = ".tmp-nlp-"
_STALE_TEMP_S = 24 * 3600.0


_ENABLED = [True]


@contextlib.contextmanager
def enabled(on: bool):
    """Within the block, use the cache (``on``) or neither read nor write it, whatever `OCPOptions.cache`
    says (how ``compare --no-cache`` reaches every NLP its task builds, in whichever process)."""
    before = _ENABLED[0]
    _ENABLED[0] = bool(on)
    try:
        yield
    finally:
        _ENABLED[0] = before


def is_enabled() -> bool:
    """False inside ``enabled(False)``."""
    return _ENABLED[0]


def cache_dir() -> Path:
    """The folder of the NLP cache: ``$XDG_CACHE_HOME/rhao-bench/nlp`` or ``~/.cache/rhao-bench/nlp``."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    root = Path(base) if base and os.path.isabs(base) else Path.home() / ".cache"
    return root / "rhao-bench" / "nlp"


def _source_hash() -> str:
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def key_material(sc, horizon: int, mode: str, options) -> str:
    """The text an entry is keyed by (canonical JSON; floats by repr, so exact)."""
    from .scenario import scenario_to_dict

    scenario = scenario_to_dict(sc)
    scenario.pop("runs", None)
    opts = {k: v for k, v in dataclasses.asdict(options).items() if k not in SOLVE_ONLY_OPTIONS}
    doc = {"format": FORMAT, "scenario": scenario, "horizon": int(horizon), "mode": mode, "options": opts,
           "casadi": ca.__version__, "numpy": np.__version__, "source": _source_hash()}
    return json.dumps(doc, sort_keys=True, default=repr)


def entry_path(material: str) -> Path:
    return cache_dir() / f"nlp-{hashlib.sha256(material.encode()).hexdigest()}.npz"


def load(material: str) -> tuple[dict[str, ca.Function], dict[str, np.ndarray]] | None:
    """(functions, arrays) of the entry keyed by `material`, or None if there is none or it cannot be read."""
    path = entry_path(material)
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["material"]) != material:
                return None
            names = [str(n) for n in data["function_names"]]
            functions = {n: ca.Function.deserialize(zlib.decompress(data[f"function_{n}"].tobytes()).decode())
                         for n in names}
            arrays = {k[len("array_"):]: data[k] for k in data.files if k.startswith("array_")}
        os.utime(path)                                       # least recently used goes first (`_evict`)
    except Exception:                                        # missing, truncated, corrupt, unreadable: a miss
        return None
    return functions, arrays


def store(material: str, functions: dict[str, ca.Function], arrays: dict[str, np.ndarray]) -> Path | None:
    """Write an entry (temporary file + atomic rename); its path, or None where it could not be written
    (never raises: the cache is an optimisation)."""
    folder = cache_dir()
    tmp = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        payload = {"material": np.array(material), "function_names": np.array(list(functions))}
        for name, f in functions.items():
            payload[f"function_{name}"] = np.frombuffer(zlib.compress(f.serialize().encode(), 1), dtype=np.uint8)
        payload |= {f"array_{k}": np.asarray(v) for k, v in arrays.items()}
        fd, tmp = tempfile.mkstemp(prefix=_TEMP_PREFIX, suffix=".npz", dir=folder)
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **payload)
        path = entry_path(material)
        os.replace(tmp, path)
        tmp = None
    except Exception:                     # a full disk, a read-only folder, a function CasADi cannot serialise
        return None
    finally:
        if tmp is not None:
            with _quiet():
                os.unlink(tmp)
    _evict(folder, keep=path)
    return path


def _evict(folder: Path, keep: Path) -> None:
    """Delete the least recently used entries while the folder holds more than `MAX_BYTES` (never `keep`),
    and temporary files of writers that died more than a day ago."""
    now = time.time()
    entries = []
    with _quiet():
        for p in folder.iterdir():
            st = p.stat()
            if _ENTRY.fullmatch(p.name):
                entries.append((st.st_mtime, st.st_size, p))
            elif p.name.startswith(_TEMP_PREFIX) and now - st.st_mtime > _STALE_TEMP_S:
                p.unlink()
    total = sum(size for _, size, _ in entries)
    for _, size, p in sorted(entries, key=lambda e: e[0]):
        if total <= MAX_BYTES:
            break
        if p != keep:
            with _quiet():
                p.unlink()
                total -= size


def clear() -> int:
    """Delete every entry (and temporary file) of the cache; the number of files removed."""
    folder, removed = cache_dir(), 0
    if folder.is_dir():
        for p in folder.iterdir():
            if _ENTRY.fullmatch(p.name) or p.name.startswith(_TEMP_PREFIX):
                with _quiet():
                    p.unlink()
                    removed += 1
    return removed


class _quiet:
    """Context manager ignoring OSError (a file another process removed first, a read-only folder)."""

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        return kind is not None and issubclass(kind, OSError)


if __name__ == "__main__":                                  # python -m ocp.solver_cache [--clear]
    import sys

    if sys.argv[1:] == ["--clear"]:
        print(f"removed {clear()} files from {cache_dir()}")
    elif sys.argv[1:]:
        print("usage: python -m ocp.solver_cache [--clear]", file=sys.stderr)
        sys.exit(2)
    else:
        entries = [p for p in cache_dir().glob("nlp-*.npz") if _ENTRY.fullmatch(p.name)]
        size = sum(p.stat().st_size for p in entries)
        print(f"{cache_dir()}: {len(entries)} entries, {size / 2 ** 20:.1f} MB (limit {MAX_BYTES / 2 ** 20:.0f} MB)")
