"""The whole-horizon OCP: agreement with the evaluator, never worse than its warm start, brute force."""

import numpy as np
import pytest
from scipy.optimize import minimize

from ocp import Plan, Scenario, draw_realisation, evaluate, model
from ocp.transcription import OCPOptions, WholeHorizonOCP
from rhao import run

T = 6
SC = Scenario().replace(horizon=T)


@pytest.fixture(scope="module")
def ocps():
    return {mode: WholeHorizonOCP(SC, T, mode) for mode in ("fixed", "relaxed")}


@pytest.mark.parametrize("seed", range(3))
def test_solution_agrees_with_evaluator_and_is_feasible(ocps, seed):
    real = draw_realisation(SC, seed, 0)
    start = run(SC, real, "rhao")
    for mode, ocp in ocps.items():
        sol = ocp.solve(start, real.target_positions)
        assert sol.success, sol.plan.info.status
        assert sol.objective == pytest.approx(sol.metrics.mean_rho, rel=1e-8)
        assert sol.metrics.feasible, (mode, sol.metrics.worst_violation())
        # the returned plan is what the evaluator scores, independently of the solver
        again = evaluate(sol.plan, real.target_positions, SC)
        assert again.mean_rho == sol.metrics.mean_rho


@pytest.mark.parametrize("seed", range(4))
def test_never_worse_than_its_rhao_warm_start(ocps, seed):
    real = draw_realisation(SC, seed, 1)
    start = run(SC, real, "rhao")
    rhao = evaluate(start, real.target_positions, SC).mean_rho
    fixed = ocps["fixed"].solve(start, real.target_positions)
    relaxed = ocps["relaxed"].solve(start, real.target_positions)
    assert fixed.metrics.mean_rho <= rhao * (1 + 1e-9)
    # relaxed never does worse than fixed from the same start
    assert relaxed.metrics.mean_rho <= fixed.metrics.mean_rho * (1 + 1e-6)


def test_fixed_mode_keeps_the_admission_exactly(ocps):
    real = draw_realisation(SC, 7, 0)
    start = run(SC, real, "rhao")
    schedule = np.zeros_like(start.admission)
    schedule[3:, 0, 1] = 1.0                   # an arbitrary schedule (no rendezvous needed to keep it)
    sol = ocps["fixed"].solve(start, real.target_positions, admission=schedule)
    np.testing.assert_array_equal(sol.plan.admission, schedule)


def test_tiny_instance_matches_a_multistart_search():
    """T = 2, N = 1, M = 0: the OCP's optimum over q[1], q[2] against SLSQP from 30 random starts on
    the evaluator's own objective."""
    sc = Scenario().replace(horizon=2, **{"fleet.n_muav": 1, "fleet.n_cuav": 0})
    real = draw_realisation(sc, 0, 0)
    r = sc.fleet.v_max_muav * sc.tau
    q0 = sc.muav_initial[0]

    def plan_of(x):
        plan = Plan.empty("search", sc)
        plan.muav[1, 0, :2] = x[:2]
        plan.muav[2, 0, :2] = x[2:]
        plan.delta[1:, 0] = [model.delta_opt(plan.muav[t, 0], sc.radio) for t in (1, 2)]
        return plan

    def objective(x):
        return evaluate(plan_of(x), real.target_positions, sc).mean_rho

    cons = [{"type": "ineq", "fun": lambda x: r ** 2 - np.sum((x[:2] - q0[:2]) ** 2)},
            {"type": "ineq", "fun": lambda x: r ** 2 - np.sum((x[2:] - x[:2]) ** 2)}]
    rng = np.random.default_rng(0)
    best = np.inf
    for _ in range(30):
        a = rng.uniform(0, 2 * np.pi, 2)
        x0 = np.concatenate([q0[:2] + r * rng.uniform() * np.array([np.cos(a[0]), np.sin(a[0])]), q0[:2]])
        x0[2:] = x0[:2] + r * rng.uniform() * np.array([np.cos(a[1]), np.sin(a[1])])
        res = minimize(objective, x0, constraints=cons, method="SLSQP", options={"ftol": 1e-12, "maxiter": 500})
        if res.success and all(c["fun"](res.x) >= -1e-6 for c in cons):
            best = min(best, res.fun)
    hover = plan_of(np.concatenate([q0[:2], q0[:2]]))
    sol = WholeHorizonOCP(sc, 2, "fixed", OCPOptions()).solve(hover, real.target_positions)
    assert sol.success
    assert sol.metrics.mean_rho == pytest.approx(best, rel=1e-5)
