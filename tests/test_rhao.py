"""RHAO's blocks, the baselines and the closed loop."""

import itertools

import numpy as np
import pytest
from gradient_check import assert_sensing_gradient_matches_fd

from ocp import Scenario, draw_realisation, evaluate, model
from ocp.evaluate import pcrb_trajectory
from rhao import POLICIES, simulate
from rhao.blocks import (
    TrajectorySOCP,
    assign_chargers,
    delta_star,
    rendezvous,
    wpt_power,
)

SC = Scenario()
F, Q, J0 = model.dynamics(SC)


def _geometry(rng, n=3):
    xi = np.array([*rng.uniform(0, 800, 2), 50.0])
    q = np.column_stack([xi[:2] + rng.uniform(-250, 250, (n, 2)), np.full(n, 100.0)])
    jp = model.predict_fim(np.linalg.inv(np.diag(rng.uniform(0.1, 30, 6))), F, Q)
    return xi, q, jp


@pytest.mark.parametrize("seed", range(8))
def test_sensing_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    xi, q, jp = _geometry(rng)
    assert_sensing_gradient_matches_fd(jp, q, xi, delta_star(q, SC), SC, axes=3)


@pytest.mark.parametrize("seed", range(30))
def test_block1_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    N, M = int(rng.integers(1, 6)), int(rng.integers(1, 4))
    q, u = rng.uniform(0, 500, (N, 3)), rng.uniform(0, 500, (M, 3))
    battery = rng.uniform(0, 12e3, N)
    pairs = assign_chargers(q, u, battery, 6e3)
    cand = [n for n in range(N) if battery[n] < 6e3]
    k = min(len(cand), M)
    assert len(pairs) == k and {n for n, _ in pairs} <= set(cand)
    assert len({m for _, m in pairs}) == len(pairs)
    best = min((sum(np.linalg.norm(q[n] - u[m]) for n, m in zip(ns, ms, strict=True))
                for ns in itertools.permutations(cand, k) for ms in itertools.permutations(range(M), k)),
               default=0.0)
    assert sum(np.linalg.norm(q[n] - u[m]) for n, m in pairs) == pytest.approx(best, rel=1e-12, abs=1e-12)


def test_block1_minimises_total_distance_not_squared_distance():
    """eq. assignment sums distances: here that pairs MUAV 0 with CUAV 0 and MUAV 1 with CUAV 1 (34.4 + 109.3 =
    143.7 m against 89.4 + 64.0 = 153.5 m), where a squared-distance cost (13137 against 12097 m^2) would cross
    the pairs."""
    q = np.array([[87.0, 47.0, 100.0], [91.0, 77.0, 100.0]])
    u = np.array([[92.0, 13.0, 100.0], [7.0, 7.0, 100.0]])
    assert sorted(assign_chargers(q, u, np.array([1e3, 2e3]), 6e3)) == [(0, 0), (1, 1)]
    assert assign_chargers(q, u, np.array([1e3, 7e3]), 6e3) == [(0, 0)]        # MUAV 1 is above B_trig


@pytest.mark.parametrize("seed", range(10))
def test_socp_solution_satisfies_speed_balls_and_linearised_collisions(seed):
    rng = np.random.default_rng(seed)
    sc = SC.replace(**{"fleet.n_muav": 5})
    socp = TrajectorySOCP(sc)
    start = sc.muav_initial[:, :2] + rng.uniform(-5, 5, (5, 2))
    iterate = start + rng.uniform(-10, 10, (5, 2))
    w = rng.standard_normal((5, 2))
    new, status = socp.solve(w, start, iterate)
    assert status == "optimal"
    r = sc.fleet.v_max_muav * sc.tau
    assert np.all(np.linalg.norm(new - start, axis=1) <= r * (1 + 1e-7))
    for i, j in socp.pairs:
        d = iterate[i] - iterate[j]
        assert 2 * d @ (new[i] - new[j]) >= (sc.fleet.d_safe ** 2 + d @ d) * (1 - 1e-7)
        # the linearisation is conservative: the true separation holds too
        assert np.linalg.norm(new[i] - new[j]) >= sc.fleet.d_safe * (1 - 1e-7)


def test_rendezvous_priority_rule():
    cuav_prev = np.array([[0.0, 0.0, 100.0], [50.0, 0.0, 100.0]])
    muav_now = np.array([[45.0, 0.0, 100.0], [25.0, 0.0, 100.0]])
    # full-speed moves would end at x = 20 and x = 30, closer than d_safe: the CUAV serving the
    # more critical MUAV proceeds, the other holds
    new = rendezvous(cuav_prev, muav_now, [(0, 0), (1, 1)], np.array([5000.0, 1000.0]), SC)
    np.testing.assert_allclose(new, [[0.0, 0.0, 100.0], [30.0, 0.0, 100.0]])
    new = rendezvous(cuav_prev, muav_now, [(0, 0), (1, 1)], np.array([1000.0, 5000.0]), SC)
    np.testing.assert_allclose(new, [[20.0, 0.0, 100.0], [50.0, 0.0, 100.0]])
    # if holding the lower-priority CUAV does not resolve the conflict, the other holds too
    muav_now = np.array([[20.0, 0.0, 100.0], [10.0, 0.0, 100.0]])
    new = rendezvous(np.array([[0.0, 0.0, 100.0], [30.0, 0.0, 100.0]]), muav_now, [(0, 0), (1, 1)],
                     np.array([5000.0, 1000.0]), SC)
    np.testing.assert_allclose(new, [[0.0, 0.0, 100.0], [30.0, 0.0, 100.0]])


def test_wpt_power_caps_keep_batteries_within_bounds():
    sc = SC.replace(**{"energy.muav_battery_max": 12.1e3})
    q = np.array([[0.0, 0.0, 100.0]])
    u = np.array([[10.0, 0.0, 100.0]])
    a, p = wpt_power(q, q, u, u, [(0, 0)], np.array([12e3]), np.array([60e3]), sc)
    hover = model.muav_battery_step(12e3, 0.0, p.sum(), sc)
    assert a[0, 0] == 1 and hover == pytest.approx(12.1e3)              # capped at B^max exactly
    weak = SC.replace(**{"energy.harvest_power": 100.0})             # our cap binds before B^c / tau
    a, p = wpt_power(q, q, u, u, [(0, 0)], np.array([1e3]), np.array([150.0]), weak)
    assert 0 < p[0, 0] < 150.0
    assert model.cuav_battery_step(150.0, 0.0, p.sum(), weak) == pytest.approx(0.0, abs=1e-9)
    far = np.array([[100.0, 0.0, 100.0]])
    a, p = wpt_power(q, q, far, far, [(0, 0)], np.array([1e3]), np.array([6e4]), SC)
    assert a[0, 0] == 0 and p[0, 0] == 0                                # out of d_wpt: no admission (C5b)


@pytest.fixture(scope="module")
def rhao_default():
    r = draw_realisation(SC, 0, 0)
    return r, simulate(SC, r, "rhao")


def test_rhao_on_default_scenario_keeps_c1_and_c4_to_c8(rhao_default):
    r, trace = rhao_default
    table = evaluate(trace.plan, r.target_positions, SC).constraint_table().set_index("constraint")
    for c in ("C1", "C4a", "C4b", "C4c", "C5a", "C5b", "C6a", "C6b", "C7a", "C7b", "C8"):
        assert table.loc[c, "violated_slots"] == 0, (c, table.loc[c])


def test_rhao_is_instrumented(rhao_default):
    _, trace = rhao_default
    for log in trace.plan.info.slots:
        assert log["sca_iterations"] >= 1 and isinstance(log["monotone"], bool)
        assert log["status"] in ("optimal", "max_iter") and log["solve_time"] > 0
        assert len(log["rho_path"]) == log["sca_iterations"] + 1
        # the recorded monotonicity flag is what the recorded rho path says
        assert log["monotone"] == bool(np.all(np.diff(log["rho_path"]) <= 1e-12 * np.abs(log["rho_path"][:-1])))


def test_same_seed_same_plan_bitwise_and_common_random_numbers():
    sc = SC.replace(horizon=8)
    r = draw_realisation(sc, 5, 2)
    for name in POLICIES:
        a, b = simulate(sc, r, name), simulate(sc, draw_realisation(sc, 5, 2), name)
        for field in ("muav", "cuav", "delta", "admission", "wpt_power"):
            np.testing.assert_array_equal(getattr(a.plan, field), getattr(b.plan, field))
        np.testing.assert_array_equal(a.estimates, b.estimates)
        # every method's measurement noise is the realisation's draw, scaled by its own sigma
        p = a.plan
        for t in range(1, 9):
            d = np.linalg.norm(p.muav[t] - r.target[t, :3], axis=1)
            sigma = np.sqrt(model.range_variance(d ** 2, np.minimum(p.delta[t], 1), sc.radio))
            np.testing.assert_allclose((a.ranges[t] - d) / sigma, r.range_noise[t], rtol=1e-6, atol=1e-9)


def test_b4_randomness_is_its_own_stream():
    sc = SC.replace(horizon=5)
    r0, r1 = draw_realisation(sc, 0, 0), draw_realisation(sc, 0, 1)
    assert not np.array_equal(simulate(sc, r0, "b4-random").plan.delta, simulate(sc, r1, "b4-random").plan.delta)
    # B4 consuming random numbers does not disturb the truth that other methods see
    np.testing.assert_array_equal(r0.target, draw_realisation(sc, 0, 0).target)


def test_ekf_mse_is_bounded_below_by_the_pcrb():
    """Fixed geometry (B1 holds the formation): over 200 runs the EKF's position MSE is not below the
    PCRB bound squared beyond Monte-Carlo error, and within a factor 1.6 of it (measured: 1.47 at slot 1,
    where the 10 m prior makes the linearisation worst, and 0.9-1.05 from slot 3 on)."""
    sc = SC.replace(horizon=15)
    policy = POLICIES["b1-static"](sc)
    err2, bound2 = [], []
    for run in range(200):
        r = draw_realisation(sc, 99, run)
        tr = simulate(sc, r, policy)
        J = pcrb_trajectory(sc, tr.plan.muav, tr.plan.delta, r.target_positions)
        err2.append(np.sum((tr.estimates[1:, :3] - r.target[1:, :3]) ** 2, axis=1))
        bound2.append([np.trace(np.linalg.inv(j)[:3, :3]) for j in J[1:]])
    err2, bound2 = np.array(err2), np.array(bound2)
    mse, se = err2.mean(axis=0), err2.std(axis=0, ddof=1) / np.sqrt(len(err2))
    b = bound2.mean(axis=0)
    assert np.all(mse >= b - 3 * se), (mse, b, se)
    assert np.all(mse <= 1.6 * b), (mse / b)


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_clarabel_assembly_matches_cvxpy_and_the_closed_form(n):
    """Our Clarabel assembly and the cvxpy DPP problem solve the same SOCP.  A linear objective over a
    ball pins the optimum only to ~sqrt(solver tolerance) along the sphere, so positions are compared
    to 1 cm and objectives to 1e-7; with no active collision pair the optimum is r w / ||w|| per MUAV."""
    from rhao.blocks import ClarabelTrajectorySOCP
    sc = SC.replace(**{"fleet.n_muav": n, "fleet.formation_radius": 60.0})
    ours, ref = ClarabelTrajectorySOCP(sc, shortcut=False), TrajectorySOCP(sc)
    fast = ClarabelTrajectorySOCP(sc)
    rng = np.random.default_rng(n)
    r = sc.fleet.v_max_muav * sc.tau
    for _ in range(10):
        start = sc.muav_initial[:, :2] + rng.uniform(-3, 3, (n, 2))
        w = rng.standard_normal((n, 2))
        a, sa = ours.solve(w, start, start)
        b, sb = ref.solve(w, start, start)
        assert sa == "optimal" and sb == "optimal"
        np.testing.assert_allclose(a, b, atol=1e-2)
        assert np.sum(w * a) == pytest.approx(np.sum(w * b), rel=1e-7, abs=1e-7)
        np.testing.assert_allclose(fast.solve(w, start, start)[0], a, atol=1e-2)     # the exact shortcut
        closed = start + r * w / np.linalg.norm(w, axis=1, keepdims=True)
        slack = [2 * (start[i] - start[j]) @ (closed[i] - closed[j]) - sc.fleet.d_safe ** 2
                 - np.sum((start[i] - start[j]) ** 2) for i, j in ours.pairs]
        if min(slack, default=np.inf) > 0:                               # no linearised pair binds
            np.testing.assert_allclose(a, closed, atol=1e-2)
            assert np.sum(w * a) == pytest.approx(np.sum(w * closed), rel=1e-7)
