"""Block 2 against oracles written here: delta* against a direct search over the split, the SOCPs (RHAO's and
rhao-prox's) against cvxpy solves of the same problems with binding collision rows, the SCA's recorded paths
and stopping rules recomputed, the Armijo step replayed, and the safe action when an SOCP fails."""

import cvxpy as cp
import numpy as np
import pytest
from gradient_check import assert_sensing_gradient_matches_fd

from ocp import Scenario, model
from rhao.blocks import (
    ClarabelTrajectorySOCP,
    LineSearch,
    TrajectorySOCP,
    delta_star,
    sca_trajectory,
    sensing_gradient,
    slot_rho,
)
from rhao.compiled import CompiledProximalSOCP, CompiledTrajectorySOCP
from rhao.prox import ProximalSOCP, lipschitz_bound, sca_proximal

SC = Scenario()
F, Q, J0 = model.dynamics(SC)
H = SC.fleet.altitude
TIGHT = SC.replace(**{"fleet.formation_radius": 14.0})       # MUAVs 24.2 m apart: collision rows bind
JP = model.predict_fim(J0, F, Q)
XI = np.array([300.0, 300.0, 50.0])


def _rate(q, delta):
    """eq. rate with eq. a2g_channel written out: (1 - delta) B log2(1 + P beta0 / (d^2 sigma^2))."""
    r = SC.radio
    d2 = np.sum((q - np.asarray(r.bs_position)) ** 2)
    return (1 - delta) * r.bandwidth * np.log2(1 + r.p_tx * r.beta0 / (d2 * r.noise_power))


@pytest.mark.parametrize("xy", [(300.0, 300.0), (10.0, 0.0), (3000.0, 4000.0), (60000.0, 80000.0)])
def test_delta_star_is_the_largest_split_that_keeps_c1(xy):
    """rho_t falls as delta grows (more radar time), so delta* is the largest delta in [0, 1] with the rate
    >= R_min: found here by bisection on the rate, and checked to minimise rho_t over a grid of feasible splits."""
    q = np.array([[*xy, H]])
    lo, hi = 0.0, 1.0
    if _rate(q[0], 0.0) < SC.radio.rate_min:
        want = 0.0
    else:
        for _ in range(200):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if _rate(q[0], mid) >= SC.radio.rate_min else (lo, mid)
        want = lo
    got = delta_star(q, SC)
    assert got.shape == (1,) and got[0] == pytest.approx(want, abs=1e-12)
    grid = np.linspace(0, 1, 101)
    feasible = [d for d in grid if _rate(q[0], d) >= SC.radio.rate_min * (1 - 1e-12)]
    if feasible:
        best = min(feasible, key=lambda d: slot_rho(JP, q, XI, [d], SC))
        assert slot_rho(JP, q, XI, got, SC) <= slot_rho(JP, q, XI, [best], SC) * (1 + 1e-12)
    assert delta_star(q, SC.replace(**{"radio.rate_min": 0.0}))[0] == 1.0


def _tight_case(rng, sc=TIGHT):
    start = sc.muav_initial[:, :2] + rng.uniform(-1, 1, (sc.n, 2))
    iterate = start + rng.uniform(-4, 4, (sc.n, 2))
    centre = start.mean(axis=0)
    w = (centre - start) + rng.normal(0, 2, (sc.n, 2))          # inward: the linearised separations bind
    return start, iterate, w


def _linearised(sc, start, iterate, q):
    pairs = [(i, j) for i in range(sc.n) for j in range(i + 1, sc.n)]
    cons = [cp.norm(q[n] - start[n]) <= sc.fleet.v_max_muav * sc.tau for n in range(sc.n)]
    for i, j in pairs:
        d = iterate[i] - iterate[j]
        cons.append(2 * d @ (q[i] - q[j]) >= sc.fleet.d_safe ** 2 + d @ d)
    return cons


@pytest.mark.parametrize("seed", range(6))
def test_rhao_socps_match_a_cvxpy_solve_with_binding_collision_rows(seed):
    rng = np.random.default_rng(seed)
    start, iterate, w = _tight_case(rng)
    q = cp.Variable((TIGHT.n, 2))
    prob = cp.Problem(cp.Maximize(cp.sum(cp.multiply(w, q))), _linearised(TIGHT, start, iterate, q))
    prob.solve(solver=cp.CLARABEL)
    best = float(np.sum(w * q.value))
    for socp in (ClarabelTrajectorySOCP(TIGHT), ClarabelTrajectorySOCP(TIGHT, shortcut=False), TrajectorySOCP(TIGHT),
                 CompiledTrajectorySOCP(TIGHT), CompiledTrajectorySOCP(TIGHT, shortcut=False)):
        new, status = socp.solve(w, start, iterate)
        assert status == "optimal"
        assert np.sum(w * new) == pytest.approx(best, rel=1e-6)
        np.testing.assert_allclose(new, q.value, atol=0.05)
        for i, j in socp.pairs:
            d = iterate[i] - iterate[j]
            assert 2 * d @ (new[i] - new[j]) >= (TIGHT.fleet.d_safe ** 2 + d @ d) - 1e-5
    # at least one collision row is active at the optimum (the case is not the ball-only shortcut)
    slack = [2 * (iterate[i] - iterate[j]) @ (q.value[i] - q.value[j]) - TIGHT.fleet.d_safe ** 2
             - np.sum((iterate[i] - iterate[j]) ** 2) for i, j in ClarabelTrajectorySOCP(TIGHT).pairs]
    assert min(slack) < 1e-3


@pytest.mark.parametrize(("seed", "lipschitz"), [(0, 0.05), (1, 0.5), (2, 5.0), (3, 0.01), (4, 50.0)])
def test_proximal_socp_matches_a_cvxpy_solve(seed, lipschitz):
    rng = np.random.default_rng(seed)
    sc = TIGHT if seed % 2 == 0 else SC
    start, iterate, w = _tight_case(rng, sc)
    q = cp.Variable((sc.n, 2))
    obj = lipschitz / 2 * cp.sum_squares(q - iterate) - cp.sum(cp.multiply(w, q))
    prob = cp.Problem(cp.Minimize(obj), _linearised(sc, start, iterate, q))
    prob.solve(solver=cp.CLARABEL)
    for socp in (ProximalSOCP(sc), CompiledProximalSOCP(sc)):
        new, status = socp.solve(w, lipschitz, start, iterate)
        assert status == "optimal"                              # Clarabel's "Solved"
        np.testing.assert_allclose(new, q.value, atol=2e-3 * max(1.0, 1 / lipschitz))
        value = lipschitz / 2 * np.sum((new - iterate) ** 2) - np.sum(w * new)
        assert value == pytest.approx(prob.value, rel=1e-6, abs=1e-6)


def test_proximal_socp_without_binding_rows_is_the_projected_step():
    """Spread MUAVs, a weak pull: each MUAV's minimiser iterate + w / L, projected on its speed ball."""
    rng = np.random.default_rng(9)
    start = SC.muav_initial[:, :2]
    iterate = start + rng.uniform(-3, 3, start.shape)
    w = rng.normal(0, 1, start.shape)
    r = SC.fleet.v_max_muav * SC.tau
    for L in (1.0, 0.2, 0.01):
        x = iterate + w / L - start
        norm = np.linalg.norm(x, axis=1, keepdims=True)
        want = start + np.where(norm > r, x * r / norm, x)
        for socp in (ProximalSOCP(SC), CompiledProximalSOCP(SC)):
            new, status = socp.solve(w, L, start, iterate)
            assert status == "optimal"
            np.testing.assert_allclose(new, want, rtol=1e-12, atol=1e-9)


def _closed_loop_state(near=False):
    """The default start formation, 300 m from the target estimate; or ``near``: a triangle of radius 40 m
    around it, where RHAO's steps overshoot (the line search backtracks, rhao-prox rejects SOCPs)."""
    if not near:
        return JP, XI, SC.muav_initial.copy()
    ang = np.arange(3) * 2 * np.pi / 3
    return JP, XI, np.column_stack([XI[0] + 40 * np.cos(ang), XI[1] + 40 * np.sin(ang), np.full(3, H)])


@pytest.mark.parametrize("near", [False, True])
def test_sca_paths_and_stopping_rules_recomputed(near):
    jp, xi, start = _closed_loop_state(near)
    socp = ClarabelTrajectorySOCP(SC)
    res = sca_trajectory(socp, jp, xi, start, SC, 1e-4, 30)
    assert res.status == ("max_iter" if near else "optimal")
    assert res.stop == ("max_iter" if near else "tolerance") and res.socp_failures == 0
    assert res.iterations == len(res.steps) == len(res.rho_path) - 1 == len(res.surrogate_path) - 1
    assert res.steps == [1.0] * res.iterations
    # replay: q^(l+1) is the SOCP's solution at q^(l), rho and the surrogate are recomputed from the definitions
    q = start.copy()
    assert res.rho_path[0] == pytest.approx(slot_rho(jp, q, xi, delta_star(q, SC), SC), rel=1e-12)
    sur = [res.rho_path[0]]
    for k in range(res.iterations):
        w = sensing_gradient(jp, q, xi, delta_star(q, SC), SC)
        new_xy, _ = ClarabelTrajectorySOCP(SC).solve(w[:, :2], start[:, :2], q[:, :2])
        new = np.column_stack([new_xy, np.full(SC.n, H)])
        sur.append(res.rho_path[k] - float(np.sum(w * (new - q))))
        q = new
        assert res.rho_path[k + 1] == pytest.approx(slot_rho(jp, q, xi, delta_star(q, SC), SC), rel=1e-9)
    np.testing.assert_allclose(res.surrogate_path, sur, rtol=1e-9)
    np.testing.assert_allclose(res.positions, q, rtol=1e-9)
    np.testing.assert_array_equal(res.positions[:, 2], H)
    np.testing.assert_allclose(res.delta, delta_star(res.positions, SC), rtol=1e-14)
    assert min(abs(np.diff(sur[:-1])), default=np.inf) > 1e-4
    assert (abs(sur[-1] - sur[-2]) <= 1e-4) == (not near)
    # the cap on SOCPs: eps = 0 never stops on the tolerance
    capped = sca_trajectory(ClarabelTrajectorySOCP(SC), jp, xi, start, SC, 0.0, 2)
    assert capped.iterations == 2 and capped.stop == capped.status == "max_iter"
    np.testing.assert_allclose(capped.rho_path, res.rho_path[:3], rtol=1e-12)
    # a huge eps stops after the first SOCP
    loose = sca_trajectory(ClarabelTrajectorySOCP(SC), jp, xi, start, SC, 1e9, 30)
    assert loose.iterations == 1 and loose.stop == "tolerance"
    assert res.solve_time > 0 and res.monotone == bool(np.all(np.diff(res.rho_path) <= 1e-12 * np.abs(
        np.array(res.rho_path[:-1]))))


@pytest.mark.parametrize("near", [False, True])
def test_the_armijo_step_is_the_first_length_that_passes(near):
    """rhao-mm's accepted length s is the first of 1, shrink, shrink^2, ... with rho(q + s d) < rho(q) and
    rho(q + s d) <= rho(q) - c1 s w^T d, replayed here from the recorded directions; it stops when the relative
    decrease is <= eps."""
    jp, xi, start = _closed_loop_state(near)
    if near:
        steps = sca_trajectory(ClarabelTrajectorySOCP(SC), jp, xi, start, SC, 1e-6, 10, LineSearch()).steps
        assert 0 < min(steps) < 0.1 and max(steps) < 1                      # the backtracking is exercised
    for ls in (LineSearch(), LineSearch(c1=0.5, shrink=0.3, max_backtracks=8)):
        res = sca_trajectory(ClarabelTrajectorySOCP(SC), jp, xi, start, SC, 1e-6, 10, ls)
        q = start.copy()
        rho = slot_rho(jp, q, xi, delta_star(q, SC), SC)
        for k, s in enumerate(res.steps):
            w = sensing_gradient(jp, q, xi, delta_star(q, SC), SC)
            new_xy, _ = ClarabelTrajectorySOCP(SC).solve(w[:, :2], start[:, :2], q[:, :2])
            d = np.column_stack([new_xy, np.full(SC.n, H)]) - q
            pred = float(np.sum(w * d))
            assert pred > 0

            def ok(length, q=q, d=d, rho=rho, pred=pred, ls=ls):
                trial = q + length * d
                r = slot_rho(jp, trial, xi, delta_star(trial, SC), SC)
                return r < rho and r <= rho - ls.c1 * length * pred

            lengths = [ls.shrink ** i for i in range(ls.max_backtracks + 1)]
            first = next((x for x in lengths if ok(x)), 0.0)
            assert s == pytest.approx(first, rel=1e-12), (k, s, first)
            if s == 0.0:
                assert res.stop == "rejected"
                break
            q = q + s * d
            rho = slot_rho(jp, q, xi, delta_star(q, SC), SC)
            assert res.rho_path[k + 1] == pytest.approx(rho, rel=1e-9)
            assert res.surrogate_path[k + 1] == pytest.approx(res.rho_path[k] - s * pred, rel=1e-9)
            if res.rho_path[k] - rho <= 1e-6 * res.rho_path[k]:
                assert k == len(res.steps) - 1 and res.stop == "tolerance"
        if res.stop == "tolerance":
            assert res.rho_path[-2] - res.rho_path[-1] <= 1e-6 * res.rho_path[-2]
        else:
            assert res.stop == "max_iter" and len(res.steps) == 10
        np.testing.assert_allclose(res.positions, q, rtol=1e-9)
        assert res.monotone


class _Scripted:
    """A stand-in SOCP: the real one for the first `good` calls, then `fail` (an exception type, a status, or
    "nan"); or a fixed answer."""

    def __init__(self, sc, good=0, fail="NumericalError", answer=None):
        self.inner, self.good, self.fail, self.answer, self.calls = ClarabelTrajectorySOCP(sc), good, fail, answer, 0

    def solve(self, w, start, iterate, *rest):
        self.calls += 1
        if self.answer is not None:
            return self.answer(w, start, iterate), "optimal"
        if self.calls <= self.good:
            return self.inner.solve(w, start, iterate)
        if isinstance(self.fail, type):
            raise self.fail("scripted")
        if self.fail == "nan":
            return np.full_like(start, np.nan), "optimal"
        return None, self.fail


@pytest.mark.parametrize("line_search", [None, LineSearch()])
@pytest.mark.parametrize(("fail", "status"), [("NumericalError", "socp_failed: NumericalError"),
                                               (RuntimeError, "socp_failed: RuntimeError"),
                                               ("nan", "socp_failed: non-finite solution")])
def test_a_failed_first_socp_hovers_with_delta_star_there(fail, status, line_search):
    jp, xi, start = _closed_loop_state()
    res = sca_trajectory(_Scripted(SC, 0, fail), jp, xi, start, SC, 1e-4, 30, line_search)
    np.testing.assert_array_equal(res.positions, start)
    np.testing.assert_array_equal(res.delta, delta_star(start, SC))
    assert (res.status, res.stop, res.socp_failures, res.iterations) == (status, "socp_failed", 1, 1)
    assert len(res.rho_path) == 1 and res.steps == []


@pytest.mark.parametrize("line_search", [None, LineSearch()])
def test_a_failed_later_socp_keeps_the_last_accepted_iterate(line_search):
    jp, xi, start = _closed_loop_state()
    ok = sca_trajectory(ClarabelTrajectorySOCP(SC), jp, xi, start, SC, 0.0, 2, line_search)
    res = sca_trajectory(_Scripted(SC, 2), jp, xi, start, SC, 0.0, 30, line_search)
    np.testing.assert_allclose(res.positions, ok.positions, rtol=1e-12)
    np.testing.assert_allclose(res.delta, delta_star(ok.positions, SC), rtol=1e-12)
    assert res.iterations == 3 and res.socp_failures == 1 and res.stop == "socp_failed"
    np.testing.assert_allclose(res.rho_path, ok.rho_path, rtol=1e-12)


def test_the_line_search_stops_on_a_stationary_or_a_rejected_step():
    jp, xi, start = _closed_loop_state()
    # the SOCP returns the iterate itself: no predicted decrease
    res = sca_trajectory(_Scripted(SC, answer=lambda w, s, it: it.copy()), jp, xi, start, SC, 1e-4, 30, LineSearch())
    assert res.stop == "stationary" and res.steps == [0.0] and res.iterations == 1
    np.testing.assert_array_equal(res.positions, start)
    # a far overshoot along the gradient with no backtracking allowed: rho_t rises, the step is rejected
    far = _Scripted(SC, answer=lambda w, s, it: it + 5e3 * w / np.linalg.norm(w))
    res = sca_trajectory(far, jp, xi, start, SC, 1e-4, 30, LineSearch(max_backtracks=0))
    assert res.stop == "rejected" and res.steps == [0.0]
    np.testing.assert_array_equal(res.positions, start)
    assert res.status == "optimal" and res.socp_failures == 0
    # with enough backtracks the same direction is accepted at a shrunk length
    res = sca_trajectory(_Scripted(SC, answer=lambda w, s, it: it + 5e3 * w / np.linalg.norm(w)), jp, xi, start,
                         SC, 1e-4, 1, LineSearch(max_backtracks=30))
    assert 0 < res.steps[0] < 1 and res.rho_path[1] < res.rho_path[0] and res.stop == "max_iter"


class _ScriptedProx:
    def __init__(self, sc, good=0, fail="NumericalError"):
        self.inner, self.good, self.fail, self.calls = ProximalSOCP(sc), good, fail, 0

    def solve(self, w, L, start, iterate):
        self.calls += 1
        if self.calls <= self.good:
            return self.inner.solve(w, L, start, iterate)
        if isinstance(self.fail, type):
            raise self.fail("scripted")
        return (np.full_like(start, np.inf), "optimal") if self.fail == "nan" else (None, self.fail)


@pytest.mark.parametrize("fail", ["MaxIterations", ValueError, "nan"])
def test_rhao_prox_falls_back_to_the_safe_action(fail):
    jp, xi, start = _closed_loop_state()
    res, weight, bound, returned = sca_proximal(_ScriptedProx(SC, 0, fail), jp, xi, start, SC, 1e-4, 30)
    np.testing.assert_array_equal(res.positions, start)
    np.testing.assert_array_equal(res.delta, delta_star(start, SC))
    assert res.stop == "socp_failed" and res.socp_failures == 1 and res.status.startswith("socp_failed: ")
    assert returned == pytest.approx(slot_rho(jp, start, xi, delta_star(start, SC), SC), rel=1e-12)
    assert bound == pytest.approx(lipschitz_bound(jp, xi, start, delta_star(start, SC), SC), rel=1e-12)
    ok, *_ = sca_proximal(ProximalSOCP(SC), jp, xi, start, SC, 0.0, 3)
    later, *_ = sca_proximal(_ScriptedProx(SC, 3, fail), jp, xi, start, SC, 0.0, 30)
    np.testing.assert_allclose(later.positions, ok.positions, rtol=1e-12)
    assert later.iterations == 4 and later.socp_failures == 1
    want = {"MaxIterations": "socp_failed: MaxIterations", ValueError: "socp_failed: ValueError",
            "nan": "socp_failed: non-finite solution"}[fail]
    assert res.status == later.status == want


@pytest.mark.parametrize("near", [False, True])
def test_rhao_prox_weights_and_majoriser_recomputed(near):
    """Replays sca_proximal: the first weight max_n ||w_n|| / r (capped by L), doubling on a rejected SOCP,
    halving (not below the floor) after an accepted one; the surrogate value at each accepted point; the stop
    on |rho~^(l) - rho~^(l-1)| <= eps; without backtracking the weight is L throughout."""
    jp, xi, start = _closed_loop_state(near)
    r = SC.fleet.v_max_muav * SC.tau
    fixed = delta_star(start, SC)
    L = lipschitz_bound(jp, xi, start, fixed, SC)
    eps = 1e-6
    for backtrack in (True, False):
        res, weight, bound, returned = sca_proximal(ProximalSOCP(SC), jp, xi, start, SC, eps, 12, backtrack)
        assert bound == L
        assert (0.0 in res.steps) == (near and backtrack)
        q = start.copy()
        rho = slot_rho(jp, q, xi, fixed, SC)
        w = sensing_gradient(jp, q, xi, fixed, SC)
        wt = min(np.max(np.linalg.norm(w[:, :2], axis=1)) / r, L) if backtrack else L
        k, sur = 0, [rho]
        for s in res.steps:
            new_xy, _ = ProximalSOCP(SC).solve(w[:, :2], wt, start[:, :2], q[:, :2])
            new = np.column_stack([new_xy, np.full(SC.n, H)])
            move = new - q
            value = rho - np.sum(w * move) + wt / 2 * np.sum(move * move)
            new_rho = slot_rho(jp, new, xi, fixed, SC)
            if s == 0.0:
                assert backtrack and new_rho > value and wt < L
                wt = min(2 * wt, L)
                continue
            assert not (new_rho > value and wt < L)
            k += 1
            sur.append(value)
            assert res.surrogate_path[k] == pytest.approx(value, rel=1e-9)
            assert res.rho_path[k] == pytest.approx(new_rho, rel=1e-9) and new_rho <= value * (1 + 1e-12)
            q, rho = new, new_rho
            if abs(sur[-1] - sur[-2]) <= eps:
                break
            w = sensing_gradient(jp, q, xi, fixed, SC)
            if backtrack:
                wt = min(max(wt / 2, np.max(np.linalg.norm(w[:, :2], axis=1)) / r), L)
        assert res.stop == ("tolerance" if abs(sur[-1] - sur[-2]) <= eps else "max_iter")
        assert weight == pytest.approx(wt, rel=1e-12)
        np.testing.assert_allclose(res.positions, q, rtol=1e-9)
        np.testing.assert_allclose(res.delta, delta_star(q, SC), rtol=1e-12)
        assert returned == pytest.approx(slot_rho(jp, q, xi, delta_star(q, SC), SC), rel=1e-12)
        assert res.iterations == len(res.steps) and res.monotone
        if not backtrack:
            assert weight == L


@pytest.mark.parametrize("kind", ["rhao", "prox"])
def test_the_shortcut_is_refused_when_a_pair_separates_too_little(kind):
    """Two MUAVs that moved apart from their start (iterate 30 m apart, start 20 m): the linearised row needs
    d^T (q_i - q_j) >= (d_safe^2 + ||d||^2) / 2, i.e. the pair 1.67 m farther apart than at the start.  The
    unconstrained step separates them by 1.4 m only, so the exact shortcut must not be taken; the result is
    cvxpy's, with the row active."""
    sc = SC.replace(**{"fleet.n_muav": 2, "fleet.formation_radius": 10.0})
    start = np.array([[300.0, 310.0], [300.0, 290.0]])
    iterate = start + [[0.0, 5.0], [0.0, -5.0]]
    q = cp.Variable((2, 2))
    cons = _linearised(sc, start, iterate, q)
    if kind == "prox":
        w, L = np.array([[0.0, -4.3], [0.0, 4.3]]), 1.0
        free = iterate + w / L
        prob = cp.Problem(cp.Minimize(L / 2 * cp.sum_squares(q - iterate) - cp.sum(cp.multiply(w, q))), cons)
        new, status = ProximalSOCP(sc).solve(w, L, start, iterate)
    else:
        w = np.array([[1.0, 0.028], [-1.0, -0.028]])               # mostly sideways, slightly apart
        r = sc.fleet.v_max_muav * sc.tau
        free = start + r * w / np.linalg.norm(w, axis=1, keepdims=True)
        prob = cp.Problem(cp.Maximize(cp.sum(cp.multiply(w, q))), cons)
        new, status = ClarabelTrajectorySOCP(sc).solve(w, start, iterate)
    d = iterate[0] - iterate[1]
    need = (sc.fleet.d_safe ** 2 + d @ d) / 2 - d @ (start[0] - start[1])
    assert 0 < d @ (free[0] - free[1] - start[0] + start[1]) < need          # the free step breaks the row
    prob.solve(solver=cp.CLARABEL)
    assert status == "optimal"
    np.testing.assert_allclose(new, q.value, atol=2e-3)
    assert 2 * d @ (new[0] - new[1]) >= sc.fleet.d_safe ** 2 + d @ d - 1e-4


class _Almost:
    """Clarabel's answer with its status replaced by AlmostSolved (reduced accuracy)."""

    def __init__(self, solver):
        self.solver = solver

    def update(self, **kw):
        self.solver.update(**kw)

    def solve(self):
        sol = self.solver.solve()

        class Sol:
            status = "AlmostSolved"
            x = sol.x
        return Sol()


def test_a_reduced_accuracy_solve_is_used_and_reported():
    rng = np.random.default_rng(1)
    start, iterate, w = _tight_case(rng)
    for socp, args in ((ClarabelTrajectorySOCP(TIGHT, shortcut=False), (w, start, iterate)),
                       (ProximalSOCP(TIGHT), (w, 0.5, start, iterate))):
        exact, status = socp.solve(*args)
        assert status == "optimal"
        socp.solver = _Almost(socp.solver)
        almost, status = socp.solve(*args)
        assert status == "optimal_inaccurate"
        np.testing.assert_allclose(almost, exact, rtol=1e-9)


def test_rhao_prox_without_a_finite_bound_hovers():
    """The target estimate at the swarm's altitude inside a MUAV's speed ball: no finite L, no SOCP."""
    jp, _, start = _closed_loop_state()
    xi = np.array([start[0, 0] + 5.0, start[0, 1], H])
    res, weight, bound, returned = sca_proximal(ProximalSOCP(SC), jp, xi, start, SC, 1e-4, 30)
    assert bound == np.inf
    assert (res.stop, res.status, res.iterations, res.steps) == ("no_bound", "no_bound", 0, [])
    np.testing.assert_array_equal(res.positions, start)
    np.testing.assert_array_equal(res.delta, delta_star(start, SC))


def test_the_gradient_with_another_transmit_power():
    """sensing_gradient against central differences of rho_t with P_tx = 2 W and kappa_s = 1e-8 (c_n = delta_n
    P_tx / kappa_s, not delta_n / (P_tx kappa_s))."""
    sc = SC.replace(**{"radio.p_tx": 2.0, "radio.kappa_s": 1e-8})
    jp, xi, q = _closed_loop_state(near=True)
    assert q.shape[0] == 3
    assert_sensing_gradient_matches_fd(jp, q, xi, delta_star(q, sc), sc, axes=2)


def test_a_large_swarm_takes_the_gather_path():
    """Above 500 000 pair-MUAV entries (here N = 101) the pair differences are gathers, not a product."""
    sc = SC.replace(**{"fleet.n_muav": 101, "fleet.formation_radius": 400.0})
    socp = ClarabelTrajectorySOCP(sc)
    assert socp._incidence is None
    start = sc.muav_initial[:, :2]
    w = start - start.mean(axis=0)                                   # outward: no pair comes closer
    new, status = socp.solve(w, start, start)
    assert status == "optimal"
    np.testing.assert_allclose(new, start + 25.0 * w / np.linalg.norm(w, axis=1, keepdims=True), rtol=1e-12)
