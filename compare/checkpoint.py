"""The partial folder of a running comparison: its settings and every finished run, so it can be resumed.

While `compare --out DIR` runs, ``DIR.partial/`` (a sibling of DIR) holds

* ``task.toml``: the resolved scenario (every field) and the experiment settings: seed, runs, horizon,
  methods, OCP choice, information pattern, OCP limits, the bound switch, the command line and the git commit;
* ``runs/run-00007.pkl``: the rows of each finished run (a pickled `RunResult`), written to a temporary
  name and renamed, so a file that exists is complete.

DIR itself is written only when every run has finished (`compare.cli`); the partial folder is then
removed.  After an interruption, ``compare --resume DIR`` re-reads ``task.toml``, skips the runs that
have a file and computes the rest; a run is a pure function of the task, so the CSVs are the same
bytes as those of an uninterrupted run.  The pickles are our own files, read back only from the folder
the user names.
"""

from __future__ import annotations

import os
import pickle
import tomllib
from dataclasses import dataclass
from pathlib import Path

from ocp import Scenario, ScenarioError
from ocp.scenario import scenario_from_dict, scenario_to_dict

from . import tomlio
from .experiment import RunResult

SUFFIX = ".partial"
FORMAT = 2
SETTINGS = ("seed", "methods", "ocp", "information", "ocp_time_limit", "ocp_max_iter", "bound",  # and the scenario
            "ocp_starts")


def partial_folder(out: Path) -> Path:
    """Where the finished runs of a comparison into `out` are kept until it completes."""
    return out.with_name(out.name + SUFFIX)


def output_folder(path: Path) -> Path:
    """The output folder a ``--resume`` argument names: DIR itself, or DIR.partial."""
    return path.with_name(path.name[: -len(SUFFIX)]) if path.name.endswith(SUFFIX) else path


@dataclass
class Stored:
    """What ``task.toml`` holds."""
    scenario: Scenario
    settings: dict          # the keys of SETTINGS
    command: str
    git_commit: str


def create(folder: Path, sc: Scenario, settings: dict, command: str, git_commit: str) -> None:
    """Make the partial folder (it must not exist) with its ``task.toml`` and an empty ``runs/``."""
    folder.mkdir()
    (folder / "runs").mkdir()
    doc = scenario_to_dict(sc)
    doc["compare"] = {"format": FORMAT, "command": command, "git_commit": git_commit,
                      **{k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}}
    atomic_write(folder / "task.toml", tomlio.dumps(doc).encode())


def load(folder: Path) -> Stored:
    """Read ``task.toml`` back; a missing or damaged file raises `ScenarioError` (one line)."""
    path = folder / "task.toml"
    try:
        doc = tomllib.loads(path.read_text())
        meta = doc.pop("compare")
        if meta.get("format") != FORMAT:
            raise ScenarioError(f"{path}: written by another version of compare (format {meta.get('format')})")
        settings = {k: tuple(meta[k]) if isinstance(meta[k], list) else meta[k] for k in SETTINGS}
        return Stored(scenario_from_dict(doc), settings, meta["command"], meta["git_commit"])
    except (OSError, tomllib.TOMLDecodeError, KeyError) as exc:
        raise ScenarioError(f"{path} cannot be read ({type(exc).__name__}: {exc}); the partial folder is "
                            "damaged: delete it and start afresh") from None


def _run_file(folder: Path, run: int) -> Path:
    return folder / "runs" / f"run-{run:05d}.pkl"


def save_run(folder: Path, result: RunResult, elapsed: float) -> None:
    """Checkpoint one finished run (atomically) with the wall time spent so far, s."""
    atomic_write(_run_file(folder, result.run),
                  pickle.dumps({"result": result, "elapsed": elapsed}, protocol=pickle.HIGHEST_PROTOCOL))


def load_runs(folder: Path, runs: range) -> tuple[dict[int, RunResult], float, list[int]]:
    """The finished runs among `runs`, the wall time spent on them so far (s), and the unreadable ones."""
    done, elapsed, damaged = {}, 0.0, []
    for r in runs:
        path = _run_file(folder, r)
        if not path.exists():
            continue
        try:
            payload = pickle.loads(path.read_bytes())
            result = payload["result"]
            if not isinstance(result, RunResult) or result.run != r:
                raise ValueError("not this run's rows")
        except Exception:                          # damaged: recompute the run
            damaged.append(r)
            continue
        done[r] = result
        elapsed = max(elapsed, float(payload.get("elapsed", 0.0)))
    return done, elapsed, damaged


def atomic_write(path: Path, data: bytes) -> None:
    """Write `data` to a temporary sibling and rename it into place: a file that exists is complete."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)
