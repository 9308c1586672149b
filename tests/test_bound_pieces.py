"""The pieces of the certified lower bound (`ocp.bound`) on tiny instances (T = 1-3, each solve well under a
second): the LMI's blocks, the noise factor, every cut coefficient against the formulas of `Cuts` written out
by hand, the information cap's recursion, the scaled relaxation against an unscaled one written here from the
module's docstring, and the bound below brute force and monotone in the obvious directions."""

import itertools
import warnings

import cvxpy as cp
import numpy as np
import pytest
from test_bound_assembly import _cvxpy_relaxation

from ocp import Scenario, draw_realisation, model
from ocp import bound as bm
from ocp.evaluate import DEFAULT_TOL


def _path(sc, horizon, xy=None, z=None, velocity=(0.0, 0.0)):
    """A target moving at `velocity` from `xy` (default the scenario's start) at altitude `z`."""
    x0 = np.array(sc.target.initial_position, float)
    if xy is not None:
        x0[:2] = xy
    if z is not None:
        x0[2] = z
    return x0 + np.outer(np.arange(horizon + 1), [velocity[0], velocity[1], 0.0])


# ---------------------------------------------------------------------------------------------
# The LMI and the noise factor
# ---------------------------------------------------------------------------------------------

def test_phi_lmi_blocks_by_hand():
    rng = np.random.default_rng(0)
    X, Y, F = (rng.standard_normal((3, 3)) for _ in range(3))
    L = rng.standard_normal((3, 2))
    m = bm.phi_lmi(X, Y, F, L)
    assert m.shape == (5, 5)
    np.testing.assert_allclose(m[:3, :3], X - F.T @ Y @ F, rtol=1e-14)
    np.testing.assert_allclose(m[:3, 3:], X @ L, rtol=1e-14)
    np.testing.assert_allclose(m[3:, :3], L.T @ X, rtol=1e-14)
    np.testing.assert_allclose(m[3:, 3:], np.eye(2) + L.T @ X @ L, rtol=1e-14)


@pytest.mark.parametrize("vertical, rank", [(False, 4), (True, 6)])
def test_noise_factor_spans_the_noisy_axes_only(vertical, rank):
    sc = Scenario().replace(tau=2.0, **{"target.vertical_noise": vertical, "target.sigma_q": 0.7})
    F, Q, _ = model.dynamics(sc)
    L = bm.noise_factor(F, Q)
    G = np.linalg.inv(F) @ Q @ np.linalg.inv(F).T
    assert L.shape == (6, rank)
    np.testing.assert_allclose(L @ L.T, G, atol=1e-14 * np.abs(G).max())
    gram = L.T @ L                                                          # orthogonal columns: eigenvectors
    np.testing.assert_allclose(gram, np.diag(np.diag(gram)), atol=1e-13 * np.abs(gram).max())
    np.testing.assert_allclose(np.sort(np.diag(gram)), np.sort(np.linalg.eigvalsh(G))[-rank:], rtol=1e-10)
    if not vertical:
        np.testing.assert_array_equal(L[[2, 5]], 0.0)                       # nothing in z
    quiet = Scenario().replace(**{"target.sigma_q": 0.0})
    F0, Q0, _ = model.dynamics(quiet)
    assert bm.noise_factor(F0, Q0).shape == (6, 0)


# ---------------------------------------------------------------------------------------------
# The cut coefficients, from the formulas of `Cuts`
# ---------------------------------------------------------------------------------------------

def _capacity(q, r):
    d2 = np.sum((np.asarray(q) - np.asarray(r.bs_position)) ** 2)
    return r.bandwidth * np.log2(1 + r.p_tx * r.beta0 / d2 / r.noise_power)


@pytest.mark.parametrize("changes, xy, z", [({"fleet.n_muav": 1}, None, None),
                                            ({"fleet.n_muav": 2, "radio.rate_min": 5e6}, (340.0, 260.0), 20.0),
                                            ({"fleet.n_muav": 3, "radio.bs_position": (600.0, -50.0, 0.0)},
                                             (150.0, 420.0), 60.0)])
def test_every_cut_coefficient_by_hand(changes, xy, z):
    sc = Scenario().replace(**changes)
    T, tol, r, fl = 3, DEFAULT_TOL, sc.radio, sc.fleet
    path = _path(sc, T + 2, xy, z, velocity=(4.0, -3.0))
    cuts = bm.path_cuts(sc, path, T)
    for name in ("trace_scale", "delta_cap", "h_lo2", "h_hi2", "dz_lo2", "dz_hi2", "floor"):
        assert getattr(cuts, name).shape == (T, sc.n), name
    assert cuts.cone.shape == (T, sc.n, 3) and cuts.cone3.shape == (T, sc.n, 6)
    for k, n in itertools.product(range(T), range(sc.n)):
        radius = fl.v_max_muav * sc.tau * (1 + tol) * (k + 1) + 1e-9
        target = path[k + 1]
        centre = sc.muav_initial[n]
        D = np.hypot(*(centre[:2] - target[:2]))
        h_lo = max(D - radius, 0.0)
        band = tol * fl.altitude                                     # Ha: |z - H| <= tol H
        dz2 = max(abs(fl.altitude - target[2]) - band, 0.0) ** 2
        assert cuts.h_lo2[k, n] == pytest.approx(h_lo ** 2, rel=1e-12, abs=1e-12)
        assert cuts.h_hi2[k, n] == pytest.approx((D + radius) ** 2, rel=1e-12)
        assert cuts.dz_lo2[k, n] == pytest.approx(dz2, rel=1e-12, abs=1e-18)
        assert cuts.dz_hi2[k, n] == pytest.approx((abs(fl.altitude - target[2]) + band) ** 2, rel=1e-12)
        # C1 at the reachable point nearest the base station, at the altitude band's edges, with the tolerance
        bs = np.asarray(r.bs_position, float)
        near = max(np.hypot(*(centre[:2] - bs[:2])) - radius, 0.0)
        cap = max(_capacity([bs[0] + near, bs[1], fl.altitude + s * band], r) for s in (-1, 1))
        delta_cap = min(max(1 - r.rate_min * (1 - tol) / cap, 0.0), 1.0)
        assert cuts.delta_cap[k, n] == pytest.approx(delta_cap, rel=1e-12)
        d_lo2 = dz2 + h_lo ** 2
        assert cuts.trace_scale[k, n] == pytest.approx(r.kappa_s * d_lo2 ** 2 / r.p_tx, rel=1e-12)
        floor = (dz2 * np.sqrt(r.kappa_s / (delta_cap * r.p_tx))) ** (2 / 3)
        assert cuts.floor[k, n] == pytest.approx(floor, rel=1e-12)
        if D > radius:
            e = (centre[:2] - target[:2]) / D
            cos2 = 1 - (radius / D) ** 2
            np.testing.assert_allclose(cuts.cone[k, n], [e[0] ** 2 - cos2, e[0] * e[1], e[1] ** 2 - cos2],
                                       rtol=1e-12, atol=1e-15)
        else:
            np.testing.assert_array_equal(cuts.cone[k, n], 0.0)


def test_no_time_to_sense_gives_a_zero_cap_and_no_floor():
    """A rate floor above every reachable capacity: delta_cap = 0, so no information and no vertical floor
    (computed without a division warning)."""
    sc = Scenario().replace(**{"fleet.n_muav": 2, "radio.rate_min": 1e9})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cuts = bm.path_cuts(sc, _path(sc, 3), 3)
    assert np.all(cuts.delta_cap == 0) and np.all(cuts.floor == 0) and np.all(cuts.trace_scale > 0)


def test_cone_cut_vanishes_once_the_disk_covers_the_target():
    sc = Scenario().replace(**{"fleet.n_muav": 1})
    q0 = sc.muav_initial[0]
    path = _path(sc, 8, xy=q0[:2] + [60.0, 0.0])                             # 60 m away: covered at slot 3
    cuts = bm.path_cuts(sc, path, 8)
    covered = 25.0 * np.arange(1, 9) * (1 + DEFAULT_TOL) >= 60.0
    assert np.all(np.any(cuts.cone[~covered, 0] != 0, axis=-1)) and np.all(cuts.cone[covered, 0] == 0)
    assert np.all(cuts.h_lo2[covered, 0] == 0)


def _rim_angle(w, radius, samples=200000):
    """The largest angle between w and the direction to a point of the horizontal disk of `radius` around w."""
    theta = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    pts = w + radius * np.stack([np.cos(theta), np.sin(theta), np.zeros(samples)], axis=-1)
    cos = pts @ w / np.linalg.norm(pts, axis=1) / np.linalg.norm(w)
    return float(np.arccos(np.clip(cos.min(), -1, 1)))


@pytest.mark.parametrize("w, radius", [((200.0, 50.0, 60.0), 25.0), ((80.0, -30.0, 50.0), 75.0),
                                       ((0.0, 300.0, 10.0), 150.0), ((10.0, 0.0, 50.0), 40.0),
                                       ((20.0, 0.0, 20.0), 28.0), ((20.0, 0.0, 20.0), 40.0)])
def test_direction_cone_is_a_tight_upper_bound_on_the_disks_angle(w, radius):
    """W3 = u0 u0^T - cos^2(beta) I with beta at most the sampling allowance above the disk's largest angle
    (found here on 200000 rim points); W3 = 0 when that angle reaches 90 deg."""
    w = np.array(w)
    d_lo = np.hypot(w[2], max(np.hypot(w[0], w[1]) - radius, 0.0))       # the disk's nearest point
    w3 = bm._direction_cone(w[None, None], np.array([radius]), np.array([[d_lo]]))[0, 0]
    full = np.zeros((3, 3))
    full[np.triu_indices(3)] = w3
    full = full + np.triu(full, 1).T
    true = _rim_angle(w, radius)
    allowance = np.pi / 720 * radius / d_lo
    if true + allowance >= np.pi / 2:
        np.testing.assert_array_equal(w3, 0.0)
        return
    u0 = w / np.linalg.norm(w)
    cos2 = (1 - np.trace(full)) / 3
    np.testing.assert_allclose(full, np.outer(u0, u0) - cos2 * np.eye(3), atol=1e-14)
    beta = np.arccos(np.sqrt(cos2))
    assert true <= beta <= true + allowance + 1e-9
    assert beta >= true + 0.5 * allowance                                   # the allowance is added, not dropped


def test_direction_cone_holds_for_every_disk_point():
    rng = np.random.default_rng(3)
    w, radius = np.array([120.0, -60.0, 50.0]), 40.0
    w3 = bm._direction_cone(w[None, None], np.array([radius]), np.array([[np.linalg.norm(w) - radius]]))[0, 0]
    full = np.zeros((3, 3))
    full[np.triu_indices(3)] = w3
    full = full + np.triu(full, 1).T
    assert np.any(full != 0)
    for _ in range(500):
        rad, ang = radius * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        u = w + [rad * np.cos(ang), rad * np.sin(ang), 0.0]
        u /= np.linalg.norm(u)
        assert u @ full @ u >= -1e-12
    side = np.cross(w, [0.0, 0.0, 1.0])                                     # far outside the cone
    side /= np.linalg.norm(side)
    assert side @ full @ side < 0


# ---------------------------------------------------------------------------------------------
# The information cap and the small helpers
# ---------------------------------------------------------------------------------------------

def test_information_cap_is_the_recursion_with_every_muav_at_its_trace_cap():
    sc = Scenario().replace(**{"fleet.n_muav": 2})
    T = 3
    path = _path(sc, T, velocity=(5.0, 2.0))
    cuts = bm.path_cuts(sc, path, T)
    F, Q, J0 = model.dynamics(sc)
    cap = bm._information_cap(sc, cuts, T)
    assert cap.shape == (T + 1, 6, 6)
    np.testing.assert_array_equal(cap[0], J0)
    for t in range(T):
        info = np.zeros((6, 6))
        info[:3, :3] = np.eye(3) * np.sum(cuts.delta_cap[t] / cuts.trace_scale[t])
        np.testing.assert_allclose(cap[t + 1], np.linalg.inv(F @ np.linalg.inv(cap[t]) @ F.T + Q) + info,
                                   rtol=1e-10)


def test_information_cap_is_capped_where_a_muav_can_reach_the_target():
    """A target at the MUAVs' altitude inside a reachable disk: d_lo = 0, an unbounded trace cap, held at 1e12."""
    sc = Scenario().replace(**{"fleet.n_muav": 1})
    path = _path(sc, 2, xy=sc.muav_initial[0, :2] + [10.0, 0.0], z=sc.fleet.altitude)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                                       # the zero ranges divide silently
        cuts = bm.path_cuts(sc, path, 2)
        cap = bm._information_cap(sc, cuts, 2)
    assert np.all(cuts.trace_scale == 0) and np.all(cuts.floor == 0)
    assert np.all(np.isfinite(cap))
    F, Q, J0 = model.dynamics(sc)
    np.testing.assert_allclose(np.diag(cap[1])[:3], np.diag(model.predict_fim(J0, F, Q))[:3] + 1e12, rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# The scaled relaxation against an unscaled one written from the docstring
# ---------------------------------------------------------------------------------------------

def _unscaled_relaxation(sc, path, T):
    """min (1/T) sum_t tr(J[t]^-1) s.t. J[t] = Y[t] + E sum_n M_n[t] E^T, Y[t] <= Phi(J[t-1]) (`phi_lmi` with
    the noise factor), M_n[t] >= 0 with the cuts of `Cuts`, read from their definitions."""
    F, Q, J0 = model.dynamics(sc)
    L = bm.noise_factor(F, Q)
    cuts = bm.path_cuts(sc, path, T)
    prev, cons, obj = J0, [], 0
    Z = np.zeros((3, 3))
    for k in range(T):
        y = cp.Variable((6, 6), symmetric=True)
        ms = [cp.Variable((3, 3), PSD=True) for _ in range(sc.n)]
        j = y + cp.bmat([[sum(ms), Z], [Z, Z]])
        s = cp.Variable((6, 6), symmetric=True)
        lmi = cp.bmat([[prev - F.T @ y @ F, prev @ L], [L.T @ prev, np.eye(L.shape[1]) + L.T @ prev @ L]])
        cons += [lmi >> 0, cp.bmat([[s, np.eye(6)], [np.eye(6), j]]) >> 0]
        obj = obj + cp.trace(s)
        for n, M in enumerate(ms):
            c, hh = cp.trace(M), M[0, 0] + M[1, 1]
            w = cuts.cone[k, n]
            w3 = np.zeros((3, 3))
            w3[np.triu_indices(3)] = cuts.cone3[k, n]
            w3 = w3 + np.triu(w3, 1).T
            cons += [cuts.trace_scale[k, n] * c <= cuts.delta_cap[k, n],
                     cuts.h_lo2[k, n] * M[2, 2] <= cuts.dz_hi2[k, n] * hh,
                     cuts.dz_lo2[k, n] * hh <= cuts.h_hi2[k, n] * M[2, 2],
                     cp.power(cuts.floor[k, n] * c, 1.5) <= M[2, 2],
                     w[0] * M[0, 0] + 2 * w[1] * M[0, 1] + w[2] * M[1, 1] >= 0,
                     cp.sum(cp.multiply(w3, M)) >= 0]
            cons += [(d @ M @ d) / sigma <= 1
                     for d, sigma in zip(cuts.directions[k, n], cuts.support[k, n], strict=True) if 0 < sigma < np.inf]
        prev = j
    problem = cp.Problem(cp.Minimize(obj / T), cons)
    problem.solve(solver=cp.CLARABEL)
    return problem.value


@pytest.mark.parametrize("changes, T", [({"fleet.n_muav": 1}, 2), ({"fleet.n_muav": 2}, 2),
                                        ({"fleet.n_muav": 2, "target.vertical_noise": True}, 3)])
def test_the_scaled_relaxation_has_the_optimum_of_the_unscaled_one(changes, T):
    sc = Scenario().replace(horizon=T, **changes)
    path = draw_realisation(sc, 0, 0).target_positions
    b = bm.lower_bound(sc, path)
    assert b.certified and b.status in bm.CERTIFYING
    assert b.value == pytest.approx(_unscaled_relaxation(sc, path, T), rel=2e-5)


# ---------------------------------------------------------------------------------------------
# The bound: its record, brute force, monotonicity
# ---------------------------------------------------------------------------------------------

def test_the_bound_records_its_solve():
    sc = Scenario().replace(horizon=2, **{"fleet.n_muav": 2})
    real = draw_realisation(sc, 0, 0)
    b = bm.lower_bound(sc, real)
    assert b.certified and b.status in bm.CERTIFYING
    assert b.dual == b.primal - b.duality_gap and b.value == b.dual - b.correction
    assert 0 <= b.correction <= 1e-4 * b.dual                     # the verification's price, here 4e-6
    assert abs(b.duality_gap) <= 1e-6 * b.primal and b.iterations >= 1
    tol = bm.SOLVER_OPTIONS["tol_feas"]
    assert 0 <= b.primal_residual <= tol and 0 <= b.dual_residual <= tol
    assert 0 < b.wall_time < 60
    _, _, J0 = model.dynamics(sc)
    assert b.slot_rho.shape == (3,) and b.slot_rho[0] == pytest.approx(np.trace(np.linalg.inv(J0)), rel=1e-15)
    assert np.mean(b.slot_rho[1:]) == pytest.approx(b.primal, rel=1e-5)       # tr S = tr(D J^-1 D) to the tolerances
    assert np.all(b.slot_rho[1:] < b.slot_rho[0])
    # a path array and the realisation give the same bound; the horizon argument shortens it
    same = bm.lower_bound(sc, real.target_positions)
    assert same.value == pytest.approx(b.value, rel=1e-9)
    one = bm.lower_bound(sc, real.target_positions, horizon=1)
    assert one.slot_rho.shape == (2,) and one.value > b.value        # slot 1 alone: the least informed
    with pytest.raises(ValueError, match=r"^target path has shape \(2, 3\), expected \(3, 3\) or longer$"):
        bm.lower_bound(sc, real.target_positions[:2])
    with pytest.raises(ValueError, match="target path has shape"):
        bm.lower_bound(sc, real.target_positions[:, :2])


def test_an_uncertified_solve_reports_its_objectives_but_no_value(monkeypatch):
    sc = Scenario().replace(horizon=2, **{"fleet.n_muav": 2})
    monkeypatch.setitem(bm.SOLVER_OPTIONS, "max_iter", 3)
    b = bm.lower_bound(sc, draw_realisation(sc, 0, 0))
    assert not b.certified and b.status == "MaxIterations"
    assert np.isnan(b.value) and np.all(np.isnan(b.slot_rho[1:])) and np.isfinite(b.slot_rho[0])
    assert b.iterations == 3


def test_one_slot_one_muav_bound_is_below_a_fine_brute_force():
    """T = 1, N = 1: the best single measurement over a fine polar grid of the reachable disk (delta = delta*)."""
    sc = Scenario().replace(horizon=1, **{"fleet.n_muav": 1})
    path = draw_realisation(sc, 0, 0).target_positions
    b = bm.lower_bound(sc, path)
    F, Q, J0 = model.dynamics(sc)
    jp = model.predict_fim(J0, F, Q)
    step = sc.fleet.v_max_muav * sc.tau
    best = np.inf
    for rad in np.linspace(0, step, 26):
        for ang in np.linspace(0, 2 * np.pi, 72, endpoint=False):
            q = sc.muav_initial[0] + [rad * np.cos(ang), rad * np.sin(ang), 0.0]
            best = min(best, model.rho(jp + model.fim_single(q, path[1], float(model.delta_opt(q, sc.radio)),
                                                             sc.radio)))
    assert b.value <= best <= 2.0 * b.value


@pytest.mark.parametrize("field, values", [("radio.kappa_s", (2.5e-9, 5e-9, 1e-8)),
                                           ("radio.rate_min", (5e5, 1e6, 4e6)),
                                           ("fleet.v_max_muav", (30.0, 25.0, 10.0))])
def test_the_bound_rises_as_the_relaxation_tightens(field, values):
    """Weaker sensing (larger kappa_s), a higher rate floor (less time to sense) and a smaller reachable disk
    (lower v_max) each shrink the relaxation's feasible set: the bound cannot fall."""
    out = []
    for v in values:
        sc = Scenario().replace(horizon=2, **{"fleet.n_muav": 2, field: v})
        b = bm.lower_bound(sc, _path(sc, 2, velocity=(6.0, 3.0)))
        assert b.certified
        out.append(b.value)
    assert out[0] < out[1] < out[2]


def test_each_cut_of_the_relaxation_is_its_formula_in_the_unscaled_measurement():
    """In the congruence-scaled variables of the cvxpy relaxation (the oracle the direct assembly is checked
    against in tests/test_bound_assembly.py), each cut evaluated at a measurement M~ is the cut of
    `Cuts` at M = diag(s) M~ diag(s), s = sqrt(diag J_cap[t])[:3] (slot by slot, MUAV by MUAV, in the order the
    constraints are built: the LMI and the objective's Schur block, then per MUAV the trace cap, both vertical
    shares, the two cones of the floor, the bearing cone and the direction cone)."""
    sc = Scenario().replace(horizon=2, **{"fleet.n_muav": 2})
    T, N = 2, 2
    path = _path(sc, T, velocity=(5.0, 2.0))
    cuts = bm.path_cuts(sc, path, T)
    problem, _ = _cvxpy_relaxation(sc, cuts, T)
    cons = problem.constraints
    live = ((cuts.support > 0) & np.isfinite(cuts.support)).sum(axis=-1)   # (T, N): support cuts per MUAV
    assert len(cons) == T * (2 + 7 * N) + live.sum() and np.all(live == cuts.directions.shape[2])
    cap = bm._information_cap(sc, cuts, T)
    rng = np.random.default_rng(2)

    def side(con):                                   # cvxpy keeps `a <= b` as args (a, b)
        return con.args[0].value, con.args[1].value

    for k, n in itertools.product(range(T), range(N)):
        base = k * (2 + 7 * N) + live[:k].sum() + 2 + 7 * n + live[k, :n].sum()
        (ms,) = {v for v in cons[base].variables() if v.shape == (3, 3)}
        a = rng.standard_normal((3, 3))
        ms.value = a @ a.T + np.eye(3)
        s = np.sqrt(np.diag(cap[k + 1]))[:3]
        M = np.diag(s) @ ms.value @ np.diag(s)
        c, hh, mzz = np.trace(M), M[0, 0] + M[1, 1], M[2, 2]
        lo, hi = side(cons[base])
        assert lo == pytest.approx(cuts.trace_scale[k, n] * c, rel=1e-9) and hi == cuts.delta_cap[k, n]
        share = (cuts.h_lo2[k, n] * mzz, cuts.dz_hi2[k, n] * hh, cuts.dz_lo2[k, n] * hh, cuts.h_hi2[k, n] * mzz)
        assert side(cons[base + 1]) == (pytest.approx(share[0], rel=1e-9), pytest.approx(share[1], rel=1e-9))
        assert side(cons[base + 2]) == (pytest.approx(share[2], rel=1e-9), pytest.approx(share[3], rel=1e-9))
        (root,) = {v for v in cons[base + 3].variables() if v.shape == ()}
        root.value = 0.7
        g = cuts.floor[k, n] * c
        lo, hi = side(cons[base + 3])
        assert lo == pytest.approx(0.49, rel=1e-12) and hi == pytest.approx(g, rel=1e-9)
        lo, hi = side(cons[base + 4])
        assert lo == pytest.approx(g ** 2 / 0.7, rel=1e-9) and hi == pytest.approx(mzz, rel=1e-9)
        w = cuts.cone[k, n]
        lo, hi = side(cons[base + 5])
        assert hi - lo == pytest.approx(w[0] * M[0, 0] + 2 * w[1] * M[0, 1] + w[2] * M[1, 1], rel=1e-9, abs=1e-12)
        w3 = np.zeros((3, 3))
        w3[np.triu_indices(3)] = cuts.cone3[k, n]
        w3 = w3 + np.triu(w3, 1).T
        lo, hi = side(cons[base + 6])
        assert hi - lo == pytest.approx(np.sum(w3 * M), rel=1e-9, abs=1e-12)
        for j, d in enumerate(cuts.directions[k, n]):                                # the support cuts: d'M d <= sigma
            lo, hi = side(cons[base + 7 + j])
            assert lo == pytest.approx(d @ M @ d / cuts.support[k, n, j], rel=1e-9) and hi == 1
    assert np.any(cuts.cone[..., 1] != 0)                                  # the xy coefficient is exercised
