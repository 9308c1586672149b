"""RHAO's vectorised Block 2 against a straightforward reference kept here, on identical inputs.

The reference evaluates the physics one MUAV at a time (`model.delta_opt` and `model.fim_single` on single
vectors, the gradient formula per MUAV), assembles each SOCP pair by pair into a freshly built Clarabel solver
(no re-use of the one built per scenario), and runs Algorithm 1's loop as written, with and without the line
search.

Faithful RHAO's closed loop is chaotic (one ulp grows to about 100 m within a horizon, docs/testing.md), and so
is its SCA within one slot (a fixed-point iteration with no step control: one slot on identical inputs moves by
up to centimetres between two BLAS kernel sets).  So nothing here compares two closed loops.  One closed loop of
the fast implementation records the observations it visits and every SCA iterate of every slot; both
implementations are then fed those same inputs:

* every SCA iteration: delta*, Psi = J^-1 and the sensing gradient to a few ulps of their scale, and the two
  SOCPs to Clarabel's accuracy (the same optimal value, both solutions feasible);
* every slot: the whole Block 2 from the recorded observation, to the tolerance its iteration supports
  (rhao-mm's line search contracts, faithful RHAO's step does not).
"""

import functools

import clarabel
import numpy as np
import pytest
from scipy import sparse

from ocp import Scenario, draw_realisation, model
from rhao import make_policy, run
from rhao.blocks import ClarabelTrajectorySOCP, SCAResult, delta_star, sensing_gradient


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
        return start + x, False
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
    return start + r * np.array(sol.x).reshape(N, 2), True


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
        new = np.column_stack([_socp(w[:, :2], start[:, :2], q[:, :2], sc)[0], np.full(len(q), H)])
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


CASES = [("rhao", 3, 60), ("rhao-mm", 3, 60), ("rhao", 6, 25), ("rhao-mm", 6, 25)]


@functools.cache
def _recorded(method, n, horizon):
    """One closed loop of the fast `method` (run 0): the observations it visited, and per slot the inputs
    (w, start, iterate) of every SOCP its SCA solved."""
    sc = _swarm(n).replace(horizon=horizon)
    policy = make_policy(method, sc)
    observations, iterations = [], []
    step, solve = policy.step, policy.socp.solve

    def recording_step(obs):
        observations.append(obs)
        iterations.append([])
        return step(obs)

    def recording_solve(w, start, iterate):
        iterations[-1].append((w.copy(), start.copy(), iterate.copy()))
        return solve(w, start, iterate)

    policy.step, policy.socp.solve = recording_step, recording_solve
    plan = run(sc, draw_realisation(sc, 0, 0), policy)
    return sc, plan, observations, iterations


def _iteration_discrepancies(sc, observations, iterations, gradient=None):
    """The largest relative differences of the fast physics and SOCP from the reference on the recorded SCA
    iterates, and how many of the reference's SOCPs reached Clarabel (not the closed-form shortcut)."""
    gradient = gradient or sensing_gradient
    socp = ClarabelTrajectorySOCP(sc)
    r = sc.fleet.v_max_muav * sc.tau
    worst = dict(delta=0.0, psi=0.0, gradient=0.0, socp_value=0.0, socp_feasibility=0.0)
    interior = 0
    for obs, its in zip(observations, iterations, strict=True):
        for w_xy, start, iterate in its:
            q = np.column_stack([iterate, np.full(len(iterate), sc.fleet.altitude)])
            delta = delta_star(q, sc)
            ref_delta = _delta(q, sc)
            worst["delta"] = max(worst["delta"], np.abs(delta - ref_delta).max())
            psi = np.linalg.inv(obs.j_pred + model.measurement_fim(q, obs.xi_pred, delta, sc.radio))
            ref_psi = _psi(obs.j_pred, q, obs.xi_pred, ref_delta, sc)
            worst["psi"] = max(worst["psi"], np.abs(psi - ref_psi).max() / np.abs(ref_psi).max())
            w = gradient(obs.j_pred, q, obs.xi_pred, delta, sc, psi)
            ref_w = _gradient(ref_psi, q, obs.xi_pred, ref_delta, sc)
            worst["gradient"] = max(worst["gradient"], np.abs(w - ref_w).max() / np.abs(ref_w).max())
            # the same SOCP (the recorded gradient) solved by both: the same optimal value of the linear
            # objective -w.x, in units of its largest possible value, and both solutions feasible
            fast_xy, _ = socp.solve(w_xy, start, iterate)
            ref_xy, solved = _socp(w_xy, start, iterate, sc)
            interior += solved
            scale = np.abs(w_xy).sum() * r
            worst["socp_value"] = max(worst["socp_value"],
                                      abs(np.sum(w_xy * (fast_xy - ref_xy))) / scale)
            worst["socp_feasibility"] = max(worst["socp_feasibility"],
                                            _infeasibility(fast_xy, start, iterate, sc),
                                            _infeasibility(ref_xy, start, iterate, sc))
    return worst, interior


def _infeasibility(xy, start, iterate, sc):
    """The worst violation of the SOCP's constraints at `xy`, relative to the speed-ball radius (C6a) and to
    d_safe^2 (the linearised collision rows)."""
    r = sc.fleet.v_max_muav * sc.tau
    ball = np.linalg.norm(xy - start, axis=1).max() / r - 1
    rows = []
    for i in range(len(xy)):
        for j in range(i + 1, len(xy)):
            d = iterate[i] - iterate[j]                  # 2 d.(q_i - q_j) >= d_safe^2 + |d|^2 (eq. coll_lin)
            rows.append(sc.fleet.d_safe ** 2 + d @ d - 2 * d @ (xy[i] - xy[j]))
    collision = max(rows, default=-np.inf) / sc.fleet.d_safe ** 2
    return max(ball, collision, 0.0)


# Tolerances.  delta*, Psi and the gradient are the same formulas in another order of operations: a few ulps,
# amplified by the conditioning of the 6x6 inverse.  Both SOCPs stop at Clarabel's default tolerances (1e-8,
# relative): their optimal values agree to about that, in units of sum |w| r.
ITERATION_TOL = dict(delta=1e-14, psi=1e-12, gradient=1e-12, socp_value=1e-7, socp_feasibility=1e-7)


@pytest.mark.parametrize(("method", "n", "horizon"), CASES)
def test_every_sca_iteration_matches_the_per_muav_reference_on_the_same_inputs(method, n, horizon):
    sc, plan, observations, iterations = _recorded(method, n, horizon)
    worst, interior = _iteration_discrepancies(sc, observations, iterations)
    assert interior > 10                         # the reference solved SOCPs, not only the shortcut
    for key, tol in ITERATION_TOL.items():
        assert worst[key] <= tol, (key, worst[key])
    if horizon >= 60:
        assert plan.wpt_power.any()              # Blocks 3 and 4 took part


def test_the_iteration_check_catches_a_gradient_wrong_in_the_sixth_digit():
    """The comparison can fail: a sensing gradient off by a relative 1e-6 in one MUAV's x component."""
    sc, _, observations, iterations = _recorded("rhao", 3, 60)

    def wrong(*args):
        w = sensing_gradient(*args)
        w[0, 0] *= 1 + 1e-6
        return w

    worst, _ = _iteration_discrepancies(sc, observations[:10], iterations[:10], gradient=wrong)
    assert worst["gradient"] > ITERATION_TOL["gradient"]


# Whole slots from the recorded observations.  rhao-mm's Armijo steps contract: its slots agree to well under a
# millimetre (measured: 3e-8 m at N = 3, 1.5e-5 m at N = 6).  Faithful RHAO's full steps do not: two solves of the
# same SOCP to Clarabel's accuracy move its final iterate by up to 6e-5 m at N = 3 and 4 cm at N = 6, and its rho
# by up to 3e-4 relative.
SLOT_TOL = {"rhao-mm": dict(position=1e-3, rho=1e-7), "rhao": dict(position=0.5, rho=1e-2)}


@pytest.mark.parametrize(("method", "n", "horizon"), CASES)
def test_every_slot_of_block2_matches_the_reference_from_the_same_observation(method, n, horizon):
    sc, _, observations, _ = _recorded(method, n, horizon)
    policy = make_policy(method, sc)
    s = policy.settings
    tol = SLOT_TOL[method]
    for obs in observations:
        fast, _ = policy.trajectory(obs)
        ref = _reference_sca(None, obs.j_pred, obs.xi_pred, obs.muav, sc, s.eps, s.max_iter,
                             s.armijo if s.line_search else None)
        assert np.abs(fast.positions - ref.positions).max() <= tol["position"], obs.t
        assert fast.rho_path[-1] == pytest.approx(ref.rho_path[-1], rel=tol["rho"]), obs.t
        np.testing.assert_allclose(fast.delta, delta_star(fast.positions, sc), rtol=0, atol=0)
        if s.line_search:
            assert fast.monotone and ref.monotone, obs.t
