"""The verified bound (`ocp.bound.verified_bound`, `dual_cone_point`, `_box`): rigorous below the optimum of a
conic problem whatever dual guess it is given, equal to the dual objective at an exact dual point, and below
every feasible plan where Clarabel's own dual objective is not (kappa_s = 1e-12)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import sparse

from ocp import Plan, Scenario, draw_realisation, evaluate, lower_bound, model
from ocp import bound as bound_module
from ocp.bound import dual_cone_point, verified_bound
from rhao import make_policy, run

SQRT2 = np.sqrt(2.0)


def _two_by_two():
    """min x1 + x2 s.t. [[x1, 1], [1, x2]] >= 0: optimum 2 at x = (1, 1); the dual optimum is z = (1, -sqrt 2, 1)
    (the PSD triangle of [[1, -1], [-1, 1]])."""
    A = sparse.csc_matrix(-np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]))
    b = np.array([0.0, SQRT2, 0.0])
    q = np.array([1.0, 1.0])
    return A, b, q, (("psd", 2, 1),)


def test_an_exact_dual_gives_its_objective():
    A, b, q, layout = _two_by_two()
    value, dual = verified_bound(A, b, q, np.array([1.0, -SQRT2, 1.0]), layout, np.zeros(2), np.full(2, 10.0))
    assert dual == pytest.approx(2.0, abs=1e-15)
    assert 2.0 - 1e-12 <= value <= 2.0


def test_a_dual_outside_its_cone_that_overstates_the_optimum_is_pulled_below_it():
    """z's matrix [[1, -(1 + e)], [-(1 + e), 1]] has eigenvalue -e: its objective 2 (1 + e) lies above the
    optimum, which a plain dual objective would report as a bound."""
    A, b, q, layout = _two_by_two()
    for e in (1e-9, 1e-6, 1e-3, 0.5):
        z = np.array([1.0, -SQRT2 * (1 + e), 1.0])
        value, _ = verified_bound(A, b, q, z, layout, np.zeros(2), np.full(2, 10.0))
        assert -(b @ z) > 2.0 >= value


@settings(max_examples=200, deadline=None)
@given(noise=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), size=st.sampled_from([1e-12, 1e-6, 1e-2, 1.0]),
       box=st.floats(1.0, 100.0))
def test_any_dual_guess_gives_a_bound_below_the_optimum(noise, size, box):
    A, b, q, layout = _two_by_two()
    z = np.array([1.0, -SQRT2, 1.0]) + size * np.array(noise)
    value, _ = verified_bound(A, b, q, z, layout, np.zeros(2), np.full(2, box))
    assert value <= 2.0
    # and it degrades gracefully: the residual r = A'z + q is at most `size`, priced over the box
    assert value >= 2.0 - 4 * size * (box + 2) - 1e-12


def test_an_infinite_box_where_the_dual_is_infeasible_certifies_nothing():
    A, b, q, layout = _two_by_two()
    value, _ = verified_bound(A, b, q, np.array([1.1, -SQRT2, 1.0]), layout, np.zeros(2), np.array([np.inf, 10.0]))
    assert value == -np.inf
    # a variable no row or objective touches costs nothing, however large its box
    value, _ = verified_bound(sparse.hstack([A, sparse.csc_matrix((3, 1))]), b, np.append(q, 0.0),
                              np.array([1.0, -SQRT2, 1.0]), layout, np.array([0.0, 0.0, -np.inf]),
                              np.array([10.0, 10.0, np.inf]))
    assert 2.0 - 1e-12 <= value <= 2.0


def test_the_dual_cone_point_is_in_every_cone():
    rng = np.random.default_rng(3)
    layout = (("nonnegative", 5, 1), ("soc", 3, 4), ("psd", 3, 6), ("psd", 12, 2))
    size = 5 + 12 + 6 * 6 + 2 * 78
    z = dual_cone_point(rng.normal(size=size), layout)
    assert np.all(z[:5] >= 0)
    soc = z[5:17].reshape(4, 3)
    assert np.all(soc[:, 0] >= np.linalg.norm(soc[:, 1:], axis=1))
    for m, start, count in ((3, 17, 6), (12, 17 + 36, 2)):
        tri = m * (m + 1) // 2
        mats = bound_module._unsvec(z[start: start + tri * count].reshape(count, tri), m)
        assert np.all(np.linalg.eigvalsh(mats) >= 0)
    # a point already well inside its cone moves by no more than the rounding margin
    inside = dual_cone_point(z + np.concatenate([np.ones(5), np.tile([1.0, 0, 0], 4), np.zeros(size - 17)]), layout)
    assert np.allclose(dual_cone_point(inside, layout), inside, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="covers"):
        dual_cone_point(np.zeros(size + 1), layout)


# ---------------------------------------------------------------------------------------------
# The box contains every feasible plan's point; the kappa_s = 1e-12 case
# ---------------------------------------------------------------------------------------------



@pytest.fixture(scope="module")
def kappa_case():
    sc = Scenario().replace(**{"radio.kappa_s": 1e-12})
    T = 10
    real = draw_realisation(sc, 0, 0)
    plan = run(sc, real, make_policy("rhao-mm", sc), horizon=T)
    return sc, T, real, plan


def test_at_kappa_1e12_a_feasible_plan_lies_below_the_dual_objective_but_not_below_the_bound(kappa_case):
    """The audit's case (N = 3, T = 10, run 0): Clarabel says Solved, and its dual objective, which the bound
    was before, lies above rhao-mm's feasible plan; the verified bound lies below it."""
    sc, T, real, plan = kappa_case
    b = lower_bound(sc, real, T)
    m = evaluate(plan, real.target_positions, sc)
    assert b.certified and m.feasible                 # Solved or AlmostSolved, as the CPU's last bits have it
    assert b.dual > m.mean_rho                                    # the unsound certificate
    assert b.value <= m.mean_rho
    assert b.correction == pytest.approx(b.dual - b.value) and 0 < b.correction < 1e-2 * b.dual


def test_every_feasible_plans_point_lies_in_the_box(kappa_case):
    """The box the bound prices the dual residual over contains the point of each feasible plan at hand: the
    closed-loop methods' and one that flies straight at the target at full sensing (the most information)."""
    for sc, T, real in (kappa_case[:3], (Scenario(), 12, draw_realisation(Scenario(), 0, 1))):
        truth = real.target_positions
        conic = bound_module._relaxation(sc, bound_module.path_cuts(sc, truth, T), T)
        plans = [run(sc, real, make_policy(name, sc), horizon=T) for name in ("rhao-mm", "b3-greedy", "b1-static")]
        plans.append(_charge(sc, truth, T))
        F, Q, J0 = model.dynamics(sc)
        checked = 0
        for plan in plans:
            m = evaluate(plan, truth, sc)
            if not m.feasible:
                continue
            x = _point(sc, plan, truth, T, conic, F, Q, m.fim)
            assert np.all(x >= conic.box_lo - 1e-9 * np.abs(conic.box_lo))
            assert np.all(x <= conic.box_hi), np.flatnonzero(x > conic.box_hi) % conic.width
            checked += 1
        assert checked >= 3


def _charge(sc: Scenario, truth: np.ndarray, T: int) -> Plan:
    """Every MUAV flies straight at the target's horizontal position at full speed, delta at the C1 cap."""
    plan = Plan.empty("charge", sc, T)
    step = sc.fleet.v_max_muav * sc.tau
    for t in range(1, T + 1):
        d = truth[t, :2] - plan.muav[t - 1, :, :2]
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        move = d * np.minimum(1.0, step / np.maximum(dist, 1e-9))
        plan.muav[t] = plan.muav[t - 1] + np.column_stack([move, np.zeros(sc.n)])
        plan.delta[t] = [float(model.delta_opt(q, sc.radio)) for q in plan.muav[t]]
    return plan


def _point(sc, plan, truth, T, conic, F, Q, fim) -> np.ndarray:
    i6, i3 = bound_module._triangle(6), bound_module._triangle(3)
    cuts = bound_module.path_cuts(sc, truth, T)
    x = np.zeros(conic.q.size)
    d = conic.scale                                                      # (T, 6)
    for k in range(T):
        t, o = k + 1, k * conic.width
        y = np.linalg.inv(F @ np.linalg.inv(fim[t - 1]) @ F.T + Q)
        x[o: o + 21] = (d[k][:, None] * y * d[k][None, :])[i6]
        x[o + 21: o + 42] = np.linalg.inv(fim[t])[i6]
        for n in range(sc.n):
            u = plan.muav[t, n] - truth[t]
            c = float(model.range_information(u @ u, np.clip(plan.delta[t, n], 0, 1), sc.radio))
            mm = c * np.outer(u, u) / (u @ u)
            x[o + 42 + 6 * n: o + 48 + 6 * n] = (d[k, :3, None] * mm * d[k, None, :3])[i3]
            x[o + 42 + 6 * sc.n + n] = np.sqrt(cuts.floor[k, n] * c)
    return x
