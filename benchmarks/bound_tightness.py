"""Study 5d, how tight the certified bound is, and what the support cuts buy.

`python -m benchmarks --only bound-tight [--quick]` computes `ocp.lower_bound` (seed 0, T = 60, the default
scenario with N = 2, 3, 4, 6 MUAVs, runs 0-2; quick: N = 3, run 0) without the support-function cuts of the
first slots (`support_slots=0`), with the default ones (`ocp.bound.SUPPORT_SLOTS` slots,
`ocp.bound.SUPPORT_DIRECTIONS` directions) and with a deeper setting (DEEP directions), and sets each against the run's
reference, the best feasible whole-horizon plan of the committed sweep (`results/sweep-n/ocp-both/sweep.csv`,
the same realisations; the reference is a plan found, not the optimum, so the bracket reference / bound - 1 is
an upper bound on how far the bound is from the optimum).  Per row: the three bounds and their statuses and
brackets, the fraction of the bracket the default cuts close, and the wall seconds of each bound (cuts,
assembly, solves and verification).
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from ocp import Scenario, draw_realisation, lower_bound
from ocp.bound import SUPPORT_DIRECTIONS, SUPPORT_SLOTS

from .common import show, write

DEEP = 800                    # support directions of the deeper setting
SWEEP = Path(__file__).resolve().parents[1] / "results" / "sweep-n" / "ocp-both" / "sweep.csv"


def _references() -> dict[tuple[int, int], float]:
    """(N, run) -> the run's reference mean rho in the committed sweep."""
    rows = pd.read_csv(SWEEP)
    rows = rows[rows["replica"] == 0]
    out = {}
    for (n, run), g in rows.groupby(["fleet.n_muav", "run"]):
        name = g["reference"].iloc[0]
        if isinstance(name, str) and name:
            out[(int(n), int(run))] = float(g.loc[g["method"] == name, "mean_rho"].iloc[0])
    return out


def main(quick: bool) -> pd.DataFrame:
    refs = _references()
    cases = [(3, 0)] if quick else [(n, run) for n in (2, 3, 4, 6) for run in range(3)]
    rows = []
    for n, run in cases:
        sc = Scenario().replace(**{"fleet.n_muav": n})
        real = draw_realisation(sc, 0, run)
        row = {"N": n, "run": run, "reference": refs.get((n, run), float("nan"))}
        for label, slots, count in (("plain", 0, SUPPORT_DIRECTIONS), ("cuts", SUPPORT_SLOTS, SUPPORT_DIRECTIONS),
                                    ("deep", SUPPORT_SLOTS, DEEP)):
            t0 = time.perf_counter()
            b = lower_bound(sc, real, 60, support_slots=slots, directions=count)
            row.update({f"{label}_bound": b.value, f"{label}_status": b.status, f"{label}_s": time.perf_counter() - t0,
                        f"{label}_bracket": row["reference"] / b.value - 1})
        row["closed"] = 1 - row["cuts_bracket"] / row["plain_bracket"]
        rows.append(row)
    df = pd.DataFrame(rows)
    write("bound_tightness", df)
    show(f"Study 5d: the bound without support cuts, with {SUPPORT_DIRECTIONS} and with {DEEP} directions in slots "
         f"1-{SUPPORT_SLOTS} (seed 0, T = 60)", df)
    return df
