"""Study 3e, the per-slot transcription at scale: build cost, MUMPS's settings by size, large references.

`python -m benchmarks --only ocp-targets [--quick]` prints three tables (CSV under benchmarks/results/); every
case runs in a fresh process (spawned), so that its memory column belongs to it:

* ``ocp_targets_build``: transcribing (P) (`ocp.transcription.transcribe`: the per-slot functions and their
  derivatives) and creating the Ipopt solver of the no-WPT row set (the MX assembly), CPU seconds of the
  process, for fixed and relaxed mode at (T, N) in `BUILD_CASES` (`common.swarm`: M = ceil(N / 2)); target
  <= 1 s at (240, 3) and (60, 10).
* ``ocp_targets_mumps``: one unboxed Ipopt solve of `MUMPS_ITER` iterations (fixed mode, from rhao-mm's plan
  with its schedule) with MUMPS's own settings and with ``mumps_scaling = 0`` and ``mumps_mem_percent = 100``,
  at the cases of `MUMPS_CASES`: wall and CPU ms per iteration, the NLP's rows (why MUMPS keeps its own
  settings, `OCPOptions.ipopt`).
* ``ocp_targets_reference``: the fixed-mode reference from rhao-mm's plan with rhao-mm's schedule (what
  `ocp.reference.solve_references` solves first where WPT is needed), built afresh and solved in its trust
  region with the default options, at (T, N) = (240, 10) with the default trigger and with `EARLY` (target:
  build and solve <= 60 s wall; capped at 600 s) and on `configs/large.toml` (N = 20, T = 600; target:
  converged and feasible, <= 15 min wall, <= 4 GB; capped at `LARGE_TIME_LIMIT`): rhao-mm's closed-loop
  seconds, build and solve wall seconds, iterations, status, start and solution mean rho (evaluated),
  feasibility of both, peak RSS.

The cases are (T, N) of `common.swarm`, or ``"large"`` for `configs/large.toml` (N = 20, M = 10, T = 600 with
an energy budget that has feasible plans; the default one has none at that size, see the file).  Each table is
written as soon as it is complete.
"""

from __future__ import annotations

import multiprocessing
import resource
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .common import show, swarm, write

BUILD_CASES = ((60, 3), (240, 3), (60, 10), (60, 20), (600, 20))
MUMPS_CASES = ((240, 3), (60, 10), (60, 20), (240, 10), "large")
MUMPS_ITER = 15
LARGE_TIME_LIMIT = 1800.0
# (240, 10, "early"): the same swarm with configs/large.toml's trigger, b_trig = 15 kJ; with the default 6 kJ
# rhao-mm's plan runs a MUAV dry (C2), so the fixed-mode solve starts infeasible and stays so
EARLY = {"energy.b_trig": 15000.0}
REFERENCE_CASES = (((240, 10), 600.0), ((240, 10, "early"), 600.0), ("large", LARGE_TIME_LIMIT))  # (case, cap s)
LARGE = Path(__file__).resolve().parent.parent / "configs" / "large.toml"


def scenario(case):
    """The scenario of a case: ``(T, N)`` -> `common.swarm`, ``(T, N, "early")`` -> the same with `EARLY`,
    ``"large"`` -> `configs/large.toml`."""
    from ocp import load_scenario

    if case == "large":
        return load_scenario(LARGE)
    sc = swarm(case[1], case[0])
    return sc.replace(**EARLY) if case[2:] == ("early",) else sc


def _spawn(fn, *args):
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _build_row(T: int, n: int, mode: str) -> dict:
    from ocp.transcription import transcribe
    from ocp.whole_horizon import create_solver

    sc = swarm(n, T)
    cpu, wall = time.process_time(), time.perf_counter()
    nlp = transcribe(sc, T, mode)
    slot_cpu = time.process_time() - cpu
    solver = create_solver(nlp, nlp.rows(np.zeros((T + 1, sc.n, sc.m))))
    return {"T": T, "N": n, "M": sc.m, "mode": mode, "variables": nlp.layout.size, "rows": solver.rows.size,
            "transcribe_cpu_s": slot_cpu, "build_cpu_s": time.process_time() - cpu,
            "build_wall_s": time.perf_counter() - wall, "rss_mb": _rss_mb()}


def build(cases) -> pd.DataFrame:
    return pd.DataFrame([_spawn(_build_row, T, n, mode) for T, n in cases for mode in ("fixed", "relaxed")])


def _rhao_mm(case):
    from ocp import draw_realisation
    from rhao import run

    sc = scenario(case)
    real = draw_realisation(sc, 0, 0)
    t0 = time.perf_counter()
    plan = run(sc, real, "rhao-mm")
    return sc, real.target_positions[: sc.horizon + 1], plan, time.perf_counter() - t0


def _mumps_row(case, setting: str) -> dict:
    from ocp.transcription import OCPOptions
    from ocp.whole_horizon import WholeHorizonOCP

    sc, truth, plan, _ = _rhao_mm(case)
    T = sc.horizon
    ipopt = {"own": (), "scaling 0": (("mumps_scaling", 0), ("mumps_mem_percent", 100))}[setting]
    ocp = WholeHorizonOCP(sc, T, "fixed", OCPOptions(trust_radius=None, max_iter=MUMPS_ITER, ipopt=ipopt,
                                                     max_wall_time=LARGE_TIME_LIMIT))
    rows = ocp.solver(plan.admission).rows.size
    cpu = time.process_time()
    info = ocp.solve(plan, truth).plan.info
    cpu = time.process_time() - cpu
    its = max(info.iterations, 1)
    return {"case": str(case), "T": T, "N": sc.n, "rows": rows, "mumps": setting, "status": info.status,
            "iterations": info.iterations,
            "ms_per_iter": 1e3 * info.wall_time / its, "cpu_ms_per_iter": 1e3 * cpu / its, "rss_mb": _rss_mb()}


def mumps(cases) -> pd.DataFrame:
    return pd.DataFrame([_spawn(_mumps_row, c, s) for c in cases for s in ("own", "scaling 0")])


def _reference_row(case, cap: float) -> dict:
    from ocp import evaluate
    from ocp.transcription import OCPOptions
    from ocp.whole_horizon import WholeHorizonOCP

    sc, truth, plan, heuristic = _rhao_mm(case)
    T = sc.horizon
    start = evaluate(plan, truth, sc)
    t0 = time.perf_counter()
    ocp = WholeHorizonOCP(sc, T, "fixed", OCPOptions(max_wall_time=cap))
    ocp.solver(plan.admission)
    build_s = time.perf_counter() - t0
    sol = ocp.solve(plan, truth)
    info = sol.plan.info
    return {"case": str(case), "cap_s": cap, "T": T, "N": sc.n, "M": sc.m, "rows": ocp.solver(plan.admission).rows.size,
            "rhao_mm_s": heuristic,
            "build_s": build_s, "solve_s": info.wall_time, "build_plus_solve_s": build_s + info.wall_time,
            "iterations": info.iterations, "ms_per_iter": 1e3 * info.wall_time / max(info.iterations, 1),
            "status": info.status, "start_rho": start.mean_rho, "start_feasible": start.feasible,
            "mean_rho": sol.metrics.mean_rho, "feasible": sol.feasible(), "rss_mb": _rss_mb()}


def reference(cases) -> pd.DataFrame:
    return pd.DataFrame([_spawn(_reference_row, c, cap) for c, cap in cases])


def main(quick: bool) -> pd.DataFrame:
    tables = {
        "ocp_targets_build": (lambda: build(((20, 3), (10, 5)) if quick else BUILD_CASES),
                              "Study 3e, building the per-slot NLP (CPU s, fresh process each)"),
        "ocp_targets_mumps": (lambda: mumps(((20, 3),) if quick else MUMPS_CASES),
                              f"Study 3e, ms per Ipopt iteration with MUMPS's own settings and without its scaling "
                              f"({MUMPS_ITER} iterations from rhao-mm's plan)"),
        "ocp_targets_reference": (lambda: reference((((20, 5), 60.0),) if quick else REFERENCE_CASES),
                                  "Study 3e, the fixed-mode reference from rhao-mm's plan at scale"),
    }
    for name, (make, title) in tables.items():
        df = make()
        write(name, df)
        show(title, df)
    return df
