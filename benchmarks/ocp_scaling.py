"""Study 3, the whole-horizon OCP: build time, Ipopt iterations, wall time and memory against T and N.

`python -m benchmarks --only ocp [--quick]` prints one row per (N, T, mode, start), M = ceil(N / 2):

* ``warm``: as `ocp.reference.solve_references` starts.  Fixed mode (no admission) from the pursuit
  plan (`ocp.reference.pursuit_plan`); relaxed mode from that fixed solution.
* ``cold``: the static plan (everyone hovers at the start), both modes.
* ``rhao`` (fixed mode): RHAO's plan of the same realisation, keeping RHAO's admission schedule —
  ocp-fixed's first start in `compare`.  At T = 120 no plan without WPT exists (the MUAVs' charge
  does not last 120 slots), so the ``warm`` rows there are infeasible by construction and this is
  the row that shows what the reference costs.
* ``re-solve`` (fixed mode): the NLP already built and solved for run 0, re-solved for run 1 (new
  target path, same NLP) from run 0's solution with the MUAVs shifted by the difference of the two
  target paths: what every further run of a comparison costs.

Columns: ``build_s`` (NLP construction and the solver of the no-WPT rows, once per (N, T, mode)), ``status``,
``iterations``, ``solve_s`` (Ipopt wall time), ``ms_per_iter``, ``fun_share`` (share of the solve spent evaluating
CasADi functions; the rest is Ipopt and MUMPS), ``mean_rho`` (evaluated), ``obj_gap`` (|NLP objective -
evaluated mean rho|), ``worst`` (largest evaluated residual; C4a is left out for relaxed rows),
``rss_mb`` (peak resident memory of the process, which builds both modes of one (N, T)).  Each (N, T)
runs in a fresh process so that the memory column belongs to it.  A solve is capped at
`TIME_LIMIT` seconds and `MAX_ITER` iterations; a capped solve shows Ipopt's status.

The growth table fits solve_s ~ c T^k by least squares on log-log over the converged rows of each
(N, mode, start) and prints k.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import resource
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ocp import draw_realisation, static_plan  # noqa: E402
from ocp.reference import pursuit_plan  # noqa: E402
from ocp.transcription import OCPOptions  # noqa: E402
from ocp.whole_horizon import OCPSolution, WholeHorizonOCP  # noqa: E402
from rhao import run  # noqa: E402

from .common import RESULTS, show, swarm, write  # noqa: E402

HORIZONS = (10, 20, 40, 60, 120)
SWARMS = (3, 5, 10)
TIME_LIMIT = 60.0         # s per solve
MAX_ITER = 3000
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def _row(n: int, T: int, mode: str, start: str, build: float, ocp: WholeHorizonOCP, sol: OCPSolution) -> dict:
    stats = ocp.stats
    fun = sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_"))
    info = sol.plan.info
    return {"N": n, "T": T, "mode": mode, "start": start, "build_s": build, "status": info.status,
            "iterations": info.iterations, "solve_s": info.wall_time,
            "ms_per_iter": 1e3 * info.wall_time / max(info.iterations, 1), "fun_share": fun / info.wall_time,
            "mean_rho": sol.metrics.mean_rho, "obj_gap": abs(sol.objective - sol.metrics.mean_rho),
            "worst": sol.worst_violation(ignore=("C4a",) if mode == "relaxed" else ())[1]}


def case_rows(n: int, T: int) -> list[dict]:
    """Every row of one (N, T), run in its own process."""
    sc = swarm(n, T)
    options = OCPOptions(max_wall_time=TIME_LIMIT, max_iter=MAX_ITER)
    real, other = draw_realisation(sc, 0, 0), draw_realisation(sc, 0, 1)
    truth = real.target_positions
    zero = np.zeros((T + 1, sc.n, sc.m))
    built = {}
    for mode in ("fixed", "relaxed"):
        t0 = time.perf_counter()
        ocp = WholeHorizonOCP(sc, T, mode, options)
        ocp.solver(zero if mode == "fixed" else None)                  # the solver of the no-WPT rows
        built[mode] = ocp, time.perf_counter() - t0
    (fixed, fixed_build), (relaxed, relaxed_build) = built["fixed"], built["relaxed"]

    rows = []
    warm = fixed.solve(pursuit_plan(sc, truth, T), truth, admission=zero)
    rows.append(_row(n, T, "fixed", "warm", fixed_build, fixed, warm))
    rows.append(_row(n, T, "fixed", "cold", fixed_build, fixed, fixed.solve(static_plan(sc), truth, admission=zero)))
    rhao = run(sc, real, "rhao")
    rows.append(_row(n, T, "fixed", "rhao", fixed_build, fixed, fixed.solve(rhao, truth)))
    shifted = dataclasses.replace(warm.plan, muav=warm.plan.muav.copy())
    shifted.muav[1:, :, :2] += (other.target_positions - truth)[1:, None, :2]
    rows.append(_row(n, T, "fixed", "re-solve", fixed_build, fixed,
                     fixed.solve(shifted, other.target_positions, admission=zero)))
    rows.append(_row(n, T, "relaxed", "warm", relaxed_build, relaxed, relaxed.solve(warm.plan, truth)))
    rows.append(_row(n, T, "relaxed", "cold", relaxed_build, relaxed, relaxed.solve(static_plan(sc), truth)))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024       # kB -> MB (Linux)
    return [row | {"rss_mb": rss} for row in rows]


def growth(df: pd.DataFrame) -> pd.DataFrame:
    """Exponent k of solve_s ~ c T^k per (N, mode, start), fitted on the converged rows."""
    out = []
    for (n, mode, start), g in df[df["status"].str.startswith(CONVERGED)].groupby(["N", "mode", "start"]):
        if g["T"].nunique() >= 2:
            k = np.polyfit(np.log(g["T"]), np.log(g["solve_s"]), 1)[0]
            k_iter = np.polyfit(np.log(g["T"]), np.log(g["ms_per_iter"]), 1)[0]
            out.append({"N": n, "mode": mode, "start": start, "horizons": ",".join(map(str, sorted(g["T"]))),
                        "k_solve": k, "k_ms_per_iter": k_iter})
    return pd.DataFrame(out)


def figure(df: pd.DataFrame) -> None:
    """Solve time against T per (N, mode, start); hollow markers are capped or failed solves."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (n, mode, start), g in df.groupby(["N", "mode", "start"]):
        g = g.sort_values("T")
        line, = ax.plot(g["T"], g["solve_s"], "-", lw=1, label=f"N={n} {mode} {start}")
        ok = g["status"].str.startswith(CONVERGED)
        ax.plot(g["T"][ok], g["solve_s"][ok], "o", color=line.get_color(), ms=4)
        ax.plot(g["T"][~ok], g["solve_s"][~ok], "o", mfc="none", color=line.get_color(), ms=6)
    ax.axhline(10, color="r", lw=0.8, ls=":", label="target T = 60: 10 s")
    ax.axhline(60, color="r", lw=0.8, ls="--", label="target T = 120: 60 s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("horizon T [slots]")
    ax.set_ylabel("Ipopt wall time [s]")
    ax.set_title("Whole-horizon OCP solve time (hollow: not converged)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(RESULTS / "ocp_scaling.png", dpi=120)
    plt.close(fig)


def study(cases) -> pd.DataFrame:
    rows = []
    spawn = multiprocessing.get_context("spawn")
    for n, T in cases:
        with spawn.Pool(1) as pool:
            rows += pool.apply(case_rows, (n, T))
        print(f"N = {n}, T = {T} done", flush=True)
    return pd.DataFrame(rows)


def main(quick: bool) -> pd.DataFrame:
    if quick:
        cases = [(3, 10), (3, 20)]
    else:
        cases = [(3, T) for T in HORIZONS] + [(n, T) for n in SWARMS[1:] for T in HORIZONS[:4]]
    df = study(cases)
    write("ocp_scaling", df)
    figure(df)
    show("Study 3, whole-horizon OCP (Ipopt + MUMPS): iterations, time and memory per (N, T)", df)
    fit = growth(df)
    write("ocp_growth", fit)
    show("Study 3, growth exponent k of solve time ~ T^k (converged rows)", fit)
    return df
