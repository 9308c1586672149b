"""B3's collision deflection (`rhao.baselines.deflect`) and b2-deflect: exact, and C7a holds in closed loop."""

import numpy as np
import pytest

from ocp import Scenario, draw_realisation, evaluate
from rhao import make_policy, simulate
from rhao.baselines import deflect, toward

SC = Scenario()


def _brute(start, goal, placed, step, d_safe, k=801):
    """Nearest feasible point by a k x k grid over the speed disk: (distance to goal, grid spacing)."""
    xs = np.linspace(-step, step, k)
    X, Y = np.meshgrid(xs, xs)
    pts = np.column_stack([X.ravel(), Y.ravel()]) + start[:2]
    ok = np.linalg.norm(pts - start[:2], axis=1) <= step
    for p in placed:
        ok &= np.linalg.norm(pts - p[:2], axis=1) >= d_safe
    if not ok.any():
        return np.inf, xs[1] - xs[0]
    return float(np.min(np.linalg.norm(pts[ok] - goal[:2], axis=1))), xs[1] - xs[0]


@pytest.mark.parametrize("seed", range(40))
def test_deflection_is_the_nearest_feasible_point(seed):
    """Against a brute-force grid: the point is feasible (speed disk, d_safe from every placed MUAV) and
    no grid point of the feasible set is nearer to the greedy goal (up to the grid spacing)."""
    rng = np.random.default_rng(seed)
    step, d_safe = 25.0, 20.0
    start = np.array([0.0, 0.0, 100.0])
    goal = toward(start, rng.uniform(-60, 60, 2), step)
    placed = [np.array([*(goal[:2] + rng.uniform(-25, 25, 2)), 100.0]) for _ in range(rng.integers(1, 4))]
    q, gap = deflect(start, goal, placed, step, d_safe)
    best, h = _brute(start, goal, placed, step, d_safe)
    assert q[2] == 100.0 and np.linalg.norm(q[:2]) <= step * (1 + 1e-9)
    if np.isfinite(best):
        assert gap >= d_safe and all(np.linalg.norm(q - p) >= d_safe for p in placed)
        assert np.linalg.norm(q - goal) <= best + 1e-6          # never farther than any feasible grid point
        assert np.linalg.norm(q - goal) >= best - np.sqrt(2) * h  # and the grid finds something as near
    else:                                                        # the disks cover the speed disk
        assert gap < d_safe


def test_deflection_reports_a_covered_speed_ball():
    """Six MUAVs placed around a hovering one at 15 m cover its 5 m speed disk: the gap says by how much."""
    start = np.array([0.0, 0.0, 100.0])
    placed = [np.array([15 * np.cos(a), 15 * np.sin(a), 100.0]) for a in np.linspace(0, 2 * np.pi, 6, endpoint=False)]
    q, gap = deflect(start, start, placed, 5.0, 20.0)
    assert gap < 20.0 and np.isclose(gap, min(np.linalg.norm(q - p) for p in placed))
    assert np.linalg.norm(q - start) <= 5.0 * (1 + 1e-9)
    assert gap >= 15.0 - 1e-9                                   # at least as good as hovering


@pytest.mark.parametrize("name", ["b3-greedy", "b2-deflect"])
def test_c7a_holds_over_many_runs(name):
    """The issue's failure (B3 broke C7a in 10/10 runs, by up to 19.5 m): over 30 runs no pair of MUAVs
    comes closer than d_safe, every slot keeps C6a, and nothing is logged as unresolved."""
    sc = SC.replace(horizon=40)
    policy = make_policy(name, sc)
    worst = []
    for run in range(30):
        r = draw_realisation(sc, 0, run)
        tr = simulate(sc, r, policy)
        m = evaluate(tr.plan, r.target_positions, sc)
        worst.append(np.nanmax(m.residuals["C7a"][1:]))
        assert np.nanmax(m.residuals["C6a"][1:]) <= 1e-12                      # round-off of a full step
        assert not any(s["c7a_unresolved"] for s in tr.plan.info.slots)
    assert max(worst) <= 0.0, max(worst)


def test_unresolved_slots_are_exactly_the_c7a_violations():
    """A crowded swarm (8 MUAVs, 3 m/s) where the greedy stack cannot always be resolved: each slot's
    logged shortfall is the evaluator's C7a residual of that slot."""
    sc = SC.replace(horizon=30, **{"fleet.n_muav": 8, "fleet.formation_radius": 60.0, "fleet.v_max_muav": 3.0})
    r = draw_realisation(sc, 0, 0)
    tr = simulate(sc, r, "b3-greedy")
    m = evaluate(tr.plan, r.target_positions, sc)
    logged = np.array([max([sc.fleet.d_safe - g for _, g in s["c7a_unresolved"]], default=-np.inf)
                       for s in tr.plan.info.slots]) / sc.fleet.d_safe
    c7a = m.residuals["C7a"][1:]
    bad = c7a > 1e-9
    assert bad.any()                                            # the case does exercise the fallback
    np.testing.assert_allclose(logged[bad], c7a[bad], rtol=1e-9)
    assert np.all(~np.isfinite(logged[~bad]) | (logged[~bad] <= 1e-9))


def test_b2_deflect_is_b3_with_delta_one_half():
    sc = SC.replace(horizon=15)
    r = draw_realisation(sc, 0, 3)
    b3, b2d = simulate(sc, r, "b3-greedy").plan, simulate(sc, r, "b2-deflect").plan
    assert np.all(b2d.delta[1:] == 0.5)
    # the geometry is B3's rule; it sees a different EKF estimate, so compare the rule, not the paths:
    # slot 1 starts from the same state, so there the positions agree exactly
    np.testing.assert_array_equal(b3.muav[1], b2d.muav[1])
