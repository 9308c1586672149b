"""The whole-horizon NLP: the lifted recursion, agreement with the evaluator, warm starts, brute force,
the admission modes and the rounded repair."""

import dataclasses

import numpy as np
import pytest
from scipy.optimize import minimize

from ocp import Plan, Scenario, draw_realisation, evaluate, model, static_plan
from ocp.evaluate import pcrb_trajectory
from ocp.reference import best_of, diverse_starts, needs_wpt, pursuit_plan, round_admission, solve_references
from ocp.transcription import OCPOptions, posterior_residual, predict_covariance, target_path
from ocp.whole_horizon import WholeHorizonOCP
from rhao.simulate import run as run_policy

T = 6
SC = Scenario().replace(horizon=T)
TOL = 1e-6                                  # Ipopt's tol and the evaluator's violation threshold


@pytest.fixture(scope="module")
def ocps():
    return {mode: WholeHorizonOCP(SC, T, mode) for mode in ("fixed", "relaxed")}


def _moving(sc, truth, horizon):
    """A simple moving feasible plan: the formation translating with the target."""
    return pursuit_plan(sc, truth, horizon, radius=sc.fleet.formation_radius, method="moving")


def _random_pd(rng, n=6):
    a = rng.standard_normal((n, n))
    return a @ a.T + n * np.eye(n)


# ---------------------------------------------------------------------------------------------
# The lifted recursion is eq. pcrb_update
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(3))
def test_lifted_recursion_is_the_pcrb_update(seed):
    rng = np.random.default_rng(seed)
    F, Q, _ = model.dynamics(SC)
    J = _random_pd(rng) * 1e-2
    np.testing.assert_allclose(np.linalg.inv(predict_covariance(np.linalg.inv(J), F, Q)),
                               model.predict_fim(J, F, Q), rtol=1e-9)
    qs = [rng.uniform(-500, 500, 3) + [0, 0, 100] for _ in range(3)]
    j_meas = model.measurement_fim(qs, np.array([300.0, 300.0, 50.0]), rng.uniform(0.1, 1, 3), SC.radio)
    P = np.linalg.inv(model.pcrb_update(J, F, Q, j_meas))
    Pp = predict_covariance(np.linalg.inv(J), F, Q)
    assert np.abs(posterior_residual(P, Pp, j_meas)).max() <= 1e-9 * np.abs(Pp).max()
    assert np.abs(posterior_residual(Pp, Pp, j_meas)).max() > 1e-3       # and it does discriminate


# ---------------------------------------------------------------------------------------------
# At a solution: the NLP's objective is the evaluator's, every constraint holds
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("mode", ["fixed", "relaxed"])
def test_objective_agrees_with_the_evaluator_and_constraints_hold(ocps, mode, seed):
    truth = draw_realisation(SC, seed, 0).target_positions
    sol = ocps[mode].solve(pursuit_plan(SC, truth, T), truth)
    assert sol.plan.info.status == "Solve_Succeeded"
    assert sol.objective == pytest.approx(sol.metrics.mean_rho, rel=1e-8, abs=1e-8)
    assert sol.worst_violation()[1] <= TOL, sol.worst_violation()
    assert [s["slot"] for s in sol.plan.info.slots] == list(range(1, T + 1))
    assert max(s["worst_residual"] for s in sol.plan.info.slots) <= TOL
    assert sol.plan.info.iterations == sum(t["iterations"] for t in ocps[mode].trace) > 0   # every solve counted
    assert 0 < sol.plan.info.wall_time < 60
    assert np.all(np.isnan(sol.plan.delta[0])) and np.allclose(sol.plan.muav[0], SC.muav_initial)


def test_nominal_information_is_optimised_on_the_prior_mean_path_and_scored_on_the_truth(ocps):
    real = draw_realisation(SC, 3, 0)
    nominal = target_path(SC, real, "nominal")
    F = model.transition_matrix(SC.tau)
    np.testing.assert_allclose(nominal[4], (np.linalg.matrix_power(F, 4) @ (real.target[0] + real.prior_error))[:3])
    sol = ocps["fixed"].solve(pursuit_plan(SC, nominal, T), real.target_positions, fim_path=nominal)
    assert sol.success
    assert sol.objective == pytest.approx(evaluate(sol.plan, nominal, SC).mean_rho, rel=1e-8)
    assert sol.metrics.mean_rho == evaluate(sol.plan, real.target_positions, SC).mean_rho
    assert sol.metrics.mean_rho != pytest.approx(sol.objective, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Warm starts
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])  # seed 1: -m slow (suite time)
@pytest.mark.parametrize("start_of", [lambda truth: static_plan(SC), lambda truth: _moving(SC, truth, T)],
                         ids=["static", "moving"])
def test_never_worse_than_its_warm_start(ocps, start_of, seed):
    truth = draw_realisation(SC, seed, 2).target_positions
    start = start_of(truth)
    before = evaluate(start, truth, SC)
    assert before.feasible
    for mode, ocp in ocps.items():
        sol = ocp.solve(start, truth)
        assert sol.success, (mode, sol.plan.info.status)
        assert sol.feasible(ignore=("C4a",) if mode == "relaxed" else ()), (mode, sol.worst_violation())
        assert sol.metrics.mean_rho <= before.mean_rho * (1 + 1e-9), mode


@pytest.mark.parametrize("seed", range(3))
def test_never_worse_than_rhao(ocps, seed):
    real = draw_realisation(SC, seed, 3)
    start = run_policy(SC, real, "rhao", horizon=T)
    before = evaluate(start, real.target_positions, SC)
    sol = ocps["fixed"].solve(start, real.target_positions)
    assert sol.success, sol.plan.info.status
    assert sol.metrics.mean_rho <= before.mean_rho * (1 + 1e-9)


def test_re_solving_at_a_solution_stays_there(ocps):
    truth = draw_realisation(SC, 4, 0).target_positions
    first = ocps["fixed"].solve(pursuit_plan(SC, truth, T), truth)
    again = ocps["fixed"].solve(first.plan, truth)
    assert again.success, again.plan.info.status
    np.testing.assert_allclose(again.plan.muav, first.plan.muav, atol=1e-2)     # m
    assert again.metrics.mean_rho == pytest.approx(first.metrics.mean_rho, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# A tiny instance against brute force
# ---------------------------------------------------------------------------------------------

def test_tiny_instance_matches_a_grid_search():
    """T = 2, N = 1, M = 0: every pair of steps on a 15 x 15 grid of each step's disc (~2.4e4 plans),
    the 5 best polished by SLSQP under the speed limits, against the OCP from a hovering start."""
    sc = Scenario().replace(horizon=2, **{"fleet.n_muav": 1, "fleet.n_cuav": 0})
    truth = draw_realisation(sc, 0, 0).target_positions
    F, Q, J0 = model.dynamics(sc)
    reach, q0 = sc.fleet.v_max_muav * sc.tau, sc.muav_initial[0]
    g = np.linspace(-reach, reach, 15)
    disc = [np.array([x, y]) for x in g for y in g if x * x + y * y <= reach ** 2]

    def fim(xy, t):
        q = np.append(xy, sc.fleet.altitude)
        return model.measurement_fim([q], truth[t], [model.delta_opt(q, sc.radio)], sc.radio)

    grid = []
    for d1 in disc:
        j1 = model.pcrb_update(J0, F, Q, fim(q0[:2] + d1, 1))
        jp = model.predict_fim(j1, F, Q)
        grid += [((model.rho(j1) + model.rho(jp + fim(q0[:2] + d1 + d2, 2))) / 2, d1, d2) for d2 in disc]
    grid.sort(key=lambda r: r[0])

    def plan_of(x):
        plan = Plan.empty("search", sc)
        plan.muav[1, 0, :2], plan.muav[2, 0, :2] = q0[:2] + x[:2], q0[:2] + x[:2] + x[2:]
        plan.delta[1:, 0] = [model.delta_opt(plan.muav[t, 0], sc.radio) for t in (1, 2)]
        return plan

    speed = [{"type": "ineq", "fun": lambda x: 1 - np.sum(x[:2] ** 2) / reach ** 2},
             {"type": "ineq", "fun": lambda x: 1 - np.sum(x[2:] ** 2) / reach ** 2}]
    polished = [minimize(lambda x: evaluate(plan_of(x), truth, sc).mean_rho, np.concatenate([d1, d2]),
                         method="SLSQP", constraints=speed, options={"ftol": 1e-14, "maxiter": 500})
                for _, d1, d2 in grid[:5]]
    brute = min(p.fun for p in polished if p.success and all(c["fun"](p.x) >= -1e-9 for c in speed))
    assert brute <= grid[0][0]
    ocp = WholeHorizonOCP(sc, 2, "fixed")
    best = best_of(ocp, [static_plan(sc), plan_of(np.concatenate([grid[0][1], grid[0][2]]))], truth)
    assert best.success and best.feasible()
    assert best.metrics.mean_rho == pytest.approx(brute, rel=1e-7)


# ---------------------------------------------------------------------------------------------
# Admission modes and the rounded repair
# ---------------------------------------------------------------------------------------------

def test_fixed_mode_keeps_the_admission_exactly():
    """CUAV 0 starts 30 m from MUAV 1 and must keep within d_wpt while it charges it in slots 2..T."""
    m1 = SC.muav_initial[1]
    sc = SC.replace(**{"fleet.cuav_initial_xy": [[m1[0] + 30, m1[1]], [m1[0] - 30, m1[1]]]})
    truth = draw_realisation(sc, 0, 0).target_positions
    schedule = np.zeros((T + 1, sc.n, sc.m))
    schedule[2:, 1, 0] = 1.0
    start = static_plan(sc)
    start.admission, start.wpt_power = schedule.copy(), 300.0 * schedule
    sol = WholeHorizonOCP(sc, T, "fixed").solve(start, truth)
    assert sol.success and sol.feasible(), sol.worst_violation()
    np.testing.assert_array_equal(sol.plan.admission, schedule)
    link = np.linalg.norm(sol.plan.muav[2:, 1] - sol.plan.cuav[2:, 0], axis=-1)
    assert np.all(link <= sc.energy.d_wpt * (1 + 1e-6))
    assert np.all(sol.plan.wpt_power <= schedule * sc.energy.p_wpt_max)


@pytest.mark.parametrize("seed", [pytest.param(0, marks=pytest.mark.slow), 1])   # 0: -m slow (suite time)
def test_relaxed_never_worse_than_fixed_from_the_same_start(ocps, seed):
    truth = draw_realisation(SC, seed, 4).target_positions
    start = _moving(SC, truth, T)
    fixed = ocps["fixed"].solve(start, truth)
    relaxed = ocps["relaxed"].solve(start, truth)
    assert fixed.success and relaxed.success
    assert relaxed.metrics.mean_rho <= fixed.metrics.mean_rho * (1 + 1e-9)
    # the fractionality it reports is the admission's own: max min(a, 1 - a) and the count above tol
    frac = np.minimum(relaxed.plan.admission[1:], 1 - relaxed.plan.admission[1:])
    assert relaxed.max_fractional == pytest.approx(frac.max(), abs=1e-15)
    assert relaxed.n_fractional == int(np.sum(frac > TOL))
    assert np.all((relaxed.plan.admission >= -TOL) & (relaxed.plan.admission <= 1 + TOL))


def test_failed_solve_is_reported_and_its_iterate_scored():
    truth = draw_realisation(SC, 0, 0).target_positions
    sol = WholeHorizonOCP(SC, T, "fixed", OCPOptions(max_iter=2)).solve(static_plan(SC), truth)
    assert not sol.success
    assert sol.plan.info.status == "Maximum_Iterations_Exceeded"
    assert sol.plan.info.iterations == 2
    assert np.isfinite(sol.metrics.mean_rho) and len(sol.plan.info.slots) == T


def test_rounding_is_one_to_one_and_keeps_the_flow():
    rng = np.random.default_rng(0)
    plan = static_plan(SC)
    plan.admission[1:] = rng.uniform(0, 1, plan.admission[1:].shape)
    plan.wpt_power[1:] = rng.uniform(0, 1, plan.admission[1:].shape) * plan.admission[1:] * SC.energy.p_wpt_max
    plan.admission[2] = 0.0                                             # nothing to round in slot 2
    admission, power = round_admission(plan, SC)
    assert set(np.unique(admission)) <= {0.0, 1.0}
    assert np.all(admission.sum(axis=1) <= 1) and np.all(admission.sum(axis=2) <= 1)
    assert not admission[2].any() and admission[1].sum() == min(SC.n, SC.m)
    kept = admission > 0
    np.testing.assert_allclose(power[kept], (plan.admission * plan.wpt_power)[kept])
    assert np.all(power[~kept] == 0)


def test_rounded_reference_is_binary_feasible_where_wpt_is_needed():
    """One MUAV with 1 kJ cannot fly 8 slots (>= 127 W each) without WPT; a CUAV starts 30 m away
    and, in the schedule given as RHAO's, charges it at 100 W every slot."""
    q0 = Scenario().replace(**{"fleet.n_muav": 1}).muav_initial[0]
    sc = Scenario().replace(horizon=8, **{"fleet.n_muav": 1, "fleet.n_cuav": 1, "energy.muav_battery_init": 1000.0,
                                          "fleet.cuav_initial_xy": [[q0[0] + 30, q0[1]]]})
    assert needs_wpt(sc, 8) and not needs_wpt(sc, 7)
    real = draw_realisation(sc, 0, 0)
    charging = static_plan(sc)
    charging.admission[1:], charging.wpt_power[1:] = 1.0, 100.0
    assert evaluate(charging, real.target_positions, sc).feasible
    refs = solve_references(sc, real, charging).plans
    scores = {k: evaluate(p, real.target_positions, sc) for k, p in refs.items()}
    assert scores["ocp-rounded"].feasible, scores["ocp-rounded"].worst_violation()
    assert set(np.unique(refs["ocp-rounded"].admission)) == {0.0, 1.0}
    assert scores["ocp-relaxed"].mean_rho <= scores["ocp-rounded"].mean_rho * (1 + 1e-9)
    # ocp-fixed starts from the schedule's own plan; local solves from other starts may land either side
    assert scores["ocp-fixed"].mean_rho <= evaluate(charging, real.target_positions, sc).mean_rho * (1 + 1e-9)
    # the rounded plan is charged for the relaxed solve it starts from
    assert refs["ocp-rounded"].info.wall_time >= refs["ocp-relaxed"].info.wall_time > 0
    assert refs["ocp-rounded"].info.iterations > refs["ocp-relaxed"].info.iterations > 0


def test_references_of_a_default_run(ocps):
    real = draw_realisation(SC, 5, 0)
    start = _moving(SC, real.target_positions, T)
    refs = solve_references(SC, real, dataclasses.replace(start, method="rhao")).plans
    assert set(refs) == {"ocp-fixed", "ocp-relaxed", "ocp-rounded"}
    for name, plan in refs.items():
        m = evaluate(plan, real.target_positions, SC)
        assert plan.method == name and m.feasible, (name, m.worst_violation())
        assert m.mean_rho <= evaluate(start, real.target_positions, SC).mean_rho
    assert refs["ocp-relaxed"].info.iterations > 0
    np.testing.assert_array_equal(refs["ocp-fixed"].admission, start.admission)
    assert np.all(np.linalg.inv(pcrb_trajectory(SC, refs["ocp-rounded"].muav, refs["ocp-rounded"].delta,
                                                real.target_positions)).diagonal(axis1=1, axis2=2) > 0)


def test_trust_region_solution_is_a_local_solution_of_the_unboxed_nlp():
    """A trust-region solve that reports success ended strictly inside its box: an unboxed solve from
    it finds nothing better, and from an infeasible start the trust region still ends feasible."""
    T = 6
    sc = SC.replace(horizon=T)
    real = draw_realisation(sc, 0, 0)
    start = run_policy(sc, real, "rhao")
    boxed = WholeHorizonOCP(sc, T, "fixed", OCPOptions(trust_radius=2.0))
    sol = boxed.solve(start, real.target_positions)
    assert sol.success and sol.feasible(), sol.plan.info.status
    assert not any(r["touches"] for r in boxed.trace[-1:])
    assert all(r["accepted"] <= (r["violation"] <= 1e-6) for r in boxed.trace)
    unboxed = WholeHorizonOCP(sc, T, "fixed", OCPOptions(trust_radius=None))
    again = unboxed.solve(sol.plan, real.target_positions)
    assert again.success
    assert again.metrics.mean_rho >= sol.metrics.mean_rho * (1 - 1e-6)
    # an infeasible start (every MUAV displaced 40 m, beyond one 2 m box and one C6 step)
    bad = dataclasses.replace(start, muav=start.muav.copy())
    bad.muav[1:, :, 0] += 40.0
    assert not evaluate(bad, real.target_positions, sc).feasible
    fixed = boxed.solve(bad, real.target_positions)
    assert fixed.feasible(), fixed.worst_violation()


# ---------------------------------------------------------------------------------------------
# The reference's multi-start
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n_muav", [2, 3])
def test_diverse_starts_lay_out_distinct_feasible_formations(n_muav):
    H = 30                                                                    # long enough to reach the rings
    sc = SC.replace(horizon=H, **{"fleet.n_muav": n_muav})
    truth = draw_realisation(sc, 0, 0).target_positions
    starts = diverse_starts(sc, truth, H, 6)
    again = diverse_starts(sc, truth, H, 6)
    assert [s.method for s in starts] == [f"start-{k}" for k in range(6)]
    layouts = set()
    for s, s2 in zip(starts, again, strict=True):
        np.testing.assert_array_equal(s.muav, s2.muav)                        # deterministic
        m = evaluate(s, truth, sc)
        for c in ("C1", "C6a", "C8"):
            assert np.nanmax(m.residuals[c][1:]) <= m.tol, (s.method, c)
        rel = s.muav[-1, :, :2] - truth[H, :2]
        layouts.add(tuple(np.round(np.sort(np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))))))
    assert len(layouts) == 6                                                  # six different bearing patterns
    if n_muav == 2:                                                           # 180, 90 and 60 deg apart
        assert {180, 90, 60} <= {min(abs(a - b), 360 - abs(a - b)) for a, b in layouts}


def test_a_multi_start_stops_at_the_first_solve_that_is_good_enough():
    """`good_enough` is a mean rho on the truth: above every plan, the base's multi-start and ocp-fixed's stop
    after their first feasible solve; below every plan (the default), every start is solved, in the documented
    order (the pursuit plan, the schedule starts, the diverse formations)."""
    sc = SC.replace(**{"fleet.n_muav": 2})
    real = draw_realisation(sc, 0, 0)
    rhao = run_policy(sc, real, "rhao")
    mm = run_policy(sc, real, "rhao-mm")
    every = solve_references(sc, real, rhao, schedule_starts=[mm], starts=3).plans
    first = solve_references(sc, real, rhao, schedule_starts=[mm], starts=3, good_enough=np.inf).plans
    optima = every["ocp-rounded"].info.local_optima
    assert len(optima) == 1 + 1 + 3 and np.isfinite(optima[0])
    assert first["ocp-rounded"].info.local_optima == optima[:1]                  # the pursuit plan's solve only
    assert first["ocp-fixed"].info.iterations < every["ocp-fixed"].info.iterations
    # a threshold between the values: the solves are the prefix up to the first feasible one at or below it
    finite = sorted(v for v in optima if np.isfinite(v))
    threshold = (finite[0] + finite[1]) / 2
    stop = next(i for i, v in enumerate(optima) if v <= threshold)
    some = solve_references(sc, real, rhao, schedule_starts=[mm], starts=3, good_enough=threshold).plans
    assert some["ocp-rounded"].info.local_optima == optima[: stop + 1]
    assert evaluate(some["ocp-rounded"], real.target_positions, sc).mean_rho <= threshold


def test_reference_is_at_least_as_good_as_every_start_of_its_multi_start():
    sc = SC.replace(**{"fleet.n_muav": 2})
    real = draw_realisation(sc, 0, 0)
    refs = solve_references(sc, real, run_policy(sc, real, "rhao"), starts=3).plans
    optima = np.array(refs["ocp-rounded"].info.local_optima)
    assert len(optima) == 1 + 3 and np.isfinite(optima).any()
    best = evaluate(refs["ocp-rounded"], real.target_positions, sc)
    assert best.feasible and best.mean_rho <= np.nanmin(optima) * (1 + 1e-9)
    assert all(p.info.local_optima == tuple(optima) for p in refs.values())
