"""Study 4: `compare` end to end, with `--jobs 1` and `--jobs 2`.

`python -m benchmarks --only compare [--quick]` runs the real command line in a subprocess per setting
(default scenario, T = 60, 10 runs; quick: T = 10, 2 runs), into a temporary folder, and reports the
wall time, the peak resident memory of the largest process so far (getrusage of the children, a
running maximum over the settings), and whether the CSV outputs of the two
settings are byte-identical (timing.csv, which holds wall times, excepted).
"""

from __future__ import annotations

import filecmp
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from compare.schema import FILES

from .common import show, write

OUTPUTS = tuple(f"{t}.csv" for t in FILES if t != "timing")


def _compare(args: list[str], out: Path) -> tuple[float, float]:
    """(wall time s, peak RSS MB of the largest child) of one `compare` run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "compare", *args, "--out", str(out), "--quiet"], check=True)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return wall, max(peak, before) / 1024


def study(horizon: int, runs: int) -> pd.DataFrame:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folders = {}
        for jobs in (1, 2):
            folders[jobs] = Path(tmp) / f"jobs{jobs}"
            wall, rss = _compare(["--horizon", str(horizon), "--runs", str(runs), "--jobs", str(jobs)], folders[jobs])
            rows.append({"horizon": horizon, "runs": runs, "jobs": jobs, "wall_s": wall, "s_per_run": wall / runs,
                         "peak_rss_mb": rss})
        same = all(filecmp.cmp(folders[1] / f, folders[2] / f, shallow=False) for f in OUTPUTS)
    df = pd.DataFrame(rows)
    df["speed_up"] = df["wall_s"].iloc[0] / df["wall_s"]
    df["identical_outputs"] = same
    return df


def main(quick: bool) -> pd.DataFrame:
    df = study(10, 2) if quick else study(60, 10)
    write("compare_e2e", df)
    show("Study 4, compare end to end (all methods and the three OCP references)", df)
    return df
