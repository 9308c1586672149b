"""Shared pieces of the benchmark studies: machine record, repeated timing, output files."""

from __future__ import annotations

import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import pandas as pd

from compare.provenance import package_versions
from ocp import Scenario

RESULTS = Path(__file__).resolve().parent / "results"
PACKAGES = ("numpy", "scipy", "casadi", "cvxpy", "clarabel", "pandas")


def machine() -> dict[str, str]:
    """Cores, Python and package versions: printed with every study and written beside its CSV."""
    return {"cores": str(os.cpu_count()), "python": sys.version.split()[0], "platform": platform.platform(),
            **package_versions(PACKAGES)}


def repeat(fn, repeats: int) -> tuple[float, float, float]:
    """(median, min, max) wall time of `fn()` over `repeats` calls, s."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), max(times)


def swarm(n: int, horizon: int = 60) -> Scenario:
    """The default scenario with N MUAVs and M = ceil(N / 2) CUAVs; the formation and the CUAV ring are
    widened so that neighbours start at least 1.5 d_safe apart."""
    sc = Scenario()
    gap = 1.5 * sc.fleet.d_safe
    m = math.ceil(n / 2)
    r_muav = max(sc.fleet.formation_radius, gap / (2 * math.sin(math.pi / n))) if n > 1 else sc.fleet.formation_radius
    r_cuav = max(sc.fleet.cuav_ring_radius, gap / (2 * math.sin(math.pi / m))) if m > 1 else sc.fleet.cuav_ring_radius
    return sc.replace(horizon=horizon, **{"fleet.n_muav": n, "fleet.n_cuav": m, "fleet.formation_radius": r_muav,
                                          "fleet.cuav_ring_radius": r_cuav})


def closed_loop(sc: Scenario, policy, runs: int) -> tuple[list[dict], list[float], int]:
    """Run `policy` on realisations 0..runs-1 (seed 0): its per-slot logs, mean rho per run, feasible runs."""
    from ocp import draw_realisation, evaluate
    from rhao import run

    logs, rhos, feasible = [], [], 0
    for r in range(runs):
        real = draw_realisation(sc, 0, r)
        plan = run(sc, real, policy)
        m = evaluate(plan, real.target_positions, sc)
        logs += plan.info.slots
        rhos.append(m.mean_rho)
        feasible += m.feasible
    return logs, rhos, feasible


def write(name: str, df: pd.DataFrame) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.csv"
    df.to_csv(path, index=False, float_format="%.6g")
    pd.DataFrame([machine()]).to_csv(RESULTS / f"{name}.machine.csv", index=False)
    return path


def show(title: str, df: pd.DataFrame) -> None:
    print(f"\n== {title}")
    print(", ".join(f"{k} {v}" for k, v in machine().items()))
    print(df.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
