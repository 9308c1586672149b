"""The whole-horizon OCP: build time, Ipopt iterations, wall time and memory against the horizon T.

`python -m benchmarks.ocp_scaling [--quick]` prints one row per (T, mode, start), N = 3, M = 2:

* ``cold``: the static plan (everyone hovers at the start).
* ``warm``: fixed mode from the pursuit plan (`ocp.reference.pursuit_plan`); relaxed mode from that
  fixed solution, as `ocp.reference.solve_references` does.
* ``rhao``: fixed mode from RHAO's plan, keeping RHAO's admission schedule.
* ``re-solve``: fixed mode, the NLP already built and solved for run 0, re-solved for run 1 (new
  target path, same NLP) from run 0's solution with the MUAVs shifted by the difference of the two
  target paths.

Columns: ``build_s`` (NLP construction, once per T and mode), ``iterations``, ``solve_s`` (Ipopt wall
time), ``ms_per_iter``, ``fun_share`` (share of the solve spent evaluating CasADi functions; the rest
is Ipopt's linear algebra in MUMPS), ``mean_rho`` (evaluated), ``obj_gap`` (|NLP objective -
evaluated mean rho|), ``worst`` (largest evaluated residual), ``rss_mb`` (peak resident memory of the
process, which builds both modes of one T) and ``py_mb`` (peak Python-heap allocation, tracemalloc).
Each T runs in a fresh process so that the memory columns belong to it.  Not run by the tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import resource
import time
import tracemalloc

import numpy as np
import pandas as pd

from ocp import Scenario, draw_realisation, static_plan
from ocp.reference import pursuit_plan
from ocp.transcription import OCPOptions, OCPSolution, WholeHorizonOCP

from .common import show, write

HORIZONS = (10, 20, 40, 60, 120)
TIME_LIMIT = 300.0        # s per solve; a truncated solve shows status Maximum_WallTime_Exceeded


def _row(T: int, mode: str, start: str, build: float, ocp: WholeHorizonOCP, sol: OCPSolution) -> dict:
    stats = ocp.solver.stats()
    fun = sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_"))
    info = sol.plan.info
    return {"T": T, "mode": mode, "start": start, "build_s": build, "status": info.status,
            "iterations": info.iterations, "solve_s": info.wall_time,
            "ms_per_iter": 1e3 * info.wall_time / max(info.iterations, 1), "fun_share": fun / info.wall_time,
            "mean_rho": sol.metrics.mean_rho, "obj_gap": abs(sol.objective - sol.metrics.mean_rho),
            "worst": sol.worst_violation(ignore=("C4a",) if mode == "relaxed" else ())[1]}


def horizon_rows(T: int) -> list[dict]:
    """Every row of one horizon (run in its own process)."""
    tracemalloc.start()
    sc = Scenario().replace(horizon=T)
    options = OCPOptions(max_wall_time=TIME_LIMIT)
    real, other = draw_realisation(sc, 0, 0), draw_realisation(sc, 0, 1)
    truth = real.target_positions
    zero = np.zeros((T + 1, sc.n, sc.m))
    rows, built = [], {}
    for mode in ("fixed", "relaxed"):
        t0 = time.perf_counter()
        built[mode] = WholeHorizonOCP(sc, T, mode, options), time.perf_counter() - t0
    fixed, fixed_build = built["fixed"]
    relaxed, relaxed_build = built["relaxed"]

    warm = fixed.solve(pursuit_plan(sc, truth, T), truth, admission=zero)
    rows.append(_row(T, "fixed", "warm", fixed_build, fixed, warm))
    rows.append(_row(T, "fixed", "cold", fixed_build, fixed, fixed.solve(static_plan(sc), truth)))
    try:
        from rhao.simulate import run
    except ImportError:
        run = None
    if run is not None:
        rhao = run(sc, real, "rhao", horizon=T)
        rows.append(_row(T, "fixed", "rhao", fixed_build, fixed, fixed.solve(rhao, truth)))
    shifted = dataclasses.replace(warm.plan, muav=warm.plan.muav.copy())
    shifted.muav[1:, :, :2] += (other.target_positions - truth)[1:, None, :2]
    resolved = fixed.solve(shifted, other.target_positions, admission=zero)
    rows.append(_row(T, "fixed", "re-solve", fixed_build, fixed, resolved))
    rows.append(_row(T, "relaxed", "warm", relaxed_build, relaxed, relaxed.solve(warm.plan, truth)))
    rows.append(_row(T, "relaxed", "cold", relaxed_build, relaxed, relaxed.solve(static_plan(sc), truth)))

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024       # kB -> MB (Linux)
    py = tracemalloc.get_traced_memory()[1] / 2 ** 20
    for row in rows:
        row |= {"rss_mb": rss, "py_mb": py}
    return rows


def study(horizons=HORIZONS) -> pd.DataFrame:
    rows = []
    spawn = multiprocessing.get_context("spawn")
    for T in horizons:
        with spawn.Pool(1) as pool:
            rows += pool.apply(horizon_rows, (T,))
        print(f"T = {T} done", flush=True)
    return pd.DataFrame(rows)


def main(quick: bool) -> pd.DataFrame:
    df = study((10, 20) if quick else HORIZONS)
    write("ocp_scaling", df)
    show("Whole-horizon OCP, N = 3, M = 2: Ipopt (MUMPS) iterations, time and memory per horizon", df)
    return df


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m benchmarks.ocp_scaling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="T = 10, 20 only")
    main(p.parse_args().quick)
