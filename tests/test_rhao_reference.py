"""RHAO's vectorised Block 2 against a straightforward reference kept here: the same plans, to 1e-12.

Faithful RHAO's closed loop is chaotic: a relative change of 1e-15 in one sensing gradient moves the MUAVs
by metres within about 15 slots (docs/benchmarks.md).  "The same plans to 1e-12" therefore means that every
number the SCA computes is the same, and this test demands it.  The reference evaluates the physics one MUAV
at a time (`model.delta_opt` and `model.fim_single` on single vectors, the gradient formula per MUAV),
assembles each SOCP pair by pair into a freshly built Clarabel solver (no re-use of the one built per
scenario), and runs Algorithm 1's loop as written, with and without the line search.  It replaces Block 2
of the policy; Blocks 1, 3 and 4 and the closed loop are shared.
"""

import sys

import clarabel
import numpy as np
import pytest
from scipy import sparse

from ocp import Scenario, draw_realisation, model
from rhao import make_policy, run
from rhao import policy as policy_module
from rhao.blocks import SCAResult


def _delta(q, sc):
    return np.array([model.delta_opt(qn, sc.radio) for qn in q])


def _psi(j_pred, q, xi, delta, sc):
    total = np.zeros((6, 6))
    for qn, dn in zip(q, delta, strict=True):
        total = total + model.fim_single(qn, xi, dn, sc.radio)
    return np.linalg.inv(j_pred + total)


def _gradient(psi, q, xi, delta, sc):
    """w_n = (2 c_n / d_n^6) [A e_n - 3 (e_n^T A e_n / d_n^2) e_n], one MUAV at a time."""
    A = (psi @ psi)[:3, :3]
    w = np.zeros((len(q), 3))
    for n in range(len(q)):
        e = q[n] - xi
        d2 = np.add.reduce(e * e)
        c = delta[n] * sc.radio.p_tx / sc.radio.kappa_s
        Ae = e @ A
        w[n] = 2 * c / d2 ** 3 * (Ae - 3 * np.add.reduce(e * Ae) / d2 * e)
    return w


def _socp(w, start, iterate, sc):
    """The SOCP of `ClarabelTrajectorySOCP`, built from scratch: the shortcut, else a fresh Clarabel solve."""
    N, r = len(w), sc.fleet.v_max_muav * sc.tau
    pairs = [(i, j) for i in range(N) for j in range(i + 1, N)]
    x = np.zeros((N, 2))
    for n in range(N):
        norm = np.sqrt(np.add.reduce(w[n] * w[n]))
        if norm > 0:
            x[n] = r * w[n] / norm
    rows, cols, vals, b = [], [], [], []
    shortcut = True
    for k, (i, j) in enumerate(pairs):
        d = iterate[i] - iterate[j]
        dd = np.add.reduce(d * d)
        rhs = sc.fleet.d_safe ** 2 + dd - 2 * np.add.reduce(d * (start[i] - start[j]))
        shortcut &= bool(2 * np.add.reduce(d * (x[i] - x[j])) >= rhs)
        unit = d / np.sqrt(dd)
        rows += [k] * 4
        cols += [2 * i, 2 * i + 1, 2 * j, 2 * j + 1]
        vals += [-unit[0], -unit[1], unit[0], unit[1]]
        b.append(-rhs / (2 * r * np.sqrt(dd)))
    if shortcut:
        return start + x
    K = len(pairs)
    for n in range(N):                                      # s = (1, x_n) in a second-order cone
        rows += [K + 3 * n + 1, K + 3 * n + 2]
        cols += [2 * n, 2 * n + 1]
        vals += [-1.0, -1.0]
        b += [1.0, 0.0, 0.0]
    A = sparse.coo_matrix((vals, (rows, cols)), shape=(K + 3 * N, 2 * N)).tocsc()
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.presolve_enable = False
    settings.equilibrate_enable = False
    settings.input_sparse_dropzeros = False
    solver = clarabel.DefaultSolver(sparse.csc_matrix((2 * N, 2 * N)), -np.ravel(w) / float(np.abs(w).max()), A,
                                    np.array(b), [clarabel.NonnegativeConeT(K)] + [clarabel.SecondOrderConeT(3)] * N,
                                    settings)
    sol = solver.solve()
    assert str(sol.status) in ("Solved", "AlmostSolved"), sol.status
    return start + r * np.array(sol.x).reshape(N, 2)


def _reference_sca(socp, j_pred, xi, start, sc, eps, max_iter, line_search=None):
    """Algorithm 1's Block 2 (and rhao-mm's Armijo variant) as written, on the functions above."""
    H = sc.fleet.altitude

    def at(q):
        delta = _delta(q, sc)
        psi = _psi(j_pred, q, xi, delta, sc)
        return delta, psi, float(np.trace(psi))

    q = start.copy()
    delta, psi, rho = at(q)
    rho_path, surrogate, steps, it, stop = [rho], [rho], [], 0, "tolerance"
    while it < max_iter:
        w = _gradient(psi, q, xi, delta, sc)
        new = np.column_stack([_socp(w[:, :2], start[:, :2], q[:, :2], sc), np.full(len(q), H)])
        it += 1
        if line_search is None:
            surrogate.append(rho_path[-1] - float(np.sum(w * (new - q))))
            q = new
            delta, psi, rho = at(q)
            rho_path.append(rho)
            steps.append(1.0)
            if abs(surrogate[-1] - surrogate[-2]) <= eps:
                break
            continue
        direction = new - q
        predicted = float(np.sum(w * direction))
        if predicted <= 0.0:
            steps.append(0.0)
            stop = "stationary"
            break
        s = 1.0
        for _ in range(line_search.max_backtracks + 1):
            trial = q + s * direction
            t_delta, t_psi, t_rho = at(trial)
            if t_rho < rho and t_rho <= rho - line_search.c1 * s * predicted:
                break
            s *= line_search.shrink
        else:
            steps.append(0.0)
            stop = "rejected"
            break
        steps.append(s)
        surrogate.append(rho - s * predicted)
        decrease = rho - t_rho
        q, delta, psi, rho = trial, t_delta, t_psi, t_rho
        rho_path.append(rho)
        if decrease <= eps * rho_path[-2]:
            break
    else:
        stop = "max_iter"
    return SCAResult(q, delta, it, rho_path, surrogate, "optimal" if stop != "max_iter" else stop, 0.0, steps, stop)


def _swarm(n):
    """The default scenario with N MUAVs on a ring wide enough for the safety distance, M = ceil(N / 2)."""
    sc = Scenario()
    radius = max(sc.fleet.formation_radius, 1.5 * sc.fleet.d_safe / (2 * np.sin(np.pi / n)))
    return sc.replace(**{"fleet.n_muav": n, "fleet.n_cuav": -(-n // 2), "fleet.formation_radius": radius})


@pytest.mark.parametrize("method", ["rhao", "rhao-mm"])
@pytest.mark.parametrize(("n", "horizon", "runs"), [(3, 60, (0, 1)), (6, 25, (0,))])
def test_block2_reproduces_the_per_muav_reference(method, n, horizon, runs, monkeypatch):
    sc = _swarm(n).replace(horizon=horizon)
    fast = make_policy(method, sc)
    plans = [run(sc, draw_realisation(sc, 0, r), fast) for r in runs]
    built = []
    with monkeypatch.context() as m:
        m.setattr(policy_module, "sca_trajectory", _reference_sca)
        m.setattr(clarabel, "DefaultSolver", lambda *a: built.append(1) or _DefaultSolver(*a))
        slow = make_policy(method, sc)
        refs = [run(sc, draw_realisation(sc, 0, r), slow) for r in runs]
    assert len(built) > 10                       # the reference solved SOCPs, not only the shortcut
    for plan, ref in zip(plans, refs, strict=True):
        for field in ("muav", "cuav", "delta", "admission", "wpt_power"):
            np.testing.assert_allclose(getattr(plan, field), getattr(ref, field), rtol=0, atol=1e-12, err_msg=field)
        assert [s["sca_iterations"] for s in plan.info.slots] == [s["sca_iterations"] for s in ref.info.slots]
        np.testing.assert_allclose(np.concatenate([s["rho_path"] for s in plan.info.slots]),
                                   np.concatenate([s["rho_path"] for s in ref.info.slots]), rtol=1e-12, atol=0)
    if horizon >= 60:
        assert any(p.wpt_power.any() for p in plans)      # Blocks 3 and 4 took part


_DefaultSolver = clarabel.DefaultSolver


def test_the_comparison_detects_one_rounding_step(monkeypatch):
    """The comparison can fail: one ulp in the prediction FIM the reference sees changes RHAO's plan."""
    sc = Scenario().replace(horizon=30)
    plan = run(sc, draw_realisation(sc, 0, 0), make_policy("rhao", sc))

    def nudged(j_pred, q, xi, delta, sc_, psi=_psi):
        return psi(np.nextafter(j_pred, np.inf), q, xi, delta, sc_)

    with monkeypatch.context() as m:
        m.setattr(sys.modules[__name__], "_psi", nudged)
        m.setattr(policy_module, "sca_trajectory", _reference_sca)
        ref = run(sc, draw_realisation(sc, 0, 0), make_policy("rhao", sc))
    assert np.abs(plan.muav - ref.muav).max() > 1e-12
