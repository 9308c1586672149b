"""Study 3c, what the OCP costs end to end: the iteration callback, the relaxed flow forms, large swarms.

`python -m benchmarks --only ocp-speed [--quick]` prints three tables (CSV under benchmarks/results/); the
build cost and MUMPS's settings by size are study 3e (`ocp_targets`):

* ``ocp_speed_callback``: the same capped Ipopt solve (fixed mode from the static plan, `CALLBACK_ITER`
  iterations, one unboxed solve, `WholeHorizonOCP.solve`) with the NLP's own solver, whose iteration callback
  tracks the best feasible iterate, and with the same solver created without the callback, twice each,
  alternating: wall and CPU ms per iteration (CPU time of this process, which is what to compare when other
  work shares the cores).
* ``ocp_speed_relaxed``: relaxed mode at T = 120 (quick: 20) on runs 0-3, from the fixed-mode solution with
  rhao-mm's schedule (the reference's base when WPT is needed), with the WPT flow as a p (default) and as
  its own variable w (``OCPOptions(relaxed_flow="linear")``), capped at `RELAXED_TIME_LIMIT` s: status,
  iterations, trust-region solves, mean rho (evaluated), the largest residual but C4a and C5a.
* ``ocp_speed_large``: the fixed-mode reference at large sizes (N = 10, T = 240 and N = 20, T = 60; quick:
  N = 5, T = 20): the NLP built afresh, then solved in its trust region from rhao-mm's plan with rhao-mm's
  schedule (what `ocp.reference.solve_references` solves first when WPT is needed), capped at
  `LARGE_TIME_LIMIT` s and `LARGE_MAX_ITER` iterations.  Build and solve seconds, iterations, status, start
  and solution mean rho (evaluated), peak RSS of the process.
"""

from __future__ import annotations

import multiprocessing
import resource
import time

import numpy as np
import pandas as pd

from .common import show, swarm, write

CALLBACK_ITER = 150
LARGE_TIME_LIMIT = 600.0
LARGE_MAX_ITER = 3000


def _spawn(fn, *args):
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


def _callback_rows(T: int) -> list[dict]:
    import casadi as ca

    from ocp import draw_realisation, static_plan
    from ocp.transcription import OCPOptions
    from ocp.whole_horizon import WholeHorizonOCP

    sc = swarm(3, T)
    truth = draw_realisation(sc, 0, 0).target_positions[: T + 1]
    ocp = WholeHorizonOCP(sc, T, "fixed", OCPOptions(trust_radius=None, max_iter=CALLBACK_ITER))
    zero = np.zeros((T + 1, sc.n, sc.m))
    solver = ocp.solver(zero)
    tracked = solver.ipopt
    plain_options = {k: v for k, v in solver.options.items() if k != "iteration_callback"}
    plain = ca.nlpsol("plain", "ipopt", tracked.oracle(), plain_options)
    solvers = {"with callback": tracked, "without callback": plain}
    rows = []
    for rep in range(2):
        for name, ipopt in solvers.items():
            solver.ipopt = ipopt
            cpu = time.process_time()
            info = ocp.solve(static_plan(sc, T), truth, admission=zero).plan.info
            cpu = time.process_time() - cpu
            its = max(info.iterations, 1)
            rows.append({"N": 3, "T": T, "repeat": rep, "case": name, "iterations": info.iterations,
                         "solve_s": info.wall_time, "ms_per_iter": 1e3 * info.wall_time / its,
                         "cpu_ms_per_iter": 1e3 * cpu / its})
    return rows


def callback_cost(horizons) -> pd.DataFrame:
    return pd.DataFrame([row for T in horizons for row in _spawn(_callback_rows, T)])


def _large_row(n: int, T: int) -> dict:
    from ocp import draw_realisation, evaluate
    from ocp.transcription import OCPOptions
    from ocp.whole_horizon import WholeHorizonOCP
    from rhao import run

    sc = swarm(n, T)
    real = draw_realisation(sc, 0, 0)
    truth = real.target_positions[: T + 1]
    t0 = time.perf_counter()
    mm = run(sc, real, "rhao-mm")
    heuristic = time.perf_counter() - t0
    t0 = time.perf_counter()
    ocp = WholeHorizonOCP(sc, T, "fixed", OCPOptions(max_wall_time=LARGE_TIME_LIMIT, max_iter=LARGE_MAX_ITER))
    ocp.solver(mm.admission)
    build = time.perf_counter() - t0
    sol = ocp.solve(mm, truth)
    info = sol.plan.info
    return {"N": n, "M": sc.m, "T": T, "rhao_mm_s": heuristic, "build_s": build, "solve_s": info.wall_time,
            "build_plus_solve_s": build + info.wall_time, "iterations": info.iterations,
            "ms_per_iter": 1e3 * info.wall_time / max(info.iterations, 1), "status": info.status,
            "start_rho": evaluate(mm, truth, sc).mean_rho, "mean_rho": sol.metrics.mean_rho, "feasible": sol.feasible(),
            "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def large(cases) -> pd.DataFrame:
    return pd.DataFrame([_spawn(_large_row, n, T) for n, T in cases])


def main(quick: bool) -> pd.DataFrame:
    tables = {
        "ocp_speed_callback": (callback_cost((20,) if quick else (60, 120)),
                               f"Study 3c, Ipopt ms / iteration with and without the iteration callback "
                               f"({CALLBACK_ITER} iterations)"),
        "ocp_speed_relaxed": (relaxed_forms([0], 20) if quick else relaxed_forms([0, 1, 2, 3], 120),
                              f"Study 3c, relaxed mode from the fixed-mode base, flow as a p or as w "
                              f"(capped at {RELAXED_TIME_LIMIT:.0f} s)"),
        "ocp_speed_large": (large([(5, 20)] if quick else [(10, 240), (20, 60)]),
                            "Study 3c, fixed-mode reference at large sizes (build afresh + trust-region solve)"),
    }
    for name, (df, title) in tables.items():
        write(name, df)
        show(title, df)
    return tables["ocp_speed_large"][0]


def _relaxed_rows(run_id: int, T: int) -> list[dict]:
    from ocp import Scenario, draw_realisation
    from ocp.transcription import OCPOptions
    from ocp.whole_horizon import WholeHorizonOCP
    from rhao import run

    sc = Scenario().replace(horizon=T)
    real = draw_realisation(sc, 0, run_id)
    truth = real.target_positions[: T + 1]
    base = WholeHorizonOCP(sc, T, "fixed", OCPOptions(max_wall_time=RELAXED_TIME_LIMIT)).solve(run(sc, real, "rhao-mm"),
                                                                                              truth)
    rows = []
    for flow in ("product", "linear"):
        ocp = WholeHorizonOCP(sc, T, "relaxed", OCPOptions(max_wall_time=RELAXED_TIME_LIMIT, relaxed_flow=flow))
        sol = ocp.solve(base.plan, truth)
        info = sol.plan.info
        rows.append({"T": T, "run": run_id, "relaxed_flow": flow, "status": info.status, "iterations": info.iterations,
                     "solve_s": info.wall_time, "box_solves": len(ocp.trace),
                     "first_box_iterations": ocp.trace[0]["iterations"] if ocp.trace else np.nan,
                     "base_rho": base.metrics.mean_rho, "mean_rho": sol.metrics.mean_rho,
                     "max_fractional": sol.max_fractional,
                     "worst_but_C4a_C5a": sol.worst_violation(("C4a", "C5a"))[1]})
    return rows


RELAXED_TIME_LIMIT = 60.0


def relaxed_forms(runs, T: int) -> pd.DataFrame:
    """Relaxed mode from the fixed-mode base (rhao-mm's schedule), both `OCPOptions.relaxed_flow` forms."""
    return pd.DataFrame([row for r in runs for row in _spawn(_relaxed_rows, r, T)])
