"""The pieces of the whole-horizon transcription (`ocp.transcription`, `ocp.plan_vector`, `ocp.whole_horizon`),
on tiny horizons (T = 2-3): the lifted recursion's algebra, the target paths, the decision-vector layout and
bounds, the plan <-> vector round trip, and the NLP's objective and every constraint row at a known plan
against the evaluator and hand formulas."""

import dataclasses
import os

import casadi as ca
import numpy as np
import pytest

from ocp import Scenario, draw_realisation, evaluate, model, plan_vector, static_plan, transcription, whole_horizon
from ocp.evaluate import InitialState, pcrb_trajectory
from ocp.reference import pursuit_plan
from ocp.transcription import (
    ENERGY,
    LENGTH,
    Layout,
    OCPOptions,
    admission_fractionality,
    from_tril,
    positive,
    posterior_residual,
    predict_covariance,
    prior_mean_path,
    target_path,
)
from ocp.whole_horizon import OCPSolution, WholeHorizonOCP, _same_state, _slot_records, worst_residual

NOCACHE = OCPOptions()


def _random_spd(rng, n=6, scale=1.0):
    a = rng.standard_normal((n, n))
    return scale * (a @ a.T + n * np.eye(n))


# ---------------------------------------------------------------------------------------------
# The lifted recursion's algebra
# ---------------------------------------------------------------------------------------------

def test_predict_covariance_by_hand():
    """Per axis, F = [[1, tau], [0, 1]] on (position, velocity): F diag(p, v) F^T = [[p + tau^2 v, tau v],
    [tau v, v]]; plus Q."""
    tau = 2.0
    F = model.transition_matrix(tau)
    P = np.diag([4.0, 5.0, 6.0, 1.0, 2.0, 3.0])
    Q = np.arange(36.0).reshape(6, 6)
    expect = np.zeros((6, 6))
    for k in range(3):
        p, v = P[k, k], P[k + 3, k + 3]
        expect[k, k], expect[k, k + 3], expect[k + 3, k], expect[k + 3, k + 3] = p + tau ** 2 * v, tau * v, tau * v, v
    np.testing.assert_allclose(predict_covariance(P, F, Q), expect + Q, rtol=1e-15)


def test_posterior_residual_is_its_formula_and_vanishes_only_at_the_posterior():
    rng = np.random.default_rng(4)
    Pp, J = _random_spd(rng), _random_spd(rng, scale=0.1)
    P = _random_spd(rng)
    expect = P + (Pp @ J @ P + P @ J @ Pp) / 2 - Pp
    np.testing.assert_allclose(posterior_residual(P, Pp, J), expect, rtol=1e-12, atol=1e-12)
    assert np.abs(expect - expect.T).max() <= 1e-9                           # symmetric for symmetric inputs
    post = np.linalg.inv(np.linalg.inv(Pp) + J)
    assert np.abs(posterior_residual(post, Pp, J)).max() <= 1e-10 * np.abs(Pp).max()
    # no measurement: the posterior is the prediction; residual P - Pp otherwise
    np.testing.assert_allclose(posterior_residual(P, Pp, np.zeros((6, 6))), P - Pp, rtol=1e-15)


@pytest.mark.parametrize("symmetric", [False, True])
def testfrom_tril_places_the_entries_in_numpys_tril_order(symmetric):
    v = ca.DM(np.arange(1.0, 22.0))
    m = np.array(from_tril(v, symmetric))
    expect = np.zeros((6, 6))
    expect[np.tril_indices(6)] = np.arange(1.0, 22.0)
    if symmetric:
        expect = expect + np.tril(expect, -1).T
    np.testing.assert_array_equal(m, expect)
    assert m.shape == (6, 6)
    assert m[1, 0] == 2.0 and m[5, 5] == 21.0 and m[5, 0] == 16.0


# ---------------------------------------------------------------------------------------------
# Target paths
# ---------------------------------------------------------------------------------------------

def test_prior_mean_path_moves_at_the_initial_velocity():
    sc = Scenario().replace(tau=2.0)
    state0 = np.array([1.0, 2.0, 3.0, 0.5, -1.0, 0.25])
    path = prior_mean_path(sc, state0, 4)
    t = 2.0 * np.arange(5)[:, None]
    np.testing.assert_allclose(path, state0[:3] + t * state0[3:], rtol=1e-15)
    assert prior_mean_path(sc, state0, 0).shape == (1, 3)


def test_target_path_clairvoyant_is_the_truth_and_nominal_the_prior_mean():
    sc = Scenario().replace(horizon=5)
    real = draw_realisation(sc, 0, 2)
    clair = target_path(sc, real)
    np.testing.assert_array_equal(clair, real.target_positions[:6])
    clair[0] = 0.0                                                             # a copy
    assert np.all(real.target_positions[0] != 0.0)
    np.testing.assert_array_equal(target_path(sc, real, "clairvoyant", 3), real.target_positions[:4])
    nominal = target_path(sc, real, "nominal", 3)
    start = sc.target_initial_state + real.prior_error
    np.testing.assert_allclose(nominal, start[:3] + sc.tau * np.arange(4)[:, None] * start[3:], rtol=1e-13)
    assert target_path(sc, real, "nominal").shape == (6, 3)
    with pytest.raises(ValueError, match="^information = 'oracle': allowed one of clairvoyant, nominal$"):
        target_path(sc, real, "oracle")


# ---------------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------------

def test_admission_fractionality_by_hand():
    a = np.zeros((3, 1, 2))
    a[0] = 0.5                                                                  # slot 0 is ignored
    a[1] = [[0.3, 1.0]]
    a[2] = [[0.9, 1e-6 * 2]]
    frac, count = admission_fractionality(a, 1e-6)
    assert frac == pytest.approx(0.3, abs=1e-15) and count == 3             # 0.3, 0.1 and 2e-6 > tol
    assert admission_fractionality(a, 0.2) == (pytest.approx(0.3, abs=1e-15), 1)
    assert admission_fractionality(np.zeros((3, 2, 0)), 1e-6) == (0.0, 0)     # no CUAVs
    frac, count = admission_fractionality(np.full((3, 1, 1), 1e-6), 1e-6)    # exactly tol: not counted
    assert count == 0 and frac == 1e-6


def test_layout_is_slot_major_with_blocks_in_insertion_order():
    lay = Layout(3, {"a": 2, "b": 1, "c": 3})
    assert lay.size == 18
    np.testing.assert_array_equal(lay.index["a"], [[0, 1], [6, 7], [12, 13]])
    np.testing.assert_array_equal(lay.index["b"], [[2], [8], [14]])
    np.testing.assert_array_equal(lay.index["c"], [[3, 4, 5], [9, 10, 11], [15, 16, 17]])
    x = np.zeros(lay.size)
    lay.put(x, "c", np.arange(9.0))
    np.testing.assert_array_equal(lay.get(x, "c"), np.arange(9.0).reshape(3, 3))
    np.testing.assert_array_equal(x[[3, 4, 5, 9]], [0, 1, 2, 3])
    assert not lay.get(x, "a").any() and lay.get(x, "b").shape == (3, 1)


def testworst_residual_takes_the_largest_violation_of_any_bound():
    lbx, ubx, lbg, ubg = np.array([0.0, -1.0]), np.array([1.0, 1.0]), np.array([0.0]), np.array([2.0])
    assert worst_residual(np.array([0.5, 0.0]), np.array([1.0]), lbx, ubx, lbg, ubg) == 0.0
    assert worst_residual(np.array([-0.25, 0.0]), np.array([1.0]), lbx, ubx, lbg, ubg) == 0.25
    assert worst_residual(np.array([0.5, 1.5]), np.array([1.0]), lbx, ubx, lbg, ubg) == 0.5
    assert worst_residual(np.array([0.5, 0.0]), np.array([-0.75]), lbx, ubx, lbg, ubg) == 0.75
    assert worst_residual(np.array([0.5, 0.0]), np.array([3.0]), lbx, ubx, lbg, ubg) == 1.0
    assert worst_residual(np.array([2.0, -3.0]), np.array([2.5]), lbx, ubx, lbg, ubg) == 2.0
    assert worst_residual(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)) == 0.0


def test_positive_falls_back_to_the_unit_only_at_zero():
    assert positive(3.0, 100.0) == 3.0 and positive(0.0, 100.0) == 100.0 and positive(1e-300, 7.0) == 1e-300


def test_same_state_compares_every_field():
    sc = Scenario()
    a = InitialState.default(sc)
    assert _same_state(a, InitialState.default(sc))
    for field in ("muav", "cuav", "muav_battery", "cuav_battery", "covariance"):
        value = np.array(getattr(a, field), dtype=float)
        value.flat[0] += 1.0
        assert not _same_state(a, dataclasses.replace(a, **{field: value})), field


def test_slot_records_give_each_slots_rho_and_worst_constraint():
    sc = Scenario().replace(horizon=3, **{"fleet.n_muav": 1, "fleet.n_cuav": 1})
    plan = static_plan(sc, 3)
    plan.muav[2:, 0, 0] += 30.0                                                 # slot 2: a 30 m step (C6a)
    plan.delta[3, 0] = -0.25                                                    # slot 3: C8 broken by 0.25
    m = evaluate(plan, np.tile(sc.target.initial_position, (4, 1)), sc)
    records = _slot_records(m)
    assert [r["slot"] for r in records] == [1, 2, 3]
    assert [r["rho"] for r in records] == [float(v) for v in m.rho[1:]]
    assert records[1]["worst_constraint"] == "C6a" and records[1]["worst_residual"] == pytest.approx(0.2)
    assert records[2]["worst_constraint"] == "C8" and records[2]["worst_residual"] == pytest.approx(0.25)
    for r in records:
        t = r["slot"]
        values = {c: v[t] for c, v in m.residuals.items() if not np.isnan(v[t])}
        assert r["worst_residual"] == max(values.values())


def test_solution_feasibility_reads_the_evaluated_residuals():
    sc = Scenario().replace(horizon=2, **{"fleet.n_muav": 1, "fleet.n_cuav": 1})
    plan = static_plan(sc, 2)
    plan.delta[2, 0] = -2e-6                                                    # C8 broken by 2e-6
    m = evaluate(plan, np.tile(sc.target.initial_position, (3, 1)), sc)
    sol = OCPSolution(plan=plan, metrics=m, objective=0.0, success=True, max_fractional=0.0, n_fractional=0)
    assert sol.worst_violation() == ("C8", pytest.approx(2e-6))
    assert not sol.feasible() and sol.feasible(ignore=("C8",))
    m.fault = "rho is not finite"
    assert not sol.feasible(ignore=("C8",))
    plan.delta[2, 0] = -1e-6                                                    # exactly at the tolerance: holds
    sol.metrics = evaluate(plan, np.tile(sc.target.initial_position, (3, 1)), sc)
    assert sol.worst_violation() == ("C8", 1e-6) and sol.feasible()


# ---------------------------------------------------------------------------------------------
# A built NLP: sizes, bounds, the round trip and every constraint row at a known plan
# ---------------------------------------------------------------------------------------------

SC = Scenario().replace(horizon=3, **{"fleet.n_muav": 2, "fleet.n_cuav": 2,
                                      "fleet.cuav_initial_xy": [[330.0, 150.0], [476.0, 476.0]]})
T = 3


def _ocp(mode, flow="product"):
    return WholeHorizonOCP(SC, T, mode, dataclasses.replace(NOCACHE, relaxed_flow=flow))


def _charging_plan(sc=SC, horizon=T, fractional=False):
    """A moving plan in which CUAV 0 flies next to MUAV 1 and charges it from slot 2 (fractionally if asked)."""
    truth = np.asarray(sc.target.initial_position, float) + np.outer(np.arange(horizon + 1), [5.0, 2.0, 0.0])
    plan = pursuit_plan(sc, truth, horizon, radius=sc.fleet.formation_radius)
    for t in range(1, horizon + 1):
        goal = plan.muav[t, 1, :2] + [30.0, 0.0]
        prev = plan.cuav[t - 1, 0, :2]
        step = goal - prev
        plan.cuav[t, 0, :2] = prev + step * min(1.0, 20.0 / np.linalg.norm(step))
        plan.cuav[t, 1, :2] = plan.cuav[t - 1, 1, :2] + [3.0, -4.0]
    a = 0.6 if fractional else 1.0
    plan.admission[2:, 1, 0] = a
    plan.wpt_power[2:, 1, 0] = 250.0
    if fractional:
        plan.admission[3, 0, 1], plan.wpt_power[3, 0, 1] = 0.3, 100.0
    return plan, truth


def _params(ocp, path, admission=None, initial=None):
    """The NLP's parameters of a solve on `path` with the nominal scale from `initial` (default the scenario's)."""
    nlp = ocp.nlp
    initial = InitialState.default(nlp.sc) if initial is None else initial
    return nlp.parameters(path, admission, nlp.scale, plan_vector.slot_zero(nlp, initial))


def _rows(ocp, x, p, admission=None):
    """(objective, f, g, kinds of g) of the solver of `admission`'s rows at (x, p)."""
    solver = ocp.solver(admission)
    f, g = (np.asarray(v).ravel() for v in solver.merit(x, p))
    return float(solver.objective(x, p)), f, g, ocp.nlp.kinds[solver.rows]


def test_wrong_mode_or_flow_is_refused():
    with pytest.raises(ValueError, match="^mode = 'both': allowed one of relaxed, fixed$"):
        WholeHorizonOCP(SC, T, "both", NOCACHE)
    with pytest.raises(ValueError, match="^OCPOptions.relaxed_flow = 'cubic': allowed one of product, linear$"):
        dataclasses.replace(NOCACHE, relaxed_flow="cubic")              # refused as it is built


def test_sizes_and_bounds_of_the_decision_vector():
    fixed, relaxed = _ocp("fixed"), _ocp("relaxed")
    assert fixed.horizon == T and fixed.mode == "fixed"
    assert list(fixed.nlp.layout.index) == ["q", "u", "delta", "p", "bm", "bc", "cov"]
    assert list(relaxed.nlp.layout.index) == ["q", "u", "delta", "p", "a", "bm", "bc", "cov"]
    per_slot = {"q": 4, "u": 4, "delta": 2, "p": 4, "a": 4, "bm": 2, "bc": 2, "cov": 21}
    for ocp in (fixed, relaxed):
        for name, idx in ocp.nlp.layout.index.items():
            assert idx.shape == (T, per_slot[name]), name
        assert ocp.nlp.layout.size == T * sum(per_slot[n] for n in ocp.nlp.layout.index)
    e = SC.energy
    lbx, ubx = relaxed.nlp.lbx, relaxed.nlp.ubx
    lay = relaxed.nlp.layout
    for name, lo, hi in (("delta", 0, 1), ("p", 0, 1), ("a", 0, 1), ("bm", 0, e.muav_battery_max / 1e3),
                         ("bc", 0, e.cuav_battery_max / 1e3), ("q", -np.inf, np.inf), ("u", -np.inf, np.inf)):
        assert np.all(lbx[lay.index[name]] == lo) and np.all(ubx[lay.index[name]] == hi), name
    cov_lo = lbx[lay.index["cov"]]
    diagonal = np.tril_indices(6)[0] == np.tril_indices(6)[1]
    assert np.all(cov_lo[:, diagonal] == 0.0) and np.all(cov_lo[:, ~diagonal] == -np.inf)
    assert np.all(ubx[lay.index["cov"]] == np.inf)
    assert ENERGY == 1e3 and LENGTH == 100.0


@pytest.mark.parametrize("key", [("fixed", "product"), ("relaxed", "product"), ("relaxed", "linear")])
def test_a_plan_survives_the_round_trip_through_the_decision_vector(key):
    ocp = _ocp(*key)
    plan, truth = _charging_plan(fractional=key[0] == "relaxed")
    x = plan_vector.initial_guess(ocp.nlp, plan, truth)
    lay = ocp.nlp.layout
    np.testing.assert_allclose(lay.get(x, "q"), plan.muav[1:, :, :2].reshape(T, -1) / LENGTH, rtol=1e-15)
    np.testing.assert_allclose(lay.get(x, "bm") * ENERGY, evaluate(plan, truth, SC).muav_battery[1:], rtol=1e-12)
    np.testing.assert_allclose(lay.get(x, "bc") * ENERGY, evaluate(plan, truth, SC).cuav_battery[1:], rtol=1e-12)
    power = (plan.wpt_power[1:] / SC.energy.p_wpt_max).reshape(T, -1)
    flow = (plan.wpt_power[1:] * plan.admission[1:] / SC.energy.p_wpt_max).reshape(T, -1)
    np.testing.assert_allclose(lay.get(x, "p"), flow if key[1] == "linear" else power, rtol=1e-15)
    back = plan_vector.plan_of(ocp.nlp, x, plan.admission if key[0] == "fixed" else None, "back")
    assert back.method == "back"
    for field in ("muav", "cuav", "admission", "wpt_power"):
        np.testing.assert_allclose(getattr(back, field), getattr(plan, field), rtol=1e-14, atol=1e-12, err_msg=field)
    np.testing.assert_allclose(back.delta[1:], plan.delta[1:], rtol=1e-15)
    assert np.all(np.isnan(back.delta[0]))


def test_the_plan_of_a_vector_clips_to_the_bounds_and_snaps_small_admissions():
    ocp = _ocp("relaxed")
    plan, truth = _charging_plan(fractional=True)
    x = plan_vector.initial_guess(ocp.nlp, plan, truth)
    lay = ocp.nlp.layout
    d = lay.get(x, "delta").copy()
    d[0, 0], d[1, 1] = -1e-8, 1 + 1e-8
    lay.put(x, "delta", d)
    a = lay.get(x, "a").copy()
    a[2, 1] = 0.99 * ocp.options.admission_snap                                 # slot 3, pair (0, 1): snapped
    a[1, 2] = 1.5                                                               # clipped to 1
    lay.put(x, "a", a)
    back = plan_vector.plan_of(ocp.nlp, x, None, "clipped")
    assert back.delta[1, 0] == 0.0 and back.delta[2, 1] == 1.0
    assert back.admission[3, 0, 1] == 0.0 and back.wpt_power[3, 0, 1] == 0.0
    assert back.admission[2, 1, 0] == 1.0
    assert np.all(back.wpt_power <= back.admission * SC.energy.p_wpt_max + 1e-12)
    # the linear flow returns p = w / a, and no power where a = 0
    lin = _ocp("relaxed", "linear")
    x = plan_vector.initial_guess(lin.nlp, plan, truth)
    back = plan_vector.plan_of(lin.nlp, x, None, "linear")
    np.testing.assert_allclose(back.wpt_power[3, 0, 1], 100.0, rtol=1e-12)
    assert back.wpt_power[1, 1, 0] == 0.0


def test_the_initial_guess_refuses_another_horizon():
    plan, truth = _charging_plan(horizon=T + 1)
    with pytest.raises(ValueError, match=f"^plan 'pursuit' has horizon {T + 1}, the OCP {T}$"):
        plan_vector.initial_guess(_ocp("fixed").nlp, plan, truth)


@pytest.mark.parametrize("key, drop", [(("fixed", "product"), False), (("fixed", "product"), True),
                                       (("relaxed", "product"), False), (("relaxed", "linear"), False)])
def test_every_constraint_row_at_a_known_plan(key, drop, monkeypatch):
    """At the vector of a plan, the NLP's objective is the evaluator's mean rho, the lifted recursion and the
    batteries hold exactly, and every other row is its hand formula, in slot-major order; in fixed mode the C5b
    rows of pairs the schedule does not admit are unbounded (small NLPs) or left out (large ones, `drop`)."""
    if drop:
        monkeypatch.setattr(transcription, "DROP_UNUSED_ROWS", 0)
    ocp = _ocp(*key)
    relaxed = key[0] == "relaxed"
    plan, truth = _charging_plan(fractional=relaxed)
    path = truth + [0.0, 0.0, 3.0]                                             # the FIM path need not be the truth
    x = plan_vector.initial_guess(ocp.nlp, plan, path)
    adm = None if relaxed else plan.admission
    p = _params(ocp, path, adm)
    m = evaluate(plan, path, SC)
    objective, f, g, kinds = _rows(ocp, x, p, adm)
    assert objective == pytest.approx(m.mean_rho, rel=1e-10)
    e, fl = SC.energy, SC.fleet
    u_steps = np.sum(np.diff(plan.cuav[:, :, :2], axis=0) ** 2, axis=-1)
    tie = ocp.options.cuav_motion_weight * u_steps.sum() / LENGTH ** 2 / T
    if relaxed:
        tie += ocp.options.admission_weight * plan.admission[1:].sum() / T
    assert f[0] == pytest.approx(m.mean_rho + tie, rel=1e-10)
    assert np.abs(g[kinds == "pcrb"]).max() <= 1e-9 and np.sum(kinds == "pcrb") == 21 * T
    assert np.abs(g[kinds == "battery"]).max() <= 1e-9 and np.sum(kinds == "battery") == (SC.n + SC.m) * T
    np.testing.assert_allclose(g[kinds == "C1"], m.rate[1:].ravel() / SC.radio.rate_min, rtol=1e-10)
    steps = np.sum(np.diff(plan.muav, axis=0) ** 2, axis=-1)
    np.testing.assert_allclose(g[kinds == "C6a"], steps.ravel() / (fl.v_max_muav * SC.tau) ** 2, rtol=1e-10)
    np.testing.assert_allclose(g[kinds == "C6b"], u_steps.ravel() / (fl.v_max_cuav * SC.tau) ** 2, rtol=1e-10)
    for kind, pos in (("C7a", plan.muav), ("C7b", plan.cuav)):
        gap2 = np.sum((pos[1:, 0] - pos[1:, 1]) ** 2, axis=-1)
        np.testing.assert_allclose(g[kinds == kind], gap2 / fl.d_safe ** 2, rtol=1e-10)
    link2 = np.sum((plan.muav[1:, :, None] - plan.cuav[1:, None]) ** 2, axis=-1)   # (T, N, M)
    gap = (link2 - e.d_wpt ** 2) / e.d_wpt ** 2
    a = plan.admission[1:]
    if relaxed:
        np.testing.assert_allclose(g[kinds == "C5b"], (a * gap).ravel(), rtol=1e-10, atol=1e-12)
        lhs = (plan.wpt_power[1:] / e.p_wpt_max * (a if key[1] == "linear" else 1.0) - a).ravel()
        np.testing.assert_allclose(g[kinds == "C5a"], lhs, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(g[kinds == "C4b"], a.sum(axis=1).ravel(), rtol=1e-12)
        np.testing.assert_allclose(g[kinds == "C4c"], a.sum(axis=2).ravel(), rtol=1e-12)
    elif drop:                                     # C5b rows of the admitted pairs only
        np.testing.assert_allclose(g[kinds == "C5b"], gap[a > 0], rtol=1e-10)
        assert np.sum(kinds == "C5b") == np.sum(a > 0) > 0
        assert not np.isin(["C4b", "C4c", "C5a"], kinds).any()
        _, _, g_none, kinds_none = _rows(ocp, x, _params(ocp, path, 0 * plan.admission), 0 * plan.admission)
        assert "C5b" not in kinds_none and g_none.size == g.size - np.sum(a > 0)
    else:                                          # every pair's row, unbounded where the pair is not admitted
        np.testing.assert_allclose(g[kinds == "C5b"], gap.ravel(), rtol=1e-10)
        assert not np.isin(["C4b", "C4c", "C5a"], kinds).any()
        upper = ocp.nlp.upper(ocp.solver(adm).rows, adm)
        np.testing.assert_array_equal(upper[kinds == "C5b"], np.where(a.ravel() > 0, 0.0, np.inf))
        assert ocp.solver(0 * adm) is ocp.solver(adm)                   # one row set for every schedule
    # the bounds of each kind
    bounds = {"pcrb": (0, 0), "battery": (0, 0), "C1": (1, np.inf), "C6a": (-np.inf, 1), "C6b": (-np.inf, 1),
              "C7a": (1, np.inf), "C7b": (1, np.inf), "C5b": (-np.inf, ocp.options.c5b_relaxation if relaxed else 0),
              "C5a": (-np.inf, 0), "C4b": (-np.inf, 1), "C4c": (-np.inf, 1)}
    assert set(kinds) == set(bounds) - (set() if relaxed else {"C5a", "C4b", "C4c"})
    solver = ocp.solver(adm)
    for kind, (lo, hi) in bounds.items():
        rows = kinds == kind
        assert np.all(solver.lbg[rows] == lo) and np.all(solver.ubg[rows] == hi), kind
    if not relaxed:                         # the plan meets every row of its schedule; every pair's row it does not
        assert worst_residual(x, g, ocp.nlp.lbx, ocp.nlp.ubx, solver.lbg, ocp.nlp.upper(solver.rows, adm)) <= 1e-9
        every = ocp.nlp.functions(np.arange(ocp.nlp.kinds.size))["nlp"]
        g_all = np.asarray(every(x, p)[1]).ravel()
        assert worst_residual(x, g_all, ocp.nlp.lbx, ocp.nlp.ubx, ocp.nlp.lbg, ocp.nlp.ubg) == pytest.approx(gap.max())


def test_a_broken_plan_shows_in_its_rows():
    """Displacing one MUAV's slot-2 position breaks the lifted recursion at the plan's covariance rows of slot
    2 only if the covariances are not recomputed: here they are, so only the geometric rows move."""
    ocp = _ocp("fixed")
    plan, truth = _charging_plan()
    plan.muav[2, 0, 0] += 40.0
    x = plan_vector.initial_guess(ocp.nlp, plan, truth)
    _, _, g, kinds = _rows(ocp, x, _params(ocp, truth, plan.admission), plan.admission)
    c6a = g[kinds == "C6a"].reshape(T, SC.n)
    assert c6a[1, 0] > 1 and c6a[2, 0] > 1 and c6a[0, 0] <= 1
    assert np.abs(g[kinds == "pcrb"]).max() <= 1e-9


def test_the_nominal_scale_makes_the_formation_covariances_unit_diagonal():
    """D_t is sqrt(diag P_t) of the formation translating with the noise-free target path: at that plan the
    scaled covariances have unit diagonal (Cholesky rows of unit norm); the warm-start scale is the plan's own."""
    sc = Scenario().replace(horizon=3, **{"fleet.n_muav": 2, "fleet.n_cuav": 1})
    path = prior_mean_path(sc, sc.target_initial_state, 3)
    plan = static_plan(sc, 3)
    plan.muav[:, :, :2] = sc.muav_initial[None, :, :2] + (path[:, None, :2] - path[0, :2])
    plan.delta[1:] = [[float(model.delta_opt(q, sc.radio)) for q in row] for row in plan.muav[1:]]
    for cholesky in (True, False):
        ocp = WholeHorizonOCP(sc, 3, "fixed", dataclasses.replace(NOCACHE, cholesky=cholesky))
        cov = np.linalg.inv(pcrb_trajectory(sc, plan.muav, plan.delta, path))[1:]
        np.testing.assert_allclose(plan_vector.covariance_scale(ocp.nlp, plan, path),
                                   np.sqrt(np.einsum("tii->ti", cov)), rtol=1e-12)
        x = plan_vector.initial_guess(ocp.nlp, plan, path)
        v = ocp.nlp.layout.get(x, "cov")
        full = np.zeros((3, 6, 6))
        full[:, np.tril_indices(6)[0], np.tril_indices(6)[1]] = v
        scaled = full @ np.swapaxes(full, 1, 2) if cholesky else full + np.swapaxes(np.tril(full, -1), 1, 2)
        np.testing.assert_allclose(np.einsum("tii->ti", scaled), 1.0, rtol=1e-10)
    warm = WholeHorizonOCP(sc, 3, "fixed", dataclasses.replace(NOCACHE, cov_scale="warm-start"))
    other = static_plan(sc, 3)
    cov = np.linalg.inv(pcrb_trajectory(sc, other.muav, other.delta, path))[1:]
    warm_scale = plan_vector.covariance_scale(warm.nlp, other, path)
    np.testing.assert_allclose(warm_scale, np.sqrt(np.einsum("tii->ti", cov)), rtol=1e-12)
    assert not np.allclose(plan_vector.covariance_scale(ocp.nlp, other, path), warm_scale)


# ---------------------------------------------------------------------------------------------
# Tiny solves
# ---------------------------------------------------------------------------------------------

SC1 = Scenario().replace(horizon=2, **{"fleet.n_muav": 1, "fleet.n_cuav": 1})


def test_a_tiny_solve_is_scored_by_the_evaluator_and_beats_its_start():
    truth = draw_realisation(SC1, 0, 0).target_positions[:3]
    ocp = WholeHorizonOCP(SC1, 2, "fixed", NOCACHE)
    start = static_plan(SC1, 2)
    sol = ocp.solve(start, truth, admission=np.zeros((3, 1, 1)))
    assert sol.success and sol.feasible() and sol.plan.info.status == "Solve_Succeeded"
    assert sol.plan.method == "ocp-fixed"
    assert sol.objective == pytest.approx(sol.metrics.mean_rho, rel=1e-8)
    assert sol.metrics.mean_rho == evaluate(sol.plan, truth, SC1).mean_rho
    assert sol.metrics.mean_rho < evaluate(start, truth, SC1).mean_rho * (1 - 1e-3)
    assert sol.plan.info.iterations == sum(r["iterations"] for r in ocp.trace) > 0
    assert [r["slot"] for r in sol.plan.info.slots] == [1, 2]
    lam_x, lam_g = sol.duals
    assert lam_x.shape == (ocp.nlp.layout.size,) and lam_g.shape == ocp.solver(np.zeros((3, 1, 1))).lbg.shape
    assert (sol.max_fractional, sol.n_fractional) == (0.0, 0)
    # C1 is tight at the optimum of a one-MUAV plan: delta = delta*
    star = [float(model.delta_opt(q, SC1.radio)) for q in sol.plan.muav[1:, 0]]
    np.testing.assert_allclose(sol.plan.delta[1:, 0], star, atol=1e-6)


def test_a_fixed_solve_checks_its_schedule_and_its_duals(monkeypatch):
    monkeypatch.setattr(transcription, "DROP_UNUSED_ROWS", 0)          # rows per schedule, as on a large NLP
    truth = draw_realisation(SC1, 0, 0).target_positions[:3]
    ocp = WholeHorizonOCP(SC1, 2, "fixed", NOCACHE)
    start = static_plan(SC1, 2)
    for bad in (np.zeros((2, 1, 1)), np.full((3, 1, 1), 1.5), np.full((3, 1, 1), -0.5)):
        with pytest.raises(ValueError, match=r"^admission must have shape \(3, 1, 1\) with entries in \[0, 1\]$"):
            ocp.solve(start, truth, admission=bad)
    sol = ocp.solve(start, truth, admission=np.zeros((3, 1, 1)), initial=InitialState.default(SC1))
    assert sol.success
    # multipliers of another schedule's rows do not fit
    with pytest.raises(ValueError, match="^duals must be"):
        ocp.solve(start, truth, admission=np.ones((3, 1, 1)), duals=sol.duals)
    again = ocp.solve(sol.plan, truth, admission=np.zeros((3, 1, 1)), duals=sol.duals)
    assert again.success and again.objective == pytest.approx(sol.objective, rel=1e-8)


def test_a_solve_starts_from_the_given_state():
    truth = draw_realisation(SC1, 0, 0).target_positions[:3]
    ocp = WholeHorizonOCP(SC1, 2, "fixed", NOCACHE)
    d = InitialState.default(SC1)
    moved = dataclasses.replace(d, muav=d.muav + [10.0, -5.0, 0.0], muav_battery=d.muav_battery - 2000.0,
                                covariance=d.covariance * 0.5)
    start = static_plan(SC1, 2)
    start.muav[:] = moved.muav
    sol = ocp.solve(start, truth, admission=np.zeros((3, 1, 1)), initial=moved)
    assert sol.success and sol.feasible()
    np.testing.assert_array_equal(sol.plan.muav[0], moved.muav)
    m = evaluate(sol.plan, truth, SC1, initial=moved)
    assert sol.metrics.mean_rho == m.mean_rho and sol.objective == pytest.approx(m.mean_rho, rel=1e-8)
    assert m.muav_battery[0] == d.muav_battery[0] - 2000.0
    x0 = plan_vector.slot_zero(ocp.nlp, moved)            # slot 0's block: q, u, delta, p, bm, bc, cov
    np.testing.assert_array_equal(x0[:6], np.concatenate([moved.muav[0, :2] / LENGTH, moved.cuav[0, :2] / LENGTH,
                                                          [0.0, 0.0]]))
    np.testing.assert_array_equal(x0[6:8], [moved.muav_battery[0] / ENERGY, moved.cuav_battery[0] / ENERGY])
    chol = np.zeros((6, 6))
    chol[np.tril_indices(6)] = x0[8:]
    np.testing.assert_allclose(chol @ chol.T, moved.covariance, rtol=1e-14)
    shapes = r"^initial state: positions must be \(1, 3\) and \(1, 3\), the covariance \(6, 6\)$"
    with pytest.raises(ValueError, match=shapes):
        plan_vector.slot_zero(ocp.nlp, dataclasses.replace(moved, covariance=np.eye(3)))


def test_the_horizon_argument_overrides_the_scenarios():
    sc = Scenario().replace(**{"fleet.n_muav": 1, "fleet.n_cuav": 1})          # horizon 60
    ocp = WholeHorizonOCP(sc, np.int64(2), "fixed", NOCACHE)
    assert ocp.horizon == 2 and isinstance(ocp.horizon, int)
    assert ocp.nlp.layout.index["cov"].shape == (2, 21) and ocp.nlp.scale.shape == (2, 6)
    plan = static_plan(sc, 2)
    x = plan_vector.initial_guess(ocp.nlp, plan, np.tile(sc.target.initial_position, (3, 1)))
    back = plan_vector.plan_of(ocp.nlp, x, plan.admission, "back")
    assert back.horizon == 2
    np.testing.assert_allclose(back.muav, plan.muav, rtol=1e-15)


def test_a_warm_start_scaled_solve_from_another_state():
    """cov_scale = "warm-start" from another initial state: the scale is the start's own, a parameter, and
    the solve is scored from the given state; a start whose row 0 is elsewhere is moved there."""
    truth = draw_realisation(SC1, 0, 0).target_positions[:3]
    ocp = WholeHorizonOCP(SC1, 2, "fixed", dataclasses.replace(NOCACHE, cov_scale="warm-start"))
    d = InitialState.default(SC1)
    moved = dataclasses.replace(d, muav=d.muav + [20.0, 0.0, 0.0], covariance=d.covariance * 0.25)
    start = static_plan(SC1, 2)                                                  # row 0 at the scenario's start
    sol = ocp.solve(start, truth, admission=np.zeros((3, 1, 1)), initial=moved)
    assert sol.success and sol.feasible(), sol.plan.info.status
    np.testing.assert_array_equal(sol.plan.muav[0], moved.muav)
    assert np.array_equal(start.muav[0], SC1.muav_initial)                      # the start itself is not changed
    m = evaluate(sol.plan, truth, SC1, initial=moved)
    assert sol.objective == pytest.approx(m.mean_rho, rel=1e-8)
    shifted = dataclasses.replace(start, muav=start.muav.copy())
    shifted.muav[0] = moved.muav
    cov = np.linalg.inv(pcrb_trajectory(SC1, shifted.muav, shifted.delta, truth, np.linalg.inv(moved.covariance)))[1:]
    np.testing.assert_allclose(plan_vector.covariance_scale(ocp.nlp, start, truth, moved),
                               np.sqrt(np.einsum("tii->ti", cov)), rtol=1e-12)


def test_the_iteration_budget_spans_the_trust_region_solves():
    """max_iter is the budget of the whole solve: a later trust-region solve gets only what is left, and an
    unboxed solve stopped by the budget or the wall-time limit reports it as Ipopt would."""
    sc = Scenario().replace(horizon=3, **{"fleet.n_muav": 2, "fleet.n_cuav": 1})
    truth = draw_realisation(sc, 0, 0).target_positions[:4]
    zero = np.zeros((4, 2, 1))
    boxed = WholeHorizonOCP(sc, 3, "fixed", dataclasses.replace(NOCACHE, trust_radius=0.5, max_iter=25))
    sol = boxed.solve(static_plan(sc, 3), truth, admission=zero)
    assert len(boxed.trace) >= 2 and sum(r["iterations"] for r in boxed.trace) == 25 == sol.plan.info.iterations
    assert sol.plan.info.status == "Maximum_Iterations_Exceeded" and not sol.success
    unboxed = WholeHorizonOCP(sc, 3, "fixed", dataclasses.replace(NOCACHE, trust_radius=None, max_iter=2))
    sol = unboxed.solve(static_plan(sc, 3), truth, admission=zero)
    assert sol.plan.info.status.startswith("Maximum_Iterations_Exceeded") and sol.plan.info.iterations == 2
    late = WholeHorizonOCP(sc, 3, "fixed", dataclasses.replace(NOCACHE, trust_radius=None, max_wall_time=1e-5))
    sol = late.solve(static_plan(sc, 3), truth, admission=zero)
    assert sol.plan.info.status.startswith("Maximum_WallTime_Exceeded") and not sol.success
    assert np.isfinite(sol.metrics.mean_rho)


@pytest.mark.slow                          # suite time: make test-all runs it
def test_a_jit_build_compiles_the_slot_functions_in_a_temporary_folder(monkeypatch, tmp_path):
    """With jit, the per-slot functions are compiled (gcc, -O1) in a fresh temporary folder, removed afterwards,
    so nothing is written next to the current directory; the compiled NLP is the same."""
    made = []
    real = ca.Function

    def spy(*args):
        if len(args) == 6 and isinstance(args[5], dict) and args[5].get("jit"):
            made.append((os.getcwd(), args[5]))
        return real(*args)

    monkeypatch.setattr(ca, "Function", spy)
    monkeypatch.chdir(tmp_path)
    compiled = WholeHorizonOCP(SC1, 2, "fixed", dataclasses.replace(NOCACHE, jit=True))
    assert {opts["jit_options"]["flags"][0] for _, opts in made} == {"-O1"} and len(made) == 4
    folder = made[0][0]
    assert os.path.basename(folder).startswith("rhao-bench-jit-") and folder != str(tmp_path)
    assert not os.path.exists(folder) and os.getcwd() == str(tmp_path) and list(tmp_path.iterdir()) == []
    monkeypatch.setattr(ca, "Function", real)
    plain = WholeHorizonOCP(SC1, 2, "fixed", NOCACHE)
    truth = draw_realisation(SC1, 0, 0).target_positions[:3]
    zero = np.zeros((3, 1, 1))
    a, b = (o.solve(static_plan(SC1, 2), truth, admission=zero) for o in (compiled, plain))
    assert a.success and a.objective == pytest.approx(b.objective, rel=1e-9)


def test_the_initial_guess_from_another_state():
    """From a given initial state the batteries and covariances of the guess are those of the start moved to
    that state; with the warm-start scale its scaled covariances have unit diagonal."""
    truth = draw_realisation(SC1, 0, 0).target_positions[:3]
    ocp = WholeHorizonOCP(SC1, 2, "fixed", dataclasses.replace(NOCACHE, cov_scale="warm-start"))
    d = InitialState.default(SC1)
    moved = dataclasses.replace(d, muav=d.muav + [0.0, 20.0, 0.0], cuav=d.cuav + [-15.0, 0.0, 0.0],
                                muav_battery=d.muav_battery - 500.0, covariance=d.covariance * 0.5)
    start = static_plan(SC1, 2)
    start.muav[1:, 0, 0] += 10.0
    x = plan_vector.initial_guess(ocp.nlp, start, truth, moved)
    shifted = dataclasses.replace(start, muav=start.muav.copy(), cuav=start.cuav.copy())
    shifted.muav[0], shifted.cuav[0] = moved.muav, moved.cuav
    m = evaluate(shifted, truth, SC1, initial=moved)
    np.testing.assert_allclose(ocp.nlp.layout.get(x, "bm").ravel() * ENERGY, m.muav_battery[1:, 0], rtol=1e-12)
    np.testing.assert_allclose(ocp.nlp.layout.get(x, "bc").ravel() * ENERGY, m.cuav_battery[1:, 0], rtol=1e-12)
    v = ocp.nlp.layout.get(x, "cov")
    chol = np.zeros((2, 6, 6))
    chol[:, np.tril_indices(6)[0], np.tril_indices(6)[1]] = v
    np.testing.assert_allclose(np.einsum("tij,tij->ti", chol, chol), 1.0, rtol=1e-10)   # rows of unit norm


def test_a_scenario_without_wpt_power_builds_and_guesses():
    sc = SC1.replace(**{"energy.p_wpt_max": 0.0})
    ocp = WholeHorizonOCP(sc, 2, "relaxed", NOCACHE)
    plan = static_plan(sc, 2)
    x = plan_vector.initial_guess(ocp.nlp, plan, np.tile(sc.target.initial_position, (3, 1)))
    assert not ocp.nlp.layout.get(x, "p").any() and np.all(np.isfinite(x))


def test_the_nlp_reads_its_initial_state_from_the_parameters():
    """Two MUAVs, two CUAVs, a full prior covariance: at a plan's vector the NLP's objective is the evaluator's
    mean rho from that state, and the lifted recursion and batteries hold."""
    ocp = WholeHorizonOCP(SC, T, "fixed", NOCACHE)
    plan, truth = _charging_plan()
    d = InitialState.default(SC)
    rng = np.random.default_rng(7)
    a = rng.standard_normal((6, 6))
    moved = dataclasses.replace(d, muav=d.muav + [4.0, -3.0, 0.0], cuav=d.cuav + [2.0, 1.0, 0.0],
                                muav_battery=d.muav_battery - [100.0, 300.0], cuav_battery=d.cuav_battery - [50.0, 0.0],
                                covariance=d.covariance + 0.2 * a @ a.T)
    plan.muav[0], plan.cuav[0] = moved.muav, moved.cuav
    x = plan_vector.initial_guess(ocp.nlp, plan, truth, moved)
    p = _params(ocp, truth, plan.admission, moved)
    m = evaluate(plan, truth, SC, initial=moved)
    objective, _, g, kinds = _rows(ocp, x, p, plan.admission)
    assert objective == pytest.approx(m.mean_rho, rel=1e-10)
    assert np.abs(g[kinds == "pcrb"]).max() <= 1e-9 and np.abs(g[kinds == "battery"]).max() <= 1e-9
    _, _, g_default, _ = _rows(ocp, x, _params(ocp, truth, plan.admission), plan.admission)
    assert np.abs(g_default[kinds == "pcrb"]).max() > 1e-3                   # the state is read, not folded in


def test_the_lifted_rows_are_the_scaled_posterior_residual_off_the_recursion():
    """With slot 1's covariance factor replaced by the identity, its 21 rows are the lower triangle of
    D^-1 (P + (Pp J_M P + P J_M Pp) / 2 - Pp) D^-1 at P = D D (D the nominal scale), in numpy's tril order."""
    ocp = _ocp("fixed")
    plan, truth = _charging_plan()
    x = plan_vector.initial_guess(ocp.nlp, plan, truth)
    v = ocp.nlp.layout.get(x, "cov").copy()
    v[0] = np.eye(6)[np.tril_indices(6)]
    ocp.nlp.layout.put(x, "cov", v)
    _, _, g, kinds = _rows(ocp, x, _params(ocp, truth, plan.admission), plan.admission)
    D = np.diag(ocp.nlp.scale[0])
    F, Q, J0 = model.dynamics(SC)
    P = D @ D
    j_meas = model.measurement_fim(plan.muav[1], truth[1], plan.delta[1], SC.radio)
    Di = np.linalg.inv(D)
    res = Di @ posterior_residual(P, predict_covariance(np.linalg.inv(J0), F, Q), j_meas) @ Di
    np.testing.assert_allclose(g[kinds == "pcrb"][:21], res[np.tril_indices(6)], rtol=1e-9, atol=1e-12)


def test_a_fixed_solve_bounds_the_admitted_pairs_and_passes_its_parameters(monkeypatch):
    """The solve's bounds: p <= a (units of P^max), C5b <= 0 on the rows of the admitted pairs, which on a large
    NLP are the only C5b rows; its parameters: the FIM path, the schedule, the warm start's own scale and slot
    0's state."""
    monkeypatch.setattr(transcription, "DROP_UNUSED_ROWS", 0)
    sc = SC
    ocp = WholeHorizonOCP(sc, T, "fixed", dataclasses.replace(NOCACHE, cov_scale="warm-start"))
    plan, truth = _charging_plan()
    d = InitialState.default(sc)
    moved = dataclasses.replace(d, covariance=d.covariance * 0.5)
    seen = []
    real = whole_horizon.ipopt_solve

    def spy(solver, start, p, lbx, box_lbx, box_ubx, ubx, ubg, *rest):
        seen.append((solver, p, ubx, ubg))
        return real(solver, start, p, lbx, box_lbx, box_ubx, ubx, ubg, *rest)

    monkeypatch.setattr(whole_horizon, "ipopt_solve", spy)
    schedule = plan.admission.copy()
    schedule[0] = 1.0                                                          # row 0 is ignored
    sol = ocp.solve(plan, truth, admission=schedule, initial=moved)
    solver, p, ubx, ubg = seen[0]
    a = plan.admission[1:]
    np.testing.assert_array_equal(ubx[ocp.nlp.layout.index["p"]], a.reshape(T, -1))
    kinds = ocp.nlp.kinds[solver.rows]
    assert np.sum(kinds == "C5b") == np.sum(a > 0) and np.all(ubg[kinds == "C5b"] == 0.0)
    scale = plan_vector.covariance_scale(ocp.nlp, plan, truth, moved)
    per_slot = np.hstack([truth[1:], a.reshape(T, -1), scale, np.vstack([np.ones((1, 6)), scale[:-1]])])
    np.testing.assert_array_equal(p, np.concatenate([per_slot.ravel(), plan_vector.slot_zero(ocp.nlp, moved)]))
    assert not np.allclose(scale, plan_vector.covariance_scale(ocp.nlp, plan, truth))
    np.testing.assert_array_equal(sol.plan.admission[1:], a)
    assert ocp.solver(schedule) is solver and ocp.solver(0 * schedule) is not solver     # one solver per row set

