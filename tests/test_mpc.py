"""mpc-W: the OCP's initial state as parameters, the W = 1 property against RHAO's step, the closed
loop, the window shift and shrink, the failure fallback and the registry."""

import numpy as np
import pytest

from ocp import Scenario, draw_realisation, evaluate, model
from ocp.evaluate import InitialState
from ocp.reference import pursuit_plan
from ocp.whole_horizon import WholeHorizonOCP
from rhao import POLICIES, RHAO, Observation, Policy, make_policy, simulate
from rhao.blocks import slot_rho
from rhao.mpc import MPC, mpc_options, predicted_path, prior_covariance

SC = Scenario().replace(horizon=6)
F, Q, J0 = model.dynamics(SC)


class Recorder(Policy):
    """RHAO, keeping every observation it was given."""
    name = "recorder"

    def __init__(self, sc):
        super().__init__(sc)
        self.rhao, self.seen = RHAO(sc), []

    def step(self, obs):
        self.seen.append(obs)
        return self.rhao.step(obs)


@pytest.fixture(scope="module")
def observations():
    """Observations of RHAO's closed loop on three realisations, T = 8."""
    sc = SC.replace(horizon=8)
    out = []
    for seed in range(3):
        rec = Recorder(sc)
        simulate(sc, draw_realisation(sc, seed, 0), rec)
        out += [(sc, obs) for obs in rec.seen if obs.t in (1, 4, 8)]
    return out


# ---------------------------------------------------------------------------------------------
# The OCP from a given initial state
# ---------------------------------------------------------------------------------------------

def test_default_initial_state_reproduces_the_default_solve_exactly():
    sc = SC.replace(horizon=4)
    truth = draw_realisation(sc, 0, 0).target_positions
    ocp = WholeHorizonOCP(sc, 4, "fixed")
    start = pursuit_plan(sc, truth, 4)
    a, b = ocp.solve(start, truth), ocp.solve(start, truth, initial=InitialState.default(sc))
    for field in ("muav", "cuav", "delta", "admission", "wpt_power"):
        np.testing.assert_array_equal(getattr(a.plan, field), getattr(b.plan, field))
    assert a.objective == b.objective and a.plan.info.iterations == b.plan.info.iterations


def test_objective_is_the_pcrb_trace_from_a_non_default_prior(observations):
    """From a mid-mission state (slot 4 of a closed loop): the NLP's objective at its solution is the
    mean PCRB trace by the numpy recursion from the given P[0], and the evaluator agrees."""
    sc, obs = next((s, o) for s, o in observations if o.t == 4)
    L = 3
    P0 = prior_covariance(obs.j_pred, F, Q)
    assert np.trace(P0) < 0.1 * np.trace(np.linalg.inv(J0))          # far from the scenario's prior
    init = InitialState(obs.muav, obs.cuav, obs.muav_battery - 500.0, obs.cuav_battery, P0)
    path = predicted_path(sc, obs.state_pred, L)
    ocp = WholeHorizonOCP(sc, L, "fixed", mpc_options())
    start = MPC(sc, L).hold_after(obs, L, obs.muav, np.array([model.delta_opt(q, sc.radio) for q in obs.muav]))
    sol = ocp.solve(start, path, path, np.zeros((L + 1, sc.n, sc.m)), initial=init)
    assert sol.success, sol.plan.info.status
    J = np.linalg.inv(P0)
    traces = []
    for t in range(1, L + 1):
        J = model.pcrb_update(J, F, Q, model.measurement_fim(sol.plan.muav[t], path[t], sol.plan.delta[t], sc.radio))
        traces.append(np.trace(np.linalg.inv(J)))
    assert sol.objective == pytest.approx(np.mean(traces), rel=1e-8)
    assert sol.metrics.mean_rho == pytest.approx(np.mean(traces), rel=1e-12)
    assert sol.metrics.feasible
    np.testing.assert_allclose(sol.metrics.muav_battery[0], obs.muav_battery - 500.0)
    np.testing.assert_array_equal(sol.plan.muav[0], obs.muav)
    # slot 1's prediction is the EKF's: rho_1 is RHAO's one-slot objective at the same decision
    assert sol.metrics.rho[1] == pytest.approx(
        slot_rho(obs.j_pred, sol.plan.muav[1], obs.xi_pred, sol.plan.delta[1], sc), rel=1e-9)


def test_prior_covariance_inverts_the_prediction(observations):
    for _, obs in observations:
        P = prior_covariance(obs.j_pred, F, Q)
        np.testing.assert_allclose(np.linalg.inv(F @ P @ F.T + Q), obs.j_pred, rtol=1e-7)
    with pytest.raises(np.linalg.LinAlgError):
        prior_covariance(np.linalg.inv(Q / 2 + 1e-9 * np.eye(6)), F, Q)      # J_p^-1 - Q = -Q/2 + ..: not PD


# ---------------------------------------------------------------------------------------------
# W = 1 against RHAO's step
# ---------------------------------------------------------------------------------------------

def test_mpc_1_is_never_worse_than_rhaos_step_on_its_own_one_slot_objective(observations):
    better = skipped = 0
    for sc, obs in observations:
        mpc, rhao = MPC(sc, 1), RHAO(sc)
        ref = rhao.step(obs)
        init = InitialState(obs.muav, obs.cuav, obs.muav_battery, obs.cuav_battery,
                            prior_covariance(obs.j_pred, F, Q))
        warm = mpc.hold_after(obs, 1, ref.muav, ref.delta)
        if not evaluate(warm, predicted_path(sc, obs.state_pred, 1), sc, initial=init).feasible:
            skipped += 1           # RHAO's step is not a feasible point of the one-slot NLP: no claim
            continue
        dec = mpc.step(obs)
        mine = slot_rho(obs.j_pred, dec.muav, obs.xi_pred, dec.delta, sc)
        theirs = slot_rho(obs.j_pred, ref.muav, obs.xi_pred, ref.delta, sc)
        assert mine <= theirs * (1 + 1e-9), (obs.t, mine, theirs, dec.log["choice"])
        assert dec.log["rho_slot"] == pytest.approx(mine, rel=1e-9)
        better += mine < theirs * (1 - 1e-6)
    assert skipped == 0                               # none so far on these 9 observations
    assert better >= len(observations) // 2          # and the exact solve usually improves on it


# ---------------------------------------------------------------------------------------------
# Closed loop, window logic, fallback, registry
# ---------------------------------------------------------------------------------------------

def test_mpc_2_closed_loop_is_feasible_and_scored_by_the_evaluator():
    r = draw_realisation(SC, 0, 0)
    trace = simulate(SC, r, "mpc-2")
    plan = trace.plan
    assert plan.method == "mpc-2"
    m = evaluate(plan, r.target_positions, SC)
    assert m.feasible, m.constraint_table()
    assert [s["window"] for s in plan.info.slots] == [2, 2, 2, 2, 2, 1]
    assert all(s["status"] == "ok" for s in plan.info.slots)
    assert plan.info.status == "ok"
    assert plan.info.slots[0]["warm_start"] in ("rhao-mm", "rhao")     # no earlier window at t = 1
    assert {s["warm_start"] for s in plan.info.slots[1:]} <= {"warm", "rhao-mm", "rhao"}
    rhao = evaluate(simulate(SC, r, "rhao").plan, r.target_positions, SC)
    assert m.mean_rho < rhao.mean_rho
    bad = evaluate(simulate(SC, r, "b2-fixed-delta").plan, r.target_positions, SC)
    assert not bad.feasible
    for metrics in (m, bad):            # worst_violation (numpy) is the constraint table's maximum
        table = metrics.constraint_table().dropna(subset=["worst"])
        row = table.loc[table["worst"].idxmax()]
        assert metrics.worst_violation() == (row["constraint"], row["worst"])


def test_window_shrinks_and_the_warm_start_shifts():
    sc = SC.replace(horizon=10)
    mpc = MPC(sc, 4)
    assert [mpc.window_length(t) for t in range(1, 11)] == [4] * 7 + [3, 2, 1]
    assert MPC(sc, 30).window_length(1) == 10
    obs0 = Observation(1, sc.muav_initial, sc.cuav_initial, np.full(sc.n, 1e4), np.full(sc.m, 5e4),
                       sc.target_initial_state, J0)
    prev = mpc._window_plan(obs0, 3)
    for k in range(1, 4):
        prev.muav[k, :, 0] += 10.0 * k
        prev.delta[k] = 0.1 * k
    mpc._prev = prev
    obs = Observation(2, prev.muav[1], sc.cuav_initial + 5.0, obs0.muav_battery, obs0.cuav_battery,
                      sc.target_initial_state, J0)
    for length, rows in ((4, [2, 3, 3, 3]), (2, [2, 3])):
        warm = mpc.shifted(obs, length)
        np.testing.assert_array_equal(warm.muav[1:], prev.muav[rows])
        np.testing.assert_array_equal(warm.delta[1:], prev.delta[rows])
        np.testing.assert_array_equal(warm.muav[0], obs.muav)
        assert np.all(warm.cuav == obs.cuav) and not warm.admission.any()
    moved = Observation(2, prev.muav[1] + 1.0, *[getattr(obs, f) for f in
                                                 ("cuav", "muav_battery", "cuav_battery", "state_pred", "j_pred")])
    assert mpc.shifted(moved, 4) is None                              # after a fallback: no shift


def test_a_failed_solve_falls_back_and_is_logged():
    r = draw_realisation(SC, 1, 0)
    pol = MPC(SC, 3, mpc_options(max_iter=1))
    trace = simulate(SC, r, pol)
    slots = trace.plan.info.slots
    assert all(s["ipopt_status"] == "Maximum_Iterations_Exceeded" for s in slots)
    assert all(s["status"] == "Maximum_Iterations_Exceeded" for s in slots)
    assert all(s["choice"] in ("warm", "rhao-mm", "rhao") for s in slots)
    assert "Maximum_Iterations_Exceeded" in trace.plan.info.status
    m = evaluate(trace.plan, r.target_positions, SC)
    assert m.feasible
    # at t = 1 the fallback is the better of the two steps (+ hover) on the window
    first = slots[0]["choice"]
    np.testing.assert_allclose(trace.plan.muav[1], simulate(SC, r, first).plan.muav[1])


def test_mpc_names_are_registered():
    assert "mpc-5" in POLICIES and "mpc-1" in POLICIES
    assert "mpc-0" not in POLICIES and "mpc-x" not in POLICIES and "mpc" not in POLICIES
    pol = make_policy("mpc-5", SC)
    assert isinstance(pol, MPC) and pol.window == 5 and pol.name == "mpc-5"
    with pytest.raises(ValueError, match="mpc-<W>"):
        make_policy("mpc-0", SC)


@pytest.mark.comparison
@pytest.mark.slow                          # suite time: make test-all runs it
def test_compare_runs_mpc_methods_and_draws_the_window_figure(tmp_path):
    import pandas as pd

    from compare.cli import main
    out = tmp_path / "results"
    assert main(["--horizon", "4", "--runs", "1", "--methods", "rhao,rhao-mm,mpc-1,mpc-2", "--ocp", "fixed",
                 "--out", str(out), "--quiet"]) == 0
    runs = pd.read_csv(out / "runs.csv")
    assert {"mpc-1", "mpc-2", "rhao", "rhao-ls", "ocp-fixed"} <= set(runs["method"])
    assert runs.loc[runs["method"] == "mpc-2", "gap"].notna().all()
    assert (out / "gap_vs_window.png").stat().st_size > 0
    assert main(["--horizon", "3", "--runs", "1", "--methods", "rhao", "--ocp", "none", "--out", str(out),
                 "--quiet"]) == 0
    assert not (out / "gap_vs_window.png").exists()
