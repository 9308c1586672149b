"""The certified lower bound (`ocp.bound`): the LMI is exactly the Loewner hypograph of Phi, every cut holds
for every reachable measurement, and the bound lies below every feasible plan, brute force included."""

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ocp import Plan, Scenario, draw_realisation, evaluate, model, static_plan
from ocp import bound as bound_module
from ocp.bound import lower_bound, noise_factor, path_cuts, phi_lmi
from ocp.reference import pursuit_plan, solve_references
from rhao import make_policy
from rhao import run as run_policy

T = 8
SC = Scenario().replace(horizon=T)


def _random_pd(rng, scale=1.0):
    a = rng.standard_normal((6, 6))
    return scale * (a @ a.T + 0.5 * np.eye(6))


# ---------------------------------------------------------------------------------------------
# The LMI [[X - F^T Y F, X L], [L^T X, I + L^T X L]] >= 0  <=>  Y <= Phi(X)
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("vertical", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_lmi_is_tight_at_phi_and_violated_above_it(seed, vertical):
    sc = SC.replace(**{"target.vertical_noise": vertical})
    F, Q, _ = model.dynamics(sc)
    rng = np.random.default_rng(seed)
    X = _random_pd(rng, 0.1)
    Y = model.predict_fim(X, F, Q)                                          # Phi(X)
    L = noise_factor(F, Q)
    Finv = np.linalg.inv(F)
    np.testing.assert_allclose(L @ L.T, Finv @ Q @ Finv.T, atol=1e-12)
    lam = np.linalg.eigvalsh(phi_lmi(X, Y, F, L))
    assert abs(lam.min()) <= 1e-9 * lam.max()                                # singular at Y = Phi(X) ...
    assert lam.min() > -1e-9 * lam.max()                                     # ... and PSD
    v = rng.standard_normal(6)
    above = Y + 1e-4 * np.outer(v, v) / (v @ v)
    assert np.linalg.eigvalsh(phi_lmi(X, above, F, L)).min() < -1e-9         # any Y above Phi(X) violates it
    below = Y - 1e-4 * np.eye(6)
    assert np.linalg.eigvalsh(phi_lmi(X, below, F, L)).min() > 0             # and strictly below satisfies it


# ---------------------------------------------------------------------------------------------
# Every cut holds for every measurement a feasible plan can make
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("scenario", [SC, SC.replace(**{"fleet.n_muav": 2}),
                                      SC.replace(**{"target.vertical_noise": True, "radio.rate_min": 5e6})])
def test_every_cut_holds_for_reachable_measurements(scenario):
    """Sample positions in each MUAV's reachable disk and time splits up to the C1 cap; each cut, read
    independently of the code that builds it, must hold for the measurement FIM made there."""
    rng = np.random.default_rng(1)
    truth = draw_realisation(scenario, 2, 0).target_positions
    cuts = path_cuts(scenario, truth, T)
    fl, r = scenario.fleet, scenario.radio
    checked = 0
    for k, n in itertools.product(range(T), range(scenario.n)):
        radius = fl.v_max_muav * scenario.tau * (k + 1)
        for _ in range(40):
            rad, ang = radius * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            # anywhere in the disk, and anywhere in the altitude band the evaluator accepts (Ha)
            dz = rng.choice([-1.0, 1.0, rng.uniform(-1, 1)]) * 1e-6 * fl.altitude
            q = scenario.muav_initial[n] + [rad * np.cos(ang), rad * np.sin(ang), dz]
            delta = rng.uniform(0, 1) * float(model.delta_opt(q, r))        # C1 and C8 hold
            M = model.fim_single(q, truth[k + 1], delta, r)[:3, :3]
            c, mzz, hh = np.trace(M), M[2, 2], M[0, 0] + M[1, 1]
            slack = 1e-9 * max(c, 1e-12)
            assert cuts.trace_scale[k, n] * c <= cuts.delta_cap[k, n] + 1e-12
            assert cuts.h_lo2[k, n] * mzz <= cuts.dz_hi2[k, n] * hh + slack * cuts.dz_hi2[k, n]
            assert cuts.dz_lo2[k, n] * hh <= cuts.h_hi2[k, n] * mzz + slack * cuts.h_hi2[k, n]
            assert (cuts.floor[k, n] * c) ** 1.5 <= mzz + slack              # the vertical floor
            w = cuts.cone[k, n]
            assert w[0] * M[0, 0] + 2 * w[1] * M[0, 1] + w[2] * M[1, 1] >= -slack
            w3 = np.zeros((3, 3))
            w3[np.triu_indices(3)] = cuts.cone3[k, n]
            w3 = w3 + np.triu(w3, 1).T
            assert np.sum(w3 * M) >= -slack                                   # the direction cone
            live = np.isfinite(cuts.support[k, n])
            assert np.all(np.einsum("ki,ij,kj->k", cuts.directions[k, n, live], M, cuts.directions[k, n, live])
                          <= cuts.support[k, n, live] * (1 + 1e-12))        # the support cuts
            checked += 1
    assert checked == T * scenario.n * 40
    # and the cuts are not vacuous: the disks exclude the target early on, so cones are active
    assert np.any(cuts.cone != 0) and np.any(cuts.cone3 != 0)
    assert np.all(cuts.trace_scale > 0) and np.all(cuts.floor > 0)


def test_cone_cut_binds_measurements_outside_the_disk():
    """A bearing outside the cone the disk subtends violates the cone cut (the cut is not vacuous)."""
    truth = draw_realisation(SC, 0, 0).target_positions
    cuts = path_cuts(SC, truth, T)
    k, n = 0, 0
    centre = SC.muav_initial[n]
    side = np.array([-(centre[1] - truth[1, 1]), centre[0] - truth[1, 0], 0.0])    # perpendicular bearing
    q = truth[1] + 150 * side / np.linalg.norm(side)
    q[2] = SC.fleet.altitude
    M = model.fim_single(q, truth[1], 1.0, SC.radio)[:3, :3]
    w = cuts.cone[k, n]
    assert w[0] * M[0, 0] + 2 * w[1] * M[0, 1] + w[2] * M[1, 1] < 0


# ---------------------------------------------------------------------------------------------
# The bound is below every feasible plan
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def run0():
    real = draw_realisation(SC, 0, 0)
    return real, lower_bound(SC, real)


def test_bound_is_certified_and_reports_its_solve(run0):
    _, b = run0
    assert b.certified and b.status in bound_module.CERTIFYING
    assert np.isfinite(b.value) and b.value <= b.primal + 1e-12
    assert abs(b.duality_gap) <= 1e-6 * b.primal
    # Solved meets the tolerance; AlmostSolved (another CPU's last bits may stop there) a reduced one
    tol = bound_module.SOLVER_OPTIONS["tol_feas"] * (1 if b.status == "Solved" else 100)
    assert b.dual_residual <= tol and b.iterations >= 1
    assert b.slot_rho.shape == (T + 1,) and np.all(np.isfinite(b.slot_rho))
    assert np.mean(b.slot_rho[1:]) == pytest.approx(b.primal, rel=1e-6)


@pytest.mark.comparison                   # every method and the references on a run: left out of the mutation suite
@pytest.mark.parametrize("scenario, bracket", [(SC, 1.03), (SC.replace(**{"fleet.n_muav": 2}), 4.5),
                                               pytest.param(SC.replace(**{"fleet.n_muav": 4}), 1.03,
                                                            marks=pytest.mark.slow),   # -m slow (suite time)
                                               pytest.param(SC.replace(**{"target.vertical_noise": True}), 1.03,
                                                            marks=pytest.mark.slow)],   # -m slow (suite time)
                         ids=["N3", "N2", "N4", "vnoise"])
def test_bound_is_below_every_method_and_the_reference(scenario, bracket):
    real = draw_realisation(scenario, 0, 1)
    b = lower_bound(scenario, real)
    assert b.certified
    truth = real.target_positions
    plans = {name: run_policy(scenario, real, make_policy(name, scenario))
             for name in ("rhao", "rhao-mm", "b1-static", "b2-fixed-delta", "b3-greedy", "b4-random")}
    plans.update(solve_references(scenario, real, plans["rhao"]).plans)
    plans["pursuit"] = pursuit_plan(scenario, truth, T)
    scores = {name: evaluate(p, truth, scenario) for name, p in plans.items()}
    feasible = {name: m.mean_rho for name, m in scores.items() if m.feasible}
    assert "ocp-rounded" in feasible or "ocp-fixed" in feasible
    assert all(b.value <= v for v in feasible.values()), (b.value, feasible)
    # the bracket measured when this test was written (1.8 %, 325 %, 0.8 %, 1.8 %): the bound is not vacuous
    assert min(feasible.values()) <= bracket * b.value


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1))
def test_bound_is_below_random_plans_that_meet_its_constraints(run0, seed):
    """Random plans meeting C1, C6a and C8 (the constraints the relaxation keeps; no WPT), scored by the
    evaluator, are never below the bound, whatever their batteries and collisions do."""
    real, b = run0
    rng = np.random.default_rng(seed)
    plan = Plan.empty("random", SC, T)
    step = SC.fleet.v_max_muav * SC.tau
    for t in range(1, T + 1):
        rad = step * np.sqrt(rng.uniform(size=SC.n))
        ang = rng.uniform(0, 2 * np.pi, SC.n)
        plan.muav[t] = plan.muav[t - 1] + np.column_stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(SC.n)])
        plan.delta[t] = [rng.uniform(0.5, 1) * float(model.delta_opt(q, SC.radio)) for q in plan.muav[t]]
    m = evaluate(plan, real.target_positions, SC)
    for c in ("C1", "C6a", "C8"):
        assert np.nanmax(m.residuals[c][1:]) <= m.tol
    assert b.value <= m.mean_rho


@pytest.mark.parametrize("n_muav", [1, 2])
def test_one_slot_bound_is_below_the_brute_force_minimum(n_muav):
    """T = 1: the best one-slot plan by a grid over every MUAV's disk (delta = delta*, the C1 cap, which
    is optimal in one slot) is above the bound.  With one or two MUAVs the weak prior makes the relaxation
    loose here (measured: 334 vs 199 for N = 1, 206 vs 103 for N = 2; dropping rank one lets a little
    information leak into directions no single range measures)."""
    sc = Scenario().replace(horizon=1, **{"fleet.n_muav": n_muav})
    real = draw_realisation(sc, 0, 0)
    b = lower_bound(sc, real)
    assert b.certified
    _, _, J0 = model.dynamics(sc)
    F, Q, _ = model.dynamics(sc)
    jp = model.predict_fim(J0, F, Q)
    step = sc.fleet.v_max_muav * sc.tau
    rad, ang = np.meshgrid(np.linspace(0, step, 9), np.linspace(0, 2 * np.pi, 24, endpoint=False))
    offsets = np.column_stack([(rad * np.cos(ang)).ravel(), (rad * np.sin(ang)).ravel(), np.zeros(rad.size)])
    xi = real.target_positions[1]
    per_muav = []
    for n in range(n_muav):
        qs = sc.muav_initial[n] + offsets
        per_muav.append([model.fim_single(q, xi, float(model.delta_opt(q, sc.radio)), sc.radio) for q in qs])
    best = min(model.rho(jp + sum(combo)) for combo in itertools.product(*per_muav))
    assert b.value <= best
    assert best <= 2.2 * b.value                       # not vacuous


def test_a_solver_that_stops_early_certifies_nothing(monkeypatch):
    monkeypatch.setitem(bound_module.SOLVER_OPTIONS, "max_iter", 2)
    b = lower_bound(SC, draw_realisation(SC, 0, 0))
    assert not b.certified and b.status != "Solved"
    assert np.isnan(b.value) and np.all(np.isnan(b.slot_rho[1:]))


def test_bad_target_path_is_rejected():
    with pytest.raises(ValueError, match="target path has shape"):
        lower_bound(SC, np.zeros((T, 3)))


def test_static_plan_sits_above_the_bound(run0):
    real, b = run0
    assert b.value < evaluate(static_plan(SC, T), real.target_positions, SC).mean_rho


@pytest.mark.comparison                   # three closed-loop runs at T = 120: left out of the mutation suite
def test_long_horizon_bound_is_below_every_closed_loop_plan_that_meets_its_constraints():
    """T = 120 (where WPT is needed): every closed-loop plan that meets C1, C6a and C8, whatever its batteries,
    is above the bound, and the best of them within a few per cent (the bound is not vacuous)."""
    sc = Scenario().replace(horizon=120)
    real = draw_realisation(sc, 0, 0)
    b = lower_bound(sc, real)
    assert b.certified
    scores = {}
    for name in ("rhao", "rhao-mm", "b3-greedy"):
        m = evaluate(run_policy(sc, real, make_policy(name, sc)), real.target_positions, sc)
        if all(np.nanmax(m.residuals[c][1:]) <= m.tol for c in ("C1", "C6a", "C8")):
            scores[name] = m.mean_rho
    assert "rhao-mm" in scores
    assert all(b.value <= v for v in scores.values()), (b.value, scores)
    assert min(scores.values()) <= 1.03 * b.value


@pytest.mark.parametrize("scenario", [SC, SC.replace(**{"target.vertical_noise": True, "radio.rate_min": 5e6})])
def test_every_cut_holds_at_the_edges_of_what_the_evaluator_accepts(scenario):
    """The extreme measurements: each MUAV on the rim of its disk (the 3-D step at v_max, C6a's edge), on the
    bearings nearest to and farthest from the target and at right angles, at the edges of the altitude band
    (Ha: |z - H| up to 1e-6 H, 0.1 mm), delta at the C1 cap: every cut holds to 1e-12 relative.  (Inside the
    disk a missing widening goes unnoticed; here a cut written for z = H exactly fails by ~4e-6.)"""
    truth = draw_realisation(scenario, 2, 0).target_positions
    cuts = path_cuts(scenario, truth, T)
    fl, r = scenario.fleet, scenario.radio
    band = 0.999e-6 * fl.altitude
    for k, n in itertools.product(range(T), range(scenario.n)):
        radius = fl.v_max_muav * scenario.tau * (k + 1)
        start = scenario.muav_initial[n]
        toward = np.arctan2(*(truth[k + 1, 1::-1] - start[1::-1]))
        for ang, dz in itertools.product(toward + np.pi / 2 * np.arange(4), (-band, band)):
            q = start + [radius * np.cos(ang), radius * np.sin(ang), dz]
            delta = float(model.delta_opt(q, r))
            M = model.fim_single(q, truth[k + 1], delta, r)[:3, :3]
            c, mzz, hh = np.trace(M), M[2, 2], M[0, 0] + M[1, 1]
            slack = 1e-12 * c
            assert cuts.trace_scale[k, n] * c <= cuts.delta_cap[k, n] * (1 + 1e-12)
            assert cuts.h_lo2[k, n] * mzz <= cuts.dz_hi2[k, n] * hh + slack * cuts.dz_hi2[k, n]
            assert cuts.dz_lo2[k, n] * hh <= cuts.h_hi2[k, n] * mzz + slack * cuts.h_hi2[k, n]
            assert (cuts.floor[k, n] * c) ** 1.5 <= mzz + slack
            w3 = np.zeros((3, 3))
            w3[np.triu_indices(3)] = cuts.cone3[k, n]
            assert np.sum((w3 + np.triu(w3, 1).T) * M) >= -slack
            live = np.isfinite(cuts.support[k, n])
            assert np.all(np.einsum("ki,ij,kj->k", cuts.directions[k, n, live], M, cuts.directions[k, n, live])
                          <= cuts.support[k, n, live] * (1 + 1e-12))        # the support cuts


@pytest.mark.parametrize("n_muav", [2, pytest.param(3, marks=pytest.mark.slow)])   # 3: -m slow (suite time)
def test_the_support_cuts_are_the_maximum_over_the_disk_from_above(n_muav):
    """sigma_k is an upper bound on max w_k^T M w_k over every reachable measurement (a fine polar grid of the disk,
    its rim included, at both edges of the altitude band, delta at the C1 cap), and within the search's relative
    tolerance of that maximum: rigorous, and not loose."""
    sc = SC.replace(**{"fleet.n_muav": n_muav})
    truth = draw_realisation(sc, 1, 0).target_positions
    cuts = path_cuts(sc, truth, T)
    fl, r = sc.fleet, sc.radio
    band = 1e-6 * fl.altitude
    early = bound_module.SUPPORT_SLOTS
    assert np.isfinite(cuts.support[:early]).all() and np.isinf(cuts.support[early:]).all()
    rad, ang = np.meshgrid(np.linspace(0, 1, 121), np.linspace(0, 2 * np.pi, 1441))
    for k, n in itertools.product(range(bound_module.SUPPORT_SLOTS), range(sc.n)):
        radius = fl.v_max_muav * sc.tau * (k + 1)
        w = cuts.directions[k, n]
        best = np.zeros(len(w))
        for dz in (-band, band):
            q = sc.muav_initial[n] + np.stack([radius * rad.ravel() * np.cos(ang.ravel()),
                                               radius * rad.ravel() * np.sin(ang.ravel()),
                                               np.full(rad.size, dz)], axis=1)
            a = q - truth[k + 1]
            d2 = np.sum(a * a, axis=1)
            info = model.range_information(d2, cuts.delta_cap[k, n], r)          # c at delta_cap: the largest
            best = np.maximum(best, np.max(info[:, None] * (a @ w.T) ** 2 / d2[:, None], axis=0))
        assert np.all(best <= cuts.support[k, n])
        assert np.all(best >= cuts.support[k, n] / (1 + 1e-3) * (1 - 1e-3))


def test_the_support_cuts_raise_the_bound_and_keep_it_below_the_plans(run0):
    """Slots 1-4 carry the support cuts: without them (support_slots=0) the bound is lower, by a margin no
    rounding explains, and with them it is still below every feasible closed-loop plan of the run."""
    real, b = run0
    plain = lower_bound(SC, real, support_slots=0)
    assert plain.certified and b.certified
    assert b.value > plain.value * (1 + 1e-3)
    for name in ("rhao-mm", "b3-greedy"):
        m = evaluate(run_policy(SC, real, make_policy(name, SC)), real.target_positions, SC)
        assert m.feasible and b.value <= m.mean_rho
