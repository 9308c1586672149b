"""The physics of `ocp.model` pinned to values computed by hand from the paper's equations.

Each case picks a geometry whose numbers are round (a 30-40-50 triangle, a MUAV right above the BS), writes
the paper's formula out again here, and compares; `test_model.py::test_backends_agree` checks only that the
numpy and CasADi paths agree with each other, which a wrong formula on both paths passes.
"""

import math

import numpy as np
import pytest

from ocp import Scenario, model

SC = Scenario()
R, P = SC.radio, SC.propulsion


# ---------------------------------------------------------------------------------------------
# Channel and uplink (eqs. a2g_channel, rate, delta_opt)
# ---------------------------------------------------------------------------------------------

def test_channel_gain_falls_with_the_squared_distance_to_the_bs():
    # a 300-400-500 triangle on the ground plane, BS at the origin: d^2 = 250 000 m^2
    assert model.channel_gain(np.array([300.0, 400.0, 0.0]), R) == pytest.approx(1e-4 / 250_000, rel=1e-14)
    # right above the BS at 100 m
    assert model.channel_gain(np.array([0.0, 0.0, 100.0]), R) == pytest.approx(1e-8, rel=1e-14)
    # the BS elsewhere: the distance is to the BS, not to the origin (3-4-5 offset of 10 m, 20 m up)
    moved = SC.replace(**{"radio.bs_position": (100.0, 200.0, 0.0)}).radio
    d2 = 6.0 ** 2 + 8.0 ** 2 + 20.0 ** 2
    assert model.channel_gain(np.array([106.0, 208.0, 20.0]), moved) == pytest.approx(1e-4 / d2, rel=1e-14)


def test_uplink_rate_is_the_papers_shannon_rate():
    q = np.array([300.0, 400.0, 0.0])                     # h = 4e-10: SNR = 1 W * 4e-10 / 4e-13 = 1000
    capacity = 1e7 * math.log2(1001.0)                    # B log2(1 + SNR), bit/s
    assert model.uplink_capacity(q, R) == pytest.approx(capacity, rel=1e-14)
    assert model.uplink_rate(q, 0.25, R) == pytest.approx(0.75 * capacity, rel=1e-14)
    assert model.uplink_rate(q, 1.0, R) == 0.0
    # every radio field enters where the paper puts it: P_tx and beta0 in the SNR, B in front
    radio = SC.replace(**{"radio.p_tx": 2.0, "radio.beta0": 2e-4, "radio.noise_power": 8e-13,
                          "radio.bandwidth": 5e6}).radio
    snr = 2.0 * (2e-4 / 250_000) / 8e-13                  # = 2000
    assert model.uplink_rate(q, 0.5, radio) == pytest.approx(0.5 * 5e6 * math.log2(1 + snr), rel=1e-14)


def test_delta_opt_spends_on_sensing_what_the_rate_leaves():
    q = np.array([300.0, 400.0, 0.0])
    capacity = 1e7 * math.log2(1001.0)
    assert model.delta_opt(q, R) == pytest.approx(1 - 1e6 / capacity, rel=1e-14)


# ---------------------------------------------------------------------------------------------
# Ranging (eqs. range_crb, jacobian, fim_single) and the bound (eqs. pcrb_update, pcrb_metric)
# ---------------------------------------------------------------------------------------------

Q_SENSE = np.array([330.0, 340.0, 50.0])                  # 30, 40, 0 m from the target: d = 50 m
XI = np.array([300.0, 300.0, 50.0])


def test_range_variance_and_information_of_the_radar_equation():
    # sigma^2 = kappa d^4 / (delta P_tx) = 5e-9 * 50^4 / (0.5 * 1) = 0.0625 m^2
    assert model.range_variance(2500.0, 0.5, R) == pytest.approx(0.0625, rel=1e-14)
    assert model.range_information(2500.0, 0.5, R) == pytest.approx(16.0, rel=1e-14)
    radio = SC.replace(**{"radio.kappa_s": 1e-8, "radio.p_tx": 4.0}).radio
    assert model.range_variance(2500.0, 0.5, radio) == pytest.approx(1e-8 * 50 ** 4 / 2.0, rel=1e-14)


def test_range_jacobian_and_single_fim_on_a_30_40_50_triangle():
    np.testing.assert_allclose(model.range_jacobian(Q_SENSE, XI), [0.6, 0.8, 0.0], rtol=0, atol=1e-15)
    expected = np.zeros((6, 6))
    expected[:2, :2] = 16.0 * np.array([[0.36, 0.48], [0.48, 0.64]])     # h^T h / sigma^2
    np.testing.assert_allclose(model.fim_single(Q_SENSE, XI, 0.5, R), expected, rtol=1e-13, atol=1e-13)
    # two MUAVs add their information; a MUAV that does not sense (delta = 0) adds none
    other = XI + [0.0, 0.0, 50.0]                          # straight above: d = 50, e = (0, 0, 1)
    total = model.measurement_fim([Q_SENSE, other, XI + [50.0, 0, 0]], XI, [0.5, 0.5, 0.0], R)
    expected[2, 2] = 16.0
    np.testing.assert_allclose(total, expected, rtol=1e-13, atol=1e-13)


def test_prior_prediction_rho_and_position_bound():
    J0 = model.prior_fim(SC.target)
    np.testing.assert_allclose(np.diag(J0), [1e-2] * 3 + [5.25 ** -2] * 3, rtol=1e-15)
    assert model.rho(J0) == pytest.approx(3 * 100 + 3 * 5.25 ** 2, rel=1e-14)
    assert model.position_bound(J0) == pytest.approx(math.sqrt(300.0), rel=1e-14)
    # prediction: P_p = F P F^T + Q; per axis [[p + tau^2 v + q11, tau v + q12], [tau v + q12, v + q22]]
    F, Q, _ = model.dynamics(SC)
    pp, vv, s2 = 100.0, 5.25 ** 2, 0.25
    axis_xy = np.array([[pp + vv + s2 / 3, vv + s2 / 2], [vv + s2 / 2, vv + s2]])
    axis_z = np.array([[pp + vv, vv], [vv, vv]])                         # no vertical process noise
    Pp = np.linalg.inv(model.predict_fim(J0, F, Q))
    for k, block in enumerate((axis_xy, axis_xy, axis_z)):
        np.testing.assert_allclose(Pp[np.ix_([k, k + 3], [k, k + 3])], block, rtol=1e-12)
    assert model.rho(model.predict_fim(J0, F, Q)) == pytest.approx(np.trace(Pp), rel=1e-12)
    # the update adds the measurement information to the prediction's
    Jm = model.fim_single(Q_SENSE, XI, 0.5, R)
    np.testing.assert_allclose(model.pcrb_update(J0, F, Q, Jm), model.predict_fim(J0, F, Q) + Jm, rtol=1e-14)


# ---------------------------------------------------------------------------------------------
# Propulsion and batteries (eqs. prop_power, muav_battery, cuav_battery)
# ---------------------------------------------------------------------------------------------

def _paper_prop_power(v: float) -> float:
    """Eq. prop_power written in the speed v, as the paper does."""
    blade = P.p0 * (1 + 3 * v ** 2 / P.u_tip ** 2)
    induced = P.p1 * math.sqrt(math.sqrt(1 + v ** 4 / (4 * P.v0 ** 4)) - v ** 2 / (2 * P.v0 ** 2))
    parasite = 0.5 * P.d0 * P.rho_air * P.solidity * P.rotor_area * v ** 3
    return blade + induced + parasite


@pytest.mark.parametrize("v", [0.0, 1.0, 4.03, 10.0, 18.0, 25.0])
def test_propulsion_power_is_the_papers_formula_in_the_speed(v):
    assert model.propulsion_power(v ** 2, P) == pytest.approx(_paper_prop_power(v), rel=1e-13)


def test_propulsion_power_at_twenty_metres_per_second():
    # the terms, by hand: blade 79.8563 (1 + 1200/14400), induced 88.6279 sqrt(sqrt(1 + 160000/(4 v_h^4))
    # - 400/(2 v_h^2)), parasite 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * 8000
    blade = 79.8563 * (1 + 1200 / 14400)
    a = 400 / (2 * 4.03 ** 2)
    induced = 88.6279 * math.sqrt(math.sqrt(1 + a ** 2) - a)
    parasite = 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * 8000
    assert model.propulsion_power(400.0, P) == pytest.approx(blade + induced + parasite, rel=1e-13)
    assert blade + induced + parasite == pytest.approx(178.296, abs=1e-3)   # 86.511 + 17.844 + 73.941 W


def test_speed_squared_divides_by_tau_squared():
    assert model.speed_squared(np.array([3.0, 4.0, 0.0]), np.zeros(3), 2.0) == pytest.approx(25 / 4, rel=1e-15)


def test_battery_steps_spend_and_receive_over_one_slot():
    sc = SC.replace(tau=2.0)                                # tau != 1: every power is multiplied by it
    v2 = 36.0
    prop = _paper_prop_power(6.0)
    # MUAV: B - (P_prop + P_tx) tau + zeta a p tau
    assert model.muav_battery_step(1e4, v2, 300.0, sc) == pytest.approx(1e4 - (prop + 1.0) * 2 + 0.8 * 300 * 2,
                                                                         rel=1e-14)
    # CUAV: B + e tau - P_prop tau - a p tau (the CUAV pays what it sends, before efficiency)
    assert model.cuav_battery_step(5e4, v2, 300.0, sc) == pytest.approx(5e4 + 200 * 2 - prop * 2 - 300 * 2,
                                                                        rel=1e-14)
    # a different efficiency and harvest move only their own terms
    sc2 = sc.replace(**{"energy.wpt_efficiency": 0.5, "energy.harvest_power": 50.0, "radio.p_tx": 3.0})
    assert model.muav_battery_step(1e4, v2, 300.0, sc2) == pytest.approx(1e4 - (prop + 3.0) * 2 + 0.5 * 300 * 2,
                                                                          rel=1e-14)
    assert model.cuav_battery_step(5e4, v2, 300.0, sc2) == pytest.approx(5e4 + 50 * 2 - prop * 2 - 300 * 2,
                                                                         rel=1e-14)
