"""The containers every method shares: `Plan` (shape checks, empty and static plans, the CSV's columns),
`InitialState.default` and `Realisation` (streams, prior error, psd_sqrt), pinned to their definitions."""

import numpy as np
import pytest

from ocp import Plan, Scenario, draw_realisation, model, static_plan
from ocp.evaluate import InitialState
from ocp.realisation import psd_sqrt

SC = Scenario().replace(horizon=3, **{"energy.muav_battery_init": 11_000.0, "energy.cuav_battery_init": 55_000.0})


def test_initial_state_default_is_the_scenarios():
    s = InitialState.default(SC)
    np.testing.assert_array_equal(s.muav, SC.muav_initial)
    np.testing.assert_array_equal(s.cuav, SC.cuav_initial)
    assert s.muav.dtype == s.cuav.dtype == float
    np.testing.assert_array_equal(s.muav_battery, [11_000.0] * 3)
    np.testing.assert_array_equal(s.cuav_battery, [55_000.0] * 2)
    np.testing.assert_allclose(s.covariance, np.diag([100.0] * 3 + [5.25 ** 2] * 3), rtol=1e-14)


def test_empty_and_static_plans():
    p = Plan.empty("x", SC, horizon=5)
    assert p.method == "x" and p.horizon == 5
    assert p.muav.shape == (6, 3, 3) and p.cuav.shape == (6, 2, 3)
    np.testing.assert_array_equal(p.muav, np.repeat(SC.muav_initial[None], 6, axis=0))
    np.testing.assert_array_equal(p.cuav, np.repeat(SC.cuav_initial[None], 6, axis=0))
    assert np.isnan(p.delta).all() and not p.admission.any() and not p.wpt_power.any()
    assert Plan.empty("y", SC).horizon == SC.horizon
    s = static_plan(SC)
    assert s.method == "static" and s.horizon == SC.horizon and np.isnan(s.delta[0]).all()
    expect = [float(model.delta_opt(q, SC.radio)) for q in SC.muav_initial]
    for t in range(1, SC.horizon + 1):
        np.testing.assert_array_equal(s.delta[t], expect)
    assert static_plan(SC, horizon=7, method="b1").horizon == 7 and static_plan(SC, method="b1").method == "b1"


@pytest.mark.parametrize("name", ["muav", "cuav", "admission", "wpt_power"])
def test_every_array_of_a_plan_is_shape_checked(name):
    p = static_plan(SC)
    arrays = {k: getattr(p, k) for k in ("muav", "cuav", "delta", "admission", "wpt_power")}
    arrays[name] = arrays[name][..., :-1]
    with pytest.raises(ValueError, match=f"Plan.{name} has shape"):
        Plan("bad", **arrays)


def test_plan_csv_columns_and_method(tmp_path):
    p = static_plan(SC)
    p.admission[2, 1, 0], p.wpt_power[2, 1, 0] = 1.0, 250.0
    p.to_csv(tmp_path / "p.csv")
    header = (tmp_path / "p.csv").read_text().splitlines()[0]
    assert header == "slot,kind,index,x,y,z,delta,admission_m0,wpt_power_m0,admission_m1,wpt_power_m1"
    back = Plan.from_csv(tmp_path / "p.csv", method="mine")
    assert back.method == "mine" and back.horizon == SC.horizon
    assert back.admission[2, 1, 0] == 1.0 and back.wpt_power[2, 1, 0] == 250.0
    frame = p.to_frame()
    assert len(frame) == (SC.horizon + 1) * (3 + 2)
    assert (frame["kind"] == "muav").sum() == (SC.horizon + 1) * 3


def test_a_plan_without_cuavs_round_trips(tmp_path):
    sc = SC.replace(**{"fleet.n_cuav": 0})
    p = static_plan(sc)
    p.to_csv(tmp_path / "p.csv")
    back = Plan.from_csv(tmp_path / "p.csv")
    assert back.cuav.shape == (SC.horizon + 1, 0, 3) and back.admission.shape == (SC.horizon + 1, 3, 0)
    np.testing.assert_array_equal(back.muav, p.muav)


def test_psd_sqrt_squares_back_and_is_symmetric():
    rng = np.random.default_rng(2)
    a = rng.standard_normal((6, 4))
    psd = a @ a.T                                          # rank 4: singular
    r = psd_sqrt(psd)
    np.testing.assert_allclose(r, r.T, atol=1e-14)
    np.testing.assert_allclose(r @ r, psd, atol=1e-10)
    assert np.all(np.linalg.eigvalsh(r) > -1e-10)
    _, Q, _ = model.dynamics(SC)
    np.testing.assert_allclose(psd_sqrt(Q) @ psd_sqrt(Q), Q, atol=1e-14)


def test_realisation_fields():
    r = draw_realisation(SC, seed=4, run=2, horizon=5)
    assert (r.seed, r.run, r.horizon) == (4, 2, 5)
    np.testing.assert_array_equal(r.target[0], SC.target_initial_state)
    np.testing.assert_array_equal(r.target_positions, r.target[:, :3])
    assert r.range_noise.shape == (6, 3) and np.isnan(r.range_noise[0]).all() and np.isfinite(r.range_noise[1:]).all()
    # without process noise the path is F^t zeta[0] exactly
    still = draw_realisation(SC.replace(**{"target.sigma_q": 0.0}), 4, 2, horizon=5)
    F = model.transition_matrix(SC.tau)
    for t in range(1, 6):
        np.testing.assert_allclose(still.target[t], np.linalg.matrix_power(F, t) @ SC.target_initial_state,
                                   rtol=1e-14)
    # the policy's stream is none of the truth's
    u = r.policy_rng().standard_normal(5)
    assert not np.allclose(u, r.range_noise[1:, 0]) and not np.allclose(u, r.prior_error[:5])


def test_prior_error_has_the_priors_covariance():
    sc = Scenario()
    e = np.array([draw_realisation(sc, 0, run, horizon=1).prior_error for run in range(2000)])
    np.testing.assert_allclose(e.std(axis=0), [10.0] * 3 + [5.25] * 3, rtol=0.06)
    assert np.abs(np.corrcoef(e.T) - np.eye(6)).max() < 0.08


def test_layouts_of_one_and_of_none():
    one = Scenario().replace(**{"fleet.n_muav": 1})
    np.testing.assert_allclose(one.muav_initial, [[300.0, 450.0, 100.0]], atol=1e-12)   # bearing 90 deg, 150 m
    assert Scenario().replace(**{"fleet.n_cuav": 0}).cuav_initial.shape == (0, 3)


def test_each_slot_has_its_own_range_draw_and_a_one_slot_plan_is_scored():
    r = draw_realisation(SC, seed=1, run=0, horizon=6)
    assert all(len(np.unique(r.range_noise[1:, n])) == 6 for n in range(3))
    from ocp import evaluate
    one = SC.replace(horizon=1)
    m = evaluate(static_plan(one), draw_realisation(one, 0, 0).target_positions, one)
    assert m.worst_violation()[0] != "" and m.feasible


def test_replace_refuses_a_table_for_a_value_and_a_value_for_a_table():
    from ocp import ScenarioError
    with pytest.raises(ScenarioError, match="tau"):
        Scenario().replace(**{"tau.x": 1.0})
    with pytest.raises(ScenarioError, match=r"\[fleet\] table"):
        Scenario().replace(fleet=3)


@pytest.mark.parametrize("n_cuav", [0, 2])
def test_a_plan_record_gives_back_the_same_plan_even_without_cuavs(n_cuav):
    """The JSON record a method's process sends (`Plan.to_record`) restores every array with its shape and value,
    also the empty CUAV arrays of a fleet without CUAVs; a record whose shapes do not fit its arrays is refused."""
    import json

    sc = Scenario().replace(horizon=3, **{"fleet.n_cuav": n_cuav})
    plan = static_plan(sc)
    plan.muav[1:, 0, 0] += np.pi                                  # values that a decimal round trip would change
    record = json.loads(json.dumps(plan.to_record()))
    back = Plan.from_record(record, plan.method)
    for name in Plan.ARRAYS:
        assert getattr(back, name).shape == getattr(plan, name).shape
        np.testing.assert_array_equal(getattr(back, name), getattr(plan, name))
    record["shapes"]["muav"] = [4, 3, 2]
    with pytest.raises(ValueError, match="malformed"):
        Plan.from_record(record, plan.method)
