"""Every plan is held to the model the certified lower bound assumes (issue 28, item 1).

`ocp.lower_bound` bounds every plan the evaluator calls feasible, from reachable disks at the altitude H centred on
the start (C6a), the C1 cap on delta and C8.  (P) writes positions in R^3 and leaves the altitude implicit, so a
plan whose MUAVs spend their spare speed descending toward the target used to be scored feasible, below the bound.
Here: the altitudes Ha (MUAVs) and Hb (CUAVs) are constraints of the evaluator with residual |z - H| / H; a plan at
H is scored as before; a plan that does not start at the start is refused; the closed loops of every default
method, and an OCP plan, are feasible exactly where the paper's C1-C8 say they are.
"""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from compare import report, schema, tables
from compare.settings import BASELINES
from ocp import CONSTRAINTS, Scenario, draw_realisation, evaluate, lower_bound, static_plan
from ocp.evaluate import DEFAULT_TOL, START_TOL, InitialState
from ocp.reference import pursuit_plan
from ocp.whole_horizon import WholeHorizonOCP
from rhao.simulate import run

ALTITUDE = ("Ha", "Hb")
PAPER = tuple(c for c in CONSTRAINTS if c not in ALTITUDE)

T = 4
SC = Scenario().replace(horizon=T)
TRUTH = draw_realisation(SC, seed=0, run=0).target_positions
H = SC.fleet.altitude


def _descending(plan, sc, floor):
    """`plan` with each MUAV spending the speed its horizontal step leaves on descending (3-D step just under
    v_max tau), down to the altitude `floor`: the audit's plan."""
    v = sc.fleet.v_max_muav * sc.tau
    out = dataclasses.replace(plan, muav=plan.muav.copy(), method=plan.method + "-descending")
    for t in range(1, plan.horizon + 1):
        h = np.linalg.norm(plan.muav[t, :, :2] - plan.muav[t - 1, :, :2], axis=1)
        spare = np.sqrt(np.maximum(v ** 2 - h ** 2, 0.0)) * (1 - 1e-9)
        out.muav[t, :, 2] = np.maximum(out.muav[t - 1, :, 2] - spare, floor)
    return out


def _worst(m, name):
    return float(np.nanmax(m.residuals[name][1:]))


@pytest.fixture(scope="module")
def audit():
    """rhao-mm at N = 3, T = 20, run 0, its certified bound, and the plan descending to 60 m."""
    sc = Scenario().replace(horizon=20)
    real = draw_realisation(sc, seed=0, run=0)
    plan = run(sc, real, "rhao-mm")
    bound = lower_bound(sc, real)
    assert bound.certified
    return sc, real.target_positions, plan, bound.value


# ---------------------------------------------------------------------------------------------
# The audit's case: MUAVs descending on their spare speed
# ---------------------------------------------------------------------------------------------

def test_descending_muavs_are_infeasible_on_the_altitude_alone(audit):
    sc, truth, plan, bound = audit
    down = _descending(plan, sc, floor=60.0)
    m = evaluate(down, truth, sc)
    # the hole: every constraint of the paper holds, and the score is below the certified bound
    assert m.worst_violation(ignore=ALTITUDE)[1] <= m.tol and not m.fault
    assert m.mean_rho < bound
    # now: infeasible, and the altitude is what it breaks, by |z - H| / H in each slot
    assert not m.feasible
    assert m.worst_violation()[0] == "Ha"
    expected = np.abs(down.muav[1:, :, 2] - sc.fleet.altitude).max(axis=1) / sc.fleet.altitude
    np.testing.assert_allclose(m.residuals["Ha"][1:], expected, rtol=1e-15, atol=0)
    assert _worst(m, "Ha") == pytest.approx(0.4, rel=1e-12) and np.isnan(m.residuals["Ha"][0])
    assert _worst(m, "Hb") <= 0                                           # the CUAVs stayed at H
    # slots 1-2 fly at full horizontal speed (no spare speed: within the tolerance), then it descends
    violated = int(np.sum(expected > DEFAULT_TOL))
    assert violated >= sc.horizon - 3
    table = m.constraint_table().set_index("constraint")
    assert table.loc["Ha", "violated_slots"] == violated and table.loc["Hb", "violated_slots"] == 0
    assert set(table.index[table["violated_slots"] > 0]) == {"Ha"}


@pytest.mark.parametrize("floor", [50.0, 55.0, 70.0, 90.0, 99.0])
def test_no_plan_called_feasible_is_below_the_bound(audit, floor):
    sc, truth, plan, bound = audit
    m = evaluate(_descending(plan, sc, floor), truth, sc)
    assert m.worst_violation(ignore=ALTITUDE)[1] <= m.tol               # C1-C8 hold: only Ha can reject it
    assert _worst(m, "Ha") > m.tol and not m.feasible
    assert not m.feasible or m.mean_rho >= bound                        # the bound's promise


def test_the_tables_and_the_report_name_the_altitude(audit):
    sc, truth, plan, _ = audit
    down = _descending(plan, sc, floor=60.0)
    m = evaluate(down, truth, sc)
    rows = schema.conform("constraints", tables.constraint_rows("rhao-mm", 0, m))
    assert list(rows["constraint"]) == list(CONSTRAINTS)
    ha = rows.set_index("constraint").loc["Ha"]
    assert ha["violated_slots"] >= sc.horizon - 3 and ha["worst_residual"] == pytest.approx(0.4, rel=1e-12)
    row = tables.run_row("rhao-mm", 0, down, m, sc) | {"replica": 0}
    assert not row["feasible"] and row["worst_constraint"] == "Ha" and row["violated_constraints"] == 1
    cells = [c.strip() for c in report.feasibility_markdown(pd.DataFrame([row]), rows, ["rhao-mm"])
             .splitlines()[2].strip("|").split("|")]
    assert cells[0] == "rhao-mm" and cells[1] == "1/1"
    assert cells[2].startswith(f"Ha ({report.CONSTRAINT_NAMES['Ha']})")
    assert set(report.CONSTRAINT_NAMES) == set(CONSTRAINTS)              # every constraint has a name
    assert len(set(report.CONSTRAINT_NAMES.values())) == len(CONSTRAINTS)


def test_a_descending_cuav_breaks_hb():
    plan = static_plan(SC)
    plan.cuav[2:, 1, 2] -= 15.0                          # 15 m down in slot 2 (within v_max^c tau = 20 m), then held
    m = evaluate(plan, TRUTH, SC)
    assert not m.feasible and m.worst_violation() == ("Hb", pytest.approx(0.15, rel=1e-12))
    assert m.worst_violation(ignore=ALTITUDE)[1] <= m.tol
    table = tables.constraint_rows("b1-static", 0, m).set_index("constraint")
    assert table.loc["Hb", "violated_slots"] == T - 1 and table.loc["Hb", "worst_slot"] == 2
    assert table.loc["Ha", "violated_slots"] == 0


# ---------------------------------------------------------------------------------------------
# The residuals by hand: sign, scale, slots, the tolerance
# ---------------------------------------------------------------------------------------------

def test_altitude_residuals_by_hand():
    plan = static_plan(SC)
    plan.muav[2, 1, 2] = H + 3.0                         # above H, one slot
    plan.muav[3:, 0, 2] = H - 0.5                        # below H, two slots
    plan.cuav[4, 1, 2] = H - 10.0
    r = evaluate(plan, TRUTH, SC).residuals
    assert np.isnan(r["Ha"][0]) and np.isnan(r["Hb"][0])
    np.testing.assert_allclose(r["Ha"][1:], [0.0, 0.03, 0.005, 0.005], rtol=1e-12, atol=0)
    np.testing.assert_allclose(r["Hb"][1:], [0.0, 0.0, 0.0, 0.1], rtol=1e-12, atol=0)


@pytest.mark.parametrize("altitude", [40.0, 250.0])
def test_the_scale_is_the_altitude(altitude):
    sc = SC.replace(**{"fleet.altitude": altitude})
    plan = static_plan(sc)
    plan.muav[1:, 2, 2] += 2.0
    plan.cuav[1:, 0, 2] -= 4.0
    r = evaluate(plan, TRUTH, sc).residuals
    np.testing.assert_allclose(r["Ha"][1:], 2.0 / altitude, rtol=1e-12)
    np.testing.assert_allclose(r["Hb"][1:], 4.0 / altitude, rtol=1e-12)


def test_a_zero_altitude_scale_falls_back_to_one_metre():
    sc = SC.replace(**{"radio.bs_position": (0.0, 0.0, -10.0), "fleet.altitude": 0.0})
    plan = static_plan(sc)
    plan.muav[3, 0, 2] = 0.25
    plan.cuav[2, 1, 2] = -0.5
    r = evaluate(plan, TRUTH, sc).residuals
    np.testing.assert_allclose(r["Ha"][1:], [0.0, 0.0, 0.25, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(r["Hb"][1:], [0.0, 0.5, 0.0, 0.0], rtol=0, atol=1e-15)


def test_the_tolerance_is_relative_to_h():
    for dz, ok in ((0.5e-6 * H, True), (-0.5e-6 * H, True), (2e-6 * H, False), (-2e-6 * H, False)):
        for tier in ("muav", "cuav"):
            plan = static_plan(SC)
            getattr(plan, tier)[1:, 0, 2] += dz
            assert evaluate(plan, TRUTH, SC).feasible == ok, (tier, dz)


def test_without_cuavs_hb_has_no_terms():
    sc = SC.replace(**{"fleet.n_cuav": 0})
    m = evaluate(static_plan(sc), TRUTH, sc)
    assert np.all(np.isnan(m.residuals["Hb"])) and m.feasible
    table = m.constraint_table().set_index("constraint")
    assert np.isnan(table.loc["Hb", "worst"]) and table.loc["Hb", "violated_slots"] == 0
    np.testing.assert_array_equal(m.residuals["Ha"][1:], 0.0)


# ---------------------------------------------------------------------------------------------
# A plan at H is scored as before
# ---------------------------------------------------------------------------------------------

def _as_before(m):
    """The new rows change nothing of a plan at H: they are 0, and feasibility, the worst constraint and the
    violations are those of the paper's C1-C8 (whose rows keep their order at the top of the table)."""
    for name in ALTITUDE:
        r = m.residuals[name][1:]
        assert np.all(np.isnan(r)) or np.nanmax(np.abs(r)) == 0.0, name
    assert m.feasible == (not m.fault and m.worst_violation(ignore=ALTITUDE)[1] <= m.tol)
    table = m.constraint_table()
    assert list(table["constraint"][: len(PAPER)]) == list(PAPER)
    assert (table["violated_slots"][len(PAPER):] == 0).all()


def test_a_plan_exactly_at_the_altitude_is_unaffected(audit):
    sc, truth, plan, bound = audit
    m = evaluate(plan, truth, sc)
    _as_before(m)
    assert m.feasible and m.mean_rho >= bound
    assert m.worst_violation() == m.worst_violation(ignore=ALTITUDE)     # M >= 1: C4a = 0 wins any tie


def test_a_shift_within_the_tolerance_stays_feasible(audit):
    sc, truth, plan, _ = audit
    up = dataclasses.replace(plan, muav=plan.muav.copy(), cuav=plan.cuav.copy())
    up.muav[1:, :, 2] += 0.5e-6 * sc.fleet.altitude
    up.cuav[1:, :, 2] -= 0.5e-6 * sc.fleet.altitude
    m, m0 = evaluate(up, truth, sc), evaluate(plan, truth, sc)
    assert m.feasible
    np.testing.assert_allclose(m.residuals["Ha"][1:], 0.5e-6, rtol=1e-6)
    assert m.mean_rho == pytest.approx(m0.mean_rho, rel=1e-5)


# ---------------------------------------------------------------------------------------------
# The start: slot 0 is given, so a plan that starts elsewhere is refused, not scored
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("tier", ["muav", "cuav"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_plan_starting_away_from_the_start_is_refused(tier, axis):
    plan = static_plan(SC)
    getattr(plan, tier)[0, 1, axis] += 1.0
    with pytest.raises(ValueError, match="slot 0"):
        evaluate(plan, TRUTH, SC)


def test_the_start_tolerance_is_a_distance():
    for offset, ok in ((0.7 * START_TOL, True), (0.8 * START_TOL, False)):   # along the diagonal: 0.99, 1.13
        for tier in ("muav", "cuav"):
            plan = static_plan(SC)
            getattr(plan, tier)[0, 0, :2] += offset
            if ok:
                assert evaluate(plan, TRUTH, SC).feasible
            else:
                with pytest.raises(ValueError, match="slot 0"):
                    evaluate(plan, TRUTH, SC)
    plan = static_plan(SC)
    plan.cuav[0, 1, 0] = np.nan
    with pytest.raises(ValueError, match="slot 0"):
        evaluate(plan, TRUTH, SC)


def test_a_window_start_is_held_to_the_same_rule():
    start = InitialState.default(SC)
    moved = static_plan(SC)
    moved.muav[0, 2, 2] += 1e-6
    with pytest.raises(ValueError, match="slot 0"):
        evaluate(moved, TRUTH, SC, initial=start)
    high = InitialState(start.muav + [0.0, 0.0, 5.0], start.cuav, start.muav_battery, start.cuav_battery,
                        start.covariance)
    plan = static_plan(SC)
    plan.muav[:, :, 2] += 5.0                           # a window started off H stays off H: Ha, not a refusal
    m = evaluate(plan, TRUTH, SC, initial=high)
    assert not m.feasible and m.worst_violation() == ("Ha", pytest.approx(0.05, rel=1e-12))


def test_a_plan_of_another_fleet_is_refused():
    other = Scenario().replace(horizon=T, **{"fleet.n_muav": 4})
    with pytest.raises(ValueError, match="MUAVs"):
        evaluate(static_plan(other), TRUTH, SC)
    fewer = Scenario().replace(horizon=T, **{"fleet.n_cuav": 1})
    with pytest.raises(ValueError, match="CUAVs"):
        evaluate(static_plan(fewer), TRUTH, SC)


# ---------------------------------------------------------------------------------------------
# Every existing method's plans: feasible exactly where they were
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("horizon, run_index", [(20, 0), (20, 1), (60, 0)])
def test_every_default_method_is_feasible_exactly_where_it_was(horizon, run_index):
    sc = Scenario().replace(horizon=horizon)
    real = draw_realisation(sc, seed=0, run=run_index)
    for method in BASELINES:
        plan = run(sc, real, method)
        np.testing.assert_array_equal(plan.muav[..., 2], sc.fleet.altitude, err_msg=method)
        np.testing.assert_array_equal(plan.cuav[..., 2], sc.fleet.altitude, err_msg=method)
        _as_before(evaluate(plan, real.target_positions, sc))


def test_an_ocp_plan_is_at_the_altitude_and_scored_as_before():
    sc = Scenario().replace(horizon=6)
    truth = draw_realisation(sc, seed=0, run=0).target_positions
    sol = WholeHorizonOCP(sc, 6, "fixed").solve(pursuit_plan(sc, truth, 6), truth)
    np.testing.assert_array_equal(sol.plan.muav[..., 2], sc.fleet.altitude)
    np.testing.assert_array_equal(sol.plan.cuav[..., 2], sc.fleet.altitude)
    m = evaluate(sol.plan, truth, sc)
    _as_before(m)
    assert m.feasible
