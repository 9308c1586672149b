"""energy.depleted = "stop": a MUAV that ran dry stops sensing, in the evaluator and in the closed loop alike."""

import numpy as np
import pytest

from ocp import Scenario, ScenarioError, draw_realisation, evaluate, load_scenario
from ocp.evaluate import battery_trajectories, pcrb_trajectory, sensing
from rhao import simulate

SENSE = Scenario()
STOP = SENSE.replace(**{"energy.depleted": "stop"})


@pytest.fixture(scope="module")
def dry_rhao():
    """The first of RHAO's default-scenario runs (seed 0) in which a MUAV runs dry, simulated both ways."""
    for run in range(10):
        r = draw_realisation(SENSE, 0, run)
        tr = simulate(SENSE, r, "rhao")
        bm, _ = battery_trajectories(SENSE, tr.plan)
        if (bm < 0).any():
            return r, tr, simulate(STOP, r, "rhao"), bm
    raise AssertionError("no RHAO run of the default scenario ran dry")


def test_the_default_is_to_keep_sensing_and_the_field_is_validated():
    assert SENSE.energy.depleted == "sense"
    with pytest.raises(ScenarioError, match=r"energy.depleted = 'off': allowed one of sense, stop"):
        SENSE.replace(**{"energy.depleted": "off"})


def test_stop_scores_a_dry_plan_without_the_dry_muavs_measurements(dry_rhao):
    """The same plan, scored with "stop": rho equals the PCRB with delta = 0 for each dry MUAV from the first
    slot its charge ends below zero, is unchanged before it, and is strictly larger from it on."""
    r, tr, _, bm = dry_rhao
    plan = tr.plan
    sense, stop = evaluate(plan, r.target_positions, SENSE), evaluate(plan, r.target_positions, STOP)
    first = int(np.argmax((bm < 0).any(axis=1)))
    delta = np.clip(plan.delta, 0, 1)
    for n in range(SENSE.n):
        dry = np.flatnonzero(bm[:, n] < 0)
        if len(dry):
            delta[dry[0]:, n] = 0.0
    np.testing.assert_allclose(stop.rho, [np.trace(np.linalg.inv(j)) for j in
                                          pcrb_trajectory(SENSE, plan.muav, delta, r.target_positions)], rtol=1e-12)
    np.testing.assert_array_equal(stop.rho[:first], sense.rho[:first])
    assert np.all(stop.rho[first:] > sense.rho[first:])
    # the constraints do not change: the plan is as infeasible as before
    assert stop.worst_violation() == sense.worst_violation() and not stop.feasible


def test_stop_leaves_a_plan_that_keeps_c2_unchanged():
    r = draw_realisation(SENSE, 0, 0)
    plan = simulate(SENSE, r, "rhao-mm").plan
    a, b = evaluate(plan, r.target_positions, SENSE), evaluate(plan, r.target_positions, STOP)
    assert a.feasible
    np.testing.assert_array_equal(a.rho, b.rho)


def test_the_closed_loop_takes_no_range_from_a_dry_muav(dry_rhao):
    """In the simulator a dry MUAV's ranges are NaN from its first dry slot on (the EKF gets nothing from it),
    and its plan scored with "stop" agrees with the sensing mask the evaluator uses."""
    r, _, tr, _ = dry_rhao
    bm, _ = battery_trajectories(STOP, tr.plan)
    mask = sensing(STOP, bm)
    assert not mask.all()
    assert np.all(np.isnan(tr.ranges[1:][~mask[1:]]))
    assert np.all(np.isfinite(tr.ranges[1:][mask[1:] & (tr.plan.delta[1:] > 0)]))


def test_a_config_can_set_it(tmp_path):
    cfg = tmp_path / "stop.toml"
    cfg.write_text('[energy]\ndepleted = "stop"\n')
    assert load_scenario(cfg).energy.depleted == "stop"
