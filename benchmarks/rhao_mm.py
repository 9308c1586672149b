"""Study 1b: RHAO against rhao-mm (Block 2 with the Armijo line search on the true rho_t).

Same swarms and realisations for both methods.  Per (N, method): time per slot (median, p10, p90,
mean), Block 2's median, SCA iterations per slot (SOCPs solved; mean, median, share at the cap),
the share of slots whose rho_t never increased over the SCA iterations, the mean rho evaluated on
the true target path and the feasible runs.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from rhao import make_policy

from .common import closed_loop, show, swarm, write

METHODS = ("rhao", "rhao-mm")


def study(sizes=(3, 10), horizon: int = 60, runs: int = 3) -> pd.DataFrame:
    rows = []
    for n in sizes:
        sc = swarm(n, horizon)
        for name in METHODS:
            policy = make_policy(name, sc)
            logs, rhos, feasible = closed_loop(sc, policy, runs)
            step = 1e3 * np.array([s["step_time"] for s in logs])
            its = np.array([s["sca_iterations"] for s in logs])
            rows.append({"N": n, "M": math.ceil(n / 2), "method": name, "slots": len(logs),
                         "slot_ms_median": np.median(step), "slot_ms_p10": np.percentile(step, 10),
                         "slot_ms_p90": np.percentile(step, 90), "slot_ms_mean": step.mean(),
                         "block2_ms_median": 1e3 * np.median([s["block_time"][1] for s in logs]),
                         "sca_iter_mean": its.mean(), "sca_iter_median": float(np.median(its)),
                         "at_cap": float(np.mean(its >= policy.settings.max_iter)),
                         "monotone": float(np.mean([s["monotone"] for s in logs])),
                         "mean_rho": float(np.mean(rhos)), "feasible_runs": f"{feasible}/{runs}"})
    return pd.DataFrame(rows)


def main(quick: bool) -> pd.DataFrame:
    df = study(sizes=(3, 10), horizon=10 if quick else 60, runs=1 if quick else 3)
    write("rhao_mm", df)
    show("RHAO vs rhao-mm (Armijo line search in Block 2): time per slot, SCA iterations per slot, "
         "share of monotone slots, evaluated mean rho", df)
    return df
