"""The bound's conic problem, assembled directly in Clarabel's standard form (`ocp.bound._relaxation`), against an
independent cvxpy formulation of the same relaxation, and the PSD-triangle convention on closed forms."""

import itertools

import clarabel
import cvxpy as cp
import numpy as np
import pytest
from scipy import sparse

from ocp import Scenario, draw_realisation, model
from ocp import bound as bound_module
from ocp.bound import Cuts, _information_cap, lower_bound, noise_factor, path_cuts

T = 8
SC = Scenario().replace(horizon=T)


def _cvxpy_relaxation(sc: Scenario, cuts: Cuts, horizon: int):
    """The relaxation written with cvxpy (the oracle): the problem and, per slot, (Y~, [M~_n], S, [root_n], D_t).

    The same mathematics as `ocp.bound` (its module docstring), written independently: J~[t] = Y~[t] +
    blkdiag(sum_n M~_n[t], 0) in the congruence-scaled coordinates J~ = D_t J D_t, D_t = diag(J_cap[t])^-1/2.
    """
    T, N = horizon, sc.n
    F, Q, J0 = model.dynamics(sc)
    ell = noise_factor(F, Q)
    r = ell.shape[1]
    D = [np.diag(np.diag(j) ** -0.5) for j in _information_cap(sc, cuts, T)]
    zeros = np.zeros((3, 3))
    cons, slots, objective = [], [], 0
    prev = D[0] @ J0 @ D[0]
    for k in range(T):
        d_prev, d_now = D[k], D[k + 1]
        f_s = np.linalg.inv(d_now) @ F @ d_prev
        ell_s = np.linalg.inv(d_prev) @ ell
        y = cp.Variable((6, 6), symmetric=True)
        m_s = [cp.Variable((3, 3), PSD=True) for _ in range(N)]
        j = y + cp.bmat([[sum(m_s), zeros], [zeros, zeros]])
        s = cp.Variable((6, 6), symmetric=True)
        lmi = cp.bmat([[prev - f_s.T @ y @ f_s, prev @ ell_s], [ell_s.T @ prev, np.eye(r) + ell_s.T @ prev @ ell_s]])
        cons += [lmi >> 0, cp.bmat([[s, d_now], [d_now, j]]) >> 0]
        objective = objective + cp.trace(s)
        scale = 1 / np.diag(d_now)[:3]                                   # M = diag(scale) M~ diag(scale)
        roots = []
        for n, ms in enumerate(m_s):
            m = cp.multiply(np.outer(scale, scale), ms)
            c, hh = cp.trace(m), m[0, 0] + m[1, 1]
            root = cp.Variable(nonneg=True)
            w = cuts.cone[k, n]
            w3 = np.zeros((3, 3))
            w3[np.triu_indices(3)] = cuts.cone3[k, n]
            w3 = w3 + np.triu(w3, 1).T
            cons += [cuts.trace_scale[k, n] * c <= cuts.delta_cap[k, n],
                     cuts.h_lo2[k, n] * m[2, 2] <= cuts.dz_hi2[k, n] * hh,
                     cuts.dz_lo2[k, n] * hh <= cuts.h_hi2[k, n] * m[2, 2],
                     cp.square(root) <= cuts.floor[k, n] * c,
                     cp.quad_over_lin(cuts.floor[k, n] * c, root) <= m[2, 2],
                     w[0] * m[0, 0] + 2 * w[1] * m[0, 1] + w[2] * m[1, 1] >= 0,
                     cp.sum(cp.multiply(w3, m)) >= 0]
            cons += [(d @ m @ d) / sigma <= 1                               # the support cuts of the first slots
                     for d, sigma in zip(cuts.directions[k, n], cuts.support[k, n], strict=True)
                     if 0 < sigma < np.inf]
            roots.append(root)
        slots.append((y, m_s, s, roots, d_now))
        prev = j
    return cp.Problem(cp.Minimize(objective / T), cons), slots


def _oracle_point(conic, slots) -> np.ndarray:
    """The oracle's solution as a point of the directly assembled problem (`ocp.bound._Conic`'s layout)."""
    x = np.zeros(conic.q.size)
    i6, i3 = bound_module._triangle(6), bound_module._triangle(3)
    n = conic.n_muav
    for k, (y, m_s, s, roots, _) in enumerate(slots):
        o = k * conic.width
        x[o: o + 21], x[o + 21: o + 42] = y.value[i6], s.value[i6]
        for i, (m, root) in enumerate(zip(m_s, roots, strict=True)):
            x[o + 42 + 6 * i: o + 48 + 6 * i], x[o + 42 + 6 * n + i] = m.value[i3], root.value
    return x


def _cone_violation(conic, x: np.ndarray) -> float:
    """The largest violation of s = b - A x in K, cone by cone, relative to the cone's size: for a nonnegative
    row -s_i / (1 + |b_i|); for a second-order cone (|s_1:| - s_0) / (1 + |s|); for a PSD triangle the most
    negative eigenvalue of the matrix over (1 + its largest |eigenvalue|)."""
    s = conic.b - conic.A @ x
    worst, pos = 0.0, 0
    for cone in conic.cones:
        kind, dim = repr(cone).removeprefix("Py").split("(")
        dim = int(dim.rstrip(")"))
        if kind == "NonnegativeConeT":
            part = s[pos: pos + dim]
            worst = max(worst, float(np.max(-part / (1 + np.abs(conic.b[pos: pos + dim])))))
        elif kind == "SecondOrderConeT":
            part = s[pos: pos + dim]
            worst = max(worst, (np.linalg.norm(part[1:]) - part[0]) / (1 + np.linalg.norm(part)))
        else:
            assert kind == "PSDTriangleConeT", kind
            size = dim * (dim + 1) // 2
            lam = np.linalg.eigvalsh(_unsvec(s[pos: pos + size], dim))
            worst = max(worst, -lam.min() / (1 + np.abs(lam).max()))
            dim = size
        pos += dim
    assert pos == conic.b.size
    return worst


def _unsvec(v: np.ndarray, m: int) -> np.ndarray:
    """The symmetric matrix of a PSDTriangleConeT vector (upper triangle by columns, off-diagonals x sqrt(2)),
    written from Clarabel's documented convention with loops, independently of `ocp.bound._svec`."""
    a, p = np.zeros((m, m)), 0
    for j in range(m):
        for i in range(j + 1):
            a[i, j] = a[j, i] = v[p] if i == j else v[p] / np.sqrt(2)
            p += 1
    return a


# ---------------------------------------------------------------------------------------------
# Clarabel's PSD triangle, on closed forms
# ---------------------------------------------------------------------------------------------

def test_svec_is_the_scaled_upper_triangle_by_columns():
    a = np.arange(16.0).reshape(4, 4)
    a = a + a.T
    r2 = np.sqrt(2)
    expected = [a[0, 0], r2 * a[0, 1], a[1, 1], r2 * a[0, 2], r2 * a[1, 2], a[2, 2],
                r2 * a[0, 3], r2 * a[1, 3], r2 * a[2, 3], a[3, 3]]
    np.testing.assert_array_equal(bound_module._svec(a), expected)
    np.testing.assert_allclose(_unsvec(bound_module._svec(a), 4), a)
    rng = np.random.default_rng(0)
    b = rng.standard_normal((4, 4))
    b = b + b.T
    assert bound_module._svec(a) @ bound_module._svec(b) == pytest.approx(np.trace(a @ b))
    v = rng.standard_normal(10)                                  # a variable vector: the unscaled triangle
    np.testing.assert_allclose(np.tensordot(v, bound_module._basis(4), 1), bound_module._unpack(v, 4))
    assert bound_module._unpack(v, 4)[1, 3] == v[7]


def _solve(q, rows, cones):
    """Clarabel on min q'x s.t. s = b - A x in cones, rows given as (A, b) blocks."""
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    a = sparse.csc_matrix(np.vstack([r[0] for r in rows]))
    b = np.concatenate([r[1] for r in rows])
    sol = clarabel.DefaultSolver(sparse.csc_matrix((q.size, q.size)), q, a, b, cones, settings).solve()
    assert str(sol.status) == "Solved"
    return sol


@pytest.mark.parametrize("n", [1, 2, 4])
def test_tiny_sdp_gives_the_trace_of_the_inverse(n):
    """min tr(S) s.t. [[S, I], [I, A]] >= 0 is tr(A^-1) at S = A^-1 (Schur complement), with A a dense SPD
    matrix whose entries are all distinct, so that any mis-ordered or mis-scaled entry changes the answer."""
    rng = np.random.default_rng(n)
    g = rng.standard_normal((n, n))
    a = g @ g.T + 0.5 * np.eye(n)
    basis = bound_module._basis(n)                               # S = sum_p x_p basis_p
    big = np.zeros((len(basis), 2 * n, 2 * n))
    big[:, :n, :n] = basis
    const = np.block([[np.zeros((n, n)), np.eye(n)], [np.eye(n), a]])
    coef = bound_module._svec(big).T                             # s = svec(const) + coef x
    q = bound_module._svec(np.eye(n)) @ bound_module._svec(basis).T   # tr(S) = <I, S>
    sol = _solve(q, [(-coef, bound_module._svec(const))], [clarabel.PSDTriangleConeT(2 * n)])
    assert sol.obj_val == pytest.approx(np.trace(np.linalg.inv(a)), rel=1e-7)
    np.testing.assert_allclose(bound_module._unpack(np.asarray(sol.x), n), np.linalg.inv(a), atol=1e-6)


def test_tiny_sdp_gives_the_smallest_eigenvalue():
    """min <C, X> s.t. tr X = 1, X >= 0 is lambda_min(C), at X = v v^T."""
    rng = np.random.default_rng(7)
    c = rng.standard_normal((3, 3))
    c = c + c.T
    basis = bound_module._basis(3)
    q = np.einsum("ij,pij->p", c, basis)
    trace = np.einsum("pii->p", basis)[None, :]
    sol = _solve(q, [(trace, np.ones(1)), (-bound_module._svec(basis).T, np.zeros(6))],
                 [clarabel.ZeroConeT(1), clarabel.PSDTriangleConeT(3)])
    lam, vec = np.linalg.eigh(c)
    assert sol.obj_val == pytest.approx(lam[0], abs=1e-7)
    np.testing.assert_allclose(bound_module._unpack(np.asarray(sol.x), 3), np.outer(vec[:, 0], vec[:, 0]), atol=1e-5)


# ---------------------------------------------------------------------------------------------
# The direct assembly is the cvxpy formulation
# ---------------------------------------------------------------------------------------------

SCENARIOS = {"N3": SC, "N2": SC.replace(**{"fleet.n_muav": 2}), "N4": SC.replace(**{"fleet.n_muav": 4}),
             "vnoise": SC.replace(**{"target.vertical_noise": True}),
             "N3-T20": Scenario().replace(horizon=20)}


@pytest.mark.parametrize("run", [0, pytest.param(1, marks=pytest.mark.slow)])   # run 1: -m slow (suite time)
@pytest.mark.parametrize("name", [*(n for n in SCENARIOS if n != "N3-T20"),
                                  pytest.param("N3-T20", marks=pytest.mark.slow)])    # T = 20: -m slow (suite time)
def test_direct_assembly_has_the_optimum_of_the_cvxpy_formulation(name, run):
    """Same optimum to 1e-6 relative, and the oracle's optimal point satisfies every row of the direct problem
    (to the solver's tolerance) with the same objective: neither problem is looser than the other."""
    sc = SCENARIOS[name]
    real = draw_realisation(sc, 0, run)
    b = lower_bound(sc, real)
    assert b.certified
    cuts = path_cuts(sc, real.target_positions, sc.horizon)
    problem, slots = _cvxpy_relaxation(sc, cuts, sc.horizon)
    problem.solve(solver=cp.CLARABEL, **bound_module.SOLVER_OPTIONS)
    assert problem.status in ("optimal", "optimal_inaccurate")     # both solvers stop at the same floor (AlmostSolved)
    assert b.dual == pytest.approx(problem.value, rel=1e-6)
    assert b.primal == pytest.approx(problem.value, rel=1e-6)
    assert (1 - 1e-5) * b.dual <= b.value <= b.dual                 # the verified bound costs little here
    conic = bound_module._relaxation(sc, cuts, sc.horizon)
    x = _oracle_point(conic, slots)
    assert conic.q @ x == pytest.approx(problem.value, rel=1e-12)
    assert _cone_violation(conic, x) <= 1e-6
    # and the oracle's per-slot objective is what `_slot_rho` reads from that point
    rho = bound_module._slot_rho(conic, x)
    np.testing.assert_allclose(rho, [np.trace(s.value) for _, _, s, _, _ in slots], rtol=1e-5)


@pytest.mark.parametrize("count", [12, 60])
def test_another_number_of_support_directions_is_the_cvxpy_formulation_with_those_cuts(count):
    """`directions=K` gives K support cuts per early slot and MUAV, in K unit directions no two of which give the
    same cut (w and -w do), and the direct assembly built from them has the optimum of the cvxpy formulation of the
    same cuts."""
    sc = SC
    real = draw_realisation(sc, 0, 0)
    cuts = path_cuts(sc, real.target_positions, sc.horizon, directions=count)
    w = cuts.directions
    assert w.shape == (sc.horizon, sc.n, count, 3) and cuts.support.shape == (sc.horizon, sc.n, count)
    np.testing.assert_allclose(np.linalg.norm(w, axis=-1), 1.0, rtol=1e-12)
    for k, n in itertools.product(range(sc.horizon), range(sc.n)):
        cut = np.einsum("ki,kj->kij", w[k, n], w[k, n]).reshape(count, 9)    # w w^T: the cut's matrix
        assert np.unique(np.round(cut, 9), axis=0).shape[0] == count
    b = lower_bound(sc, real, directions=count)
    assert b.certified
    problem, _ = _cvxpy_relaxation(sc, cuts, sc.horizon)
    problem.solve(solver=cp.CLARABEL, **bound_module.SOLVER_OPTIONS)
    assert b.dual == pytest.approx(problem.value, rel=1e-6)


def test_dropped_rows_are_only_vacuous_ones():
    """Rows 0 >= 0 (a cone cut with W = 0) are the only ones left out: count the linear rows."""
    sc = Scenario().replace(horizon=40)
    real = draw_realisation(sc, 0, 0)
    cuts = path_cuts(sc, real.target_positions, 40)
    conic = bound_module._relaxation(sc, cuts, 40)
    vacuous = np.all(cuts.cone == 0, axis=-1).sum() + np.all(cuts.cone3 == 0, axis=-1).sum()
    assert vacuous > 0                                           # the disks reach the target: some cuts are void
    support = np.isfinite(cuts.support).sum()                    # the support cuts, in the first slots only
    assert support == bound_module.SUPPORT_SLOTS * sc.n * bound_module.SUPPORT_DIRECTIONS
    assert repr(conic.cones[0]).removeprefix("Py") == f"NonnegativeConeT({6 * 40 * sc.n - vacuous + support})"


def test_phi_lmi_batches_over_leading_axes():
    """The batched `phi_lmi` (what the assembly uses for all slots at once) is the 2-D one slice by slice."""
    rng = np.random.default_rng(3)
    F, Q, _ = model.dynamics(SC.replace(**{"target.vertical_noise": True}))
    ell = noise_factor(F, Q)
    x = rng.standard_normal((4, 2, 6, 6))
    y = rng.standard_normal((2, 6, 6))
    f = F + 0.1 * rng.standard_normal((4, 1, 6, 6))
    out = bound_module.phi_lmi(x, y, f, ell)
    assert out.shape == (4, 2, 6 + ell.shape[1], 6 + ell.shape[1])
    for i in range(4):
        for j in range(2):
            xs, ys, fs = x[i, j], y[j], f[i, 0]
            np.testing.assert_allclose(out[i, j], np.block([[xs - fs.T @ ys @ fs, xs @ ell],
                                                            [ell.T @ xs, np.eye(ell.shape[1]) + ell.T @ xs @ ell]]))


def test_the_default_run_that_stalls_near_the_residual_tolerance_certifies():
    """T = 60, run 8 of seed 0: Clarabel ends near its feasibility tolerance (AlmostSolved at a dual residual of
    about 1.7e-6 with the default cuts; with tol_feas = 1e-7 and the hemisphere's directions it once stalled at
    1.02e-7), and the verified bound still certifies, with a correction well under 1e-4 of it."""
    sc = Scenario()
    b = lower_bound(sc, draw_realisation(sc, 0, 8))
    assert b.status in bound_module.CERTIFYING and b.certified
    assert 0 <= b.correction <= 1e-4 * b.value and abs(b.duality_gap) <= 1e-6 * b.value


def _injected(monkeypatch, status: str, z=None) -> tuple:
    """lower_bound on run 0 with Clarabel's answer given `status` (and dual iterate `z`, if given): which status a
    solve reaches depends on its last iterations, and so on the CPU, so it is injected, not provoked."""
    solve = bound_module._solve

    class Injected:
        def __init__(self, raw):
            self._raw = raw
            self.status = status
            self.z = raw.z if z is None else z(np.asarray(raw.z))

        def __getattr__(self, name):
            return getattr(self._raw, name)

    answers = []
    monkeypatch.setattr(bound_module, "_solve",
                        lambda conic, options: answers.append(Injected(solve(conic, options))) or answers[-1])
    return lower_bound(SC, draw_realisation(SC, 0, 0)), answers[0]._raw


def test_an_almost_solved_bound_is_verified_like_a_solved_one(monkeypatch):
    """AlmostSolved: the verified bound holds for any dual iterate, so it is computed and certified; both
    objectives and the residuals of the iterate are recorded."""
    solved = lower_bound(SC, draw_realisation(SC, 0, 0))
    b, raw = _injected(monkeypatch, "AlmostSolved")
    assert b.status == "AlmostSolved" and b.certified and b.value == solved.value
    assert b.primal == raw.obj_val and b.dual == raw.obj_val_dual and b.duality_gap == raw.obj_val - raw.obj_val_dual
    assert b.dual_residual == raw.r_dual and b.primal_residual == raw.r_prim
    assert np.isfinite(b.slot_rho).all()


@pytest.mark.parametrize("status", ["MaxIterations", "InsufficientProgress", "NumericalError"])
def test_a_status_that_certifies_nothing_gives_no_value(monkeypatch, status):
    b, _ = _injected(monkeypatch, status)
    assert b.status == status and not b.certified and np.isnan(b.value)
    assert np.isnan(b.slot_rho[1:]).all() and np.isfinite(b.slot_rho[0])


def test_a_dual_iterate_with_nan_or_far_from_its_cone_is_not_a_certificate(monkeypatch):
    b, _ = _injected(monkeypatch, "Solved", z=lambda z: np.where(np.arange(z.size) == 7, np.nan, z))
    assert not b.certified and np.isnan(b.value)
    # a dual pushed far outside its cone and off its equalities still gives a valid bound, only a weak one,
    # and a worthless one (<= 0) is no certificate
    b, _ = _injected(monkeypatch, "Solved", z=lambda z: -1e3 * np.abs(z))
    assert not b.certified and np.isnan(b.value)


def test_a_first_solve_that_certifies_nothing_is_retried_regularised(monkeypatch):
    """The first solve's status is injected as a failure: a second solve with RETRY_OPTIONS is made, and its
    certified answer is reported (`retried`); where the second fails too, nothing is certified."""
    solve = bound_module._solve
    calls = []

    def failing_first(conic, options):
        raw = solve(conic, options)
        calls.append(options)
        if len(calls) == 1:
            class Failed:
                status, z = "NumericalError", raw.z

                def __getattr__(self, name):
                    return getattr(raw, name)
            return Failed()
        return raw

    monkeypatch.setattr(bound_module, "_solve", failing_first)
    b = lower_bound(SC, draw_realisation(SC, 0, 0))
    assert len(calls) == 2
    assert calls[0] == bound_module.SOLVER_OPTIONS
    assert calls[1] == {**bound_module.SOLVER_OPTIONS, **bound_module.RETRY_OPTIONS}
    assert b.retried and b.certified and b.status in bound_module.CERTIFYING and np.isfinite(b.value)
    # a certifying first solve is not retried
    monkeypatch.setattr(bound_module, "_solve", solve)
    b = lower_bound(SC, draw_realisation(SC, 0, 0))
    assert not b.retried and b.certified
    # both fail: nothing certified, the first answer's status reported
    b, _ = _injected(monkeypatch, "NumericalError")
    assert b.retried and not b.certified and b.status == "NumericalError"
