"""Study 2: the SCA subproblem three ways on the same inputs.

cvxpy rebuilt for every solve, cvxpy with Parameters (DPP, built once), and our assembly through
Clarabel's own API (`rhao.blocks.ClarabelTrajectorySOCP`), with and without its exact closed-form
shortcut (taken when no linearised collision row binds).  All are solved by Clarabel.
"""

from __future__ import annotations

import functools

import cvxpy as cp
import numpy as np
import pandas as pd

from ocp import draw_realisation, model
from rhao.blocks import ClarabelTrajectorySOCP, TrajectorySOCP, delta_star, sensing_gradient

from .common import repeat, show, swarm, write


def rebuilt_solve(w, start, iterate, sc):
    """The SOCP built from constants every time (how a first implementation would do it)."""
    N = len(start)
    x = cp.Variable((N, 2))
    r = sc.fleet.v_max_muav * sc.tau
    cons = [cp.norm(x[n]) <= r for n in range(N)]
    for i in range(N):
        for j in range(i + 1, N):
            d = iterate[i] - iterate[j]
            cons.append(2 * d @ (x[i] - x[j]) >= sc.fleet.d_safe ** 2 + d @ d - 2 * d @ (start[i] - start[j]))
    cp.Problem(cp.Minimize(-cp.sum(cp.multiply(w, x))), cons).solve(solver=cp.CLARABEL)
    return start + x.value


def instances(n: int, count: int):
    """Realistic inputs: sensing gradients at the start of RHAO's first slot on `count` realisations."""
    sc = swarm(n)
    F, Q, J0 = model.dynamics(sc)
    out = []
    for r in range(count):
        real = draw_realisation(sc, 1, r)
        xi = (F @ (real.initial_estimate()))[:3]
        jp = model.predict_fim(J0, F, Q)
        q = sc.muav_initial
        w = sensing_gradient(jp, q, xi, delta_star(q, sc), sc)[:, :2]
        out.append((w / np.abs(w).max(), q[:, :2], q[:, :2]))
    return sc, out


def study(sizes=(3, 10, 50), repeats: int = 30) -> pd.DataFrame:
    rows = []
    for n in sizes:
        sc, cases = instances(n, 5)
        dpp, ours = TrajectorySOCP(sc), ClarabelTrajectorySOCP(sc)
        interior = ClarabelTrajectorySOCP(sc, shortcut=False)
        case = cases[0]
        t_rebuilt = repeat(functools.partial(rebuilt_solve, *case, sc), max(3, repeats // 10))
        t_dpp = repeat(functools.partial(dpp.solve, *case), repeats)
        t_ip = repeat(functools.partial(interior.solve, *case), repeats * 5)
        t_ours = repeat(functools.partial(ours.solve, *case), repeats * 5)
        diff = max(max(np.abs(ours.solve(*c)[0] - dpp.solve(*c)[0]).max(),
                       np.abs(interior.solve(*c)[0] - rebuilt_solve(*c, sc)).max()) for c in cases)
        rows.append({"N": n, "rebuilt_ms": 1e3 * t_rebuilt[0], "dpp_ms": 1e3 * t_dpp[0],
                     "clarabel_ms": 1e3 * t_ip[0], "clarabel_shortcut_ms": 1e3 * t_ours[0],
                     "rebuilt_over_clarabel": t_rebuilt[0] / t_ip[0], "dpp_over_clarabel": t_dpp[0] / t_ip[0],
                     "max_position_diff_m": diff})
    return pd.DataFrame(rows)


def main(quick: bool) -> pd.DataFrame:
    df = study(sizes=(3, 10) if quick else (3, 10, 50), repeats=10 if quick else 40)
    write("socp_backends", df)
    show("SCA subproblem: cvxpy rebuilt / cvxpy DPP / our Clarabel assembly (median per solve)", df)
    return df
