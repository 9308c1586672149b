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
  disk of radius v_max tau t around its start, at altitude H within the evaluator's band, C6a and Ha), the
  support cuts of the first SUPPORT_SLOTS slots among them (`_support`);

and drops C2-C5 and C7 (batteries, admission, WPT, collisions).  Its optimum is therefore below the
evaluated mean rho of every plan, causal or clairvoyant, that meets C1, C6a, C8 and Ha on that realisation,
within the evaluator's tolerance (`DEFAULT_TOL`: the cuts widen the reachable disk, the altitude and the C1 cap
by it).

Certification.  Clarabel's dual objective is not a bound by itself: its iterate z is only nearly dual feasible
(its stopping test is on residuals normalised by the data, and where the data span many decades, as at
kappa_s = 1e-12, a normalised residual that passes leaves |A'z + q| at 1e-3 and z slightly outside the PSD
cone), and plans were found 1e-4 below it.  The value reported is therefore a verified bound in the style of
Jansson and Neumaier (`verified_bound`): z is moved into the dual cone (`dual_cone_point`), and the remaining
dual infeasibility r = A'z + q is priced over a box that contains the point of every feasible plan (`_box`,
from the trace caps, the information cap and the covariance propagated without measurements):
q'x >= -b'z + sum_i min(r_i lo_i, r_i hi_i) for every such x, with every rounding error of that sum enclosed
by a priori bounds.  It is computed for the statuses in CERTIFYING (``Solved`` and ``AlmostSolved``); it holds
for any z, so the status only says how good z is.  The correction (dual objective minus the bound) is about
1e-7 to 1e-5 relative on the default scenarios and 4e-3 at kappa_s = 1e-12 (docs/reference.md).  What it certifies:
every plan that meets C1, C6a, C8 and the model's altitude and start (which the evaluator checks) on that
realisation has a mean rho at least `Bound.value`, to the rounding of the evaluator's own arithmetic.

The problem is solved in congruence-scaled coordinates (`_relaxation`): unscaled, the FIM spans seven
decades, Clarabel stalls, and its relative residuals certify little.  It is assembled per realisation directly
in Clarabel's standard form (min q'x s.t. A x + s = b, s in K) with numpy and scipy.sparse, every block for all
slots and MUAVs at once; the assembly costs a few hundredths of a second at T = 60, the solve the rest.
Measurements: docs/reference.md and docs/benchmarks.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import numpy as np
from scipy import sparse

from . import model
from .evaluate import DEFAULT_TOL, START_TOL
from .realisation import Realisation
from .scenario import Scenario

# Clarabel's stopping tolerances (relative residuals and gap).  Its default, 1e-8, is beyond what double
# precision reaches here, and a residual tolerance of 1e-7 too: 2 of the 14 default runs at T = 60 and 120 then
# end AlmostSolved with a dual residual of 1.01-1.02e-7 (docs/reference.md).
SOLVER_OPTIONS = {"tol_feas": 1e-6, "tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "max_iter": 500}
# The statuses whose dual iterate is turned into a verified bound (`verified_bound`); any other status (an
# iteration cap, insufficient progress, a numerical error) certifies nothing.
CERTIFYING = ("Solved", "AlmostSolved")
# The information caps scale the relaxation (`_information_cap`); a cap above CAP_CLIP (a MUAV that can reach
# the target's horizontal position at the target's altitude) is clipped there, and the box of `_box` has no
# finite bound on that slot's information, so no bound is certified.
CAP_CLIP = 1e12
# Relative margin of the box over the bounds it is computed from (`_box`): it covers the rounding of the
# recursions that compute them, and costs the same fraction of the correction term.
BOX_MARGIN = 1e-2
# Support-function cuts w^T M_n[t] w <= sigma_n[t](w) (`_support`) in SUPPORT_DIRECTIONS directions per slot and
# MUAV (`_directions`), for the first SUPPORT_SLOTS slots, where the reachable disks are small and the bound's slack
# sits (docs/reference.md: more directions tighten the bound a little, at a cost about proportional to their number).
# RING_SHARE of them lie in the band RING_ANGLE..90 deg from the direction u0 to the disk's centre, where the
# relaxation leaks information that no range from the disk can carry; the rest spread over the hemisphere.
SUPPORT_SLOTS = 4
SUPPORT_DIRECTIONS = 150
RING_SHARE = 0.8
RING_ANGLE = 60.0
_U = np.finfo(float).eps / 2                  # unit roundoff
# Where the first solve certifies nothing, a second one with a stronger static regularisation (Clarabel's default
# 1e-8): measured at radio.kappa_s = 1e-13 (N = 3, T = 10, run 0) the first ends AlmostDualInfeasible after 2
# iterations and this one Solved; the verified bound holds for either's dual iterate (docs/reference.md).
RETRY_OPTIONS = {"static_regularization_constant": 1e-7}


@dataclass(frozen=True)
class Bound:
    """The relaxation's answer on one realisation.

    Attributes
    ----------
    value : float
        Certified lower bound on the mean rho of every feasible plan, m^2 + (m/s)^2: the verified bound
        (`verified_bound`) from Clarabel's dual iterate; NaN unless ``certified``.
    primal, dual : float
        The relaxation's primal and dual objectives at Clarabel's iterate, as Clarabel reports them (NaN
        unless the status is in CERTIFYING).  Neither is a bound by itself.
    status : str
        Clarabel's status.
    certified : bool
        The status is in CERTIFYING and the verified bound is finite and positive.
    retried : bool
        The first solve certified nothing, so a second one with RETRY_OPTIONS was made (its answer is reported
        where it certifies, else the first's).
    correction : float
        dual - value: what the verification costs (the dual's infeasibility priced over the box, and rounding).
    duality_gap : float
        primal - dual objective.
    primal_residual, dual_residual : float
        Clarabel's relative residuals at the returned iterate.
    iterations : int
    wall_time : float
        Seconds for the build (cuts, the assembly) and the Clarabel solve.
    slot_rho : ndarray (T + 1,)
        tr(J[t]^-1) of the relaxation's J[t] (slot 0: the prior's); not a bound slot by slot, only their
        mean is (a plan may trade one slot against another).
    """
    value: float
    primal: float
    dual: float
    status: str
    certified: bool
    retried: bool
    correction: float
    duality_gap: float
    primal_residual: float
    dual_residual: float
    iterations: int
    wall_time: float
    slot_rho: np.ndarray


def phi_lmi(x: np.ndarray, y: np.ndarray, f: np.ndarray, ell: np.ndarray) -> np.ndarray:
    """The matrix [[X - F^T Y F, X L], [L^T X, I + L^T X L]], PSD exactly when Y <= Phi(X) (module docstring).

    L is `noise_factor(F, Q)` (or its scaled form).  Every argument may carry leading batch axes
    (x, y, f: (..., 6, 6); ell: (..., 6, r)), broadcast against each other; so does the result.
    """
    x, y, f, ell = (np.asarray(a, dtype=float) for a in (x, y, f, ell))
    r = ell.shape[-1]
    batch = np.broadcast_shapes(x.shape[:-2], y.shape[:-2], f.shape[:-2], ell.shape[:-2])
    x, y, f, ell = (np.broadcast_to(a, batch + a.shape[-2:]) for a in (x, y, f, ell))
    ft, lt = np.swapaxes(f, -1, -2), np.swapaxes(ell, -1, -2)
    top = np.concatenate([x - ft @ y @ f, x @ ell], axis=-1)
    bottom = np.concatenate([lt @ x, np.eye(r) + lt @ x @ ell], axis=-1)
    return np.concatenate([top, bottom], axis=-2)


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

    With d the 3-D and h the horizontal range from the target to the MUAV, dz = |z - z_target| in
    [dz_lo, dz_hi] (z within the evaluator's altitude band |z - H| <= tol H, Ha), and the MUAV anywhere in its
    reachable disk (horizontal range in [h_lo, h_hi], so d >= d_lo = sqrt(dz_lo^2 + h_lo^2)), M = c u u^T has
    tr M = c, M_zz = c dz^2 / d^2, tr M_h = c h^2 / d^2.  Then

    * trace cap: c = delta P / (kappa d^4) <= delta_cap P / (kappa d_lo^4), written
      ``trace_scale * c <= delta_cap`` with trace_scale = kappa d_lo^4 / P, where delta_cap bounds delta
      over the disk by C1 (delta <= 1 - R_th / capacity(q), largest at the disk point nearest the BS)
      and C8;
    * vertical share: h_lo^2 M_zz <= dz_hi^2 tr M_h and dz_lo^2 tr M_h <= h_hi^2 M_zz (tr M_h / M_zz =
      h^2 / dz^2);
    * vertical floor: from delta <= delta_cap, d^2 <= sqrt(delta_cap P / (kappa c)), so
      M_zz >= dz_lo^2 sqrt(kappa / (delta_cap P)) c^(3/2) = (g c)^(3/2), as two rotated second-order cones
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
    dz_lo2: np.ndarray           # (T, N), m^2: the least (z - z_target)^2 within the evaluator's altitude band
    dz_hi2: np.ndarray           # (T, N), m^2: the largest
    floor: np.ndarray            # (T, N): g = (dz_lo^2 sqrt(kappa / (delta_cap P)))^(2/3); 0 where delta_cap = 0
    cone: np.ndarray             # (T, N, 3): W's entries (xx, xy, yy)
    cone3: np.ndarray            # (T, N, 6): W3's entries (xx, xy, xz, yy, yz, zz)
    support: np.ndarray          # (T, N, K): sigma_k >= w_k^T M w_k over the disk (inf: no cut)
    directions: np.ndarray       # (T, N, K, 3): the support cuts' unit directions w_k (`_directions`)


def path_cuts(sc: Scenario, path: np.ndarray, horizon: int, tol: float = DEFAULT_TOL,
              support_slots: int = SUPPORT_SLOTS, directions: int = SUPPORT_DIRECTIONS) -> Cuts:
    """The cut coefficients for target path `path` (>= T + 1 rows, m), widened by the evaluator's `tol`; support
    cuts in `directions` directions in the first `support_slots` slots."""
    T, N, r = horizon, sc.n, sc.radio
    start = sc.muav_initial[:, :2]                                            # (N, 2)
    radius = sc.fleet.v_max_muav * sc.tau * (1 + tol) * np.arange(1, T + 1) + START_TOL   # (T,), m
    target = np.asarray(path, dtype=float)[1: T + 1]                         # (T, 3)
    rel = start[None, :, :] - target[:, None, :2]                            # (T, N, 2): target -> centre
    dist = np.linalg.norm(rel, axis=-1)                                      # D
    h_lo = np.maximum(dist - radius[:, None], 0.0)
    h_hi = dist + radius[:, None]
    # the evaluator accepts |z - H| <= tol H (Ha; H = 0 counts as 1 m), so each vertical offset is an interval
    band = tol * (sc.fleet.altitude if sc.fleet.altitude != 0 else 1.0)
    dz = np.abs(sc.fleet.altitude - target[:, 2])
    dz_lo2 = np.broadcast_to((np.maximum(dz - band, 0.0) ** 2)[:, None], (T, N)).copy()
    dz_hi2 = np.broadcast_to(((dz + band) ** 2)[:, None], (T, N)).copy()
    # C1: delta <= 1 - R_th / capacity, largest where the capacity is: at the disk point nearest the BS, at the
    # altitude band's edge nearer to it
    bs = np.asarray(r.bs_position, dtype=float)
    to_bs = np.linalg.norm(start - bs[:2], axis=1)                           # (N,)
    near = np.maximum(to_bs[None, :] - radius[:, None], 0.0)                 # (T, N) horizontal range to BS
    capacity = np.max([np.vectorize(lambda x, z: float(model.uplink_capacity(np.array([x, bs[1], z]), r)))(
        bs[0] + near, np.full_like(near, z)) for z in (sc.fleet.altitude - band, sc.fleet.altitude + band)], axis=0)
    delta_cap = np.clip(1 - r.rate_min * (1 - tol) / capacity, 0.0, 1.0)
    d_lo2 = dz_lo2 + h_lo ** 2
    # eq. range_crb through `model`: 1/sigma^2 = range_information(d^2, delta), so the largest information per
    # unit delta at d_lo is range_information(d_lo^2, 1), and delta P / kappa = range_information(1 m^2, delta)
    with np.errstate(divide="ignore"):
        k = dz_lo2 / np.sqrt(model.range_information(1.0, delta_cap, r))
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
    cone3 = _direction_cone(centre - target[:, None, :], radius, np.sqrt(d_lo2), band)
    w = _directions(centre - target[:, None, :], directions)               # (T, N, K, 3)
    support = np.full((T, N, directions), np.inf)
    early = min(T, support_slots)
    if early:
        peak = _support(start[None] - target[:early, None, :2], sc.fleet.altitude - target[:early, 2], radius[:early],
                        band, w[:early])                                      # (early, N, K): max (a.w)^2 / |a|^6
        support[:early] = model.range_information(1.0, delta_cap[:early], r)[..., None] * peak
    return Cuts(trace_scale=trace_scale, delta_cap=delta_cap, h_lo2=h_lo ** 2, h_hi2=h_hi ** 2, dz_lo2=dz_lo2,
                dz_hi2=dz_hi2, floor=floor, cone=cone, cone3=cone3, support=support, directions=w)


def _directions(axis: np.ndarray, count: int) -> np.ndarray:
    """(T, N, count, 3) unit directions per (slot, MUAV): round(RING_SHARE count) of them spread evenly (a
    Fibonacci lattice) over the band between RING_ANGLE and 90 deg from `axis` (T, N, 3), the direction from the
    target to the disk's centre, the others over the upper hemisphere (`_hemisphere`).

    Every direction gives a valid cut (sigma bounds w^T M w over the disk for any w), so the choice only decides
    how tight the bound is.  A MUAV's information c u u^T has u within beta of u0 (the direction cone), so in
    directions far from u0 it is small; a relaxed M mixes bearings and puts information there.  Measured at
    T = 60, 150 directions (docs/reference.md): the band lowers the bracket of all nine N = 3, 4, 6 cases
    (N = 3, run 0: 0.565 % -> 0.514 %) for about 8 % more CPU."""
    T, N, _ = axis.shape
    ring = int(round(RING_SHARE * count))
    spread = np.broadcast_to(_hemisphere(count - ring), (T, N, count - ring, 3))
    if ring == 0:
        return np.ascontiguousarray(spread)
    k = np.arange(ring) + 0.5
    z = np.cos(np.radians(RING_ANGLE)) * (1 - k / ring)                     # equal areas on the band
    phi = np.pi * (3 - np.sqrt(5)) * np.arange(ring)
    rho = np.sqrt(1 - z ** 2)
    band = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])        # about e_z
    u = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    other = np.where(np.abs(u[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = np.cross(u, other)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    frame = np.stack([e1, np.cross(u, e1), u], axis=-1)                      # an orthonormal frame, e_z -> u
    return np.concatenate([spread, np.einsum("tnij,kj->tnki", frame, band)], axis=2)


def _hemisphere(count: int) -> np.ndarray:
    """`count` unit vectors spread over the upper hemisphere (a Fibonacci lattice; w and -w give the same cut)."""
    k = np.arange(count) + 0.5
    z = 1 - k / count                                                        # uniform in (0, 1]: equal areas
    phi = np.pi * (3 - np.sqrt(5)) * np.arange(count)
    rho = np.sqrt(1 - z ** 2)
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


def _support(centre: np.ndarray, height: np.ndarray, radius: np.ndarray, band: float, w: np.ndarray,
             rel_tol: float = 1e-3, grid: int = 8, max_rounds: int = 40) -> np.ndarray:
    """Rigorous upper bounds on max (a.w_k)^2 / |a|^6 over the MUAV positions a MUAV can reach, per (slot, MUAV,
    direction): a = q - target, q in the horizontal disk of radius `radius` (S,) around the start (`centre`
    (S, N, 2) is start - target, horizontally), at height `height` (S,) = H - z_target above the target, give or
    take `band`; `w` (S, N, K, 3) are the directions of each (slot, MUAV).

    Branch and bound over square cells: on a cell (centre c, half-widths e, with e_z = band) the exact
    max |a.w| = |c.w| + e.|w| and min |a| = |max(|c| - e, 0)| give an upper bound, and so does Taylor's
    f(c) + grad f(c).e + ||grad^2 f||_max |e|^2 / 2 with the Hessian's norm bounded over the cell (second order:
    the cells near the maximum need not be small); the disk points among the cells' centres give a lower one.
    Cells whose upper bound is within (1 + rel_tol) of the best lower bound are dropped, the others split in
    four, until none is left (or `max_rounds`); the answer is the larger of the best lower bound times
    (1 + rel_tol) and every cell left's upper bound, raised by 1e-12 for rounding.  So it is an upper bound on
    the maximum, and within rel_tol of it when the search ends.
    """
    S, N, _ = centre.shape
    K = w.shape[2]
    problems = S * N * K
    # one problem per (slot, MUAV, direction); a cell is (problem, x, y, half-width)
    slot = np.repeat(np.arange(S), N * K)
    muav = np.tile(np.repeat(np.arange(N), K), S)
    direction = np.tile(np.arange(K), S * N)
    u = (np.arange(grid) + 0.5) / grid * 2 - 1                              # cell centres in [-1, 1]
    gx, gy = (g.ravel() for g in np.meshgrid(u, u))
    prob = np.repeat(np.arange(problems), grid * grid)
    half = np.repeat(radius[slot] / grid, grid * grid)
    x = np.repeat(radius[slot], grid * grid) * np.tile(gx, problems)
    y = np.repeat(radius[slot], grid * grid) * np.tile(gy, problems)
    best = np.zeros(problems)
    upper = np.zeros(problems)
    unbounded = np.zeros(problems, dtype=bool)
    # per problem: the disk's centre from the target, the height, the direction, the disk's radius
    px, py = centre[slot, muav, 0], centre[slot, muav, 1]
    pz, rad2 = height[slot], radius[slot] ** 2
    wx, wy, wz = (w[slot, muav, direction, i] for i in range(3))
    spread, lift = np.abs(wx) + np.abs(wy), band * np.abs(wz)
    vertical = np.maximum(np.abs(pz) - band, 0.0) ** 2

    def bounds(prob, x, y, half):
        ax, ay, az = px[prob] + x, py[prob] + y, pz[prob]
        proj = ax * wx[prob] + ay * wy[prob] + az * wz[prob]
        r2 = ax ** 2 + ay ** 2 + az ** 2
        dot = np.abs(proj) + half * spread[prob] + lift[prob]               # max |a.w| over the cell
        near = np.maximum(np.abs(ax) - half, 0.0) ** 2 + np.maximum(np.abs(ay) - half, 0.0) ** 2 + vertical[prob]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            value = proj ** 2 / r2 ** 3                                      # f at the cell's centre
            # f <= max|a.w|^2 / min|a|^6, and Taylor's bound with the Hessian's norm over the cell,
            # ||grad^2 f|| <= 2 / r^6 + 24 |p| / r^7 + 48 p^2 / r^8 (f = p^2 r^-6, p = a.w, |p| <= r)
            crude = dot ** 2 / near ** 3
            g = 2 * proj / r2 ** 3                                           # grad f = g w - h a
            h = 6 * proj ** 2 / r2 ** 4
            gx, gy, gz = g * wx[prob] - h * ax, g * wy[prob] - h * ay, g * wz[prob] - h * az
            hess = 2 / near ** 3 + 24 * dot / near ** 3.5 + 48 * dot ** 2 / near ** 4
            taylor = (value + half * (np.abs(gx) + np.abs(gy)) + band * np.abs(gz)
                      + hess * (2 * half ** 2 + band ** 2) / 2)
            ub = np.where(near > 0, np.minimum(crude, taylor), np.inf)
        return ub, np.where(x ** 2 + y ** 2 <= rad2[prob], value, 0.0)

    for _ in range(max_rounds):
        # a cell that misses the disk holds no reachable point
        touches = np.hypot(np.maximum(np.abs(x) - half, 0.0), np.maximum(np.abs(y) - half, 0.0)) <= radius[slot[prob]]
        prob, x, y, half = prob[touches], x[touches], y[touches], half[touches]
        ub, lb = bounds(prob, x, y, half)
        np.maximum.at(best, prob, lb)
        # a cell that reaches the target (|a| = 0 possible) has no finite maximum: that problem's sigma is inf
        unbounded[prob[~np.isfinite(ub)]] = True
        open_ = (ub > best[prob] * (1 + rel_tol)) & ~unbounded[prob]
        prob, x, y, half = prob[open_], x[open_], y[open_], half[open_]
        if not prob.size:
            break
        half = half / 2
        prob = np.repeat(prob, 4)
        x = np.repeat(x, 4) + np.tile([-1.0, 1.0, -1.0, 1.0], half.size) * np.repeat(half, 4)
        y = np.repeat(y, 4) + np.tile([-1.0, -1.0, 1.0, 1.0], half.size) * np.repeat(half, 4)
        half = np.repeat(half, 4)
    if prob.size:
        ub, _ = bounds(prob, x, y, half)
        np.maximum.at(upper, prob, ub)
    sigma = np.maximum(best * (1 + rel_tol), upper) * (1 + 1e-12)
    return np.where(unbounded, np.inf, sigma).reshape(S, N, K)


def _direction_cone(w: np.ndarray, radius: np.ndarray, d_lo: np.ndarray, band: float = 0.0,
                    samples: int = 720) -> np.ndarray:
    """W3 = u0 u0^T - cos^2(beta) I per (slot, MUAV), u0 = w / |w|, w (T, N, 3) from the target to the disk's
    centre, the disk horizontal with radius `radius` (T,), each of its points free to move vertically by `band`
    (m; which turns the direction by at most asin(band / d_lo), added to beta).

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
    beta = beta + np.arcsin(np.minimum(1.0, band / np.maximum(d_lo, 1e-300)))
    cos2 = np.where(beta < np.pi / 2, np.cos(np.minimum(beta, np.pi / 2)) ** 2, 0.0)
    outer = u0[..., :, None] * u0[..., None, :]
    w3 = np.where((beta < np.pi / 2)[..., None, None], outer - cos2[..., None, None] * np.eye(3), 0.0)
    iu = ([0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2])
    return w3[..., iu[0], iu[1]]


# ---------------------------------------------------------------------------------------------
# The relaxation of one realisation, in Clarabel's standard form
# ---------------------------------------------------------------------------------------------

def _trace_cap(cuts: Cuts) -> np.ndarray:
    """(T, N): the largest tr M_n[t] = c of a feasible plan, delta_cap / trace_scale (inf where the disk reaches
    the target, trace_scale = 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(cuts.trace_scale > 0, cuts.delta_cap / cuts.trace_scale, np.inf)


def _information_cap(sc: Scenario, cuts: Cuts, horizon: int) -> np.ndarray:
    """J_cap[t] = Phi(J_cap[t-1]) + sum_n cap_n[t] E I_3 E^T: above every feasible J[t] (M_n <= tr(M_n) I and
    Phi is monotone).  Only its diagonal is used, to scale the relaxation."""
    F, Q, J0 = model.dynamics(sc)
    cap = _trace_cap(cuts).sum(axis=1)
    J = [J0]
    for t in range(horizon):
        info = np.zeros((6, 6))
        info[:3, :3] = np.eye(3) * min(cap[t], CAP_CLIP)
        J.append(model.pcrb_update(J[-1], F, Q, info))
    return np.array(J)


def _triangle(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the upper triangle of an m x m matrix, column by column: Clarabel's
    `PSDTriangleConeT` order ((0,0), (0,1), (1,1), (0,2), ...)."""
    lo_i, lo_j = np.tril_indices(m)
    return lo_j, lo_i


def _svec(a: np.ndarray) -> np.ndarray:
    """The PSDTriangleConeT vector of symmetric a (..., m, m): the upper triangle column by column, the
    off-diagonal entries times sqrt(2) (so that <svec A, svec B> = tr(A B))."""
    i, j = _triangle(a.shape[-1])
    return a[..., i, j] * np.where(i == j, 1.0, np.sqrt(2.0))


def _basis(m: int) -> np.ndarray:
    """(m (m + 1) / 2, m, m): the symmetric matrices E_ij + E_ji (E_ii on the diagonal) in triangle order;
    a symmetric matrix variable is the vector of its upper-triangle entries in that order."""
    i, j = _triangle(m)
    b = np.zeros((i.size, m, m))
    p = np.arange(i.size)
    b[p, i, j] = 1.0
    b[p, j, i] = 1.0
    return b


def _unsvec(v: np.ndarray, m: int) -> np.ndarray:
    """The symmetric matrices (..., m, m) whose PSDTriangleConeT vectors are v (the inverse of `_svec`)."""
    i, j = _triangle(m)
    return _unpack(v * np.where(i == j, 1.0, 1 / np.sqrt(2.0)), m)


def _unpack(v: np.ndarray, m: int) -> np.ndarray:
    """The symmetric matrices (..., m, m) whose upper-triangle entries (triangle order) are v (..., m (m+1) / 2)."""
    i, j = _triangle(m)
    out = np.zeros(v.shape[:-1] + (m, m))
    out[..., i, j] = v
    out[..., j, i] = v
    return out


@dataclass(frozen=True)
class _Conic:
    """The relaxation as min q'x s.t. A x + s = b, s in cones (Clarabel's standard form, P = 0).

    Variables, slot k = 0..T-1 (slot t = k + 1) at columns k * width + ...: Y~_t's upper triangle (21),
    S_t's (21), M~_{t,n}'s (6 each) and root_{t,n} (one each).  `layout` lists the cones in row order as
    (kind, dimension, count), kind "nonnegative", "soc" or "psd" (a PSD triangle of an m x m matrix: dimension
    m).  [box_lo, box_hi] contains the point of every feasible plan (`_box`), which the verified bound needs.
    """
    q: np.ndarray
    A: sparse.csc_matrix
    b: np.ndarray
    layout: tuple
    width: int
    n_muav: int
    scale: np.ndarray            # (T, 6): diag(D_t), t = 1..T
    box_lo: np.ndarray
    box_hi: np.ndarray

    @property
    def cones(self) -> list:
        """Clarabel's cone objects, in row order."""
        make = {"nonnegative": clarabel.NonnegativeConeT, "soc": clarabel.SecondOrderConeT,
                "psd": clarabel.PSDTriangleConeT}
        return [make[kind](dim) for kind, dim, count in self.layout for _ in range(count)]


class _Rows:
    """Accumulates constraint rows s = b - A x, block by block, as COO triplets."""

    def __init__(self):
        self.rows, self.cols, self.vals, self.b, self.count = [], [], [], [], 0

    def add(self, coef: np.ndarray, cols: np.ndarray, const: np.ndarray) -> None:
        """Blocks of rows s = const + coef x[cols]: coef (B, R, P), cols (B, P) global columns, const (B, R);
        the B blocks are stacked in order, R rows each."""
        nb, nr, _ = coef.shape
        rows = self.count + np.arange(nb * nr).reshape(nb, nr, 1)
        rows, cols = np.broadcast_arrays(rows, cols[:, None, :])
        keep = coef != 0
        self.rows.append(rows[keep])
        self.cols.append(cols[keep])
        self.vals.append(-coef[keep])
        self.b.append(np.broadcast_to(const, (nb, nr)).ravel())
        self.count += nb * nr


def _relaxation(sc: Scenario, cuts: Cuts, horizon: int) -> _Conic:
    """The conic problem, assembled directly in Clarabel's standard form.

    Scaling: Clarabel's stopping test is in the problem's own coordinates, where J[t] spans ~1e-2 (prior
    position information) to ~1e5 (vertical velocity, which no process noise blurs by default); solved as
    is, it stalls at AlmostSolved.  The variables are therefore the congruence-scaled J~[t] = D_t J[t] D_t
    with D_t = diag(J_cap[t])^(-1/2) (`_information_cap`), an automorphism of the PSD cone: the same
    problem, with every matrix of order one.  In these coordinates Y <= Phi(X) reads as `phi_lmi` with
    F~ = D_t^-1 F D_{t-1} and L~ = D_{t-1}^-1 L, and tr(J^-1) = tr(D_t J~^-1 D_t) = min tr(S) subject to
    [[S, D_t], [D_t, J~]] >= 0.  J~[t] = Y~[t] + E sum_n M~_n[t] E^T with M~ = D M D on the position block,
    so every cut on M reads on M~ through M = diag(1 / D_pos) M~ diag(1 / D_pos).

    Rows, in order: the linear cuts (one nonnegative cone), the two second-order cones of the vertical floor
    per (slot, MUAV), then the PSD cones M~_{t,n} >= 0, the Phi LMIs and the objective's LMIs.  Every block is
    an affine map of the variables given by the images of the basis matrices (`_basis`), computed for all
    slots at once; rows that are 0 >= 0 (a cone cut with W = 0) are left out.
    """
    T, N = horizon, sc.n
    F, Q, J0 = model.dynamics(sc)
    ell = noise_factor(F, Q)
    r = ell.shape[1]
    cap = _trace_cap(cuts)
    dg = np.diagonal(_information_cap(sc, cuts, T), axis1=1, axis2=2) ** -0.5   # (T + 1, 6): diag(D_t)
    width = 42 + 7 * N
    base = width * np.arange(T)[:, None]                                      # (T, 1)
    col_y, col_s = base + np.arange(21), base + 21 + np.arange(21)           # (T, 21)
    col_m = base[:, :, None] + 42 + 6 * np.arange(N)[:, None] + np.arange(6)  # (T, N, 6)
    col_root = base + 42 + 6 * N + np.arange(N)                               # (T, N)
    b3, b6 = _basis(3), _basis(6)
    i3, j3 = _triangle(3)
    scale = 1 / dg[1:, :3]                                                    # (T, 3): M = diag(s) M~ diag(s)
    # <W, M> as a linear form on M~'s triangle: sum_p m_p W_ij s_i s_j (twice off the diagonal)
    mult = np.where(i3 == j3, 1.0, 2.0)

    def form(w: np.ndarray) -> np.ndarray:                                    # w (T, N, K, 3, 3) -> (T, N, K, 6)
        return w[..., i3, j3] * (scale[:, i3] * scale[:, j3] * mult)[:, None, None, :]

    # --- linear cuts (Cuts): s = const + coef . (M~, root) >= 0 ---------------------------------
    eye3 = np.broadcast_to(np.eye(3), (T, N, 3, 3))
    diag = np.zeros((T, N, 2, 3, 3))
    diag[:, :, 0] = np.eye(3) * np.stack([cuts.dz_hi2, cuts.dz_hi2, -cuts.h_lo2], axis=-1)[..., None, :]
    diag[:, :, 1] = np.eye(3) * np.stack([-cuts.dz_lo2, -cuts.dz_lo2, cuts.h_hi2], axis=-1)[..., None, :]
    cone = np.zeros((T, N, 3, 3))
    cone[..., 0, 0], cone[..., 1, 1] = cuts.cone[..., 0], cuts.cone[..., 2]
    cone[..., 0, 1] = cone[..., 1, 0] = cuts.cone[..., 1]
    cone3 = np.zeros((T, N, 3, 3))
    iu = np.triu_indices(3)                                                   # Cuts.cone3's order: xx, xy, xz, yy, ...
    cone3[..., iu[0], iu[1]] = cone3[..., iu[1], iu[0]] = cuts.cone3
    # support cuts 1 - <w_k w_k^T, M> / sigma_k >= 0 (each row scaled to order one), where sigma_k is finite (the
    # first SUPPORT_SLOTS slots)
    live_k = np.isfinite(cuts.support) & (cuts.support > 0)                  # (T, N, K)
    outer = np.einsum("tnki,tnkj->tnkij", cuts.directions, cuts.directions)
    with np.errstate(divide="ignore"):
        inv_sigma = np.where(live_k, 1 / cuts.support, 0.0)
    support = -inv_sigma[..., None, None] * outer                             # (T, N, K, 3, 3)
    w = np.concatenate([-cuts.trace_scale[..., None, None, None] * eye3[:, :, None], diag,
                        cone[:, :, None], cone3[:, :, None], support], axis=2)   # (T, N, 5 + K, 3, 3)
    rows_tn = w.shape[2] + 1
    coef = np.zeros((T, N, rows_tn, 7))
    coef[:, :, :-1, :6] = form(w)
    coef[:, :, -1, 6] = 1.0                                                   # root >= 0
    const = np.zeros((T, N, rows_tn))
    const[..., 0] = cuts.delta_cap                                            # delta_cap - trace_scale c >= 0
    const[..., 5: -1] = live_k
    coef, const = coef.reshape(T * N * rows_tn, 1, 7), const.reshape(T * N * rows_tn, 1)
    cols = np.concatenate([col_m, col_root[..., None]], axis=-1)             # (T, N, 7)
    cols = np.repeat(cols.reshape(T * N, 1, 7), rows_tn, axis=1).reshape(T * N * rows_tn, 7)
    live = np.any(coef[:, 0] != 0, axis=1) | (const[:, 0] != 0)
    rows = _Rows()
    rows.add(coef[live], cols[live], const[live])
    layout = [("nonnegative", rows.count, 1)]
    # --- vertical floor: root^2 <= g c as (1 + g c, 1 - g c, 2 root) in SOC, (g c)^2 <= M_zz root as
    # (M_zz + root, M_zz - root, 2 g c) in SOC ----------------------------------------------------
    gc = cuts.floor[..., None] * form(eye3[:, :, None])[:, :, 0]             # (T, N, 6): g c
    mzz = np.zeros((T, N, 6))
    mzz[..., 5] = scale[:, None, 2] ** 2
    soc = np.zeros((T, N, 2, 3, 7))
    soc[:, :, 0, 0, :6], soc[:, :, 0, 1, :6], soc[:, :, 0, 2, 6] = gc, -gc, 2.0
    soc[:, :, 1, 0, :6], soc[:, :, 1, 0, 6] = mzz, 1.0
    soc[:, :, 1, 1, :6], soc[:, :, 1, 1, 6] = mzz, -1.0
    soc[:, :, 1, 2, :6] = 2 * gc
    soc_const = np.zeros((T, N, 2, 3))
    soc_const[:, :, 0, :2] = 1.0
    rows.add(soc.reshape(T * N * 2, 3, 7), np.repeat(cols.reshape(T * N, rows_tn, 7)[:, 0], 2, axis=0),
             soc_const.reshape(T * N * 2, 3))
    layout.append(("soc", 3, T * N * 2))
    # --- M~_{t,n} >= 0 -----------------------------------------------------------------------------
    rows.add(np.broadcast_to(_svec(b3).T, (T * N, 6, 6)), col_m.reshape(T * N, 6), np.zeros((T * N, 6)))
    layout.append(("psd", 3, T * N))
    # --- Y~_t <= Phi~(J~_{t-1}): phi_lmi(X, Y, F~, L~) >= 0 -------------------------------------------
    f_s = dg[1:, :, None] ** -1 * F * dg[:-1, None, :]                        # D_t^-1 F D_{t-1}, (T, 6, 6)
    ell_s = ell / dg[:-1, :, None]                                            # D_{t-1}^-1 L, (T, 6, r)
    z6 = np.zeros((6, 6))
    zero = phi_lmi(z6, z6, f_s, ell_s)                                        # (T, 6 + r, 6 + r)
    x_basis = np.concatenate([b6, np.zeros((N * 6, 6, 6))])                  # X's images: Y~_{t-1}, M~_{t-1,n}
    x_basis[21:, :3, :3] = np.tile(b3, (N, 1, 1))
    img_x = _svec(phi_lmi(x_basis[None], z6, f_s[:, None], ell_s[:, None]) - zero[:, None])
    img_y = _svec(phi_lmi(z6, b6[None], f_s[:, None], ell_s[:, None]) - zero[:, None])
    prev = np.zeros((T, 6, 6))
    prev[0] = dg[0][:, None] * J0 * dg[0][None, :]                            # J~_0 = D_0 J_0 D_0, a constant
    const = _svec(phi_lmi(prev, z6, f_s, ell_s))                              # (T, R)
    coef = np.concatenate([img_y, img_x], axis=1).transpose(0, 2, 1)         # (T, R, 21 + 21 + 6 N)
    cols_prev = np.concatenate([col_y, col_m.reshape(T, 6 * N)], axis=1)     # the variables of J~_t
    cols = np.concatenate([col_y, np.roll(cols_prev, 1, axis=0)], axis=1)
    coef[0, :, 21:] = 0.0                                                     # slot 1's X is the constant J~_0
    cols[0, 21:] = cols[0, :1]
    rows.add(coef, cols, const)
    layout.append(("psd", 6 + r, T))
    # --- objective: [[S_t, D_t], [D_t, J~_t]] >= 0 ---------------------------------------------------
    big = np.zeros((21 + 21 + 6 * N, 12, 12))
    big[:21, :6, :6] = b6                                                     # S_t
    big[21:42, 6:, 6:] = b6                                                   # Y~_t
    big[42:, 6:9, 6:9] = np.tile(b3, (N, 1, 1))                               # M~_{t,n}
    off = np.zeros((T, 12, 12))
    idx = np.arange(6)
    off[:, idx, 6 + idx] = off[:, 6 + idx, idx] = dg[1:]                      # D_t
    rows.add(np.broadcast_to(_svec(big).T, (T, 78, big.shape[0])),
             np.concatenate([col_s, col_y, col_m.reshape(T, 6 * N)], axis=1), _svec(off))
    layout.append(("psd", 12, T))
    q = np.zeros(width * T)
    q[col_s[:, np.flatnonzero(_triangle(6)[0] == _triangle(6)[1])]] = 1.0 / T
    A = sparse.csc_matrix((np.concatenate(rows.vals), (np.concatenate(rows.rows), np.concatenate(rows.cols))),
                          shape=(rows.count, width * T))
    lo, hi = _box(sc, cuts, T, dg, cap)
    return _Conic(q=q, A=A, b=np.concatenate(rows.b), layout=tuple(layout), width=width, n_muav=N, scale=dg[1:],
                  box_lo=lo, box_hi=hi)


# ---------------------------------------------------------------------------------------------
# The verified bound: a dual point made feasible, and a box on the primal
# ---------------------------------------------------------------------------------------------

def _box(sc: Scenario, cuts: Cuts, horizon: int, dg: np.ndarray, cap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds [lo, hi] on every variable of the relaxation at the point of any feasible plan.

    A feasible plan's point has Y~_t = D_t Phi(J[t-1]) D_t, S_t = J[t]^-1, M~_{t,n} = D M_n[t] D (position
    block) and root_{t,n} = sqrt(g c) (c = tr M_n[t]); it satisfies every row of the relaxation.  Each block is
    positive semi-definite, so |X_ij| <= sqrt(X_ii X_jj), and its diagonal is bounded:

    * M_n[t] <= c I with c <= cap_{t,n} (`_trace_cap`, the trace cut), so M~_ii <= D_ii^2 cap;
    * Y~_t <= D_t J[t] D_t <= D_t J_cap[t] D_t, whose diagonal is 1 (`_information_cap`: J[t] <= J_cap[t] by
      induction, Phi being monotone), unless a cap was clipped at CAP_CLIP in slot t or before (then inf);
    * J[t] >= Phi^t(J_0) (no measurement at all), so S_t <= P_t with P_t = F P_{t-1} F^T + Q, P_0 = J_0^-1;
    * 0 <= root <= sqrt(g cap).

    Every upper bound is widened by the relative BOX_MARGIN.
    """
    T, N = horizon, sc.n
    F, Q, J0 = model.dynamics(sc)
    i6, j6 = _triangle(6)
    i3, j3 = _triangle(3)
    J_cap = _information_cap(sc, cuts, T)
    clipped = np.cumsum(cap.sum(axis=1) > CAP_CLIP) > 0                      # (T,): slot t or an earlier one
    y_diag = np.where(clipped[:, None], np.inf, dg[1:] ** 2 * np.diagonal(J_cap[1:], axis1=1, axis2=2))
    J, s_diag = J0, []
    for _ in range(T):                                                       # Phi^t(J_0): no measurement at all
        J = model.predict_fim(J, F, Q)
        s_diag.append(np.diag(np.linalg.inv(J)))
    s_diag = np.array(s_diag)                                                # (T, 6)
    with np.errstate(invalid="ignore"):
        m_diag = dg[1:, None, :3] ** 2 * cap[..., None]                     # (T, N, 3)
        root = np.sqrt(cuts.floor * cap)                                     # (T, N)
    root = np.where(cuts.floor > 0, root, 0.0)
    m_diag = np.where(np.isnan(m_diag), np.inf, m_diag)

    def entries(diag, i, j):                                                 # |X_ij| <= sqrt(X_ii X_jj)
        with np.errstate(invalid="ignore"):
            return np.where(i == j, diag[..., i], np.sqrt(diag[..., i] * diag[..., j]))

    hi = np.concatenate([entries(y_diag, i6, j6), entries(s_diag, i6, j6),
                         entries(m_diag, i3, j3).reshape(T, 6 * N), root], axis=1) * (1 + BOX_MARGIN)
    diagonal = np.concatenate([i6 == j6, i6 == j6, np.tile(i3 == j3, N), np.ones(N, dtype=bool)])
    lo = np.where(diagonal, 0.0, -hi)                  # diagonals (and the roots) are nonnegative
    return lo.ravel(), hi.ravel()


def _gamma(k: float) -> float:
    """Higham's gamma_k = k u / (1 - k u): a sum or dot product of k terms in floating point is within
    gamma_k times the sum of the terms' magnitudes of the exact one."""
    return k * _U / (1 - k * _U)


def dual_cone_point(z: np.ndarray, layout) -> np.ndarray:
    """A point of the dual cone K* (K is self-dual here) near z: nonnegative entries clipped at 0, each
    second-order cone's head raised to the norm of its tail, and each PSD block's negative eigenvalues set to 0,
    then shifted by a multiple of the identity that covers the eigensolver's error (Weyl), so that the result
    is in K* whatever the rounding."""
    z = np.array(z, dtype=float)
    pos = 0
    for kind, dim, count in layout:
        if kind == "nonnegative":
            part = z[pos: pos + dim * count]
            np.maximum(part, 0.0, out=part)
            pos += dim * count
        elif kind == "soc":
            part = z[pos: pos + dim * count].reshape(count, dim)
            tail = np.linalg.norm(part[:, 1:], axis=1)
            part[:, 0] = np.maximum(part[:, 0], tail * (1 + 4 * dim * _U) + np.finfo(float).tiny)
            z[pos: pos + dim * count] = part.ravel()
            pos += dim * count
        else:
            size = dim * (dim + 1) // 2
            mats = _unsvec(z[pos: pos + size * count].reshape(count, size), dim)
            w, v = np.linalg.eigh(mats)
            mats = (v * np.maximum(w, 0.0)[:, None, :]) @ np.swapaxes(v, 1, 2)
            mats = (mats + np.swapaxes(mats, 1, 2)) / 2
            lam = np.linalg.eigvalsh(mats)[:, 0]
            frob = np.linalg.norm(mats, axis=(1, 2))
            shift = np.maximum(-lam, 0.0) + 32 * dim * _U * frob + np.finfo(float).tiny
            mats = mats + shift[:, None, None] * np.eye(dim)
            z[pos: pos + size * count] = _svec(mats).ravel()
            pos += size * count
    if pos != z.size:
        raise ValueError(f"the cone layout covers {pos} rows, z has {z.size}")
    return z


def verified_bound(A: sparse.spmatrix, b: np.ndarray, q: np.ndarray, z: np.ndarray, layout,
                   lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """A rigorous lower bound on min q'x s.t. A x + s = b, s in K, x in [lo, hi], from any dual guess z.

    With z in K* (`dual_cone_point`) and r = A^T z + q, every such x has
    q'x = -b'z + r'x + z's >= -b'z + sum_i min(r_i lo_i, r_i hi_i), since z's >= 0 (Jansson and Neumaier's
    bound; a dual that is exactly feasible has r = 0 and gives its objective).  Rounding: r is enclosed in
    r^ +- gamma_k (|A|^T |z| + |q|) (k the largest column count plus one), and each sum is lowered by its
    gamma bound.  Returns (bound, -b'z at the projected z); -inf if the box is infinite where r may be nonzero.
    """
    z = dual_cone_point(z, layout)
    A = sparse.csc_matrix(A)
    r = A.T @ z + q
    k = int(np.diff(A.indptr).max(initial=0)) + 1
    err = _gamma(k + 1) * (abs(A).T @ np.abs(z) + np.abs(q))
    rl, rh = r - err, r + err
    with np.errstate(invalid="ignore"):
        terms = np.minimum(np.minimum(rl * lo, rl * hi), np.minimum(rh * lo, rh * hi))
    terms = np.where((rl == 0) & (rh == 0), 0.0, terms)
    terms = np.where(np.isnan(terms), -np.inf, terms)
    dual = float(-(b @ z))
    if not np.all(np.isfinite(terms)):
        return -np.inf, dual
    total = dual + float(terms.sum())
    slack = _gamma(b.size + 1) * float(np.abs(b) @ np.abs(z)) + _gamma(terms.size + 2) * (
        float(np.abs(terms).sum()) + abs(dual) + abs(total))
    return total - slack, dual


def lower_bound(sc: Scenario, target: Realisation | np.ndarray, horizon: int | None = None,
                support_slots: int = SUPPORT_SLOTS, directions: int = SUPPORT_DIRECTIONS) -> Bound:
    """Certified lower bound on the mean rho of every feasible plan of (P) on one realisation.

    Parameters
    ----------
    sc : Scenario
    target : Realisation or ndarray (>= T + 1, 3)
        The realisation (its true target path is used) or the true target positions, m.
    horizon : int, optional
        Number of slots T (default sc.horizon).
    support_slots : int, optional
        The slots 1..support_slots get support-function cuts (`_support`; 0: none).  More cost more and, past
        the first four, measured to gain nothing (docs/reference.md).
    directions : int, optional
        The number of support cuts per slot and MUAV (`_directions`).  More tighten the bound a little (N = 3,
        T = 60, run 0: 150 give a bracket of 0.514 %, 400 give 0.495 %, 800 give 0.486 %) and cost about
        proportionally more (docs/reference.md).

    Returns
    -------
    Bound
        ``value`` is NaN unless ``certified`` (module docstring).
    """
    t0 = time.perf_counter()
    T = sc.horizon if horizon is None else int(horizon)
    path = target.target_positions if isinstance(target, Realisation) else np.asarray(target, dtype=float)
    if path.ndim != 2 or path.shape[0] < T + 1 or path.shape[1] != 3:
        raise ValueError(f"target path has shape {path.shape}, expected ({T + 1}, 3) or longer")
    conic = _relaxation(sc, path_cuts(sc, path, T, support_slots=support_slots, directions=directions), T)
    raw, value = _certify(conic, SOLVER_OPTIONS)
    retried = not value > 0
    if retried:                                # a second solve, regularised, where the first certified nothing
        second = _certify(conic, {**SOLVER_OPTIONS, **RETRY_OPTIONS})
        if second[1] > 0:
            raw, value = second
    status = str(raw.status)
    primal = dual = np.nan
    slot_rho = np.full(T + 1, np.nan)
    slot_rho[0] = float(np.trace(np.linalg.inv(model.prior_fim(sc.target))))
    if status in CERTIFYING:
        primal, dual = float(raw.obj_val), float(raw.obj_val_dual)
        slot_rho[1:] = _slot_rho(conic, np.asarray(raw.x))
    certified = bool(value > 0)
    value = value if certified else np.nan
    return Bound(value=value, primal=primal, dual=dual, status=status, certified=certified, retried=retried,
                 correction=dual - value, duality_gap=primal - dual, primal_residual=float(raw.r_prim),
                 dual_residual=float(raw.r_dual), iterations=int(raw.iterations),
                 wall_time=time.perf_counter() - t0, slot_rho=slot_rho)


def _certify(conic: _Conic, options: dict) -> tuple:
    """Clarabel's answer with `options` and its verified bound (NaN unless its status is in CERTIFYING and its
    dual iterate is finite)."""
    raw = _solve(conic, options)
    z = np.asarray(raw.z, dtype=float)
    if str(raw.status) not in CERTIFYING or not np.all(np.isfinite(z)):
        return raw, np.nan
    return raw, verified_bound(conic.A, conic.b, conic.q, z, conic.layout, conic.box_lo, conic.box_hi)[0]


def _solve(conic: _Conic, options: dict):
    """Clarabel on `conic` with `options` (the rest at Clarabel's defaults): its solution object."""
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for name, value in options.items():
        setattr(settings, name, value)
    n = conic.q.size
    return clarabel.DefaultSolver(sparse.csc_matrix((n, n)), conic.q, conic.A, conic.b, conic.cones,
                                  settings).solve()


def _slot_rho(conic: _Conic, x: np.ndarray) -> np.ndarray:
    """tr(J[t]^-1) = tr(D_t J~[t]^-1 D_t), t = 1..T, at the solution x."""
    T, N = conic.scale.shape[0], conic.n_muav
    v = x.reshape(T, conic.width)
    j = _unpack(v[:, :21], 6)
    j[:, :3, :3] += _unpack(v[:, 42: 42 + 6 * N].reshape(T, N, 6), 3).sum(axis=1)
    inv = np.linalg.inv(j)
    return np.einsum("ti,tii->t", conic.scale ** 2, inv)
