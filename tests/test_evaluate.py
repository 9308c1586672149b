"""The evaluator: constraint flags, energy bookkeeping, and the Plan CSV round trip."""

import numpy as np
import pytest

from ocp import CONSTRAINTS, Plan, Scenario, draw_realisation, evaluate, static_plan

SC = Scenario()
TRUTH = draw_realisation(SC, seed=0, run=0).target_positions


def _flagged(plan, sc=SC):
    table = evaluate(plan, TRUTH, sc).constraint_table().set_index("constraint")
    return {c for c in CONSTRAINTS if table.loc[c, "violated_slots"] > 0}


def test_static_initial_plan_is_feasible():
    assert _flagged(static_plan(SC)) == set()
    m = evaluate(static_plan(SC), TRUTH, SC)
    assert m.feasible
    # hover only: every MUAV loses (P0 + P1 + P_tx) tau per slot
    per_slot = SC.propulsion.p0 + SC.propulsion.p1 + SC.radio.p_tx
    np.testing.assert_allclose(m.muav_battery[-1], SC.energy.muav_battery_init - SC.horizon * per_slot)


_M1 = SC.muav_initial[1]
# both CUAVs start 30 m either side of MUAV 1
SC_CH = SC.replace(**{"fleet.cuav_initial_xy": [[_M1[0] + 30, _M1[1]], [_M1[0] - 30, _M1[1]]]})


def _charging_plan():
    """Static plan (on SC_CH) where CUAV 0 charges MUAV 1 at 300 W in slots 5..9."""
    plan = static_plan(SC_CH)
    plan.admission[5:10, 1, 0] = 1
    plan.wpt_power[5:10, 1, 0] = 300.0
    return plan


def _violate(name):
    """A plan built to break constraint `name` (and the slot where it breaks)."""
    charging = name in {"C4a", "C4b", "C4c", "C5a", "C5b", "C2", "C3"}
    plan, sc = (_charging_plan(), SC_CH) if charging else (static_plan(SC), SC)
    if name == "C1":
        plan.delta[7, 0] = 0.999999                    # more sensing than the rate allows
    elif name == "C2":
        plan.wpt_power[5:10, 1, 0] = 500.0
        sc = SC_CH.replace(**{"energy.muav_battery_max": 12.1e3})  # charged above capacity
    elif name == "C3":
        sc = SC_CH.replace(**{"energy.cuav_battery_init": 100.0, "energy.harvest_power": 0.0})
    elif name == "C4a":
        plan.admission[6, 1, 0] = 0.5
    elif name == "C4b":
        plan.admission[6, 2, 0] = 1                    # CUAV 0 serves two MUAVs
    elif name == "C4c":
        plan.admission[6, 1, 1] = 1                    # MUAV 1 served by two CUAVs
    elif name == "C5a":
        plan.wpt_power[6, 1, 0] = 600.0                # above P_wpt^max
    elif name == "C5b":
        plan.cuav[6:, 0] = plan.muav[0, 1] + [70.0, 0.0, 0.0]   # admitted but 70 m away
    elif name == "C6a":
        plan.muav[9:, 2] += [30.0, 0.0, 0.0]           # one 30 m jump: above 25 m/s
    elif name == "C6b":
        plan.cuav[9:, 1] += [0.0, 25.0, 0.0]
    elif name == "C7a":
        plan.muav[9:, 0] = plan.muav[9, 1] + [10.0, 0.0, 0.0]
    elif name == "C7b":
        plan.cuav[9:, 0] = plan.cuav[9, 1] + [5.0, 0.0, 0.0]
    elif name == "C8":
        plan.delta[4, 1] = 1.2
    elif name == "Ha":
        plan.muav[9:, 1, 2] -= 10.0                    # below the altitude H (a 10 m step, within C6a)
    elif name == "Hb":
        plan.cuav[9:, 0, 2] += 10.0
    return plan, sc


@pytest.mark.parametrize("name", CONSTRAINTS)
def test_each_constraint_violation_is_flagged(name):
    plan, sc = _violate(name)
    assert name in _flagged(plan, sc)


def test_charging_plan_is_feasible_and_energy_balances():
    plan = _charging_plan()
    m = evaluate(plan, TRUTH, SC_CH)
    assert m.feasible, m.constraint_table()
    sent = plan.wpt_power.sum() * SC.tau                               # J sent by the CUAVs
    # MUAV 1 received zeta * sent on top of its hovering budget
    hover = SC.propulsion.p0 + SC.propulsion.p1 + SC.radio.p_tx
    received = m.muav_battery[-1, 1] - (SC.energy.muav_battery_init - SC.horizon * hover)
    assert received == pytest.approx(SC.energy.wpt_efficiency * sent, rel=1e-12)
    # CUAV 0 hovered all along, harvesting, and paid for what it sent
    e = SC.energy
    hover_c = SC.propulsion.p0 + SC.propulsion.p1
    expected = e.cuav_battery_init + (e.harvest_power - hover_c) * SC.horizon * SC.tau - sent
    assert m.cuav_battery[-1, 0] == pytest.approx(expected, rel=1e-12)


def test_whole_fleet_energy_books_balance_on_a_random_plan():
    """Sum over both tiers: what the CUAVs send times zeta is what the MUAVs receive, slot by slot."""
    rng = np.random.default_rng(4)
    plan = static_plan(SC)
    plan.muav[1:] += np.cumsum(rng.uniform(-5, 5, plan.muav[1:].shape) * [1, 1, 0], axis=0)
    plan.cuav[1:] += np.cumsum(rng.uniform(-5, 5, plan.cuav[1:].shape) * [1, 1, 0], axis=0)
    plan.admission[1:] = rng.integers(0, 2, plan.admission[1:].shape)
    plan.wpt_power[1:] = plan.admission[1:] * rng.uniform(0, 500, plan.admission[1:].shape)
    m = evaluate(plan, TRUTH, SC)
    from ocp import model
    for t in range(1, SC.horizon + 1):
        v2m = np.sum((plan.muav[t] - plan.muav[t - 1]) ** 2, axis=1)
        v2c = np.sum((plan.cuav[t] - plan.cuav[t - 1]) ** 2, axis=1)
        gained_m = m.muav_battery[t] - m.muav_battery[t - 1] + (model.propulsion_power(v2m, SC.propulsion)
                                                               + SC.radio.p_tx) * SC.tau
        lost_c = m.cuav_battery[t - 1] - m.cuav_battery[t] + (SC.energy.harvest_power
                                                              - model.propulsion_power(v2c, SC.propulsion)) * SC.tau
        assert gained_m.sum() == pytest.approx(SC.energy.wpt_efficiency * lost_c.sum(), rel=1e-9, abs=1e-9)


def test_plan_csv_round_trip_is_lossless(tmp_path):
    rng = np.random.default_rng(7)
    plan = static_plan(SC, horizon=6)
    plan.muav[1:] += rng.standard_normal(plan.muav[1:].shape) * np.pi
    plan.cuav[1:] += rng.standard_normal(plan.cuav[1:].shape) / 3
    plan.delta[1:] = rng.uniform(0, 1, plan.delta[1:].shape)
    plan.admission[1:] = rng.uniform(0, 1, plan.admission[1:].shape)
    plan.wpt_power[1:] = rng.uniform(0, 500, plan.wpt_power[1:].shape)
    plan.to_csv(tmp_path / "plan.csv")
    back = Plan.from_csv(tmp_path / "plan.csv", method=plan.method)
    for name in ("muav", "cuav", "delta", "admission", "wpt_power"):
        np.testing.assert_array_equal(getattr(back, name), getattr(plan, name))


def test_rho_one_of_the_static_formation_matches_the_papers_prior():
    """The documented J0 default: rho_1 ~ 80 m^2 for the initial formation (paper, Sec. IV-C)."""
    nominal = np.array([SC.target.initial_position,
                        np.add(SC.target.initial_position, np.multiply(SC.tau, SC.target.initial_velocity))])
    m = evaluate(static_plan(SC, horizon=1), nominal, SC)
    assert 78 < m.rho[1] < 82


def test_plan_must_start_at_the_scenarios_initial_state():
    plan = static_plan(SC, horizon=3)
    plan.muav[0, 0] += 1.0
    with pytest.raises(ValueError, match="slot 0"):
        evaluate(plan, TRUTH, SC)


def test_plan_shape_is_checked():
    plan = static_plan(SC, horizon=3)
    with pytest.raises(ValueError, match="admission"):
        Plan("bad", plan.muav, plan.cuav, plan.delta, plan.admission[:, :, :1], plan.wpt_power)
