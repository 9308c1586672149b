"""mpc-W's choices on single observations, recomputed here: the warm start and the applied plan are the
feasible minimisers of the window mean rho (by the evaluator), the fallbacks (a prior that is not positive
definite; no feasible candidate) apply RHAO's step, and every log entry is present with its value."""

import numpy as np
import pytest

from ocp import Scenario, evaluate, model
from ocp.evaluate import InitialState
from rhao import RHAO, Observation, RHAOMonotone
from rhao.mpc import MPC, mpc_options, predicted_path, prior_covariance

SC = Scenario().replace(horizon=6)
F, Q, J0 = model.dynamics(SC)
H = SC.fleet.altitude
LOG = {"window", "pairs", "ipopt_iterations", "solve_time", "ipopt_status", "warm_start", "status", "choice",
       "window_rho", "rho_slot"}


def _obs(t=2, battery=(12e3, 12e3, 12e3), j_pred=None, near=True):
    xi = np.array([300.0, 300.0, 50.0])
    ang = np.arange(3) * 2 * np.pi / 3
    radius = 40.0 if near else 150.0
    muav = np.column_stack([xi[0] + radius * np.cos(ang), xi[1] + radius * np.sin(ang), np.full(3, H)])
    jp = model.predict_fim(J0, F, Q) if j_pred is None else j_pred
    return Observation(t, muav, SC.cuav_initial.copy(), np.array(battery, float), np.full(SC.m, 5e4),
                       np.r_[xi, 1.0, -0.5, 0.0], jp)


def _same_decision(a, b):
    for f in ("muav", "delta", "cuav", "admission", "wpt_power"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_a_prior_that_is_not_positive_definite_applies_rhaos_step():
    obs = _obs(j_pred=np.linalg.inv(Q / 2 + 1e-9 * np.eye(6)))
    with pytest.raises(np.linalg.LinAlgError):
        prior_covariance(obs.j_pred, F, Q)
    mpc = MPC(SC, 2)
    mpc._prev = mpc._window_plan(obs, 2)                      # a shift that the fallback must forget
    dec = mpc.step(obs)
    _same_decision(dec, RHAO(SC).step(obs))
    log = dec.log
    assert set(log) == LOG - {"warm_start"}
    assert (log["status"], log["choice"], log["window"], log["ipopt_iterations"], log["solve_time"],
            log["ipopt_status"]) == ("prior-not-spd", "rhao-infeasible", 2, 0, 0.0, "")
    assert np.isnan(log["window_rho"]) and np.isnan(log["rho_slot"])
    assert log["pairs"] == [] and mpc._prev is None


def test_the_warm_start_and_the_choice_are_the_feasible_minimisers():
    """Near the target RHAO's plain step overshoots and rhao-mm's is better on the window: the warm start is
    chosen by the window mean rho, not by name; the applied plan is the best feasible candidate."""
    obs = _obs()
    mpc = MPC(SC, 1)
    init = InitialState(obs.muav, obs.cuav, obs.muav_battery, obs.cuav_battery, prior_covariance(obs.j_pred, F, Q))
    path = predicted_path(SC, obs.state_pred, 1)
    scores = {}
    for name, pol in (("rhao-mm", RHAOMonotone(SC)), ("rhao", RHAO(SC))):
        d = pol.step(obs)
        scores[name] = evaluate(mpc.hold_after(obs, 1, d.muav, d.delta), path, SC, initial=init)
    assert scores["rhao-mm"].feasible and scores["rhao"].feasible
    assert scores["rhao-mm"].mean_rho < scores["rhao"].mean_rho
    dec = mpc.step(obs)
    log = dec.log
    assert set(log) == LOG
    assert log["warm_start"] == "rhao-mm"
    assert log["status"] == "ok" and log["ipopt_status"] and log["ipopt_iterations"] > 0 and log["solve_time"] > 0
    best = min(s.mean_rho for s in scores.values())
    assert log["window_rho"] <= best * (1 + 1e-12)
    assert log["choice"] == "nlp" and log["window_rho"] < best * (1 - 1e-7)      # Ipopt improves on the start
    assert log["rho_slot"] == pytest.approx(log["window_rho"], rel=1e-12)        # W = 1: one slot
    chosen = evaluate(mpc.hold_after(obs, 1, dec.muav, dec.delta), path, SC, initial=init)
    assert chosen.feasible and chosen.mean_rho == pytest.approx(log["window_rho"], rel=1e-12)
    # Blocks 3 and 4 at the MPC's positions
    cuav, a, p = mpc.charge(obs, dec.muav, log["pairs"])
    np.testing.assert_array_equal(dec.cuav, cuav)
    np.testing.assert_array_equal(dec.wpt_power, p)


def test_no_feasible_candidate_applies_rhaos_step():
    """MUAVs with 100 J left cannot finish the slot (hovering alone costs ~169 J, C2): no start and no NLP
    solution is feasible, so RHAO's step is applied and its window rho logged."""
    obs = _obs(battery=(100.0, 100.0, 100.0), near=False)
    mpc = MPC(SC, 1, mpc_options(max_iter=20))
    dec = mpc.step(obs)
    _same_decision(dec, RHAO(SC).step(obs))
    log = dec.log
    assert set(log) == LOG and log["choice"] == "rhao-infeasible"
    init = InitialState(obs.muav, obs.cuav, obs.muav_battery, obs.cuav_battery, prior_covariance(obs.j_pred, F, Q))
    r = RHAO(SC).step(obs)
    rhao_window = evaluate(mpc.hold_after(obs, 1, r.muav, r.delta), predicted_path(SC, obs.state_pred, 1), SC,
                           initial=init)
    assert not rhao_window.feasible
    assert log["window_rho"] == pytest.approx(rhao_window.mean_rho, rel=1e-12)
    assert log["rho_slot"] == pytest.approx(float(rhao_window.rho[1]), rel=1e-12)


def test_prepare_builds_every_window_length_the_mission_uses():
    short = SC.replace(horizon=2)
    mpc = MPC(short, 3)
    mpc.prepare()
    assert sorted(mpc._ocps) == [1, 2]
    assert all(mpc._ocps[k].horizon == k for k in (1, 2))
    assert mpc.ocp(2) is mpc._ocps[2]                       # built once


def test_the_window_nlp_settings_and_window_names():
    """mpc_options: the warm start's covariance scale, 200 iterations and 30 s
    per solve (the module's docstring); a caller's changes override them."""
    from rhao.mpc import parse_window
    o = mpc_options()
    assert (o.cov_scale, o.max_iter, o.max_wall_time) == ("warm-start", 200, 30.0)
    assert mpc_options(max_iter=5).max_iter == 5 and mpc_options(max_iter=5).max_wall_time == 30.0
    assert [parse_window(n) for n in ("mpc-1", "mpc-25", "mpc-0", "mpc-01", "mpc-2x", "rhao", "xmpc-2")] == [
        1, 25, None, None, None, None, None]
    with pytest.raises(ValueError, match="window = 0: allowed an integer >= 1"):
        MPC(SC, 0)
    assert MPC(SC, 2).options == mpc_options() and MPC(SC, 2).name == "mpc-2"


def test_a_failed_solve_applies_the_best_start():
    """Ipopt stopped after one iteration: not used; the better of the two feasible steps (rhao-mm's here) is
    applied, with Blocks 3 and 4 at its positions."""
    obs = _obs()
    mpc = MPC(SC, 1, mpc_options(max_iter=1))
    dec = mpc.step(obs)
    log = dec.log
    assert log["ipopt_status"] == log["status"] == "Maximum_Iterations_Exceeded"
    assert log["choice"] == "rhao-mm" == log["warm_start"]
    mm = RHAOMonotone(SC).step(obs)
    np.testing.assert_array_equal(dec.muav, mm.muav)
    np.testing.assert_array_equal(dec.delta, mm.delta)
    cuav, a, p = mpc.charge(obs, mm.muav, log["pairs"])
    np.testing.assert_array_equal(dec.cuav, cuav)
    np.testing.assert_array_equal(dec.admission, a)


def test_rhaos_step_applied_when_it_is_the_best_start():
    """With the rhao-mm start replaced by hovering (worse on the window here) and Ipopt stopped after one
    iteration, RHAO's step is the best feasible candidate: its decision is applied as it is, logged "rhao"."""
    from rhao import Decision, Policy

    class Hover(Policy):
        def step(self, obs):
            n, m = len(obs.muav), len(obs.cuav)
            return Decision(obs.muav.copy(), np.full(n, 0.5), obs.cuav.copy(), np.zeros((n, m)), np.zeros((n, m)))

    obs = _obs(near=False)
    mpc = MPC(SC, 1, mpc_options(max_iter=1))
    mpc.rhao_mm = Hover(SC)
    dec = mpc.step(obs)
    assert dec.log["choice"] == "rhao" == dec.log["warm_start"]
    _same_decision(dec, RHAO(SC).step(obs))
