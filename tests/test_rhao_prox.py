"""rhao-prox: Block 2 as a majorisation-minimisation with a proximal term (the paper's remark made true)."""

import numpy as np
import pytest

from ocp import Scenario, draw_realisation, evaluate, model
from rhao import RHAO, make_policy, simulate
from rhao.blocks import delta_star
from rhao.prox import K1, K2, lipschitz_bound

SC = Scenario()
SHORT = SC.replace(horizon=20)
F, Q, _ = model.dynamics(SC)


def _g(e):
    return np.outer(e, e) / np.dot(e, e) ** 3


@pytest.fixture(scope="module")
def loops():
    out = {}
    for name in ("rhao-prox", "rhao-prox-bound"):
        policy = make_policy(name, SHORT)
        out[name] = [simulate(SHORT, draw_realisation(SHORT, 0, run), policy) for run in range(3)]
    return out


def test_the_direction_constants_of_the_bound():
    """K1 and K2 bound ||D G[v]||_F r^5 and ||D^2 G[v, v]||_F r^6 over all unit directions (finite differences),
    and are attained along e itself (c = 1)."""
    rng = np.random.default_rng(1)
    h = 1e-4
    for _ in range(200):
        e = rng.standard_normal(3) * rng.uniform(0.5, 3)
        v = rng.standard_normal(3)
        v /= np.linalg.norm(v)
        r = np.linalg.norm(e)
        d1 = (_g(e + h * v) - _g(e - h * v)) / (2 * h)
        d2 = (_g(e + h * v) - 2 * _g(e) + _g(e - h * v)) / h ** 2
        c = np.dot(e, v) / r
        assert np.isclose(np.linalg.norm(d1) * r ** 5, np.sqrt(14 * c ** 2 + 2), rtol=1e-5)
        assert np.isclose(np.linalg.norm(d2) * r ** 6, np.sqrt((26 * c ** 2 - 6) ** 2 + 200 * c ** 2 * (1 - c ** 2)
                                                                 + 4 * (1 - c ** 2) ** 2), rtol=1e-4)
        assert np.linalg.norm(d1) * r ** 5 <= K1 + 1e-6 and np.linalg.norm(d2) * r ** 6 <= K2 + 1e-4
    e = np.array([1.0, 2.0, 2.0])
    v = e / 3
    assert np.isclose(np.linalg.norm((_g(e + h * v) - 2 * _g(e) + _g(e - h * v)) / h ** 2) * 3 ** 6, K2, rtol=1e-4)


def test_the_lipschitz_bound_dominates_the_curvature_in_the_speed_balls(loops):
    """At states of the closed loop, the second derivative of rho_t (delta fixed) along random horizontal
    directions at random points of the speed balls never exceeds L."""
    rng = np.random.default_rng(2)
    tr = loops["rhao-prox"][0]
    reach = SC.fleet.v_max_muav * SC.tau
    for t in (1, 2, 5, 12, 20):
        jp = np.linalg.inv(F @ tr.covariances[t - 1] @ F.T + Q)
        xi = (F @ tr.estimates[t - 1])[:3]
        start = tr.plan.muav[t - 1]
        d = delta_star(start, SC)
        L = lipschitz_bound(jp, xi, start, d, SC)

        def rho(q, jp=jp, xi=xi, d=d):
            return np.trace(np.linalg.inv(jp + model.measurement_fim(list(q), xi, list(d), SC.radio)))
        for _ in range(100):
            q = start.copy()
            ang, rad = rng.uniform(0, 2 * np.pi, 3), reach * np.sqrt(rng.uniform(0, 0.99, 3))
            q[:, 0] += rad * np.cos(ang)
            q[:, 1] += rad * np.sin(ang)
            u = np.zeros_like(q)
            u[:, :2] = rng.standard_normal((3, 2))
            u /= np.linalg.norm(u)
            h = 0.05
            curvature = (rho(q + h * u) - 2 * rho(q) + rho(q - h * u)) / h ** 2
            assert curvature <= L, (t, curvature, L)


@pytest.mark.parametrize("name", ["rhao-prox", "rhao-prox-bound"])
def test_rho_never_increases_and_the_surrogate_majorises(loops, name):
    """Every accepted SCA step: rho_t(q^(l+1)) <= surrogate(q^(l+1)) <= rho_t(q^(l)) (fixed delta), so the
    path is non-increasing; the returned rho_t (delta* at the new positions) is within 1e-3 of it."""
    for tr in loops[name]:
        for log in tr.plan.info.slots:
            rho = np.asarray(log["rho_path"])
            assert np.all(np.diff(rho) <= 1e-12 * rho[:-1]), (log["slot"], rho)
            assert log["monotone"]
            assert abs(log["rho_returned"] / rho[-1] - 1) < 1e-3
            steps = np.asarray(log["steps"])
            assert len(steps) == log["sca_iterations"] and len(rho) == 1 + np.count_nonzero(steps)
            if name == "rhao-prox-bound":
                assert np.all(steps == 1) and log["weight"] == log["lipschitz"]
            else:
                assert 0 < log["weight"] <= log["lipschitz"]


def test_the_surrogate_values_bracket_rho():
    """Direct check of the majorisation chain on the SCA result itself (not only the logged rho)."""
    from rhao.prox import ProximalSOCP, sca_proximal
    tr = simulate(SHORT, draw_realisation(SHORT, 0, 1), "rhao-mm")
    socp = ProximalSOCP(SHORT)
    for t in (1, 3, 8, 15):
        jp = np.linalg.inv(F @ tr.covariances[t - 1] @ F.T + Q)
        xi = (F @ tr.estimates[t - 1])[:3]
        for backtrack in (False, True):
            res, *_ = sca_proximal(socp, jp, xi, tr.plan.muav[t - 1], SHORT, 1e-4, 30, backtrack)
            rho, sur = np.asarray(res.rho_path), np.asarray(res.surrogate_path)
            assert np.all(rho[1:] <= sur[1:] + 1e-12) and np.all(sur[1:] <= rho[:-1] + 1e-12)
            assert res.status in ("optimal", "max_iter")


def test_rhao_prox_is_rhao_with_another_block_2_and_stays_feasible(loops):
    assert isinstance(make_policy("rhao-prox", SC), RHAO)
    for tr, run in zip(loops["rhao-prox"], range(3), strict=True):
        r = draw_realisation(SHORT, 0, run)
        assert evaluate(tr.plan, r.target_positions, SHORT).feasible
