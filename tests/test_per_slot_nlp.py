"""The per-slot transcription (`ocp.transcription.NLP.functions`: per-slot blocks mapped over T and scattered by
index maps) is the NLP of (P) written out over the whole horizon: an independent, straightforward SX build here,
with every datum folded in as a constant, has the same rows, and the same f, g, grad f, Jacobian and Hessian of
the Lagrangian at random points to 1e-12; Ipopt on it converges to the same objective."""

import casadi as ca
import numpy as np
import pytest

from ocp import Scenario, draw_realisation, model, plan_vector, transcription
from ocp.evaluate import InitialState
from ocp.reference import pursuit_plan
from ocp.transcription import ENERGY, LENGTH, OCPOptions, posterior_residual, predict_covariance
from ocp.whole_horizon import WholeHorizonOCP

TRIL = np.tril_indices(6)
SC = Scenario().replace(horizon=4, **{"fleet.n_muav": 3, "fleet.n_cuav": 2})


def _matrix(v, symmetric):
    m = [[0] * 6 for _ in range(6)]
    for k, (i, j) in enumerate(zip(*TRIL, strict=True)):
        m[i][j] = v[k]
        if symmetric:
            m[j][i] = v[k]
    return ca.vertcat(*[ca.horzcat(*r) for r in m])


def _whole_horizon(sc, T, mode, o, path, admission, scale, initial, drop):
    """(x, f, g, kinds) of (P) over T slots, written out slot after slot with the data as constants; fixed mode
    with `drop`: C5b rows only for the admitted pairs."""
    N, M, e, fl, r = sc.n, sc.m, sc.energy, sc.fleet, sc.radio
    relaxed = mode == "relaxed"
    sizes = {"q": 2 * N, "u": 2 * M, "delta": N, "p": N * M} | ({"a": N * M} if relaxed else {}) \
        | {"bm": N, "bc": M, "cov": 21}
    per = sum(sizes.values())
    x = ca.SX.sym("x", T * per)
    F, Q, _ = model.dynamics(sc)
    g, kinds, f = [], [], 0

    def add(expr, kind):
        expr = ca.vec(expr)
        g.append(expr)
        kinds.extend([kind] * expr.numel())

    pos = lambda v, k: ca.vertcat(LENGTH * v[2 * k], LENGTH * v[2 * k + 1], fl.altitude)   # noqa: E731
    q_prev, u_prev = [ca.DM(v) for v in initial.muav], [ca.DM(v) for v in initial.cuav]
    bm_prev, bc_prev = list(initial.muav_battery / ENERGY), list(initial.cuav_battery / ENERGY)
    cov_prev = ca.DM(initial.covariance)
    for t in range(T):
        blk, k0 = {}, t * per
        for name, k in sizes.items():
            blk[name], k0 = x[k0: k0 + k], k0 + k
        qs, us = [pos(blk["q"], n) for n in range(N)], [pos(blk["u"], m) for m in range(M)]
        a = blk["a"] if relaxed else ca.DM(admission[t + 1].ravel())
        w = blk["p"] if relaxed and o.relaxed_flow == "linear" else a * blk["p"]
        flow = ca.reshape(w * e.p_wpt_max, M, N).T
        D = ca.DM(np.diag(scale[t]))
        L = _matrix(blk["cov"], symmetric=not o.cholesky)
        cov = D @ L @ L.T @ D if o.cholesky else D @ L @ D
        j = model.measurement_fim(qs, ca.DM(path[t + 1]), [blk["delta"][n] for n in range(N)], r)
        res = ca.DM(np.diag(1 / scale[t])) @ posterior_residual(cov, predict_covariance(cov_prev, F, Q), j) \
            @ ca.DM(np.diag(1 / scale[t]))
        add(ca.vertcat(*[res[i, k] for i, k in zip(*TRIL, strict=True)]), "pcrb")
        f += model.trace(cov) / T
        for n in range(N):
            v2 = model.speed_squared(qs[n], q_prev[n], sc.tau) + o.hover_eps
            add(model.muav_battery_step(bm_prev[n] * ENERGY, v2, ca.sum2(flow[n, :]), sc) / ENERGY - blk["bm"][n],
                "battery")
        for m in range(M):
            v2 = model.speed_squared(us[m], u_prev[m], sc.tau) + o.hover_eps
            add(model.cuav_battery_step(bc_prev[m] * ENERGY, v2, ca.sum1(flow[:, m]), sc) / ENERGY - blk["bc"][m],
                "battery")
        for n in range(N):
            add(model.uplink_rate(qs[n], blk["delta"][n], r) / r.rate_min, "C1")
        for n in range(N):
            for m in range(M):
                gap = (model.sumsq(qs[n] - us[m]) - e.d_wpt ** 2) / e.d_wpt ** 2
                if relaxed:
                    add(blk["p"][n * M + m] - a[n * M + m], "C5a")
                    add(a[n * M + m] * gap, "C5b")
                elif admission[t + 1, n, m] > 0 or not drop:
                    add(gap, "C5b")
        if relaxed:
            A = ca.reshape(a, M, N).T
            add(ca.sum1(A).T, "C4b")
            add(ca.sum2(A), "C4c")
            f += o.admission_weight * ca.sum1(a) / T
        for n in range(N):
            add(model.sumsq(qs[n] - q_prev[n]) / (fl.v_max_muav * sc.tau) ** 2, "C6a")
        for m in range(M):
            add(model.sumsq(us[m] - u_prev[m]) / (fl.v_max_cuav * sc.tau) ** 2, "C6b")
            f += o.cuav_motion_weight * model.sumsq(us[m] - u_prev[m]) / LENGTH ** 2 / T
        for kind, pts in (("C7a", qs), ("C7b", us)):
            for i in range(len(pts)):
                for k in range(i + 1, len(pts)):
                    add(model.sumsq(pts[i] - pts[k]) / fl.d_safe ** 2, kind)
        q_prev, u_prev, cov_prev = qs, us, cov
        bm_prev, bc_prev = [blk["bm"][n] for n in range(N)], [blk["bc"][m] for m in range(M)]
    return x, f, ca.vertcat(*g), np.array(kinds)


def _case(mode, options, seed, admitted=0.4, drop=False):
    T = SC.horizon
    rng = np.random.default_rng(seed)
    truth = draw_realisation(SC, 0, seed).target_positions[: T + 1]
    admission = (rng.random((T + 1, SC.n, SC.m)) < admitted).astype(float)
    admission[0] = 0.0
    d = InitialState.default(SC)
    initial = InitialState(d.muav + [7.0, -3.0, 0.0], d.cuav, d.muav_battery - 100.0, d.cuav_battery,
                           d.covariance * 0.7)
    ocp = WholeHorizonOCP(SC, T, mode, options)
    nlp = ocp.nlp
    scale = nlp.scale * rng.uniform(0.5, 2.0, nlp.scale.shape)
    fixed = admission if mode == "fixed" else None
    rows = nlp.rows(fixed)
    fns = nlp.functions(rows)
    p = nlp.parameters(truth, fixed, scale, plan_vector.slot_zero(nlp, initial))
    x, f, g, kinds = _whole_horizon(SC, T, mode, nlp.options, truth, admission, scale, initial, drop)
    start = pursuit_plan(SC, truth, T)
    start.admission[:], start.wpt_power[:] = admission, 0.3 * admission * SC.energy.p_wpt_max
    x0 = plan_vector.initial_guess(nlp, start, truth, initial, scale)
    return ocp, rows, fns, p, (x, f, g, kinds), x0, rng, admission


def _close(a, b):
    a, b = np.asarray(ca.DM(a)), np.asarray(ca.DM(b))
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * max(np.abs(b).max(), 1.0))


@pytest.mark.parametrize("mode, options, drop", [("fixed", OCPOptions(), False), ("fixed", OCPOptions(), True),
                                                 ("relaxed", OCPOptions(), False),
                                                 ("relaxed", OCPOptions(cholesky=False, relaxed_flow="linear"), False)])
def test_the_per_slot_nlp_is_the_whole_horizon_nlp(mode, options, drop, monkeypatch):
    if drop:                                                                    # as on a large NLP
        monkeypatch.setattr(transcription, "DROP_UNUSED_ROWS", 0)
    ocp, rows, fns, p, (x, f, g, kinds), x0, rng, _ = _case(mode, options, seed=3, drop=drop)
    nlp = ocp.nlp
    np.testing.assert_array_equal(nlp.kinds[rows], kinds)                       # the same rows, in order
    if drop:
        assert np.sum(kinds == "C5b") < SC.horizon * SC.n * SC.m               # only the admitted pairs' C5b
    sigma, lam = ca.SX.sym("sigma"), ca.SX.sym("lam", g.numel())
    lag = ca.Function("oracle", [x, sigma, lam],
                      [f, g, ca.gradient(f, x), ca.jacobian(g, x),
                       ca.triu(ca.hessian(sigma * f + ca.dot(lam, g), x)[0])])
    for k in range(4):
        point = x0 + (0.0 if k == 0 else rng.normal(0.0, 0.05, x0.size))
        s, multipliers = rng.uniform(0.5, 2.0), rng.normal(size=rows.size)
        of, og, ograd, ojac, ohess = lag(point, s, multipliers)
        nf, ng = fns["nlp"](point, p)
        _close(nf, of)
        _close(ng, og)
        _close(fns["grad_f"](point, p)[1], ograd)
        _close(fns["jac_g"](point, p)[1], ojac)
        _close(fns["hess_lag"](point, p, s, multipliers), ohess)


def test_ipopt_on_the_whole_horizon_nlp_converges_to_the_same_objective():
    """Plain Ipopt on the written-out NLP and on the per-slot one, from the same start (no admission: the
    random schedules of `_case` need rendezvous that four slots do not allow)."""
    options = OCPOptions(trust_radius=None)
    ocp, rows, _, p, (x, f, g, _), x0, _, admission = _case("fixed", options, seed=1, admitted=0.0)
    T = SC.horizon
    lbg, ubg = ocp.nlp.lbg[rows], ocp.nlp.upper(rows, admission)
    ubx = ocp.nlp.ubx.copy()
    ubx[ocp.nlp.layout.index["p"]] = admission[1:].reshape(T, -1)
    plain = ca.nlpsol("oracle", "ipopt", {"x": x, "f": f, "g": g},
                      {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": options.tol,
                                                      "mu_init": 1e-4, "bound_push": 1e-8, "bound_frac": 1e-8,
                                                      "slack_bound_push": 1e-8, "slack_bound_frac": 1e-8}})
    ref = plain(x0=np.clip(x0, ocp.nlp.lbx, ubx), lbx=ocp.nlp.lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    assert plain.stats()["success"]
    mine = ocp.solver(admission)
    new = mine.ipopt(x0=np.clip(x0, ocp.nlp.lbx, ubx), p=p, lbx=ocp.nlp.lbx, ubx=ubx, lbg=mine.lbg, ubg=ubg)
    assert mine.ipopt.stats()["success"]
    assert float(new["f"]) == pytest.approx(float(ref["f"]), rel=1e-6)
    assert float(new["f"]) < float(plain.get_function("nlp_f")(x0, [])[0]) * (1 - 1e-3)      # it did move
