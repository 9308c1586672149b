"""Study 1: RHAO time per slot, Blocks 1-4 separately, Block 2's SOCP calls, and SCA iterations, for growing swarms."""

from __future__ import annotations

import math
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ocp import draw_realisation  # noqa: E402
from rhao import make_policy, run  # noqa: E402

from .common import RESULTS, show, swarm, write  # noqa: E402


class _TimedSolver:
    """Clarabel's `DefaultSolver` with the CPU time of its `update` and `solve` calls added up."""

    def __init__(self, solver):
        self.solver, self.cpu = solver, 0.0

    def update(self, **data):
        c0 = time.process_time()
        self.solver.update(**data)
        self.cpu += time.process_time() - c0

    def solve(self):
        c0 = time.process_time()
        out = self.solver.solve()
        self.cpu += time.process_time() - c0
        return out


def study(sizes=(3, 5, 10, 20, 50), horizon: int = 30, runs: int = 2) -> pd.DataFrame:
    rows = []
    for n in sizes:
        sc = swarm(n, horizon)
        policy = make_policy("rhao", sc)
        policy.socp.solver = clarabel = _TimedSolver(policy.socp.solver)
        logs, cpu = [], 0.0
        for r in range(runs):
            real = draw_realisation(sc, 0, r)
            c0 = time.process_time()                 # CPU time: less sensitive to other jobs than wall time
            logs += run(sc, real, policy).info.slots
            cpu += time.process_time() - c0
        step = np.array([s["step_time"] for s in logs])
        blocks = np.array([s["block_time"] for s in logs])
        its = np.array([s["sca_iterations"] for s in logs])
        socp = np.array([s["solve_time"] for s in logs])           # inside socp.solve: assembly + Clarabel
        rows.append({"N": n, "M": math.ceil(n / 2), "slots": len(logs), "cpu_ms_per_slot": 1e3 * cpu / len(logs),
                     "clarabel_cpu_ms_per_slot": 1e3 * clarabel.cpu / len(logs),
                     "slot_ms_median": 1e3 * np.median(step),
                     "slot_ms_p10": 1e3 * np.percentile(step, 10), "slot_ms_p90": 1e3 * np.percentile(step, 90),
                     **{f"block{k + 1}_ms": 1e3 * np.median(blocks[:, k]) for k in range(4)},
                     "socp_ms_median": 1e3 * np.median(socp), "rest_of_block2_ms": 1e3 * np.median(blocks[:, 1] - socp),
                     "sca_iter_median": float(np.median(its)), "sca_iter_mean": float(its.mean()),
                     "ms_per_sca_iter": 1e3 * np.median(blocks[:, 1] / its),
                     "real_time_factor": sc.tau / np.median(step)})
    return pd.DataFrame(rows)


def figure(df: pd.DataFrame) -> None:
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ax.errorbar(df["N"], df["slot_ms_median"], yerr=[df["slot_ms_median"] - df["slot_ms_p10"],
                                                     df["slot_ms_p90"] - df["slot_ms_median"]],
                fmt="o-", capsize=3, label="whole slot (median, p10-p90)")
    for k, style in zip(range(1, 5), ("s--", "^--", "v--", "d--"), strict=True):
        ax.plot(df["N"], df[f"block{k}_ms"], style, ms=4, label=f"Block {k} (median)")
    ax.axhline(2, color="r", lw=0.8, ls=":", label="target at N = 3: 2 ms")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("MUAVs N (M = ceil(N/2))")
    ax.set_ylabel("time per slot [ms]")
    ax.set_title("RHAO time per slot")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "rhao_scaling.png", dpi=120)
    plt.close(fig)


def main(quick: bool) -> pd.DataFrame:
    df = study(sizes=(3, 5, 10) if quick else (3, 5, 10, 20, 50), horizon=10 if quick else 30, runs=1 if quick else 2)
    write("rhao_scaling", df)
    figure(df)
    show("RHAO time per slot (Blocks 1-4), SCA iterations, real-time factor = tau / median slot time", df)
    return df
