"""The one evaluator: a `Plan` plus the realised target path gives `Metrics`.

Every method, the whole-horizon OCP included, is scored here and only here; gaps are computed
from `Metrics`, never from a solver's own objective.

Constraint residuals are dimensionless and positive when violated (negative = slack).  C1-C8 are the
paper's (P); Ha and Hb are the model's fixed altitude (paper, Sec. IV-A: both tiers "fixed at altitude
H"; docs/model.md), which (P) leaves implicit and every method, the whole-horizon OCP and the lower bound
assume:

=====  ==================================================  =====================
C1     (R_th - R_n[t]) / R_th                               per MUAV
C2     max(-B_n[t], B_n[t] - B^max) / B^max                 per MUAV
C3     max(-B_m^c[t], B_m^c[t] - B^c,max) / B^c,max         per CUAV
C4a    min(a, 1 - a)  (distance from {0, 1})                per pair
C4b    sum_n a_{n,m}[t] - 1                                 per CUAV
C4c    sum_m a_{n,m}[t] - 1                                 per MUAV
C5a    max(-p, p - a P^max) / P^max                         per pair
C5b    a (||q_n - u_m|| - d_wpt) / d_wpt                    per pair
C6a    (||q_n[t] - q_n[t-1]|| - v^m tau) / (v^m tau)         per MUAV
C6b    (||u_m[t] - u_m[t-1]|| - v^c tau) / (v^c tau)         per CUAV
C7a    (d_safe - ||q_n - q_n'||) / d_safe                   per MUAV pair
C7b    (d_safe - ||u_m - u_m'||) / d_safe                   per CUAV pair
C8     max(-delta, delta - 1)                               per MUAV
Ha     |z(q_n[t]) - H| / H   (MUAV altitude)                per MUAV
Hb     |z(u_m[t]) - H| / H   (CUAV altitude)                per CUAV
=====  ==================================================  =====================

(A scale that is zero in a scenario, e.g. R_th = 0, is replaced by 1 in its unit.)  Every residual counts
as violated above the tolerance `DEFAULT_TOL` = 1e-6, so Ha and Hb allow |z - H| <= 1e-6 H (0.1 mm at the
default H = 100 m); they are 0 for a plan exactly at H, and are never negative (an equality, like C4a).
The batteries are *not* clipped: a plan that over-spends shows a negative charge and a C2/C3 violation.
The FIM and the rate use delta clipped to [0, 1]; C8 reports the unclipped value.

What is not a residual but refused outright (ValueError, the plan is not scored): a plan whose fleet size
differs from the scenario's, a delta that is not finite in slots 1..T, and slot 0 positions more than
`START_TOL` = 1e-9 m (Euclidean, per UAV) from the initial layout (the scenario's, or `initial`'s).  Slot 0
is given, not decided: the closed loop (`rhao.simulate`) starts every plan there, and the lower bound's
reachable disks are centred on it.  The paper's mission area (1 km x 1 km) is the simulation's setting, not
a constraint of (P), and is not checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from . import model
from .plan import Plan
from .scenario import Scenario

# the paper's C1-C8, then the model's implicit fixed altitude of each tier (Ha: MUAVs, Hb: CUAVs); appended
# last, so that a tie for the worst residual still names a constraint of the paper
CONSTRAINTS = ("C1", "C2", "C3", "C4a", "C4b", "C4c", "C5a", "C5b", "C6a", "C6b", "C7a", "C7b", "C8", "Ha", "Hb")
DEFAULT_TOL = 1e-6
START_TOL = 1e-9            # m: how far (Euclidean, per UAV) slot 0 may be from the initial layout


@dataclass
class Metrics:
    """Scores of one plan on one realisation; arrays are indexed by slot 0..T.

    Attributes
    ----------
    rho : ndarray (T + 1,)
        tr(J[t]^{-1}); rho[0] is the prior's.
    pos_bound : ndarray (T + 1,)
        sqrt(tr of the position block of J[t]^{-1}), m.
    muav_battery, cuav_battery : ndarray (T + 1, N), (T + 1, M)
        Charge after each slot, J.
    rate : ndarray (T + 1, N)
        Uplink rate, bit/s (row 0 NaN).
    residuals : dict[str, ndarray (T + 1,)]
        Worst residual per slot of each constraint (row 0 NaN; NaN where the constraint has no terms).
    fim : ndarray (T + 1, 6, 6)
        J[t].
    tol : float
        Residuals above `tol` count as violations.
    fault : str
        Empty for a numerically healthy score; else what is not finite (or a non-positive rho) and
        from which slot (`numerical_fault`).  A plan with a fault is never `feasible`.
    """
    rho: np.ndarray
    pos_bound: np.ndarray
    muav_battery: np.ndarray
    cuav_battery: np.ndarray
    rate: np.ndarray
    residuals: dict[str, np.ndarray]
    fim: np.ndarray
    tol: float = DEFAULT_TOL
    fault: str = ""

    @property
    def mean_rho(self) -> float:
        """The objective of (P): (1/T) sum_{t=1..T} rho_t."""
        return float(np.mean(self.rho[1:]))

    @property
    def mean_pos_bound(self) -> float:
        return float(np.mean(self.pos_bound[1:]))

    @property
    def min_muav_battery(self) -> float:
        return float(np.min(self.muav_battery))

    def constraint_table(self) -> pd.DataFrame:
        """One row per constraint: worst residual, its slot, and how many slots violate it."""
        rows = []
        for name in CONSTRAINTS:
            r = self.residuals[name][1:]
            if np.all(np.isnan(r)):
                rows.append(dict(constraint=name, worst=np.nan, worst_slot=-1, violated_slots=0))
                continue
            k = int(np.nanargmax(r))
            rows.append(dict(constraint=name, worst=float(r[k]), worst_slot=k + 1,
                             violated_slots=int(np.sum(r > self.tol))))
        return pd.DataFrame(rows)

    def worst_violation(self, ignore: tuple[str, ...] = ()) -> tuple[str, float]:
        """(constraint, residual) of the largest residual over slots 1..T and all constraints but those in
        `ignore` (the first in `CONSTRAINTS` order on a tie); plain numpy, since policies call it per slot."""
        worst = {name: float(np.nanmax(self.residuals[name][1:])) for name in CONSTRAINTS
                 if name not in ignore and not np.all(np.isnan(self.residuals[name][1:]))}
        if not worst:                                   # every residual NaN: only a numerically failed plan
            return "", float("nan")
        name = max(worst, key=worst.get)
        return name, worst[name]

    @property
    def feasible(self) -> bool:
        """Every constraint holds within `tol` and the score is numerically sound (no `fault`)."""
        return not self.fault and self.worst_violation()[1] <= self.tol


@dataclass(frozen=True)
class InitialState:
    """The state at slot 0 of a plan: positions, charges and the prior covariance.

    The default (`InitialState.default`) is the scenario's: its initial layout, B_n[0], B_m^c[0] and
    P[0] = J0^-1.  A receding-horizon window (`rhao.mpc`) starts from the closed loop's current state
    instead; its plans are scored against that state by the same evaluator.

    Attributes
    ----------
    muav, cuav : ndarray (N, 3), (M, 3)
        Positions at slot 0, m.
    muav_battery, cuav_battery : ndarray (N,), (M,)
        Charge at slot 0, J.
    covariance : ndarray (6, 6)
        P[0] = J[0]^-1, symmetric positive definite.
    """
    muav: np.ndarray
    cuav: np.ndarray
    muav_battery: np.ndarray
    cuav_battery: np.ndarray
    covariance: np.ndarray

    @classmethod
    def default(cls, sc: Scenario) -> InitialState:
        _, _, J0 = model.dynamics(sc)
        return cls(np.array(sc.muav_initial, dtype=float), np.array(sc.cuav_initial, dtype=float),
                   np.full(sc.n, float(sc.energy.muav_battery_init)), np.full(sc.m, float(sc.energy.cuav_battery_init)),
                   np.linalg.inv(J0))


def _scale(x: float, unit: float = 1.0) -> float:
    return x if x > 0 else unit


def _worst(values: np.ndarray) -> np.ndarray:
    """Max over every axis but the first (slots); NaN where there is nothing to take the max of."""
    v = values.reshape(values.shape[0], -1)
    return np.max(v, axis=1) if v.shape[1] else np.full(v.shape[0], np.nan)


def _pair_gaps(pos: np.ndarray) -> np.ndarray:
    """Distances between every unordered pair of agents, shape (T + 1, K choose 2)."""
    K = pos.shape[1]
    i, j = np.triu_indices(K, k=1)
    return np.linalg.norm(pos[:, i] - pos[:, j], axis=-1)


def pcrb_trajectory(sc: Scenario, muav: np.ndarray, delta: np.ndarray, target_pos: np.ndarray,
                    j0: np.ndarray | None = None) -> np.ndarray:
    """J[t] for t = 0..T by eq. pcrb_update, sensing at muav[t] on the target at target_pos[t];
    J[0] = `j0` (default the scenario's prior J0)."""
    F, Q, J0 = model.dynamics(sc)
    T = delta.shape[0] - 1
    J = np.empty((T + 1, 6, 6))
    J[0] = J0 if j0 is None else j0
    for t in range(1, T + 1):
        J[t] = model.pcrb_update(J[t - 1], F, Q, model.measurement_fim(muav[t], target_pos[t], delta[t], sc.radio))
    return J


def slot_batteries(sc: Scenario, muav_prev, muav_now, cuav_prev, cuav_now, admission, power, b_muav, b_cuav):
    """Both tiers' charge after one slot, from the charge before it (eqs. muav_battery, cuav_battery), J.

    Positions are (N, 3) and (M, 3) arrays; `admission` and `power` are (N, M).
    """
    flow = admission * power                                     # a p, W sent from CUAV m to MUAV n
    v2m = np.sum((muav_now - muav_prev) ** 2, axis=1) / sc.tau ** 2
    v2c = np.sum((cuav_now - cuav_prev) ** 2, axis=1) / sc.tau ** 2
    return (model.muav_battery_step(b_muav, v2m, flow.sum(axis=1), sc),
            model.cuav_battery_step(b_cuav, v2c, flow.sum(axis=0), sc))


def battery_trajectories(sc: Scenario, plan: Plan, initial: InitialState | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """MUAV and CUAV charge after each slot, unclipped, J; row 0 is the scenario's initial charge
    (or `initial`'s)."""
    T = plan.horizon
    bm = np.empty((T + 1, sc.n))
    bc = np.empty((T + 1, sc.m))
    bm[0] = sc.energy.muav_battery_init if initial is None else initial.muav_battery
    bc[0] = sc.energy.cuav_battery_init if initial is None else initial.cuav_battery
    for t in range(1, T + 1):
        bm[t], bc[t] = slot_batteries(sc, plan.muav[t - 1], plan.muav[t], plan.cuav[t - 1], plan.cuav[t],
                                      plan.admission[t], plan.wpt_power[t], bm[t - 1], bc[t - 1])
    return bm, bc


def sensing(sc: Scenario, muav_battery: np.ndarray) -> np.ndarray:
    """Which MUAV senses in which slot, (T + 1, N) booleans, from the charges after each slot (row 0: slot 0).

    With ``energy.depleted = "sense"`` every MUAV does.  With ``"stop"`` MUAV n senses in slot t only if its
    charge has not ended below zero in any slot up to t (row 0 included): the slot it could not pay for
    carries no measurement, nor does any later one, even if WPT brings the charge back.  A plan that keeps
    C2 is scored the same either way, so the whole-horizon OCP (which imposes C2) needs no such rule.
    """
    bm = np.asarray(muav_battery, dtype=float)
    if sc.energy.depleted == "sense":
        return np.ones(bm.shape, dtype=bool)
    return np.minimum.accumulate(bm, axis=0) >= 0


def numerical_fault(plan: Plan, metrics: Metrics) -> str:
    """What of a scored plan is not a finite float64, from which slot; "" when all is sound.

    The one numerical-health check of every score (docs/scenario.md): positions, powers, admissions,
    rho and the position bound, both tiers' charges, the uplink rates and the residuals must be finite
    (a residual may be NaN only where its constraint has no terms), and rho = tr(J^-1) must be positive.
    A target that flies into a hovering MUAV (range 0: infinite information) fails it, for instance.
    """
    checks = (("MUAV positions", plan.muav), ("CUAV positions", plan.cuav), ("WPT powers", plan.wpt_power),
              ("admission", plan.admission), ("rho", metrics.rho), ("position bound", metrics.pos_bound),
              ("MUAV battery", metrics.muav_battery), ("CUAV battery", metrics.cuav_battery),
              ("uplink rate", metrics.rate[1:]))
    for name, values in checks:
        bad = ~np.isfinite(np.asarray(values, dtype=float))
        if bad.any():
            slot = int(np.argwhere(bad)[0][0]) + (name == "uplink rate")
            return f"{name} not finite from slot {slot}"
    for name in CONSTRAINTS:
        bad = np.isinf(metrics.residuals[name])
        if bad.any():
            return f"{name} residual infinite from slot {int(np.argmax(bad))}"
    if np.any(metrics.rho <= 0):
        return f"rho <= 0 from slot {int(np.argmax(metrics.rho <= 0))} (J[t] cannot be inverted in float64)"
    return ""


def evaluate(plan: Plan, target_pos: np.ndarray, sc: Scenario, tol: float = DEFAULT_TOL,
             initial: InitialState | None = None) -> Metrics:
    """Score `plan` against the realised target positions `target_pos` (shape (T + 1, 3), m).

    Parameters
    ----------
    plan : Plan
        Decisions over slots 0..T.
    target_pos : ndarray
        True target positions xi[t]; extra slots beyond the plan's horizon are ignored.
    sc : Scenario
    tol : float
        Residuals above `tol` count as violations.
    initial : InitialState, optional
        The state at slot 0 (default: the scenario's layout, charges and prior J0).  Only a
        receding-horizon window (`rhao.mpc`) passes another one; a mission plan is always scored
        from the scenario's.

    Returns
    -------
    Metrics
        With `Metrics.fault` set (and `feasible` False) where the score is not finite.
    """
    with np.errstate(all="ignore"):          # a non-finite value is reported in `fault`, not as a warning
        return _evaluate(plan, target_pos, sc, tol, initial)


def _evaluate(plan: Plan, target_pos: np.ndarray, sc: Scenario, tol: float, initial: InitialState | None
              ) -> Metrics:
    T = plan.horizon
    if np.any(~np.isfinite(plan.delta[1:])):
        raise ValueError(f"plan '{plan.method}': delta is not finite in slots 1..{T}")
    if plan.muav.shape[1] != sc.n or plan.cuav.shape[1] != sc.m:
        raise ValueError(f"plan '{plan.method}' has {plan.muav.shape[1]} MUAVs and {plan.cuav.shape[1]} CUAVs, "
                         f"the scenario N = {sc.n} and M = {sc.m}")
    muav0, cuav0 = (sc.muav_initial, sc.cuav_initial) if initial is None else (initial.muav, initial.cuav)
    off = np.concatenate([np.linalg.norm(plan.muav[0] - muav0, axis=-1), np.linalg.norm(plan.cuav[0] - cuav0, axis=-1)])
    if not np.all(off <= START_TOL):                          # a NaN position too
        raise ValueError(f"plan '{plan.method}': slot 0 positions differ from the "
                         f"{'scenario' if initial is None else 'given'}'s initial layout by {np.max(off):.3g} m "
                         f"(allowed {START_TOL:g} m)")
    target_pos = np.asarray(target_pos)[: T + 1]
    if target_pos.shape != (T + 1, 3):
        raise ValueError(f"target path has shape {target_pos.shape}, expected ({T + 1}, 3) or longer")
    delta = np.clip(plan.delta, 0.0, 1.0)
    delta[0] = np.nan

    bm, bc = battery_trajectories(sc, plan, initial)
    J = pcrb_trajectory(sc, plan.muav, np.where(sensing(sc, bm), delta, 0.0), target_pos,
                        None if initial is None else np.linalg.inv(initial.covariance))
    rho = np.array([model.rho(j) for j in J])
    pos = np.array([model.position_bound(j) for j in J])
    rate = np.array([[model.uplink_rate(plan.muav[t, n], delta[t, n], sc.radio) for n in range(sc.n)]
                     for t in range(T + 1)])

    e, fl, r = sc.energy, sc.fleet, sc.radio
    a, p = plan.admission, plan.wpt_power
    link = np.linalg.norm(plan.muav[:, :, None, :] - plan.cuav[:, None, :, :], axis=-1)  # (T+1, N, M)
    step_m = np.linalg.norm(np.diff(plan.muav, axis=0), axis=-1)
    step_c = np.linalg.norm(np.diff(plan.cuav, axis=0), axis=-1)
    pad = lambda x: np.concatenate([np.full((1,) + x.shape[1:], np.nan), x])  # noqa: E731 - slot-0 row
    terms = {
        "C1": (r.rate_min - rate) / _scale(r.rate_min),
        "C2": np.maximum(-bm, bm - e.muav_battery_max) / e.muav_battery_max,
        "C3": np.maximum(-bc, bc - e.cuav_battery_max) / e.cuav_battery_max,
        "C4a": np.minimum(a, 1 - a),
        "C4b": a.sum(axis=1) - 1,
        "C4c": a.sum(axis=2) - 1,
        "C5a": np.maximum(-p, p - a * e.p_wpt_max) / _scale(e.p_wpt_max),
        "C5b": a * (link - e.d_wpt) / e.d_wpt,
        "C6a": pad((step_m - fl.v_max_muav * sc.tau) / _scale(fl.v_max_muav * sc.tau)),
        "C6b": pad((step_c - fl.v_max_cuav * sc.tau) / _scale(fl.v_max_cuav * sc.tau)),
        "C7a": (fl.d_safe - _pair_gaps(plan.muav)) / _scale(fl.d_safe),
        "C7b": (fl.d_safe - _pair_gaps(plan.cuav)) / _scale(fl.d_safe),
        "C8": np.maximum(-plan.delta, plan.delta - 1),
        "Ha": np.abs(plan.muav[..., 2] - fl.altitude) / _scale(fl.altitude),
        "Hb": np.abs(plan.cuav[..., 2] - fl.altitude) / _scale(fl.altitude),
    }
    residuals = {}
    for name, v in terms.items():
        w = _worst(np.asarray(v, dtype=float))
        w[0] = np.nan
        residuals[name] = w
    rate[0] = np.nan
    metrics = Metrics(rho=rho, pos_bound=pos, muav_battery=bm, cuav_battery=bc, rate=rate,
                      residuals=residuals, fim=J, tol=tol)
    metrics.fault = numerical_fault(plan, metrics)
    return metrics
