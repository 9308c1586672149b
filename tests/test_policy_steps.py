"""One slot of RHAO and its variants against the blocks called by hand: each policy's decision is its blocks'
output, its log carries every documented entry with the blocks' values, and rhao-prox / rhao-prox-bound are
`sca_proximal` with and without backtracking; also with tau = 2 s (a slot length other than 1) and a
swarm that cannot move (v_max = 0)."""

import numpy as np
import pytest

from ocp import Scenario, model
from rhao import Observation, RHAOSettings, make_policy
from rhao.blocks import (
    LineSearch,
    assign_chargers,
    delta_star,
    rendezvous,
    sca_trajectory,
    slot_rho,
    wpt_power,
)
from rhao.compiled import CompiledPhysics, CompiledProximalSOCP, CompiledTrajectorySOCP
from rhao.prox import ProximalSOCP, lipschitz_bound, sca_proximal

SC = Scenario()
H = SC.fleet.altitude
RHAO_LOG = {"sca_iterations", "monotone", "status", "socp_failures", "solve_time", "rho_path", "steps", "stop",
            "outer_iterations", "pairs", "block_time"}


def _obs(sc, near=False, battery=(4e3, 12e3, 5e3)):
    F, Q, J0 = model.dynamics(sc)
    xi = np.array([300.0, 300.0, 50.0])
    if near:
        ang = np.arange(3) * 2 * np.pi / 3
        muav = np.column_stack([xi[0] + 40 * np.cos(ang), xi[1] + 40 * np.sin(ang), np.full(3, H)])
    else:
        muav = sc.muav_initial.copy()
    cuav = muav[[0, 2]] + np.array([30.0, 0.0, 0.0])
    return Observation(3, muav, cuav, np.array(battery, float), np.array([5e4, 6e4]),
                       np.r_[xi, 1.0, -0.5, 0.0], model.predict_fim(J0, F, Q))


SCENARIOS = [SC, SC.replace(tau=2.0)]


@pytest.mark.parametrize("sc", SCENARIOS, ids=["tau1", "tau2"])
@pytest.mark.parametrize("near", [False, True])
@pytest.mark.parametrize("name", ["rhao", "rhao-mm"])
def test_rhao_step_is_its_four_blocks(name, near, sc):
    obs = _obs(sc, near)
    dec = make_policy(name, sc).step(obs)
    s = RHAOSettings()
    sca = sca_trajectory(CompiledTrajectorySOCP(sc), obs.j_pred, obs.state_pred[:3], obs.muav, sc, s.eps, s.max_iter,
                         LineSearch() if name == "rhao-mm" else None, CompiledPhysics(sc))
    pairs = assign_chargers(obs.muav, obs.cuav, obs.muav_battery, sc.energy.b_trig)
    cuav = rendezvous(obs.cuav, sca.positions, pairs, obs.muav_battery, sc)
    a, p = wpt_power(obs.muav, sca.positions, obs.cuav, cuav, pairs, obs.muav_battery, obs.cuav_battery, sc)
    np.testing.assert_array_equal(dec.muav, sca.positions)
    np.testing.assert_array_equal(dec.delta, sca.delta)
    np.testing.assert_array_equal(dec.cuav, cuav)
    np.testing.assert_array_equal(dec.admission, a)
    np.testing.assert_array_equal(dec.wpt_power, p)
    log = dec.log
    assert set(log) == RHAO_LOG
    assert log["pairs"] == pairs == [(0, 0), (2, 1)]
    assert (log["sca_iterations"], log["status"], log["stop"], log["socp_failures"]) == (
        sca.iterations, sca.status, sca.stop, 0)
    assert log["rho_path"] == sca.rho_path and log["steps"] == sca.steps and log["monotone"] == sca.monotone
    assert log["outer_iterations"] == 1
    assert 0 < log["solve_time"] < sum(log["block_time"]) and len(log["block_time"]) == 4
    assert all(t >= 0 for t in log["block_time"])
    # the speed limit of this tau: C6a holds with the step v_max tau (not v_max / tau)
    reach = np.linalg.norm(dec.muav - obs.muav, axis=1)
    assert np.all(reach <= sc.fleet.v_max_muav * sc.tau * (1 + 1e-7))
    assert reach.max() > sc.fleet.v_max_muav * sc.tau * 0.5 or near


@pytest.mark.parametrize("sc", SCENARIOS, ids=["tau1", "tau2"])
@pytest.mark.parametrize("near", [False, True])
@pytest.mark.parametrize(("name", "backtrack"), [("rhao-prox", True), ("rhao-prox-bound", False)])
def test_rhao_prox_step_is_sca_proximal(name, backtrack, near, sc):
    obs = _obs(sc, near)
    dec = make_policy(name, sc).step(obs)
    s = RHAOSettings()
    sca, weight, bound, returned = sca_proximal(CompiledProximalSOCP(sc), obs.j_pred, obs.state_pred[:3], obs.muav,
                                                sc, s.eps, s.max_iter, backtrack, CompiledPhysics(sc))
    np.testing.assert_array_equal(dec.muav, sca.positions)
    np.testing.assert_array_equal(dec.delta, sca.delta)
    log = dec.log
    assert set(log) == RHAO_LOG | {"lipschitz", "weight", "rho_returned"}
    assert log["lipschitz"] == bound and log["weight"] == weight and log["rho_returned"] == returned
    assert log["steps"] == sca.steps and log["rho_path"] == sca.rho_path
    assert bound == lipschitz_bound(obs.j_pred, obs.state_pred[:3], obs.muav, delta_star(obs.muav, sc), sc)
    if not backtrack:
        assert weight == bound and 0.0 not in sca.steps
    elif near:
        assert weight < bound and 0.0 in sca.steps              # the backtracked weight, some SOCPs rejected
    assert returned == pytest.approx(slot_rho(obs.j_pred, dec.muav, obs.state_pred[:3], dec.delta, sc), rel=1e-12)
    assert 0 <= log["solve_time"] < 5
    assert np.all(np.linalg.norm(dec.muav - obs.muav, axis=1) <= sc.fleet.v_max_muav * sc.tau * (1 + 1e-7))


def test_rhao_prox_floor_uses_the_speed_ball_radius():
    """The first proximal weight is max_n ||w_n|| / r with r = v_max tau: with tau = 2 the SCA replays with that
    weight and not with max ||w_n|| tau / v_max."""
    sc = SC.replace(tau=2.0)
    obs = _obs(sc, near=True)
    fixed = delta_star(obs.muav, sc)
    from rhao.blocks import sensing_gradient
    w = sensing_gradient(obs.j_pred, obs.muav, obs.state_pred[:3], fixed, sc)
    bound = lipschitz_bound(obs.j_pred, obs.state_pred[:3], obs.muav, fixed, sc)
    first = min(float(np.max(np.linalg.norm(w[:, :2], axis=1))) / (sc.fleet.v_max_muav * sc.tau), bound)
    res, weight, *_ = sca_proximal(ProximalSOCP(sc), obs.j_pred, obs.state_pred[:3], obs.muav, sc, 1e-4, 1)
    assert res.steps in ([1.0], [0.0])
    new_xy, _ = ProximalSOCP(sc).solve(w[:, :2], first, obs.muav[:, :2], obs.muav[:, :2])
    if res.steps == [1.0]:
        np.testing.assert_allclose(res.positions[:, :2], new_xy, rtol=1e-12)
    else:
        assert weight == pytest.approx(min(2 * first, bound), rel=1e-12)


@pytest.mark.parametrize("name", ["rhao-prox", "rhao-prox-bound"])
def test_a_swarm_that_cannot_move_hovers(name):
    sc = SC.replace(**{"fleet.v_max_muav": 0.0})
    obs = _obs(sc)
    res, weight, bound, returned = sca_proximal(ProximalSOCP(sc), obs.j_pred, obs.state_pred[:3], obs.muav, sc,
                                                1e-4, 30, name == "rhao-prox")
    np.testing.assert_array_equal(res.positions, obs.muav)
    np.testing.assert_array_equal(res.delta, delta_star(obs.muav, sc))
    assert (res.iterations, res.stop, res.status, res.steps, res.solve_time) == (0, "stationary", "optimal", [], 0.0)
    assert res.rho_path == res.surrogate_path and len(res.rho_path) == 1
    assert weight == bound == lipschitz_bound(obs.j_pred, obs.state_pred[:3], obs.muav, res.delta, sc)
    assert returned == slot_rho(obs.j_pred, obs.muav, obs.state_pred[:3], res.delta, sc)
    dec = make_policy(name, sc).step(obs)
    np.testing.assert_array_equal(dec.muav, obs.muav)


def test_lipschitz_bound_is_its_closed_form():
    """L = 32 p^3 sum_n c_n^2 / r_n^10 + 20 sqrt(3) p^2 max_n c_n / r_n^6 (rhao.prox's docstring), written out:
    p the largest eigenvalue of J_p^-1, c_n = delta_n P_tx / kappa_s, r_n^2 = (horizontal distance - v_max tau)_+^2
    + (altitude gap)^2; a MUAV with delta = 0 adds nothing, even when its ball reaches the target."""
    rng = np.random.default_rng(0)
    F, Q, J0 = model.dynamics(SC)
    for sc in (SC, SC.replace(tau=2.0)):
        jp = model.predict_fim(np.linalg.inv(np.diag(rng.uniform(0.5, 30, 6))), F, Q)
        xi = np.array([310.0, 280.0, 40.0])
        start = np.array([[310.0 + 90, 280.0, H], [310.0, 280 - 130.0, H], [310 - 10.0, 285.0, H]])
        deltas = np.array([0.9, 0.4, 0.7])
        p = np.max(np.linalg.eigvalsh(np.linalg.inv(jp)))
        reach = sc.fleet.v_max_muav * sc.tau
        horiz = np.array([90.0, 130.0, np.hypot(10, 5)])
        r2 = np.maximum(horiz - reach, 0) ** 2 + (H - 40.0) ** 2
        c = deltas * sc.radio.p_tx / sc.radio.kappa_s
        want = 32 * p ** 3 * np.sum(c ** 2 / r2 ** 5) + 20 * np.sqrt(3) * p ** 2 * np.max(c / r2 ** 3)
        assert lipschitz_bound(jp, xi, start, deltas, sc) == pytest.approx(want, rel=1e-12)
        # MUAV 2 does not sense: its term drops out of the sum and the max
        d0 = deltas * [1, 1, 0]
        want0 = 32 * p ** 3 * np.sum((c * [1, 1, 0]) ** 2 / r2 ** 5) + 20 * np.sqrt(3) * p ** 2 * np.max(
            c[:2] / r2[:2] ** 3)
        assert lipschitz_bound(jp, xi, start, d0, sc) == pytest.approx(want0, rel=1e-12)
        # ... even at the target's altitude, where its ball reaches the target (r = 0)
        level = start.copy()
        level[2, 2] = 40.0
        with np.errstate(invalid="ignore"):                  # 0 / 0 in the masked-out term
            assert np.isfinite(lipschitz_bound(jp, xi, level, d0, sc))
            assert lipschitz_bound(jp, xi, level, deltas, sc) == np.inf
