"""Exact residual values of every constraint C1-C8 on hand-built plans (`ocp.evaluate`'s table).

`test_evaluate.py` checks that a broken constraint is flagged; here each residual is pinned to the value its
definition gives on a plan whose geometry, charges and powers are worked out by hand, in the slot where the
plan breaks it and in the slots where it does not, so a wrong scale (C2 by 1 kJ instead of B^max), a wrong
sign or a residual booked in the wrong slot fails.
"""

import math

import numpy as np
import pytest

from ocp import CONSTRAINTS, Scenario, draw_realisation, evaluate, static_plan

T = 4
SC = Scenario().replace(horizon=T)
TRUTH = draw_realisation(SC, seed=0, run=0).target_positions
_M1 = SC.muav_initial[1]
SC_CH = SC.replace(**{"fleet.cuav_initial_xy": [[_M1[0] + 30, _M1[1]], [_M1[0] - 30, _M1[1]]]})
HOVER = SC.propulsion.p0 + SC.propulsion.p1            # W, P_prop(0)


def _residuals(plan, sc=SC):
    return evaluate(plan, TRUTH, sc).residuals


def _pin(actual, expected, atol=1e-12):
    """Slot 0 is NaN for every constraint; slots 1..T are `expected`."""
    assert np.isnan(actual[0])
    np.testing.assert_allclose(actual[1:], expected, rtol=1e-12, atol=atol)


def test_c1_is_the_rate_shortfall_over_r_th():
    plan = static_plan(SC)
    plan.delta[2, 0] = 0.999
    q0 = SC.muav_initial[0]
    d2 = float(np.sum((q0 - np.asarray(SC.radio.bs_position)) ** 2))
    capacity = 1e7 * math.log2(1 + 1.0 * 1e-4 / d2 / 4e-13)
    r = _residuals(plan)["C1"]
    # slot 2: MUAV 0 keeps 0.1 % of the slot for the uplink; elsewhere delta* makes C1 bind (residual 0)
    _pin(r, [0.0, 1 - 0.001 * capacity / 1e6, 0.0, 0.0], atol=1e-9)


def test_c1_without_a_rate_demand_is_minus_the_rate_in_bit_per_second():
    sc = SC.replace(**{"radio.rate_min": 0.0})
    plan = static_plan(sc)
    plan.delta[1:] = 0.5
    m = evaluate(plan, TRUTH, sc)
    _pin(m.residuals["C1"], -m.rate[1:].min(axis=1), atol=0)
    assert np.all(m.rate[1:] > 1e7)


def test_c2_below_zero_and_above_capacity_is_scaled_by_b_max():
    sc = SC.replace(**{"energy.muav_battery_init": 400.0})
    b = 400.0 - np.arange(1, T + 1) * (HOVER + 1.0)         # every MUAV hovers: 230.5, 61.0, -108.5, -277.9 J
    _pin(_residuals(static_plan(sc), sc)["C2"], np.maximum(-b, b - 20_000) / 20_000)
    assert b[1] > 0 > b[2]
    # above capacity: CUAV 0 sends 500 W to MUAV 1 every slot, B^max = 12.1 kJ
    sc = SC_CH.replace(**{"energy.muav_battery_max": 12_100.0})
    plan = static_plan(sc)
    plan.admission[1:, 1, 0] = 1.0
    plan.wpt_power[1:, 1, 0] = 500.0
    b1 = 12_000.0 + np.arange(1, T + 1) * (0.8 * 500 - HOVER - 1.0)
    _pin(_residuals(plan, sc)["C2"], (b1 - 12_100.0) / 12_100.0)


def test_c3_is_the_cuav_deficit_over_its_capacity():
    sc = SC.replace(**{"energy.cuav_battery_init": 100.0, "energy.harvest_power": 0.0})
    b = 100.0 - np.arange(1, T + 1) * HOVER
    _pin(_residuals(static_plan(sc), sc)["C3"], -b / 80_000)


def test_c4_admission_residuals():
    plan = static_plan(SC_CH)
    plan.admission[1, 1, 0] = 0.3                           # fractional: 0.3 from {0, 1}
    plan.admission[2, 0, 0] = plan.admission[2, 2, 0] = 1.0    # CUAV 0 serves two MUAVs
    plan.admission[3, 1, 0] = plan.admission[3, 1, 1] = 1.0    # MUAV 1 served by both CUAVs
    r = _residuals(plan, SC_CH)
    _pin(r["C4a"], [0.3, 0.0, 0.0, 0.0])
    _pin(r["C4b"], [-0.7, 1.0, 0.0, -1.0])                  # sum_n a_nm - 1, worst CUAV
    _pin(r["C4c"], [-0.7, 0.0, 1.0, -1.0])                  # sum_m a_nm - 1, worst MUAV


def test_c5a_power_outside_zero_and_a_p_max():
    plan = static_plan(SC_CH)
    plan.admission[1, 1, 0], plan.wpt_power[1, 1, 0] = 1.0, 600.0     # 100 W above P^max = 500 W
    plan.admission[2, 1, 0], plan.wpt_power[2, 1, 0] = 1.0, -50.0     # negative
    plan.wpt_power[3, 1, 0] = 100.0                                   # not admitted: a P^max = 0
    _pin(_residuals(plan, SC_CH)["C5a"], [0.2, 0.1, 0.2, 0.0])


def test_c5b_admitted_pairs_beyond_d_wpt():
    plan = static_plan(SC_CH)
    plan.admission[1, 1, 0] = 1.0                          # 30 m apart: slack 20 m
    plan.cuav[3:, 0] = plan.muav[0, 1] + [70.0, 0.0, 0.0]   # CUAV 0 jumps to 70 m from MUAV 1
    plan.admission[3, 1, 0] = 1.0
    plan.admission[4, 1, 0] = 0.5                          # half admitted: half the residual
    r = _residuals(plan, SC_CH)["C5b"]
    # slot 1: the admitted pair has -0.4, the pairs with a = 0 give 0, which is the worst
    _pin(r, [0.0, 0.0, 0.4, 0.2])


@pytest.mark.parametrize("tau", [1.0, 2.0])
def test_c6_steps_against_v_max_tau(tau):
    sc = SC.replace(tau=tau)
    plan = static_plan(sc)
    plan.muav[2:, 2] += [30.0, 0.0, 0.0]
    plan.cuav[3:, 1] += [0.0, 25.0, 0.0]
    r = _residuals(plan, sc)
    vm, vc = 25.0 * tau, 20.0 * tau
    _pin(r["C6a"], [-1.0, (30 - vm) / vm, -1.0, -1.0])
    _pin(r["C6b"], [-1.0, -1.0, (25 - vc) / vc, -1.0])


def test_c7_separation_shortfall_over_d_safe():
    plan = static_plan(SC)
    plan.muav[3:, 0] = plan.muav[3, 1] + [10.0, 0.0, 0.0]
    plan.cuav[2:, 0] = plan.cuav[2, 1] + [0.0, 5.0, 0.0]
    r = _residuals(plan)
    side = 150.0 * math.sqrt(3)                             # the equilateral formation of radius 150 m
    ring = 500.0                                           # two CUAVs opposite on a 250 m ring
    _pin(r["C7a"], [(20 - side) / 20, (20 - side) / 20, 0.5, 0.5])
    _pin(r["C7b"], [(20 - ring) / 20, 0.75, 0.75, 0.75])


def test_zero_scales_fall_back_to_one_in_their_unit():
    sc = SC.replace(**{"fleet.d_safe": 0.0, "fleet.v_max_muav": 0.0, "energy.p_wpt_max": 0.0})
    plan = static_plan(sc)
    plan.muav[2:, 0] += [3.0, 4.0, 0.0]                     # a 5 m step with v_max = 0: 5 m over
    plan.wpt_power[3, 1, 1] = 7.0                          # 7 W with P^max = 0
    r = _residuals(plan, sc)
    _pin(r["C6a"], [0.0, 5.0, 0.0, 0.0])
    _pin(r["C5a"], [0.0, 0.0, 7.0, 0.0])
    gaps = [np.linalg.norm(plan.muav[t, 0] - plan.muav[t, 1]) for t in range(1, T + 1)]
    closest = [min(np.linalg.norm(plan.muav[t, i] - plan.muav[t, j]) for i, j in ((0, 1), (0, 2), (1, 2)))
               for t in range(1, T + 1)]
    assert min(gaps) > 0
    _pin(r["C7a"], -np.array(closest))


def test_c8_is_the_distance_of_delta_from_the_unit_interval():
    plan = static_plan(SC)
    plan.delta[1, 2] = 1.2
    plan.delta[3, 0] = -0.1
    plan.delta[2] = plan.delta[4] = [0.4, 0.7, 0.9]
    _pin(_residuals(plan)["C8"], [0.2, -0.1, 0.1, -0.1])


def test_the_constraint_table_worst_slot_and_count():
    plan = static_plan(SC)
    plan.delta[1, 2] = 1.2
    plan.delta[3, 0] = 1.5
    plan.delta[4, 1] = 1 + 1e-6                            # exactly at the tolerance: not a violation
    m = evaluate(plan, TRUTH, SC)
    table = m.constraint_table().set_index("constraint")
    assert list(table.index) == list(CONSTRAINTS)
    assert table.loc["C8", "worst"] == pytest.approx(0.5, abs=1e-12)
    assert table.loc["C8", "worst_slot"] == 3
    assert table.loc["C8", "violated_slots"] == 2
    assert m.worst_violation() == ("C1", pytest.approx(1.0, abs=1e-12))     # rate 0 where delta >= 1
    assert m.worst_violation(ignore=("C1",)) == ("C8", pytest.approx(0.5, abs=1e-12))
    assert not m.feasible
    # C1 also breaks where delta > 1 (no uplink time left), by exactly 1 (rate 0)
    assert table.loc["C1", "worst"] == pytest.approx(1.0, abs=1e-12)
    assert table.loc["C1", "violated_slots"] == 3
    # a constraint without terms (no CUAV pairs when M = 1) has no worst slot
    one = SC.replace(**{"fleet.n_cuav": 1})
    t1 = evaluate(static_plan(one), TRUTH, one).constraint_table().set_index("constraint")
    assert np.isnan(t1.loc["C7b", "worst"]) and t1.loc["C7b", "worst_slot"] == -1 and t1.loc["C7b",
                                                                                             "violated_slots"] == 0


def test_the_tolerance_decides_feasibility():
    plan = static_plan(SC)
    plan.delta[2, 0] = 1 + 5e-4                            # C8 5e-4 (and C1 by 1: no uplink time left)
    assert not evaluate(plan, TRUTH, SC).feasible
    plan.delta[2, 0] = 1.0
    m = evaluate(plan, TRUTH, SC, tol=1.0)                  # C1 residual exactly 1 = tol: still feasible
    assert m.worst_violation()[1] == pytest.approx(1.0, abs=1e-12) and m.feasible
    assert not evaluate(plan, TRUTH, SC, tol=0.999).feasible


def test_summary_properties_of_the_metrics():
    m = evaluate(static_plan(SC), TRUTH, SC)
    assert m.mean_rho == pytest.approx(np.mean(m.rho[1:]), rel=1e-15) and m.mean_rho < m.rho[0]
    assert m.mean_pos_bound == pytest.approx(np.mean(m.pos_bound[1:]), rel=1e-15)
    assert m.min_muav_battery == pytest.approx(12_000.0 - T * (HOVER + 1.0), rel=1e-14)


def test_the_start_must_match_to_a_nanometre():
    cases = (("muav", 5e-10, True), ("muav", 5e-9, False), ("cuav", 5e-10, True), ("cuav", 1e-6, False))
    for tier, offset, ok in cases:
        plan = static_plan(SC)
        getattr(plan, tier)[0, 0, 0] += offset
        if ok:
            evaluate(plan, TRUTH, SC)
        else:
            with pytest.raises(ValueError, match="slot 0 positions differ from the scenario's initial layout"):
                evaluate(plan, TRUTH, SC)


def test_a_window_is_scored_from_its_own_prior():
    from ocp.evaluate import InitialState
    start = InitialState(SC.muav_initial, SC.cuav_initial, np.full(3, 5000.0), np.full(2, 9000.0),
                         np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))
    m = evaluate(static_plan(SC), TRUTH, SC, initial=start)
    assert m.rho[0] == pytest.approx(21.0, rel=1e-14) and m.pos_bound[0] == pytest.approx(math.sqrt(6.0), rel=1e-14)
    np.testing.assert_allclose(m.fim[0], np.diag(1 / np.arange(1.0, 7.0)), rtol=1e-14)
    moved = static_plan(SC)
    moved.muav[0, 0, 0] += 1.0
    with pytest.raises(ValueError, match="differ from the given's initial layout"):
        evaluate(moved, TRUTH, SC, initial=start)


def test_numerical_fault_names_what_and_from_which_slot():
    from ocp.evaluate import numerical_fault
    plan = static_plan(SC)
    good = evaluate(plan, TRUTH, SC)
    assert numerical_fault(plan, good) == ""
    cases = [("cuav_battery", (2, 0), np.nan, "CUAV battery not finite from slot 2"),
             ("muav_battery", (3, 1), np.inf, "MUAV battery not finite from slot 3"),
             ("rate", (2, 1), np.inf, "uplink rate not finite from slot 2"),
             ("pos_bound", (4,), np.nan, "position bound not finite from slot 4"),
             ("rho", (3,), -1.0, "rho <= 0 from slot 3 (J[t] cannot be inverted in float64)")]
    for name, index, value, message in cases:
        m = evaluate(plan, TRUTH, SC)
        getattr(m, name)[index] = value
        assert numerical_fault(plan, m) == message, name
    m = evaluate(plan, TRUTH, SC)
    m.residuals["C5b"][2] = np.inf
    assert numerical_fault(plan, m) == "C5b residual infinite from slot 2"
    bad = static_plan(SC)
    bad.wpt_power[2, 0, 0] = np.nan
    assert evaluate(bad, TRUTH, SC).fault == "WPT powers not finite from slot 2"
    assert not evaluate(bad, TRUTH, SC).feasible
