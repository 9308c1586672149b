"""Study 3b, the long-horizon reference: Ipopt with and without the trust region at T = 120.

`python -m benchmarks --only ocp-tr [--quick]` prints one row per (run, case, trust radius), default
scenario (N = 3, M = 2), seed 0, each solve capped at `TIME_LIMIT` seconds:

* ``fixed-mm``: fixed mode with rhao-mm's schedule, from rhao-mm's (feasible) plan: the base of
  `ocp.reference.solve_references` when WPT is needed.
* ``fixed-rhao``: fixed mode with RHAO's schedule, from RHAO's plan (which breaks C2 at T = 120): ocp-fixed's
  start.
* ``relaxed``: relaxed mode from the ``fixed-mm`` solution: ocp-relaxed's start.

Columns: ``status``, ``iterations`` (summed over the trust-region solves), ``solve_s``, ``start_rho`` and
``mean_rho`` (evaluated), ``worst`` (largest evaluated residual, C4a left out for relaxed rows), ``solves``
(Ipopt solves of the trust-region loop).  ``radius_m`` = none is one unboxed Ipopt solve.
"""

from __future__ import annotations

import pandas as pd

from ocp import Scenario, draw_realisation, evaluate
from ocp.transcription import OCPOptions
from ocp.whole_horizon import WholeHorizonOCP
from rhao import run

from .common import show, write

TIME_LIMIT = 60.0
HORIZON = 120


def _row(run_id, case, radius, ocp, sol, start, truth, sc) -> dict:
    info = sol.plan.info
    return {"T": ocp.horizon, "run": run_id, "case": case, "radius_m": "none" if radius is None else radius,
            "status": info.status, "iterations": info.iterations, "solve_s": info.wall_time,
            "start_rho": evaluate(start, truth, sc).mean_rho, "mean_rho": sol.metrics.mean_rho,
            "worst": sol.worst_violation(("C4a",) if ocp.mode == "relaxed" else ())[1],
            "solves": len(ocp.trace) if radius is not None else 1}


def main(quick: bool) -> pd.DataFrame:
    T, runs, radii = (20, [0], (None, 5.0)) if quick else (HORIZON, [0, 1, 2, 3], (None, 5.0))
    sc = Scenario().replace(horizon=T)
    rows = []
    for radius in radii:
        options = OCPOptions(max_wall_time=TIME_LIMIT, trust_radius=radius)
        fixed, relaxed = WholeHorizonOCP(sc, T, "fixed", options), WholeHorizonOCP(sc, T, "relaxed", options)
        for r in runs:
            real = draw_realisation(sc, 0, r)
            truth = real.target_positions[: T + 1]
            rhao, mm = run(sc, real, "rhao"), run(sc, real, "rhao-mm")
            base = fixed.solve(mm, truth)
            rows.append(_row(r, "fixed-mm", radius, fixed, base, mm, truth, sc))
            rows.append(_row(r, "fixed-rhao", radius, fixed, fixed.solve(rhao, truth), rhao, truth, sc))
            rows.append(_row(r, "relaxed", radius, relaxed, relaxed.solve(base.plan, truth), base.plan, truth, sc))
            print(f"radius {radius}, run {r} done", flush=True)
    df = pd.DataFrame(rows)
    write("ocp_trust_region", df)
    show(f"Study 3b, T = {T}: Ipopt unboxed and in a 5 m trust region (each solve capped at {TIME_LIMIT:.0f} s)", df)
    return df
