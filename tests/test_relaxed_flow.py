"""`OCPOptions.relaxed_flow = "linear"`: the flow fraction w = a p as the variable (relaxed mode) admits
exactly the plans of the product form at every binary admission, and differs only at fractional ones."""

import numpy as np
import pytest

from ocp import Scenario, evaluate, plan_vector
from ocp.evaluate import InitialState
from ocp.plan import Plan
from ocp.transcription import OCPOptions
from ocp.whole_horizon import WholeHorizonOCP

T = 4


@pytest.fixture(scope="module")
def pair():
    sc = Scenario().replace(horizon=T)
    return sc, (WholeHorizonOCP(sc, T, "relaxed", OCPOptions()),
                WholeHorizonOCP(sc, T, "relaxed", OCPOptions(relaxed_flow="linear")))


def _params(ocp, path):
    nlp = ocp.nlp
    return nlp.parameters(path, None, nlp.scale, plan_vector.slot_zero(nlp, InitialState.default(nlp.sc)))


def _random_plan(sc, rng, binary: bool) -> Plan:
    plan = Plan.empty("sample", sc, T)
    plan.muav[1:, :, :2] = sc.muav_initial[None, :, :2] + rng.uniform(-60, 60, (T, sc.n, 2))
    plan.cuav[1:, :, :2] = sc.cuav_initial[None, :, :2] + rng.uniform(-60, 60, (T, sc.m, 2))
    plan.delta[1:] = rng.uniform(0.5, 1.0, (T, sc.n))
    a = rng.integers(0, 2, (T, sc.n, sc.m)).astype(float) if binary else rng.uniform(0, 1, (T, sc.n, sc.m))
    plan.admission[1:] = a
    plan.wpt_power[1:] = rng.uniform(0, 1, a.shape) * a * sc.energy.p_wpt_max        # C5a: p <= a P^max
    return plan


def test_every_binary_plan_has_the_same_constraint_values_in_both_forms(pair):
    sc, (product, linear) = pair
    rng = np.random.default_rng(7)
    path = np.tile(sc.target_initial_state[:3], (T + 1, 1))
    for _ in range(40):
        plan = _random_plan(sc, rng, binary=True)
        values = []
        for ocp in (product, linear):
            x = plan_vector.initial_guess(ocp.nlp, plan, path)
            p = _params(ocp, path)
            f, g = (np.asarray(v).ravel() for v in ocp.solver().merit(x, p))
            values.append((f, g, ocp.solver().objective(x, p)))
            back = plan_vector.plan_of(ocp.nlp, x, None, "back")
            np.testing.assert_array_equal(back.admission, plan.admission)
            np.testing.assert_allclose(back.wpt_power[1:], plan.wpt_power[1:], rtol=1e-15, atol=0)
        (f0, g0, o0), (f1, g1, o1) = values
        np.testing.assert_array_equal(g0, g1)          # bit for bit: every constraint row, so the same feasible set
        assert float(o0) == float(o1) and f0[0] == f1[0]
        assert np.array_equal(product.nlp.kinds, linear.nlp.kinds) and np.array_equal(product.nlp.ubg, linear.nlp.ubg)


def test_a_fractional_admission_is_where_the_forms_differ(pair):
    sc, (product, linear) = pair
    plan = Plan.empty("frac", sc, T)
    plan.muav[1:], plan.cuav[1:] = sc.muav_initial, sc.cuav_initial
    plan.delta[1:] = 0.9
    path = np.tile(sc.target_initial_state[:3], (T + 1, 1))
    x = plan_vector.initial_guess(linear.nlp, plan, path)
    w = linear.nlp.layout.get(x, "p").reshape(T, sc.n, sc.m)
    a = linear.nlp.layout.get(x, "a").reshape(T, sc.n, sc.m)
    a[:], w[:] = 0.5, 0.4                                   # a^2 = 0.25 < w <= a: the linear form only
    linear.nlp.layout.put(x, "p", w)
    linear.nlp.layout.put(x, "a", a)
    g = np.asarray(linear.solver().merit(x, _params(linear, path))[1]).ravel()
    assert np.all(g[linear.nlp.kinds == "C5a"] <= 0)         # admitted by the linear form ...
    back = plan_vector.plan_of(linear.nlp, x, None, "back")
    np.testing.assert_allclose(back.wpt_power[1:] / sc.energy.p_wpt_max, 0.8)      # p = w / a, flow a p = w
    m = evaluate(back, path, sc)
    assert m.residuals["C5a"][1:].max() > 0.25              # ... and its plan breaks C5a (p = 0.8 > a = 0.5)
    assert m.residuals["C4a"][1:].max() > 0                  # where C4a is broken anyway


def test_an_unknown_flow_form_is_refused():
    with pytest.raises(ValueError, match="relaxed_flow"):
        WholeHorizonOCP(Scenario(), 2, "relaxed", OCPOptions(relaxed_flow="cubic"))
