"""When energy moves: the slot convention of docs/model.md pinned on single events.

Row t of a battery is the charge after slot t; WPT in slot t and the flight from q[t-1] to q[t] are both
booked in row t, no earlier and no later (eqs. muav_battery, cuav_battery with the paper's B[t+1] shifted
by one index).  Each test changes one decision in one slot of a hovering plan and compares every battery
row with the hovering plan's: exactly the rows from that slot on move, by the hand-computed amount.
"""

import numpy as np
import pytest

from ocp import Scenario, draw_realisation, evaluate, model, static_plan
from ocp.evaluate import InitialState, battery_trajectories, slot_batteries

T = 8
SC = Scenario().replace(horizon=T, tau=2.0)              # tau != 1: energy is power times tau
_M1 = SC.muav_initial[1]
SC_CH = SC.replace(**{"fleet.cuav_initial_xy": [[_M1[0] + 30, _M1[1]], [_M1[0] - 30, _M1[1]]]})
TRUTH = draw_realisation(SC_CH, seed=0, run=0).target_positions
ZETA = SC.energy.wpt_efficiency


def _increments(batteries):
    return np.diff(batteries, axis=0)                      # row t-1: what slot t added


@pytest.mark.parametrize("slot", [1, 4, T])
def test_one_wpt_slot_raises_exactly_one_battery_row(slot):
    hover = static_plan(SC_CH)
    plan = static_plan(SC_CH)
    plan.admission[slot, 1, 0] = 1.0
    plan.wpt_power[slot, 1, 0] = 300.0
    base, m = evaluate(hover, TRUTH, SC_CH), evaluate(plan, TRUTH, SC_CH)
    assert m.feasible, m.constraint_table()
    d_muav = _increments(m.muav_battery) - _increments(base.muav_battery)
    d_cuav = _increments(m.cuav_battery) - _increments(base.cuav_battery)
    expect_muav = np.zeros((T, SC.n))
    expect_muav[slot - 1, 1] = ZETA * 300.0 * SC.tau        # zeta p tau = 480 J, received in slot `slot`
    expect_cuav = np.zeros((T, SC.m))
    expect_cuav[slot - 1, 0] = -300.0 * SC.tau              # the CUAV pays p tau = 600 J
    np.testing.assert_allclose(d_muav, expect_muav, rtol=0, atol=1e-9)
    np.testing.assert_allclose(d_cuav, expect_cuav, rtol=0, atol=1e-9)
    # and so the charge itself differs from the row of that slot on, not before
    assert np.all(m.muav_battery[:slot] == base.muav_battery[:slot])
    np.testing.assert_allclose(m.muav_battery[slot:, 1] - base.muav_battery[slot:, 1], 480.0, rtol=0, atol=1e-9)


def test_a_fractional_admission_moves_a_times_p():
    plan = static_plan(SC_CH)
    plan.admission[3, 1, 0] = 0.25
    plan.wpt_power[3, 1, 0] = 400.0
    base, m = evaluate(static_plan(SC_CH), TRUTH, SC_CH), evaluate(plan, TRUTH, SC_CH)
    assert m.muav_battery[3, 1] - base.muav_battery[3, 1] == pytest.approx(ZETA * 100.0 * SC.tau, abs=1e-9)
    assert m.cuav_battery[3, 0] - base.cuav_battery[3, 0] == pytest.approx(-100.0 * SC.tau, abs=1e-9)


def test_power_without_admission_moves_nothing():
    plan = static_plan(SC_CH)
    plan.wpt_power[3, 1, 0] = 400.0                        # p > 0 but a = 0: C5a breaks, no energy moves
    base, m = evaluate(static_plan(SC_CH), TRUTH, SC_CH), evaluate(plan, TRUTH, SC_CH)
    np.testing.assert_array_equal(m.muav_battery, base.muav_battery)
    np.testing.assert_array_equal(m.cuav_battery, base.cuav_battery)


@pytest.mark.parametrize("slot", [1, 5])
def test_one_flight_is_paid_in_the_slot_it_happens(slot):
    """MUAV 2 and CUAV 1 fly 12 m (6 m/s at tau = 2 s) during slot `slot` only, then hover there."""
    plan = static_plan(SC)
    plan.muav[slot:, 2] += [12.0, 0.0, 0.0]
    plan.cuav[slot:, 1] += [0.0, -12.0, 0.0]
    base = battery_trajectories(SC, static_plan(SC))
    bm, bc = battery_trajectories(SC, plan)
    extra = (model.propulsion_power(36.0, SC.propulsion) - model.propulsion_power(0.0, SC.propulsion)) * SC.tau
    expect = np.zeros((T, SC.n))
    expect[slot - 1, 2] = -extra
    np.testing.assert_allclose(_increments(bm) - _increments(base[0]), expect, rtol=0, atol=1e-9)
    expect_c = np.zeros((T, SC.m))
    expect_c[slot - 1, 1] = -extra
    np.testing.assert_allclose(_increments(bc) - _increments(base[1]), expect_c, rtol=0, atol=1e-9)


def test_hover_books_every_slot_and_row_zero_is_the_initial_charge():
    bm, bc = battery_trajectories(SC, static_plan(SC))
    hover = SC.propulsion.p0 + SC.propulsion.p1
    slots = np.arange(T + 1)[:, None]
    muav = SC.energy.muav_battery_init - slots * (hover + SC.radio.p_tx) * SC.tau
    cuav = SC.energy.cuav_battery_init + slots * (SC.energy.harvest_power - hover) * SC.tau
    np.testing.assert_allclose(bm, np.repeat(muav, SC.n, axis=1), rtol=1e-14)
    np.testing.assert_allclose(bc, np.repeat(cuav, SC.m, axis=1), rtol=1e-14)
    assert bm.shape == (T + 1, SC.n) and bc.shape == (T + 1, SC.m)


def test_a_window_starts_from_its_own_charges():
    _, _, J0 = model.dynamics(SC)
    start = InitialState(SC.muav_initial, SC.cuav_initial, np.array([1000.0, 2000.0, 3000.0]),
                         np.array([7000.0, 8000.0]), np.linalg.inv(J0))
    bm, bc = battery_trajectories(SC, static_plan(SC), start)
    hover = SC.propulsion.p0 + SC.propulsion.p1
    np.testing.assert_allclose(bm[0], [1000.0, 2000.0, 3000.0])
    np.testing.assert_allclose(bm[2], np.array([1000.0, 2000.0, 3000.0]) - 2 * (hover + 1.0) * SC.tau, rtol=1e-14)
    np.testing.assert_allclose(bc[1], np.array([7000.0, 8000.0]) + (200.0 - hover) * SC.tau, rtol=1e-14)


def test_slot_batteries_routes_each_pair_to_its_own_muav_and_cuav():
    """Three MUAVs, two CUAVs: CUAV 0 -> MUAV 2 at 100 W, CUAV 1 -> MUAV 0 at 50 W, in one hovering slot."""
    a = np.zeros((3, 2))
    p = np.zeros((3, 2))
    a[2, 0], p[2, 0] = 1.0, 100.0
    a[0, 1], p[0, 1] = 1.0, 50.0
    p[1, 1] = 999.0                                        # not admitted: ignored
    q, u = SC.muav_initial, SC.cuav_initial
    bm, bc = slot_batteries(SC, q, q, u, u, a, p, np.full(3, 5000.0), np.full(2, 9000.0))
    hover = SC.propulsion.p0 + SC.propulsion.p1
    np.testing.assert_allclose(bm, 5000.0 - (hover + 1.0) * 2 + ZETA * np.array([50.0, 0.0, 100.0]) * 2, rtol=1e-14)
    np.testing.assert_allclose(bc, 9000.0 + (200.0 - hover) * 2 - np.array([100.0, 50.0]) * 2, rtol=1e-14)


def test_delta_is_clipped_to_the_unit_interval_for_the_fim_and_the_rate():
    """delta = 1.3 scores as delta = 1 (all sensing, no uplink, rate 0 not negative); delta = -0.2 as 0
    (no information, the whole capacity); C8 reports the unclipped excess."""
    clipped, over = static_plan(SC), static_plan(SC)
    over.delta[3, 0], clipped.delta[3, 0] = 1.3, 1.0
    over.delta[5, 1], clipped.delta[5, 1] = -0.2, 0.0
    mo, mc = evaluate(over, TRUTH, SC), evaluate(clipped, TRUTH, SC)
    np.testing.assert_array_equal(mo.rho, mc.rho)
    np.testing.assert_array_equal(mo.fim, mc.fim)
    np.testing.assert_array_equal(mo.rate[1:], mc.rate[1:])
    assert mo.rate[3, 0] == 0.0
    assert mo.rate[5, 1] == pytest.approx(model.uplink_capacity(SC.muav_initial[1], SC.radio), rel=1e-14)
    assert mo.residuals["C8"][3] == pytest.approx(0.3, abs=1e-12)
    assert mo.residuals["C8"][5] == pytest.approx(0.2, abs=1e-12)
    assert np.nanmax(mc.residuals["C8"]) <= 0
