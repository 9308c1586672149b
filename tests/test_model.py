"""The physics: both backends agree, and the formulas obey what the paper says of them."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from ocp import Scenario, model

SC = Scenario()
R = SC.radio


def _sym_eval(fun, *args):
    """Evaluate `fun` on CasADi SX symbols of the same shapes as `args`, then numerically at `args`."""
    syms = [ca.SX.sym(f"a{i}", *np.atleast_2d(np.asarray(a, float).reshape(-1, 1) if np.ndim(a) == 1 else a).shape)
            if np.ndim(a) else ca.SX.sym(f"a{i}") for i, a in enumerate(args)]
    f = ca.Function("f", syms, [fun(*syms)])
    out = f(*[np.asarray(a, float).reshape(-1, 1) if np.ndim(a) == 1 else a for a in args])
    return np.array(out).squeeze()


def _random_pd(rng, n=6):
    a = rng.standard_normal((n, n))
    return a @ a.T + n * np.eye(n)


@pytest.mark.parametrize("seed", range(5))
def test_backends_agree(seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-500, 500, 3) + [0, 0, 100]
    xi = rng.uniform(-500, 500, 3) + [0, 0, 50]
    delta = rng.uniform(0.05, 1)
    v2 = rng.uniform(0, 30) ** 2
    J = _random_pd(rng) * 1e-2
    F, Q, _ = model.dynamics(SC)
    cases = [
        (lambda q, x, d: model.fim_single(q, x, d, R), (q, xi, delta)),
        (lambda j: model.predict_fim(j, F, Q), (J,)),
        (lambda j: model.rho(j), (J,)),
        (lambda j: model.position_bound(j), (J,)),
        (lambda q: model.channel_gain(q, R), (q,)),
        (lambda q, d: model.uplink_rate(q, d, R), (q, delta)),
        (lambda q: model.delta_opt(q, R), (q,)),
        (lambda v: model.propulsion_power(v, SC.propulsion), (v2,)),
        (lambda b, v, w: model.muav_battery_step(b, v, w, SC), (1e4, v2, 300.0)),
        (lambda b, v, w: model.cuav_battery_step(b, v, w, SC), (5e4, v2, 300.0)),
        (lambda d2, d: model.range_variance(d2, d, R), (float(np.sum((q - xi) ** 2)), delta)),
    ]
    for fun, args in cases:
        num = np.asarray(fun(*args), float)
        sym = _sym_eval(fun, *args)
        np.testing.assert_allclose(sym, num.squeeze(), rtol=1e-9, atol=0)
    # the whole recursion step with several MUAVs
    qs = [rng.uniform(-500, 500, 3) for _ in range(3)]
    ds = rng.uniform(0.1, 1, 3)
    num = model.pcrb_update(J, F, Q, model.measurement_fim(qs, xi, ds, R))
    qsym = [ca.SX.sym(f"q{i}", 3) for i in range(3)]
    dsym = [ca.SX.sym(f"d{i}") for i in range(3)]
    jsym = ca.SX.sym("J", 6, 6)
    f = ca.Function("f", [jsym, *qsym, *dsym],
                    [model.pcrb_update(jsym, F, Q, model.measurement_fim(qsym, ca.DM(xi), dsym, R))])
    np.testing.assert_allclose(np.array(f(J, *qs, *ds)), num, rtol=1e-9)


def test_fim_single_is_the_paper_outer_product():
    q, xi, delta = np.array([10.0, -20.0, 100.0]), np.array([40.0, 30.0, 50.0]), 0.7
    d = np.linalg.norm(q - xi)
    h = np.concatenate([(q - xi) / d, np.zeros(3)])
    sigma2 = R.kappa_s * d ** 4 / (delta * R.p_tx)
    np.testing.assert_allclose(model.fim_single(q, xi, delta, R), np.outer(h, h) / sigma2, rtol=1e-12)
    assert model.range_variance(d ** 2, delta, R) == pytest.approx(sigma2, rel=1e-12)


def test_transition_matches_paper_kronecker_form():
    tau = 0.7
    F = model.transition_matrix(tau)
    paper = np.kron(np.eye(3), np.array([[1, tau], [0, 1]]))        # interleaved [x, vx, y, vy, z, vz]
    perm = [0, 2, 4, 1, 3, 5]                                       # interleaved index of our state k
    np.testing.assert_array_equal(F, paper[np.ix_(perm, perm)])
    Q = model.process_noise(tau, 0.5, vertical=True)
    block = 0.25 * np.array([[tau ** 3 / 3, tau ** 2 / 2], [tau ** 2 / 2, tau]])
    np.testing.assert_allclose(Q, np.kron(np.eye(3), block)[np.ix_(perm, perm)])
    Qh = model.process_noise(tau, 0.5, vertical=False)
    assert Qh[2, 2] == Qh[5, 5] == Qh[2, 5] == 0 and Qh[0, 0] == Q[0, 0]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 2), bump=st.floats(0.01, 0.5))
def test_rho_strictly_decreases_in_each_delta(seed, n, bump):
    rng = np.random.default_rng(seed)
    xi = rng.uniform(0, 600, 3) * [1, 1, 0] + [0, 0, 50]
    qs = [xi + rng.uniform(-300, 300, 3) * [1, 1, 0] + [0, 0, 50] for _ in range(3)]
    deltas = rng.uniform(0.0, 0.5, 3)
    Jp = model.predict_fim(_random_pd(rng) * rng.uniform(1e-3, 1), *model.dynamics(SC)[:2])
    base = model.rho(Jp + model.measurement_fim(qs, xi, deltas, R))
    up = deltas.copy()
    up[n] += bump
    assert model.rho(Jp + model.measurement_fim(qs, xi, up, R)) < base


def test_delta_opt_binds_c1_inside_and_clips_outside():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = np.append(rng.uniform(-3000, 3000, 2), 100.0)
        d = model.delta_opt(q, R)
        assert 0 < d < 1
        assert model.uplink_rate(q, d, R) == pytest.approx(R.rate_min, rel=1e-9)
        assert model.uplink_rate(q, d - 1e-3, R) > R.rate_min            # more uplink time: slack
    q = np.array([300.0, 300.0, 100.0])
    greedy = SC.replace(**{"radio.rate_min": 1e12}).radio                  # unreachable: delta* = 0, C1 broken
    assert model.delta_opt(q, greedy) == 0.0
    assert model.uplink_rate(q, 0.0, greedy) < greedy.rate_min
    free = SC.replace(**{"radio.rate_min": 0.0}).radio                     # no rate demand: delta* = 1
    assert model.delta_opt(q, free) == 1.0


def test_propulsion_hover_and_minimum_power_speed():
    P = SC.propulsion
    assert model.propulsion_power(0.0, P) == pytest.approx(P.p0 + P.p1, abs=1e-9)
    assert model.propulsion_power(0.0, P) == pytest.approx(168.4842, abs=1e-4)
    res = minimize_scalar(lambda v: model.propulsion_power(v * v, P), bounds=(0, 40), method="bounded",
                          options={"xatol": 1e-8})
    grid = np.linspace(0, 40, 400_001)
    v_grid = grid[np.argmin(model.propulsion_power(grid ** 2, P))]
    assert res.x == pytest.approx(v_grid, abs=1e-3)
    # Zeng et al. (2019), Fig. 3: the maximum-endurance (minimum-power) speed of this model is ~10.2 m/s
    assert res.x == pytest.approx(10.2, abs=0.05)
    assert model.propulsion_power(res.x ** 2, P) < P.p0 + P.p1


def test_propulsion_gradient_is_finite_at_hover():
    """The NLP starts from hovering plans, so d P / d v2 must exist at v2 = 0."""
    v2 = ca.SX.sym("v2")
    g = ca.Function("g", [v2], [ca.gradient(model.propulsion_power(v2, SC.propulsion), v2)])
    assert np.isfinite(float(g(0.0)))


@pytest.mark.parametrize("n", [1, 3, 50])
def test_a_stack_of_muavs_gives_the_numbers_of_one_muav_at_a_time(n):
    """The closed loop evaluates a swarm as an (N, 3) stack; it must reproduce the per-vector formula bit for bit
    (RHAO's plans are chaotic in the last bit, tests/test_rhao_reference.py)."""
    rng = np.random.default_rng(n)
    for _ in range(200):
        qs = np.column_stack([rng.uniform(-2000, 2000, (n, 2)), np.full(n, 100.0)]) * rng.uniform(0.01, 2)
        xi = np.append(rng.uniform(-500, 500, 2), rng.uniform(0, 80))
        deltas = rng.uniform(0, 1, n)
        assert np.array_equal(model.delta_opt(qs, R), [model.delta_opt(q, R) for q in qs])
        assert np.array_equal(model.sumsq(qs - xi), [model.sumsq(q - xi) for q in qs])
        one_by_one = np.zeros((6, 6))
        for q, d in zip(qs, deltas, strict=True):
            one_by_one = one_by_one + model.fim_single(q, xi, d, R)
        assert np.array_equal(model.measurement_fim(qs, xi, deltas, R), one_by_one)
        assert np.array_equal(model.measurement_fim(list(qs), xi, list(deltas), R), one_by_one)
        d2 = model.sumsq(qs - xi)
        assert np.array_equal(model.power(d2, 3), [model.power(x, 3) for x in d2])
    assert isinstance(model.sumsq(qs[0]), float) and isinstance(model.delta_opt(qs[0], R), float)


def test_measurement_fim_closed_form_and_shape_errors():
    """sum_n delta_n P/(kappa d_n^6) e_n e_n^T in the position block, written out by hand."""
    qs = np.array([[0.0, 0.0, 100.0], [300.0, -40.0, 100.0]])
    xi, deltas = np.array([100.0, 50.0, 40.0]), np.array([0.3, 0.9])
    want = np.zeros((6, 6))
    for q, d in zip(qs, deltas, strict=True):
        e = q - xi
        want[:3, :3] += d * R.p_tx / (R.kappa_s * np.sum(e * e) ** 3) * np.outer(e, e)
    np.testing.assert_allclose(model.measurement_fim(qs, xi, deltas, R), want, rtol=1e-13, atol=0)
    with pytest.raises(ValueError, match="allowed"):
        model.measurement_fim(qs, xi, deltas[:1], R)
    with pytest.raises(ValueError, match="allowed"):
        model.measurement_fim(np.zeros((0, 3)), xi, np.zeros(0), R)


def test_measurement_fim_goes_symbolic_when_only_the_splits_are_symbols():
    """Numeric positions and target with symbolic time splits (the NLP's delta variables) give a CasADi
    expression equal to the closed form at the splits' values; mismatched lengths are refused on both paths,
    with the allowed shapes in the message."""
    qs = [np.array([0.0, 0.0, 100.0]), np.array([300.0, -40.0, 100.0])]
    xi = np.array([100.0, 50.0, 40.0])
    d = ca.SX.sym("d", 2)
    expr = model.measurement_fim(qs, xi, [d[0], d[1]], R)
    assert isinstance(expr, ca.SX)
    value = np.array(ca.Function("f", [d], [expr])([0.3, 0.9]))
    np.testing.assert_allclose(value, model.measurement_fim(np.array(qs), xi, np.array([0.3, 0.9]), R),
                               rtol=1e-13, atol=0)
    with pytest.raises(ValueError):
        model.measurement_fim([ca.DM(q) for q in qs], xi, [d[0], d[1], d[0]], R)
    with pytest.raises(ValueError, match=r"allowed \(N, 3\) and \(N,\), N >= 1$"):
        model.measurement_fim([], xi, [], R)                                   # no MUAV, as lists
    with pytest.raises(ValueError, match=r"^measurement_fim: positions of shape \(2, 3\) with splits of shape \(1,\): "
                                           r"allowed \(N, 3\) and \(N,\), N >= 1$"):
        model.measurement_fim(np.array(qs), xi, np.array([0.3]), R)
