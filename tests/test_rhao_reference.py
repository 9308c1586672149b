"""RHAO's compiled Block 2 against today's array physics and a per-MUAV reference, on identical inputs, under the
same loop.

Algorithm 1's loop exists once (`rhao.blocks.sca_trajectory`, rhao-prox's in `rhao.prox.sca_proximal`); it runs on
callables.  Three physics are fed to it here: the compiled one (`rhao.compiled.CompiledPhysics`, CasADi Functions
of `ocp.model`: RHAO's default), the array one (`rhao.blocks.ArrayPhysics`, numpy on the whole swarm: the oracle)
and a reference written here (`model.delta_opt` and `model.fim_single` one MUAV at a time, the closed-form gradient
per MUAV); and three SOCPs: the compiled assembly (`CompiledTrajectorySOCP`), the array one
(`ClarabelTrajectorySOCP`) and each SOCP assembled pair by pair into a freshly built Clarabel solver.

Faithful RHAO's closed loop is chaotic (one ulp grows to about 100 m within a horizon, docs/testing.md), and so
is its SCA within one slot.  So nothing here compares two closed loops.  Closed loops of the compiled RHAO record
the observations they visit (several trajectories, with energy-critical slots: slots where Block 1 admits charging
pairs) and every SCA iterate; all implementations are then fed those same inputs:

* every SCA iteration: delta*, rho_t and the sensing gradient to rounding amplified by the conditioning of J, and
  the SOCPs to Clarabel's accuracy (the same optimal value, every solution feasible);
* every slot: Block 1 identical, Block 2 from the recorded observation to the tolerance its iteration supports
  (rhao-mm's line search and rhao-prox's majorisation contract, faithful RHAO's full steps do not).
"""

import functools

import clarabel
import numpy as np
import pytest
from scipy import sparse

from ocp import Scenario, draw_realisation, model
from rhao import RHAOSettings, make_policy, run
from rhao.blocks import ArrayPhysics, ClarabelTrajectorySOCP, SCAResult, delta_star, sca_trajectory
from rhao.compiled import CompiledPhysics, CompiledTrajectorySOCP
from rhao.policy import RHAO, RHAOMonotone
from rhao.prox import ProximalSOCP, RHAOProximal, sca_proximal


class PerMUAVPhysics:
    """The reference physics: one MUAV at a time, in the loop's callable form (`ArrayPhysics.bind`)."""

    def __init__(self, sc):
        self.sc = sc

    def bind(self, j_pred, xi, delta=None):
        sc = self.sc

        def at(q):
            split = np.array([model.delta_opt(qn, sc.radio) for qn in q]) if delta is None else delta
            total = np.zeros((6, 6))
            for qn, dn in zip(q, split, strict=True):
                total = total + model.fim_single(qn, xi, dn, sc.radio)
            psi = np.linalg.inv(j_pred + total)
            return split, float(np.trace(psi)), psi

        def gradient(q, split, psi):
            """w_n = (2 c_n / d_n^6) [A e_n - 3 (e_n^T A e_n / d_n^2) e_n], one MUAV at a time."""
            A = (psi @ psi)[:3, :3]
            w = np.zeros((len(q), 3))
            for n in range(len(q)):
                e = q[n] - xi
                d2 = np.add.reduce(e * e)
                c = split[n] * sc.radio.p_tx / sc.radio.kappa_s
                Ae = e @ A
                w[n] = 2 * c / d2 ** 3 * (Ae - 3 * np.add.reduce(e * Ae) / d2 * e)
            return w

        return at, gradient


class FreshSOCP:
    """The SOCP of `ClarabelTrajectorySOCP`, built from scratch each time: the shortcut, else a fresh Clarabel
    solve.  `interior` counts the solves that reached Clarabel."""

    def __init__(self, sc):
        self.sc, self.interior = sc, 0

    def solve(self, w, start, iterate):
        sc = self.sc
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
            return start + x, "optimal"
        self.interior += 1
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
        cones = [clarabel.NonnegativeConeT(K)] + [clarabel.SecondOrderConeT(3)] * N
        solver = clarabel.DefaultSolver(sparse.csc_matrix((2 * N, 2 * N)), -np.ravel(w) / float(np.abs(w).max()),
                                        A, np.array(b), cones, settings)
        sol = solver.solve()
        assert str(sol.status) in ("Solved", "AlmostSolved"), sol.status
        return start + r * np.array(sol.x).reshape(N, 2), "optimal"


def _swarm(n):
    """The default scenario with N MUAVs on a ring wide enough for the safety distance, M = ceil(N / 2)."""
    sc = Scenario()
    radius = max(sc.fleet.formation_radius, 1.5 * sc.fleet.d_safe / (2 * np.sin(np.pi / n)))
    return sc.replace(**{"fleet.n_muav": n, "fleet.n_cuav": -(-n // 2), "fleet.formation_radius": radius})


# (method, N, T, runs): faithful RHAO on two trajectories of N = 3 (their energy-critical slots included) and one
# of N = 6; rhao-mm and rhao-prox on one each
CASES = [("rhao", 3, 60, (0, 1)), ("rhao-mm", 3, 60, (0,)), ("rhao-prox", 3, 40, (0,)), ("rhao", 6, 25, (0,)),
         ("rhao-mm", 6, 25, (0,))]
IDS = [f"{m}-N{n}" for m, n, _, _ in CASES]


@functools.cache
def _recorded(method, n, horizon, runs):
    """Closed loops of the compiled `method`: the observations they visited, and per slot the inputs of every SOCP
    its SCA solved ((w, start, iterate), rhao-prox: (w, weight, start, iterate))."""
    sc = _swarm(n).replace(horizon=horizon)
    policy = make_policy(method, sc)
    assert isinstance(policy.physics, CompiledPhysics)
    observations, iterations = [], []
    step = policy.step
    socp = policy.prox if method == "rhao-prox" else policy.socp
    solve = socp.solve

    def recording_step(obs):
        observations.append(obs)
        iterations.append([])
        return step(obs)

    def recording_solve(*args):
        iterations[-1].append(tuple(np.copy(a) for a in args))
        return solve(*args)

    policy.step, socp.solve = recording_step, recording_solve
    plans = [run(sc, draw_realisation(sc, 0, r), policy) for r in runs]
    return sc, plans, observations, iterations


def _relative(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-300))


def _physics_discrepancies(sc, observations, iterations, fixed_delta=False, compiled=None):
    """The largest differences of the compiled and array physics from the reference on the recorded SCA iterates:
    delta* (absolute), rho_t (relative) and the gradient (relative to its largest entry); the compiled ones also
    in units of cond(J) eps at each iterate (`_ulps`); and the largest cond(J) met."""
    compiled = compiled or CompiledPhysics(sc)
    array, reference = ArrayPhysics(sc), PerMUAVPhysics(sc)
    worst = {f"{kind}_{key}": 0.0 for kind in ("compiled", "array") for key in ("delta", "rho", "gradient")}
    worst |= {"compiled_rho_ulps": 0.0, "compiled_gradient_ulps": 0.0}
    cond = 0.0
    for obs, its in zip(observations, iterations, strict=True):
        fixed = delta_star(obs.muav, sc) if fixed_delta else None
        bound = {k: p.bind(obs.j_pred, obs.xi_pred, fixed) for k, p in
                 (("compiled", compiled), ("array", array), ("reference", reference))}
        for args in its:
            iterate = args[-1]
            q = np.column_stack([iterate, np.full(len(iterate), sc.fleet.altitude)])
            got = {}
            for kind, (at, gradient) in bound.items():
                delta, rho, aux = at(q)
                got[kind] = (delta, rho, gradient(q, delta, aux))
            ref = got["reference"]
            here = np.linalg.cond(obs.j_pred + model.measurement_fim(q, obs.xi_pred, ref[0], sc.radio))
            cond = max(cond, here)
            for kind in ("compiled", "array"):
                delta, rho, w = got[kind]
                errors = dict(delta=float(np.abs(delta - ref[0]).max()), rho=abs(rho - ref[1]) / ref[1],
                              gradient=_relative(w, ref[2]))
                for key, value in errors.items():
                    worst[f"{kind}_{key}"] = max(worst[f"{kind}_{key}"], value)
                    if kind == "compiled" and key != "delta":
                        worst[f"{kind}_{key}_ulps"] = max(worst[f"{kind}_{key}_ulps"], value / (here * EPS))
    return worst, cond


def _socp_discrepancies(sc, iterations):
    """The largest differences of the compiled and array SOCPs from a fresh solve on the recorded inputs: the
    optimal value of the linear objective -w.x in units of its largest possible value sum |w| r, and the worst
    constraint violation of any of the three solutions; and how many fresh solves reached Clarabel."""
    fast, array, fresh = CompiledTrajectorySOCP(sc), ClarabelTrajectorySOCP(sc), FreshSOCP(sc)
    r = sc.fleet.v_max_muav * sc.tau
    worst = dict(compiled_value=0.0, array_value=0.0, feasibility=0.0)
    for its in iterations:
        for w, start, iterate in its:
            ref, _ = fresh.solve(w, start, iterate)
            scale = np.abs(w).sum() * r
            for kind, socp in (("compiled", fast), ("array", array)):
                xy, status = socp.solve(w, start, iterate)
                assert status == "optimal"
                worst[f"{kind}_value"] = max(worst[f"{kind}_value"], abs(np.sum(w * (xy - ref))) / scale)
                worst["feasibility"] = max(worst["feasibility"], _infeasibility(xy, start, iterate, sc))
            worst["feasibility"] = max(worst["feasibility"], _infeasibility(ref, start, iterate, sc))
    return worst, fresh.interior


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


# Tolerances.  The array physics is the reference's formulas in another order over the swarm: a few ulps (1e-14 of
# delta, 1e-12 of rho and the gradient).  The compiled physics inverts J by CasADi's symbolic elimination instead of
# LAPACK's pivoted LU and differentiates model.rho instead of evaluating the closed form: a backward-stable inverse
# errs by about cond(J) ulps, so rho_t and the gradient (relative to its largest entry) may differ by a few
# cond(J) eps at each iterate; cond(J) runs from ~8 to ~1e6 along these trajectories.  Measured: at most 0.23
# cond(J) eps for rho and 1.05 cond(J) eps for the gradient (2e-13 relative at worst); delta* (the same formula,
# no inverse) to one ulp.  Both SOCPs stop at Clarabel's default tolerances (1e-8, relative): their optimal values
# agree to about that, in units of sum |w| r (measured: 2.3e-9 for the compiled one, whose iterative refinement is
# off, 0 for the array one), and every solution is feasible to 2e-8.
EPS = np.finfo(float).eps
ARRAY_TOL = dict(array_delta=1e-14, array_rho=1e-12, array_gradient=1e-12)
COMPILED_TOL = dict(compiled_delta=2 * EPS, compiled_rho_ulps=1.0, compiled_gradient_ulps=8.0)
SOCP_TOL = dict(compiled_value=1e-7, array_value=1e-7, feasibility=1e-7)


@pytest.mark.parametrize(("method", "n", "horizon", "runs"), CASES, ids=IDS)
def test_every_sca_iteration_matches_the_reference_on_the_same_inputs(method, n, horizon, runs):
    sc, plans, observations, iterations = _recorded(method, n, horizon, runs)
    worst, _ = _physics_discrepancies(sc, observations, iterations, fixed_delta=method == "rhao-prox")
    for key, tol in (ARRAY_TOL | COMPILED_TOL).items():
        assert worst[key] <= tol, (key, worst)
    if method != "rhao-prox":
        socp, interior = _socp_discrepancies(sc, iterations)
        assert interior > 10                     # the fresh solver solved SOCPs, not only the shortcut
        for key, tol in SOCP_TOL.items():
            assert socp[key] <= tol, (key, socp)
    if horizon >= 60:
        assert any(plan.wpt_power.any() for plan in plans)              # Blocks 3 and 4 took part


def test_the_iteration_check_catches_a_gradient_wrong_in_the_ninth_digit():
    """The comparison can fail: a compiled gradient off by a relative 1e-9 in one MUAV's x component."""
    sc, _, observations, iterations = _recorded(*CASES[0])

    class Wrong(CompiledPhysics):
        def bind(self, j_pred, xi, delta=None):
            at, gradient = super().bind(j_pred, xi, delta)

            def wrong(q, split, aux):
                w = gradient(q, split, aux).copy()
                w[0, 0] *= 1 + 1e-9
                return w

            return at, wrong

    worst, _ = _physics_discrepancies(sc, observations[:10], iterations[:10], compiled=Wrong(sc))
    assert worst["compiled_gradient_ulps"] > COMPILED_TOL["compiled_gradient_ulps"]


# Whole slots from the recorded observations.  rhao-mm's Armijo steps and rhao-prox's majorised steps contract: their
# slots agree to well under a millimetre (measured: 0.6 mm and 3e-8 of rho at worst, rhao-mm at N = 6; rhao-prox
# 1e-13 m).  Faithful RHAO's full steps do not: two solves of the same SOCP to Clarabel's accuracy move its final
# iterate by up to centimetres and its rho by up to 1e-3 relative (measured: 3 cm and 1.7e-4).
SLOT_TOL = {"rhao-mm": dict(position=1e-3, rho=1e-7), "rhao-prox": dict(position=1e-3, rho=1e-7),
            "rhao": dict(position=0.5, rho=1e-2)}
OLD = {"rhao": RHAO, "rhao-mm": RHAOMonotone, "rhao-prox": RHAOProximal}


def _reference_block2(method, policy, obs, sc):
    """Block 2 of `method` from `obs` on the reference physics (and, but for rhao-prox, the fresh SOCP)."""
    s = policy.settings
    if method == "rhao-prox":
        return sca_proximal(ProximalSOCP(sc), obs.j_pred, obs.xi_pred, obs.muav, sc, s.eps, s.max_iter, True,
                            PerMUAVPhysics(sc))[0]
    return sca_trajectory(FreshSOCP(sc), obs.j_pred, obs.xi_pred, obs.muav, sc, s.eps, s.max_iter,
                          s.armijo if s.line_search else None, PerMUAVPhysics(sc))


@pytest.mark.parametrize(("method", "n", "horizon", "runs"), CASES, ids=IDS)
def test_every_slot_of_blocks_1_and_2_matches_the_old_implementation_from_the_same_observation(method, n, horizon,
                                                                                                runs):
    """Block 1 of the compiled policy and of the old one (kernel "array") identical; Block 2 of both, and on the
    first trajectory's slots also the reference loop's, to the tolerance of the slot's iteration."""
    sc, _, observations, _ = _recorded(method, n, horizon, runs)
    new = make_policy(method, sc)
    old = OLD[method](sc, RHAOSettings(kernel="array"))
    tol = SLOT_TOL[method]
    critical = 0
    for k, obs in enumerate(observations):
        pairs = new.admission(obs)                                               # Block 1
        assert pairs == old.admission(obs)
        critical += bool(pairs)
        fast, _ = new.trajectory(obs)                                            # Block 2
        references = [old.trajectory(obs)[0]]
        if k < horizon:                                                          # the first trajectory's slots
            references.append(_reference_block2(method, new, obs, sc))
        for ref in references:
            assert isinstance(ref, SCAResult)
            assert np.abs(fast.positions - ref.positions).max() <= tol["position"], obs.t
            assert fast.rho_path[-1] == pytest.approx(ref.rho_path[-1], rel=tol["rho"]), obs.t
        np.testing.assert_allclose(fast.delta, delta_star(fast.positions, sc), rtol=1e-15, atol=1e-15)
        if method != "rhao":
            assert fast.monotone, obs.t
    assert critical > 0 or horizon < 60                                          # energy-critical slots met
