"""A certified lower bound on (P): a convex relaxation of the whole-horizon problem, solved by Clarabel.

Every plan the evaluator calls feasible gives J[t] = Phi(J[t-1]) + sum_n M_n[t] (eq. pcrb_update), with
Phi(X) = (F X^-1 F^T + Q)^-1 and M_n[t] = c u u^T the rank-one position FIM of MUAV n (eq. fim_single:
c = delta P_tx / (kappa_s d^4), u the unit vector from the target to the MUAV).  The relaxation keeps

* the recursion as J[t] = Y[t] + E sum_n M_n[t] E^T with Y[t] <= Phi(J[t-1]) (Loewner order; E embeds the
  3x3 position block).  With G = F^-1 Q F^-T = L L^T (L over the nonzero eigenvalues of G), Woodbury gives

      Y <= Phi(X)  <=>  [[X - F^T Y F, X L], [L^T X, I + L^T X L]] >= 0,

  linear in (X, Y) (`phi_lmi`).  Phi is monotone, so every feasible plan's J[t] satisfies the relaxed chain;
* M_n[t] symmetric positive semi-definite (the rank-one condition is dropped), with the valid cuts of
  `Cuts`, computed from the true target path and the set of positions MUAV n can reach by slot t (the
  disk of radius v_max tau t around its start at altitude H, C6a);

and drops C2-C5 and C7 (batteries, admission, WPT, collisions).  Its optimum is therefore below the
evaluated mean rho of every plan, causal or clairvoyant, that meets C1, C6a and C8 on that realisation,
within the evaluator's tolerance (`DEFAULT_TOL`: the cuts widen the reachable disk and the C1 cap by it).

Certification.  The value reported is Clarabel's *dual* objective of the conic problem cvxpy builds,
taken only when Clarabel's status is ``Solved``: by weak duality it is below the relaxation's optimum,
hence below every feasible plan, provided the dual iterate is feasible.  Clarabel stops when the primal
and dual residuals are below ``tol_feas`` and the duality gap below ``tol_gap_abs`` / ``tol_gap_rel``
(`SOLVER_OPTIONS`: 1e-7, relative), so the certificate holds to that relative accuracy, far below the
per-cent brackets it is used for; `Bound` records the status, both objectives, the gap and the residuals.
Any other status gives ``certified = False`` and a NaN value.

The problem is solved in congruence-scaled coordinates (`_relaxation`): unscaled, the FIM spans seven
decades, Clarabel stalls, and its relative residuals certify little.  It is rebuilt per realisation rather
than kept as a cvxpy DPP problem with Parameters, whose compilation of the ~7 N T cut coefficients costs far
more than compiling the problem with constants.  Measurements behind both choices: docs/reference.md.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from . import model
from .evaluate import DEFAULT_TOL
from .realisation import Realisation
from .scenario import Scenario

# Clarabel's stopping tolerances (relative residuals and gap).  Its default, 1e-8, is at the edge of what
# double precision reaches here: some instances then end AlmostSolved (docs/reference.md).
SOLVER_OPTIONS = {"tol_feas": 1e-7, "tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "max_iter": 500}


@dataclass(frozen=True)
class Bound:
    """The relaxation's answer on one realisation.

    Attributes
    ----------
    value : float
        Certified lower bound on the mean rho of every feasible plan, m^2 + (m/s)^2: Clarabel's dual
        objective (or its primal one, should that be lower by rounding); NaN unless ``certified``.
    primal : float
        The relaxation's primal objective at Clarabel's iterate (>= value by the duality gap).
    status : str
        Clarabel's status (``Solved`` is the only certifying one).
    certified : bool
        status is ``Solved``.
    duality_gap : float
        primal - dual objective.
    primal_residual, dual_residual : float
        Clarabel's relative residuals at the returned iterate.
    iterations : int
    wall_time : float
        Seconds for the build (cuts, cvxpy's compilation) and the Clarabel solve.
    slot_rho : ndarray (T + 1,)
        tr(J[t]^-1) of the relaxation's J[t] (slot 0: the prior's); not a bound slot by slot, only their
        mean is (a plan may trade one slot against another).
    """
    value: float
    primal: float
    status: str
    certified: bool
    duality_gap: float
    primal_residual: float
    dual_residual: float
    iterations: int
    wall_time: float
    slot_rho: np.ndarray


def phi_lmi(x, y, f: np.ndarray, ell: np.ndarray):
    """The matrix [[X - F^T Y F, X L], [L^T X, I + L^T X L]], PSD exactly when Y <= Phi(X) (module docstring).

    Works on numpy arrays and cvxpy expressions alike; L is `noise_factor(F, Q)` (or its scaled form).
    """
    r = ell.shape[1]
    if isinstance(x, np.ndarray) and isinstance(y, np.ndarray):
        return np.block([[x - f.T @ y @ f, x @ ell], [ell.T @ x, np.eye(r) + ell.T @ x @ ell]])
    return cp.bmat([[x - f.T @ y @ f, x @ ell], [ell.T @ x, np.eye(r) + ell.T @ x @ ell]])


def noise_factor(f: np.ndarray, q: np.ndarray) -> np.ndarray:
    """L with L L^T = F^-1 Q F^-T, over its eigenvalues above 1e-12 of the largest (Q is singular in z
    unless the vertical axis is noisy)."""
    finv = np.linalg.inv(f)
    g = finv @ q @ finv.T
    w, v = np.linalg.eigh((g + g.T) / 2)
    keep = w > 1e-12 * max(w.max(), 1e-300)
    return v[:, keep] * np.sqrt(w[keep])


# ---------------------------------------------------------------------------------------------
# Valid cuts on M_n[t], from the reachable disks and the true target path
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Cuts:
    """Per (slot t = 1..T, MUAV n) coefficients of the cuts, each valid for every feasible plan.

    With d the 3-D and h the horizontal range from the target to the MUAV, dz = H - z_target, and the
    MUAV anywhere in its reachable disk (horizontal range in [h_lo, h_hi], so d >= d_lo =
    sqrt(dz^2 + h_lo^2)), M = c u u^T has tr M = c, M_zz = c dz^2 / d^2, tr M_h = c h^2 / d^2.  Then

    * trace cap: c = delta P / (kappa d^4) <= delta_cap P / (kappa d_lo^4), written
      ``trace_scale * c <= delta_cap`` with trace_scale = kappa d_lo^4 / P, where delta_cap bounds delta
      over the disk by C1 (delta <= 1 - R_th / capacity(q), largest at the disk point nearest the BS)
      and C8;
    * vertical share: h_lo^2 M_zz <= dz^2 tr M_h <= h_hi^2 M_zz (tr M_h / M_zz = h^2 / dz^2);
    * vertical floor: from delta <= delta_cap, d^2 <= sqrt(delta_cap P / (kappa c)), so
      M_zz >= dz^2 sqrt(kappa / (delta_cap P)) c^(3/2) = (g c)^(3/2), as two rotated second-order cones
      s^2 <= g c, (g c)^2 <= M_zz s;
    * bearing cone: while the disk excludes the target's horizontal position (distance D from the disk's
      centre to it above the radius r), the horizontal bearing lies within alpha = asin(r / D) of the
      centre's bearing e, so e^T M_h e >= cos^2(alpha) tr M_h, written <W, M_h> >= 0 with
      W = e e^T - cos^2(alpha) I (W = 0 otherwise);
    * direction cone: u lies within beta of u0, the direction from the target to the disk's centre, where
      beta bounds the angle the disk subtends around u0 (`_direction_cone`), so
      u0^T M u0 >= cos^2(beta) tr M, written <W3, M> >= 0 with W3 = u0 u0^T - cos^2(beta) I (W3 = 0 when
      beta >= 90 deg).  Early in the mission the disk is small and far, and this cut makes M nearly
      rank one in the right direction: it is what couples a MUAV's horizontal and vertical information.
    """
    trace_scale: np.ndarray      # (T, N)
    delta_cap: np.ndarray        # (T, N)
    h_lo2: np.ndarray            # (T, N), m^2
    h_hi2: np.ndarray            # (T, N), m^2
    dz2: np.ndarray              # (T, N), m^2
    floor: np.ndarray            # (T, N): g = (dz^2 sqrt(kappa / (delta_cap P)))^(2/3); 0 where delta_cap = 0
    cone: np.ndarray             # (T, N, 3): W's entries (xx, xy, yy)
    cone3: np.ndarray            # (T, N, 6): W3's entries (xx, xy, xz, yy, yz, zz)


def path_cuts(sc: Scenario, path: np.ndarray, horizon: int, tol: float = DEFAULT_TOL) -> Cuts:
    """The cut coefficients for target path `path` (>= T + 1 rows, m), widened by the evaluator's `tol`."""
    T, N, r = horizon, sc.n, sc.radio
    start = sc.muav_initial[:, :2]                                            # (N, 2)
    radius = sc.fleet.v_max_muav * sc.tau * (1 + tol) * np.arange(1, T + 1) + 1e-9   # (T,), m
    target = np.asarray(path, dtype=float)[1: T + 1]                         # (T, 3)
    rel = start[None, :, :] - target[:, None, :2]                            # (T, N, 2): target -> centre
    dist = np.linalg.norm(rel, axis=-1)                                      # D
    h_lo = np.maximum(dist - radius[:, None], 0.0)
    h_hi = dist + radius[:, None]
    dz2 = np.broadcast_to(((sc.fleet.altitude - target[:, 2]) ** 2)[:, None], (T, N)).copy()
    # C1: delta <= 1 - R_th / capacity, largest where the capacity is: at the disk point nearest the BS
    bs = np.asarray(r.bs_position, dtype=float)
    to_bs = np.linalg.norm(start - bs[:2], axis=1)                           # (N,)
    near = np.maximum(to_bs[None, :] - radius[:, None], 0.0)                 # (T, N) horizontal range to BS
    best_q = np.stack([bs[0] + near, np.full_like(near, bs[1]), np.full_like(near, sc.fleet.altitude)], axis=-1)
    capacity = np.vectorize(lambda x, y, z: float(model.uplink_capacity(np.array([x, y, z]), r)))(
        best_q[..., 0], best_q[..., 1], best_q[..., 2])
    delta_cap = np.clip(1 - r.rate_min * (1 - tol) / capacity, 0.0, 1.0)
    d_lo2 = dz2 + h_lo ** 2
    # eq. range_crb through `model`: 1/sigma^2 = range_information(d^2, delta), so the largest information per
    # unit delta at d_lo is range_information(d_lo^2, 1), and delta P / kappa = range_information(1 m^2, delta)
    with np.errstate(divide="ignore"):
        k = dz2 / np.sqrt(model.range_information(1.0, delta_cap, r))
        trace_scale = 1 / model.range_information(d_lo2, 1.0, r)
    floor = np.where(delta_cap > 0, k, 0.0) ** (2 / 3)
    cone = np.zeros((T, N, 3))
    outside = dist > radius[:, None]
    e = rel / np.maximum(dist, 1e-300)[..., None]
    cos2 = 1 - (radius[:, None] / np.maximum(dist, 1e-300)) ** 2
    cone[..., 0] = np.where(outside, e[..., 0] ** 2 - cos2, 0.0)
    cone[..., 1] = np.where(outside, e[..., 0] * e[..., 1], 0.0)
    cone[..., 2] = np.where(outside, e[..., 1] ** 2 - cos2, 0.0)
    centre = np.concatenate([np.broadcast_to(start, (T, N, 2)), np.full((T, N, 1), sc.fleet.altitude)], axis=-1)
    cone3 = _direction_cone(centre - target[:, None, :], radius, np.sqrt(d_lo2))
    return Cuts(trace_scale=trace_scale, delta_cap=delta_cap, h_lo2=h_lo ** 2,
                 h_hi2=h_hi ** 2, dz2=dz2, floor=floor, cone=cone, cone3=cone3)


def _direction_cone(w: np.ndarray, radius: np.ndarray, d_lo: np.ndarray, samples: int = 720) -> np.ndarray:
    """W3 = u0 u0^T - cos^2(beta) I per (slot, MUAV), u0 = w / |w|, w (T, N, 3) from the target to the disk's
    centre, the disk horizontal with radius `radius` (T,).

    The angle between u0 and the direction to a disk point is quasi-convex on the cone of directions
    (its sublevel sets are circular cones), so its maximum over the disk is on the rim.  The rim is
    sampled at `samples` bearings; between two samples the direction turns by at most
    (pi / samples) r / d_lo (the rim moves at r per radian, at range >= d_lo), which is added to the
    sampled maximum, so beta is a rigorous upper bound.
    """
    theta = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    rim = np.stack([np.cos(theta), np.sin(theta), np.zeros(samples)], axis=-1)          # (S, 3)
    points = w[..., None, :] + radius[:, None, None, None] * rim                        # (T, N, S, 3)
    u0 = w / np.linalg.norm(w, axis=-1, keepdims=True)
    cosang = np.einsum("tnsk,tnk->tns", points, u0) / np.linalg.norm(points, axis=-1)
    beta = np.arccos(np.clip(cosang.min(axis=-1), -1.0, 1.0))
    beta = beta + np.pi / samples * radius[:, None] / np.maximum(d_lo, 1e-300)
    cos2 = np.where(beta < np.pi / 2, np.cos(np.minimum(beta, np.pi / 2)) ** 2, 0.0)
    outer = u0[..., :, None] * u0[..., None, :]
    w3 = np.where((beta < np.pi / 2)[..., None, None], outer - cos2[..., None, None] * np.eye(3), 0.0)
    iu = ([0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2])
    return w3[..., iu[0], iu[1]]


# ---------------------------------------------------------------------------------------------
# The relaxation of one realisation
# ---------------------------------------------------------------------------------------------

def _information_cap(sc: Scenario, cuts: Cuts, horizon: int) -> np.ndarray:
    """J_cap[t] = Phi(J_cap[t-1]) + sum_n cap_n[t] E I_3 E^T: above every feasible J[t] (M_n <= tr(M_n) I and
    Phi is monotone).  Only its diagonal is used, to scale the relaxation."""
    F, Q, J0 = model.dynamics(sc)
    with np.errstate(divide="ignore"):
        cap = np.where(cuts.trace_scale > 0, cuts.delta_cap / cuts.trace_scale, np.inf).sum(axis=1)
    J = [J0]
    for t in range(horizon):
        info = np.zeros((6, 6))
        info[:3, :3] = np.eye(3) * min(cap[t], 1e12)
        J.append(model.pcrb_update(J[-1], F, Q, info))
    return np.array(J)


def _relaxation(sc: Scenario, cuts: Cuts, horizon: int) -> tuple[cp.Problem, list]:
    """The conic problem and its per-slot FIM expressions J[t], t = 1..T.

    Scaling: Clarabel's stopping test is in the problem's own coordinates, where J[t] spans ~1e-2 (prior
    position information) to ~1e5 (vertical velocity, which no process noise blurs by default); solved as
    is, it stalls at AlmostSolved.  The variables are therefore the congruence-scaled J~[t] = D_t J[t] D_t
    with D_t = diag(J_cap[t])^(-1/2) (`_information_cap`), an automorphism of the PSD cone: the same
    problem, with every matrix of order one.  In these coordinates Y <= Phi(X) reads as `phi_lmi` with
    F~ = D_t^-1 F D_{t-1} and L~ = D_{t-1}^-1 L, and tr(J^-1) = tr(D_t J~^-1 D_t) = min tr(S) subject to
    [[S, D_t], [D_t, J~]] >= 0.
    """
    T, N = horizon, sc.n
    F, Q, J0 = model.dynamics(sc)
    ell = noise_factor(F, Q)
    D = [np.diag(np.diag(j) ** -0.5) for j in _information_cap(sc, cuts, T)]
    zeros = np.zeros((3, 3))
    cons, fims, objective = [], [], 0
    prev = D[0] @ J0 @ D[0]
    for k in range(T):
        d_prev, d_now = D[k], D[k + 1]
        f_s = np.linalg.inv(d_now) @ F @ d_prev
        ell_s = np.linalg.inv(d_prev) @ ell
        y = cp.Variable((6, 6), symmetric=True)
        m_s = [cp.Variable((3, 3), PSD=True) for _ in range(N)]
        j = y + cp.bmat([[sum(m_s), zeros], [zeros, zeros]])
        s = cp.Variable((6, 6), symmetric=True)
        cons += [phi_lmi(prev, y, f_s, ell_s) >> 0, cp.bmat([[s, d_now], [d_now, j]]) >> 0]
        objective = objective + cp.trace(s)
        scale = 1 / np.diag(d_now)[:3]                                   # M = diag(scale) M~ diag(scale)
        for n, ms in enumerate(m_s):
            mxx, myy, mzz = ms[0, 0] * scale[0] ** 2, ms[1, 1] * scale[1] ** 2, ms[2, 2] * scale[2] ** 2
            mxy = ms[0, 1] * scale[0] * scale[1]
            c, hh = mxx + myy + mzz, mxx + myy
            root = cp.Variable(nonneg=True)                                # sqrt(g c), see Cuts.floor
            w = cuts.cone[k, n]
            cons += [cuts.trace_scale[k, n] * c <= cuts.delta_cap[k, n],
                     cuts.h_lo2[k, n] * mzz <= cuts.dz2[k, n] * hh,
                     cuts.dz2[k, n] * hh <= cuts.h_hi2[k, n] * mzz,
                     cp.square(root) <= cuts.floor[k, n] * c,
                     cp.quad_over_lin(cuts.floor[k, n] * c, root) <= mzz,
                     w[0] * mxx + 2 * w[1] * mxy + w[2] * myy >= 0,
                     _inner(cuts.cone3[k, n], ms, scale) >= 0]
        fims.append((j, d_now))
        prev = j
    return cp.Problem(cp.Minimize(objective / T), cons), fims


def lower_bound(sc: Scenario, target: Realisation | np.ndarray, horizon: int | None = None) -> Bound:
    """Certified lower bound on the mean rho of every feasible plan of (P) on one realisation.

    Parameters
    ----------
    sc : Scenario
    target : Realisation or ndarray (>= T + 1, 3)
        The realisation (its true target path is used) or the true target positions, m.
    horizon : int, optional
        Number of slots T (default sc.horizon).

    Returns
    -------
    Bound
        ``value`` is NaN unless Clarabel reports ``Solved`` (module docstring).
    """
    t0 = time.perf_counter()
    T = sc.horizon if horizon is None else int(horizon)
    path = target.target_positions if isinstance(target, Realisation) else np.asarray(target, dtype=float)
    if path.ndim != 2 or path.shape[0] < T + 1 or path.shape[1] != 3:
        raise ValueError(f"target path has shape {path.shape}, expected ({T + 1}, 3) or longer")
    problem, fims = _relaxation(sc, path_cuts(sc, path, T), T)
    data, chain, inverse = problem.get_problem_data(cp.CLARABEL, solver_opts=SOLVER_OPTIONS)
    raw = chain.solve_via_data(problem, data, warm_start=False, verbose=False, solver_opts=SOLVER_OPTIONS)
    status = str(raw.status)
    certified = status == "Solved"
    primal = dual = np.nan
    slot_rho = np.full(T + 1, np.nan)
    slot_rho[0] = float(np.trace(np.linalg.inv(model.prior_fim(sc.target))))
    if status in ("Solved", "AlmostSolved"):
        with warnings.catch_warnings():                  # cvxpy warns on inaccurate statuses; ours is recorded
            warnings.simplefilter("ignore")
            problem.unpack_results(raw, chain, inverse)
        offset = float(problem.value) - float(raw.obj_val)             # cvxpy's constant term (zero here)
        primal, dual = float(raw.obj_val) + offset, float(raw.obj_val_dual) + offset
        if certified:
            slot_rho[1:] = [float(np.trace(d @ np.linalg.inv(_sym(j.value)) @ d)) for j, d in fims]
    return Bound(value=min(primal, dual) if certified else np.nan, primal=primal, status=status, certified=certified,
                 duality_gap=primal - dual, primal_residual=float(raw.r_prim), dual_residual=float(raw.r_dual),
                 iterations=int(raw.iterations), wall_time=time.perf_counter() - t0, slot_rho=slot_rho)


def _inner(w3: np.ndarray, ms, scale: np.ndarray):
    """<W3, M> for W3 given by its entries (xx, xy, xz, yy, yz, zz) and M = diag(scale) M~ diag(scale)."""
    terms = 0
    for (i, j), wij in zip(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), w3, strict=True):
        if wij != 0:
            terms = terms + (1 if i == j else 2) * wij * scale[i] * scale[j] * ms[i, j]
    return terms


def _sym(a: np.ndarray) -> np.ndarray:
    return (a + a.T) / 2
