"""Study 5b, what the certified bound costs: the conic problem assembled directly against cvxpy's compilation.

`python -m benchmarks --only bound-speed [--quick]` computes, in one process, the bound of the default scenario
(N = 3, seed 0, runs 0-1) at T = 60 and T = 120 (quick: 10 and 20) two ways, alternating:

* ``direct``: `ocp.lower_bound` (the problem assembled in Clarabel's standard form with numpy/scipy.sparse);
* ``cvxpy``: the same relaxation written with cvxpy (the oracle of tests/test_bound_assembly.py, loaded from
  that file), compiled by cvxpy's ``get_problem_data`` for Clarabel and solved through cvxpy's Clarabel
  interface with the same `ocp.bound.SOLVER_OPTIONS`: how `lower_bound` computed the bound before.

Per row: wall and CPU seconds in all (cuts, build, solve), the compile seconds (cvxpy only: build and
``get_problem_data``), Clarabel's own ``solve_time``, iterations, status and min(primal, dual) objective; then
the speed-up per (T, run) and the largest relative difference of the two values.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import cvxpy as cp
import pandas as pd

from ocp import Scenario, draw_realisation, lower_bound
from ocp.bound import SOLVER_OPTIONS, path_cuts

from .common import show, write

ORACLE = Path(__file__).resolve().parents[1] / "tests" / "test_bound_assembly.py"


def _oracle():
    spec = importlib.util.spec_from_file_location("_bound_oracle", ORACLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module._cvxpy_relaxation


def _cvxpy_bound(relaxation, sc: Scenario, path, horizon: int) -> dict:
    w0, c0 = time.perf_counter(), time.process_time()
    problem, _ = relaxation(sc, path_cuts(sc, path, horizon), horizon)
    data, chain, _ = problem.get_problem_data(cp.CLARABEL, solver_opts=SOLVER_OPTIONS)
    compile_s = time.perf_counter() - w0
    raw = chain.solve_via_data(problem, data, warm_start=False, verbose=False, solver_opts=SOLVER_OPTIONS)
    return {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0, "compile_s": compile_s,
            "clarabel_s": float(raw.solve_time), "iterations": int(raw.iterations), "status": str(raw.status),
            "value": min(float(raw.obj_val), float(raw.obj_val_dual))}


def _direct_bound(sc: Scenario, path, horizon: int) -> dict:
    w0, c0 = time.perf_counter(), time.process_time()
    b = lower_bound(sc, path, horizon)
    return {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0, "compile_s": float("nan"),
            "clarabel_s": float("nan"), "iterations": b.iterations, "status": b.status, "value": b.value}


def main(quick: bool) -> pd.DataFrame:
    horizons = (10, 20) if quick else (60, 120)
    relaxation = _oracle()
    rows = []
    for horizon in horizons:
        sc = Scenario().replace(horizon=horizon)
        for run in (0, 1):
            path = draw_realisation(sc, 0, run).target_positions
            for method in ("cvxpy", "direct"):
                res = _cvxpy_bound(relaxation, sc, path, horizon) if method == "cvxpy" else \
                    _direct_bound(sc, path, horizon)
                rows.append({"T": horizon, "run": run, "method": method, **res})
    df = pd.DataFrame(rows)
    write("bound_speed", df)
    show("Study 5b: the certified bound, direct assembly vs cvxpy (N = 3, seed 0; one process)", df)
    wide = df.pivot_table(index=["T", "run"], columns="method", values=["wall_s", "cpu_s", "value"])
    summary = pd.DataFrame({"wall speed-up": wide["wall_s", "cvxpy"] / wide["wall_s", "direct"],
                            "cpu speed-up": wide["cpu_s", "cvxpy"] / wide["cpu_s", "direct"],
                            "value rel diff": (wide["value", "direct"] / wide["value", "cvxpy"] - 1).abs()})
    print(summary.reset_index().to_string(index=False, float_format=lambda x: f"{x:.3g}"))
    return df
