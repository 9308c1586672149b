"""Study 5c, what verifying the bound's dual costs, and where it matters.

`python -m benchmarks --only bound-verify [--quick]` computes `ocp.lower_bound` (seed 0, run 0) on the default
scenario at T = 10 and 60, at N = 6, at `radio.kappa_s` = 1e-11, 1e-12 and 1e-13 (T = 10: there the data of
the conic problem span 12 decades), and on configs/paper.toml at T = 20 and 60 (quick: the T = 10 cases only).
Per case, from `ocp.lower_bound`: Clarabel's status, whether a second (regularised) solve was needed, whether the
bound is certified, Clarabel's dual objective, the verified bound, the correction relative to the dual objective;
and the wall seconds of the first solve and of the verification alone.  At T = 10 it also
flies rhao-mm and scores it: `rhao_mm_vs_dual` < 0 means a feasible plan lies below Clarabel's dual objective,
which therefore is no bound; `rhao_mm_vs_bound` must be >= 0.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from ocp import Scenario, draw_realisation, evaluate, load_scenario, lower_bound
from ocp import bound as bound_module
from rhao import make_policy, run

from .common import show, write

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.toml"


def _cases(quick: bool) -> list[tuple[str, Scenario, int]]:
    sc = Scenario()
    cases = [("default", sc, 10)] + [(f"kappa_s={k:g}", sc.replace(**{"radio.kappa_s": k}), 10)
                                     for k in (1e-11, 1e-12, 1e-13)]
    if not quick:
        paper = load_scenario(PAPER)
        cases += [("default", sc, 60), ("N=6", sc.replace(**{"fleet.n_muav": 6}), 60),
                  ("paper.toml", paper, 20), ("paper.toml", paper, 60)]
    return cases


def _one(name: str, sc: Scenario, T: int) -> dict:
    real = draw_realisation(sc, 0, 0)
    conic = bound_module._relaxation(sc, bound_module.path_cuts(sc, real.target_positions, T), T)
    t0 = time.perf_counter()
    raw = bound_module._solve(conic, bound_module.SOLVER_OPTIONS)
    t1 = time.perf_counter()
    bound_module.verified_bound(conic.A, conic.b, conic.q, np.asarray(raw.z), conic.layout, conic.box_lo,
                                conic.box_hi)
    t2 = time.perf_counter()
    b = lower_bound(sc, real, T)                     # what compare reports (with its second solve, if any)
    row = {"case": name, "T": T, "status": b.status, "retried": b.retried, "certified": b.certified,
           "clarabel_dual": b.dual, "verified": b.value, "correction_rel": b.correction / b.dual,
           "solve_s": t1 - t0, "verify_s": t2 - t1}
    if T <= 10:
        m = evaluate(run(sc, real, make_policy("rhao-mm", sc), horizon=T), real.target_positions, sc)
        row.update(rhao_mm_feasible=m.feasible, rhao_mm_vs_dual=m.mean_rho / b.dual - 1,
                   rhao_mm_vs_bound=m.mean_rho / b.value - 1)
    return row


def main(quick: bool) -> pd.DataFrame:
    df = pd.DataFrame([_one(*case) for case in _cases(quick)])
    write("bound_verification", df)
    show("Study 5c: the verified bound against Clarabel's dual objective (seed 0, run 0)", df)
    return df
