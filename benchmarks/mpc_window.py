"""Study 1c: time per slot of mpc-W (the whole-horizon transcription re-solved over a W-slot window).

Per W at N = 3 (M = 2): the window NLPs are built first (build time reported apart, once per W and
window length), then the closed loop runs on the same realisations as RHAO.  Per W: time per slot
(median, p10, p90, mean; RHAO's step, the Ipopt solve and the evaluator's scoring of the candidates
included), Ipopt's median wall time and mean iterations per slot, the share of slots that applied the
NLP's solution, the failed solves, the evaluated mean rho and the feasible runs.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from rhao import make_policy

from .common import closed_loop, show, swarm, write


def study(windows=(1, 5, 10, 20), n: int = 3, horizon: int = 60, runs: int = 1) -> pd.DataFrame:
    sc = swarm(n, horizon)
    rows = []
    for w in windows:
        policy = make_policy(f"mpc-{w}", sc)
        t0 = time.perf_counter()
        policy.prepare()
        build = time.perf_counter() - t0
        logs, rhos, feasible = closed_loop(sc, policy, runs)
        step = 1e3 * np.array([s["step_time"] for s in logs])
        rows.append({"N": n, "W": w, "slots": len(logs), "build_s": build,
                     "slot_ms_median": np.median(step), "slot_ms_p10": np.percentile(step, 10),
                     "slot_ms_p90": np.percentile(step, 90), "slot_ms_mean": step.mean(),
                     "ipopt_ms_median": 1e3 * np.median([s["solve_time"] for s in logs]),
                     "ipopt_iter_mean": float(np.mean([s["ipopt_iterations"] for s in logs])),
                     "nlp_applied": float(np.mean([s["choice"] == "nlp" for s in logs])),
                     "failed_solves": int(sum(s["status"] != "ok" for s in logs)),
                     "mean_rho": float(np.mean(rhos)), "feasible_runs": f"{feasible}/{runs}"})
    return pd.DataFrame(rows)


def main(quick: bool) -> pd.DataFrame:
    df = study(windows=(1, 5) if quick else (1, 5, 10, 20), horizon=10 if quick else 60)
    write("mpc_window", df)
    show("mpc-W: time per slot against the window W at N = 3 (NLP builds excluded, reported as build_s)", df)
    return df
