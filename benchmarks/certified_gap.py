"""Study 5, the certified bracket: lower bound, reference and the reference's multi-start, per run.

`python -m benchmarks --only bracket [--quick]` runs `compare`'s own task (`compare.experiment.run_task`,
methods rhao and rhao-mm, both admission modes, the bound) on seed 0 for each configuration and
multi-start size K (``--ocp-starts``), two tasks at a time, and prints one row per (configuration, K, run):

* ``bound``: the certified lower bound (`ocp.lower_bound`), ``bound_status``, ``bound_s``;
* ``reference``: the best feasible OCP plan's mean rho, and ``slack`` = reference / bound - 1;
* ``starts``, ``spread`` (worst / best - 1 over the feasible multi-start solves), ``ocp_s`` (every OCP solve of
  the run), ``rhao_gap`` and ``rhao_gap_to_bound`` (RHAO's bracket).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import pandas as pd

from compare.experiment import Task, run_task
from compare.settings import Settings
from compare.tables import add_gaps
from ocp import Scenario

from .common import show, write

CONFIGS = {"N3-T60": dict(horizon=60), "N2-T60": {"horizon": 60, "fleet.n_muav": 2},
           "N6-T60": {"horizon": 60, "fleet.n_muav": 6, "fleet.formation_radius": 150.0},
           "N3-T120": dict(horizon=120)}


def _one(args) -> dict:
    name, k, run, sc = args
    res = run_task(Task(sc, run, Settings(methods=("rhao", "rhao-mm"), ocp="both", ocp_starts=k)))
    rows = add_gaps(res.runs).set_index("method")
    times = res.timing.set_index("method")["wall_time"]
    ref = rows.loc[rows.index[0], "reference"]
    return {"config": name, "K": k, "run": run, "bound": rows["lower_bound"].iloc[0],
            "bound_status": rows["bound_status"].iloc[0], "bound_s": times["lower-bound"],
            "reference": rows.loc[ref, "mean_rho"] if ref else float("nan"), "reference_method": ref,
            "slack": rows["reference_slack"].iloc[0], "starts": rows.loc["ocp-rounded", "starts"],
            "spread": rows.loc["ocp-rounded", "start_spread"],
            "ocp_s": max(times[m] for m in times.index if m.startswith("ocp-")),
            "rhao_gap": rows.loc["rhao", "gap"], "rhao_gap_to_bound": rows.loc["rhao", "gap_to_bound"]}


def main(quick: bool) -> pd.DataFrame:
    if quick:
        configs, ks, runs = {"N3-T10": dict(horizon=10)}, (0, 2), [0]
    else:
        configs, ks, runs = CONFIGS, (0, 4, 8), [0, 1, 2]
    jobs = []
    for name, fields in configs.items():
        sc = Scenario().replace(**fields)
        for k in ks:
            jobs += [(name, k, r, sc) for r in (runs[:2] if fields.get("horizon") == 120 else runs)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        rows = list(pool.map(_one, jobs))
    df = pd.DataFrame(rows)
    write("certified_gap", df)
    show("Study 5: certified lower bound, reference and multi-start per run (seed 0; two tasks at a time)", df)
    return df
