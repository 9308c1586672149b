"""Plans <-> decision vectors of the whole-horizon NLP (`ocp.transcription.NLP`): the warm start of a solve,
slot 0's block, the covariance scale of a solve, and the plan of an iterate."""

from __future__ import annotations

import numpy as np

from .evaluate import InitialState, battery_trajectories, pcrb_trajectory
from .plan import Plan
from .transcription import ENERGY, LENGTH, NLP, TRIL, positive


def linear_flow(nlp: NLP) -> bool:
    """The power block holds the flow fraction w = a p (relaxed mode, ``relaxed_flow = "linear"``)."""
    return nlp.mode == "relaxed" and nlp.options.relaxed_flow == "linear"


def started(plan: Plan, initial: InitialState) -> Plan:
    """`plan` with row 0's positions replaced by `initial`'s (a copy; `plan` itself if they agree)."""
    if np.array_equal(plan.muav[0], initial.muav) and np.array_equal(plan.cuav[0], initial.cuav):
        return plan
    muav, cuav = plan.muav.copy(), plan.cuav.copy()
    muav[0], cuav[0] = initial.muav, initial.cuav
    return Plan(plan.method, muav, cuav, plan.delta, plan.admission, plan.wpt_power, plan.info)


def covariances(nlp: NLP, plan: Plan, delta: np.ndarray, fim_path: np.ndarray,
                initial: InitialState | None) -> np.ndarray:
    """P_t = J[t]^-1 for t = 1..T of `plan` from `initial`'s P[0] (default J0^-1) by the numpy recursion,
    (T, 6, 6)."""
    j0 = None if initial is None else np.linalg.inv(initial.covariance)
    return np.linalg.inv(pcrb_trajectory(nlp.sc, plan.muav, delta, np.asarray(fim_path)[: nlp.horizon + 1], j0))[1:]


def covariance_scale(nlp: NLP, plan: Plan, fim_path: np.ndarray, initial: InitialState | None = None) -> np.ndarray:
    """D_t for a solve from `plan` (T, 6): the nominal scale, or with ``OCPOptions.cov_scale = "warm-start"``
    sqrt(diag P_t) of `plan` itself from `initial`."""
    if nlp.options.cov_scale != "warm-start":
        return nlp.scale
    plan = plan if initial is None else started(plan, initial)
    cov = covariances(nlp, plan, np.clip(plan.delta, 0.0, 1.0), fim_path, initial)
    return np.sqrt(np.einsum("tii->ti", cov))


def slot_zero(nlp: NLP, initial: InitialState) -> np.ndarray:
    """Slot 0's block x_0 of the initial state (data of the NLP): positions and charges in the NLP's units,
    P[0] as the lifted covariance at scale D_0 = I (its Cholesky factor, or the matrix); delta, p, a zero."""
    sc, lay = nlp.sc, nlp.layout
    muav, cuav = np.asarray(initial.muav, dtype=float), np.asarray(initial.cuav, dtype=float)
    cov = np.asarray(initial.covariance, dtype=float)
    if muav.shape != (sc.n, 3) or cuav.shape != (sc.m, 3) or cov.shape != (6, 6):
        raise ValueError(f"initial state: positions must be ({sc.n}, 3) and ({sc.m}, 3), the covariance (6, 6)")
    x0 = np.zeros(lay.per_slot)
    blocks = lay.split(np.arange(lay.per_slot))
    x0[blocks["q"]] = muav[:, :2].ravel() / LENGTH
    x0[blocks["u"]] = cuav[:, :2].ravel() / LENGTH
    x0[blocks["bm"]] = np.asarray(initial.muav_battery, dtype=float) / ENERGY
    x0[blocks["bc"]] = np.asarray(initial.cuav_battery, dtype=float) / ENERGY
    x0[blocks["cov"]] = (np.linalg.cholesky(cov) if nlp.options.cholesky else cov)[TRIL]
    return x0


def initial_guess(nlp: NLP, plan: Plan, fim_path: np.ndarray, initial: InitialState | None = None,
                  scale: np.ndarray | None = None) -> np.ndarray:
    """Decision vector of `plan`; batteries and covariance factors by the numpy recursions.

    Parameters
    ----------
    nlp : NLP
    plan : Plan
        Over the NLP's horizon; row 0 is ignored (the start is `initial`).
    fim_path : ndarray (>= T + 1, 3)
        Target positions the FIM is evaluated on, m.
    initial : InitialState, optional
        Slot 0's positions, charges and P[0] (default: the scenario's, `InitialState.default`).
    scale : ndarray (T, 6), optional
        The covariance scale D_t (default: `covariance_scale(nlp, plan, fim_path, initial)`).
    """
    sc, T, lay = nlp.sc, nlp.horizon, nlp.layout
    if plan.horizon != T:
        raise ValueError(f"plan '{plan.method}' has horizon {plan.horizon}, the OCP {T}")
    x = np.zeros(lay.size)
    delta = np.clip(plan.delta, 0.0, 1.0)
    lay.put(x, "q", plan.muav[1:, :, :2] / LENGTH)
    lay.put(x, "u", plan.cuav[1:, :, :2] / LENGTH)
    lay.put(x, "delta", delta[1:])
    power = plan.wpt_power[1:] / positive(sc.energy.p_wpt_max, 1.0)
    lay.put(x, "p", power * plan.admission[1:] if linear_flow(nlp) else power)
    if "a" in lay.index:
        lay.put(x, "a", plan.admission[1:])
    plan = plan if initial is None else started(plan, initial)
    bm, bc = battery_trajectories(sc, plan, initial)
    lay.put(x, "bm", bm[1:] / ENERGY)
    lay.put(x, "bc", bc[1:] / ENERGY)
    cov = covariances(nlp, plan, delta, fim_path, initial)
    scale = covariance_scale(nlp, plan, fim_path, initial) if scale is None else scale
    scaled = cov / (scale[:, :, None] * scale[:, None, :])
    if nlp.options.cholesky:
        scaled = np.linalg.cholesky(scaled)
    lay.put(x, "cov", scaled[:, TRIL[0], TRIL[1]])
    return x


def plan_of(nlp: NLP, x: np.ndarray, admission: np.ndarray | None, method: str,
            initial: InitialState | None = None) -> Plan:
    """The plan of decision vector `x`: clipped to its bounds (undoing Ipopt's 1e-8 relaxation of them);
    in relaxed mode (`admission` None) admissions below ``OCPOptions.admission_snap`` are zero."""
    sc, T, lay = nlp.sc, nlp.horizon, nlp.layout
    plan = Plan.empty(method, sc, T)
    if initial is not None:
        plan.muav[0], plan.cuav[0] = initial.muav, initial.cuav
    plan.muav[1:, :, :2] = lay.get(x, "q").reshape(T, sc.n, 2) * LENGTH
    plan.cuav[1:, :, :2] = lay.get(x, "u").reshape(T, sc.m, 2) * LENGTH
    plan.delta[1:] = np.clip(lay.get(x, "delta"), 0.0, 1.0)
    if admission is None:
        a = np.clip(lay.get(x, "a"), 0.0, 1.0).reshape(T, sc.n, sc.m)
        a[a < nlp.options.admission_snap] = 0.0
    else:
        a = admission[1:]
    plan.admission[1:] = a
    p = lay.get(x, "p").reshape(T, sc.n, sc.m)
    linear = linear_flow(nlp)
    if linear:                                             # p = w / a, so that the plan's flow a p is the NLP's w
        p = np.divide(np.clip(p, 0.0, a), a, out=np.zeros_like(a), where=a > 0)
    plan.wpt_power[1:] = np.clip(p, 0.0, 1.0 if linear else a) * sc.energy.p_wpt_max
    return plan
