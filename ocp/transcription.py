"""Whole-horizon transcription of problem (P): a pure function from (scenario, horizon, mode, options) to one
sparse NLP, `transcribe`.  Solving it is `ocp.whole_horizon`; plans <-> decision vectors are `ocp.plan_vector`.

Decision variables per slot t = 1..T, each scaled to be of order one (the slot's block x_t of the stacked,
slot-major decision vector x):

=========  ==============================================  ===========================
``q``      MUAV horizontal positions                        units of ``LENGTH`` (100 m)
``u``      CUAV horizontal positions                        units of ``LENGTH``
``delta``  time splits (C8 as bounds)                       -
``p``      WPT powers p_nm                                  units of P_wpt^max
``a``      admission a_nm (relaxed mode only)               -
``bm``     MUAV charge B_n[t] (C2 as bounds)                kJ
``bc``     CUAV charge B_m^c[t] (C3 as bounds)              kJ
``cov``    posterior covariance, lifted                     21 entries, see below
=========  ==============================================  ===========================

Per-slot structure.  Every slot is one SX function ``slot(z_t, d_t) -> (f_t, rho_t / T, g_t)`` of
z_t = [x_{t-1}; x_t] and the slot's data d_t (the FIM's target position, the fixed admission, the covariance
scales D_t and D_{t-1}): its objective term (with the tie-breaks), the scored objective term and every
constraint row of the slot.  Its gradient, Jacobian and the Hessian of its Lagrangian are derived once, for
one slot, w.r.t. z_t; `casadi.Function.map` evaluates them for all T slots at once, and constant index maps
scatter the per-slot blocks into the global sparse Jacobian and (upper-triangular) Hessian that Ipopt
receives as user-supplied derivatives (`NLP.functions`).  Slot 0's block x_0 is data too (the initial
state, `ocp.plan_vector.slot_zero`), so slot 1 is a slot like any other.

The PCRB recursion (eq. pcrb_update) is *lifted*.  With the prediction covariance
Pp_t = F P_{t-1} F^T + Q and the measurement FIM J_M,t (`model.measurement_fim` on symbols),
P_t = J[t]^-1 = (Pp_t^-1 + J_M,t)^-1 is the unique symmetric solution of

    P_t + (Pp_t J_M,t P_t + P_t J_M,t Pp_t) / 2 = Pp_t

(for Pp_t > 0 the operator X -> B X + X B^T, B = (I + Pp_t J_M,t) / 2, has eigenvalues >= 1), so 21
local equations per slot replace the dense chain of 6x6 inverses whose exact Hessian couples every
slot.  By default P_t = D_t L_t L_t^T D_t, the 21 variables being the lower-triangular L_t (diagonal
>= 0), with D_t = diag(sqrt(diag P_t)) of a reference plan (P spans ~200 m^2 down to ~0.05 (m/s)^2);
with ``OCPOptions.cov_scale = "warm-start"`` D_t is that of each solve's warm start.  Either way D_t is
data of the slot, not a constant of the NLP.  The Cholesky form keeps every iterate's covariance positive
semi-definite; with ``cholesky=False`` the variables are the lower triangle of D_t^-1 P_t D_t^-1 itself,
and Ipopt can wander into indefinite covariances where the operator above is singular and stall there
("infeasible").  The objective (1/T) sum_t tr(P_t) = (1/T) sum_t rho_t is exact whenever the equations
hold.

Constraints, scaled: C1 as R_n / R_th >= 1; the battery recursions (eqs. muav_battery, cuav_battery,
evaluated by `model`) as equalities in kJ; C4b, C4c linear; C5a as p - a <= 0 (relaxed) or the bound
p <= a (fixed); C5b as a (||q - u||^2 - d_wpt^2) / d_wpt^2 <= `OCPOptions.c5b_relaxation` (relaxed)
or (||q - u||^2 - d_wpt^2) / d_wpt^2 <= 0 for the admitted pairs (fixed; the other pairs' rows are left out of
large NLPs and unbounded in small ones, `NLP.rows`); C6 as ||step||^2 / (v_max tau)^2 <= 1; C7 as
||q_n - q_n'||^2 / d_safe^2 >= 1.

Hover smoothing: `model.propulsion_power` contains v2^1.5, whose Hessian in the positions is 0/0 at
hover.  The NLP passes v2 + `OCPOptions.hover_eps` (default 1e-8 (m/s)^2) to it; the power changes by
at most 1.4e-8 W (the induced term's slope at hover), i.e. < 1e-5 J over 120 slots.  The evaluator,
which scores every plan, uses the exact physics.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import model
from .evaluate import pcrb_trajectory
from .modes import CovScale, Hessian, Information, Mode, RelaxedFlow, choose
from .realisation import Realisation
from .scenario import Scenario

MODES = tuple(Mode)
# fixed mode: from this many potential C5b rows (T N M) on, the rows of pairs a schedule does not admit are left
# out; below, they stay with the bounds (-inf, inf) (docs/benchmarks.md, study 3e: leaving them out made the
# solves from RHAO's plan take 1.8-11x the iterations at N = 3, keeping them makes MUMPS 4x slower per iteration
# at (T, N) = (60, 20) and fail to allocate at (600, 20))
DROP_UNUSED_ROWS = 10_000
INFORMATION = tuple(Information)
LENGTH = 100.0     # m, position unit of the NLP
ENERGY = 1e3       # J, battery unit of the NLP (kJ)
TRIL = np.tril_indices(6)


@dataclass(frozen=True)
class OCPOptions:
    """Settings of the transcription and of its solves (`ocp.whole_horizon.WholeHorizonOCP`); hashable.

    Attributes
    ----------
    tol : float
        Ipopt's `tol` (scaled KKT error).  The objective is nearly flat in some directions (rotating
        the formation about the target changes rho_t by ~1e-8 per 100 m), so tighter values mostly
        buy line-search thrashing.
    constr_viol_tol : float
        Ipopt's `constr_viol_tol`: the lifted covariances and batteries must match the plan, so a
        converged solve is feasible to 1e-9.
    acceptable_constr_viol_tol : float
        Ipopt's `acceptable_constr_viol_tol` (with acceptable_tol = 1e-5, acceptable_compl_inf_tol =
        1e-6): where the line search stalls in a flat direction just short of constr_viol_tol, Ipopt
        stops at such an acceptable point (status ``Solved_To_Acceptable_Level``) instead of entering a
        restoration phase that can wreck a near-optimal iterate.  1e-6 is the evaluator's tolerance.
    max_iter : int
        Iteration limit of one `WholeHorizonOCP.solve`, summed over its trust-region solves; hitting it
        returns status ``Maximum_Iterations_Exceeded``.
    max_wall_time : float
        Wall-time limit of one `WholeHorizonOCP.solve`, s; hitting it returns ``Maximum_WallTime_Exceeded``.
    trust_radius : float or None
        Initial radius of the trust region on the MUAV and CUAV positions, m (`WholeHorizonOCP.solve`);
        None solves the NLP once, unboxed.  Why a box: from a near-optimal start the unboxed Ipopt path
        wanders off with Hessian regularisation, the boxed one converges to a local solution of the
        unboxed NLP with the box inactive (docs/benchmarks.md, study 3b).
    mu_init : float, optional
        Initial barrier parameter; below tol / 10 it is also the final one.  Default: 1e-4 in fixed
        mode; 1e-10 in relaxed mode, which is meant to start at a fixed-mode solution: the barrier
        holds every unneeded admission at about 3 mu T / admission_weight, so a larger mu leaves
        a ~ 1e-3 and lets CUAVs drift into WPT range.  In fixed mode a small value keeps an exact
        solution where it is but stalls from every poorer start; 1e-4 converges from RHAO's plan and from
        the pursuit plan alike (docs/reference.md).
    bound_push : float
        Ipopt's bound_push and bound_frac and their slack counterparts: how far the start is moved off
        its bounds.  Ipopt's default (1e-2) would move delta* ~ 0.99 and break a warm start.
    hessian : Hessian
        ``"exact"`` or ``"limited-memory"``.
    hover_eps : float
        Added to the squared speed inside the propulsion power, (m/s)^2 (module docstring).
    admission_weight : float
        Relaxed mode: the NLP minimises mean rho + admission_weight (1/T) sum_{t,n,m} a, m^2.  Where
        energy does not bind, rho does not depend on a; without this tie-break the iterates drift to
        the barrier's centre a = 1/2.  It biases the relaxed mean rho by at most min(N, M)
        admission_weight.
    c5b_relaxation : float
        Relaxed mode: right-hand side of the product form of C5b (Scholtes' relaxation).  With 0 the
        product a gap and the bound a >= 0 are both active at every unused pair, a degenerate corner
        that costs hundreds of iterations.  The evaluator's C5b residual a (d - d_wpt) / d_wpt is at
        most half of it, so 1e-6 stays within the evaluator's tolerance.
    relaxed_flow : RelaxedFlow
        Relaxed mode: how the WPT flow enters the batteries.  ``"product"`` (default): the flow is
        a p P^max with 0 <= p <= a (C5a), as in (P).  ``"linear"``: the power variable holds the flow
        fraction w = a p itself, with 0 <= w <= a; the returned plan has p = w / a.  At a binary admission
        the two admit exactly the same plans (a = 0: w = 0; a = 1: w = p in [0, 1]; tested); at a
        fractional a the linear form also admits a^2 < w <= a, whose plan has p > a and so breaks C5a
        where C4a is broken too.  It removes the bilinear a p from the battery equations, whose
        curvature (eigenvalues +-lambda per pair) is what makes Ipopt regularise the Hessian at almost
        every relaxed iteration at T = 120 (docs/benchmarks.md, study 3b).
    cuav_motion_weight : float
        The NLP also minimises cuav_motion_weight (1/T) sum ||u[t] - u[t-1]||^2 / LENGTH^2, m^2.  CUAV
        positions enter rho only through C5b, so a CUAV that charges nobody spans flat directions
        (zero gradient and curvature at hover) that cost Ipopt regularisation and wild steps.
    cholesky : bool
        Lift each covariance through its Cholesky factor (True) or as the matrix itself (module
        docstring).
    admission_snap : float
        Relaxed mode: admissions below this are returned as a = p = 0.  They are the barrier's residue
        (about 3 mu T / admission_weight, see mu_init), and their flow a p P^max is below 1e-5 W.
    cov_scale : CovScale
        The covariance scale D_t of the lifting (module docstring).  ``"nominal"`` (default): fixed
        at build time from the formation translating with the noise-free target path from P[0] =
        J0^-1, right for a solve from the scenario's start.  ``"warm-start"``: D_t = sqrt(diag P_t) of
        each solve's warm start (from the given initial state), for solves that start later in the
        mission, where P is orders of magnitude smaller than the nominal scale (`rhao.mpc`).
    jit : bool
        Compile the per-slot functions to C with gcc (-O1) when the NLP is built.
    print_level : int
        Ipopt's print level (0 = silent).
    ipopt : tuple of (str, value)
        Further Ipopt options, passed through verbatim.  MUMPS keeps its own settings: ``mumps_scaling = 0``
        was measured 5x faster per iteration at (T, N) = (60, 20) and 1.1-1.4x slower at (240, 3), (60, 10),
        (240, 10) and (600, 20) (docs/benchmarks.md, study 3e), so no rule by size holds.

    Both tie-breaks are excluded from `OCPSolution.objective`; the evaluator never sees them.  The choices
    (`hessian`, `relaxed_flow`, `cov_scale`) take an `ocp.modes` member or its string value; any other value is a
    ValueError at construction, naming the allowed ones.
    """
    tol: float = 1e-6
    constr_viol_tol: float = 1e-9
    acceptable_constr_viol_tol: float = 1e-6
    max_iter: int = 3000
    max_wall_time: float = 600.0
    trust_radius: float | None = 5.0
    mu_init: float | None = None
    bound_push: float = 1e-8
    hessian: Hessian = Hessian.EXACT
    hover_eps: float = 1e-8
    admission_weight: float = 1e-3
    c5b_relaxation: float = 1e-6
    relaxed_flow: RelaxedFlow = RelaxedFlow.PRODUCT
    cuav_motion_weight: float = 1e-3
    admission_snap: float = 1e-4
    cholesky: bool = True
    cov_scale: CovScale = CovScale.NOMINAL
    jit: bool = False
    print_level: int = 0
    ipopt: tuple = ()

    def __post_init__(self):
        for name, kind in (("hessian", Hessian), ("relaxed_flow", RelaxedFlow), ("cov_scale", CovScale)):
            object.__setattr__(self, name, choose(kind, getattr(self, name), f"OCPOptions.{name}"))


# ---------------------------------------------------------------------------------------------
# The lifted PCRB recursion
# ---------------------------------------------------------------------------------------------

def predict_covariance(p_prev, f, q):
    """Prediction covariance F P[t-1] F^T + Q = J_p[t]^-1 (the braced term of eq. pcrb_update).

    The inverse-free counterpart of `model.predict_fim`; a test checks
    ``inv(predict_covariance(inv(J), F, Q)) == model.predict_fim(J, F, Q)``.
    """
    return f @ p_prev @ f.T + q


def posterior_residual(p, p_pred, j_meas):
    """P + (Pp J_M P + P J_M Pp) / 2 - Pp, zero exactly at P = (Pp^-1 + J_M)^-1 (eq. pcrb_update)."""
    cross = p_pred @ j_meas @ p
    return p + (cross + cross.T) / 2 - p_pred


def from_tril(v, symmetric: bool):
    """6x6 CasADi matrix from its 21 lower-triangular entries (numpy's tril order), mirrored if `symmetric`."""
    rows = [[0] * 6 for _ in range(6)]
    for k, (i, j) in enumerate(zip(*TRIL, strict=True)):
        rows[i][j] = v[k]
        if symmetric:
            rows[j][i] = v[k]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


# ---------------------------------------------------------------------------------------------
# Target paths
# ---------------------------------------------------------------------------------------------

def prior_mean_path(sc: Scenario, state0: np.ndarray, horizon: int) -> np.ndarray:
    """Positions [F^t state0]_{1:3} for t = 0..T, shape (T + 1, 3), m."""
    F = model.transition_matrix(sc.tau)
    states = [np.asarray(state0, dtype=float)]
    for _ in range(horizon):
        states.append(F @ states[-1])
    return np.array(states)[:, :3]


def target_path(sc: Scenario, realisation: Realisation, information: str = "clairvoyant",
                horizon: int | None = None) -> np.ndarray:
    """Target positions the FIM is evaluated on, shape (T + 1, 3), m.

    Parameters
    ----------
    sc : Scenario
    realisation : Realisation
    information : Information
        ``"clairvoyant"``: the realised true path.  ``"nominal"``: the prior-mean prediction the
        estimator makes without measurements, xi_hat[t] = [F^t (zeta[0] + e0)]_{1:3}.
    horizon : int, optional
        Number of slots T (default: the realisation's).
    """
    T = realisation.horizon if horizon is None else horizon
    if choose(Information, information, "information") is Information.CLAIRVOYANT:
        return realisation.target_positions[: T + 1].copy()
    return prior_mean_path(sc, sc.target_initial_state + realisation.prior_error, T)


def admission_fractionality(admission: np.ndarray, tol: float) -> tuple[float, int]:
    """(max min(a, 1 - a), count of entries with min(a, 1 - a) > tol) over slots 1..T."""
    frac = np.minimum(admission[1:], 1 - admission[1:])
    return (float(frac.max()) if frac.size else 0.0), int(np.sum(frac > tol))


def positive(x: float, unit: float) -> float:
    """`x` as a scale, or `unit` where the scenario sets it to zero."""
    return x if x > 0 else unit


def nominal_scale(sc: Scenario, horizon: int) -> np.ndarray:
    """The nominal covariance scale D_t, t = 1..T (T, 6): sqrt(diag P_t) of the formation translating with
    the noise-free target path, from P[0] = J0^-1."""
    path = prior_mean_path(sc, sc.target_initial_state, horizon)
    muav = sc.muav_initial[None] + np.pad(path[:, :2] - path[0, :2], ((0, 0), (0, 1)))[:, None]
    delta = np.array([[float(model.delta_opt(q, sc.radio)) for q in row] for row in muav])
    cov = np.linalg.inv(pcrb_trajectory(sc, muav, delta, path))
    return np.sqrt(np.einsum("tii->ti", cov[1:]))


# ---------------------------------------------------------------------------------------------
# The decision vector and the slot data
# ---------------------------------------------------------------------------------------------

class Layout:
    """Index bookkeeping of the stacked decision vector (slot-major, blocks in insertion order).

    Attributes
    ----------
    per_slot : int
        Entries of one slot's block x_t.
    size : int
        T per_slot.
    offset : dict of str to int
        Where each block starts within x_t.
    index : dict of str to ndarray (T, k)
        Indices of each block in x.
    """

    def __init__(self, horizon: int, sizes: dict[str, int]):
        self.per_slot = sum(sizes.values())
        self.size = horizon * self.per_slot
        self.sizes = dict(sizes)
        self.offset: dict[str, int] = {}
        self.index: dict[str, np.ndarray] = {}
        offset = 0
        for name, k in sizes.items():
            self.offset[name] = offset
            self.index[name] = np.arange(horizon)[:, None] * self.per_slot + offset + np.arange(k)[None, :]
            offset += k

    def get(self, x: np.ndarray, name: str) -> np.ndarray:
        """Block `name` of x, shape (T, size)."""
        return x[self.index[name]]

    def put(self, x: np.ndarray, name: str, values) -> None:
        x[self.index[name]] = np.reshape(values, self.index[name].shape)

    def split(self, v) -> dict:
        """The blocks of one slot's vector `v` (symbolic or numeric), by name."""
        return {name: v[self.offset[name]: self.offset[name] + k] for name, k in self.sizes.items()}


def slot_sizes(sc: Scenario, mode: str) -> dict[str, int]:
    """Decision variables per slot, by block (the order of `Layout`)."""
    N, M = sc.n, sc.m
    return {"q": 2 * N, "u": 2 * M, "delta": N, "p": N * M} | ({"a": N * M} if mode == "relaxed" else {}) \
        | {"bm": N, "bc": M, "cov": 21}


# ---------------------------------------------------------------------------------------------
# One slot, by constraint group
# ---------------------------------------------------------------------------------------------

@dataclass
class _Slot:
    """The symbols of one slot: x_{t-1}'s and x_t's blocks as physical quantities, and the slot's data."""
    sc: Scenario
    options: OCPOptions
    horizon: int
    relaxed: bool
    qs: list            # MUAV positions at t, 3-D, m
    us: list            # CUAV positions at t
    q_prev: list
    u_prev: list
    cur: dict           # x_t's blocks
    prev: dict          # x_{t-1}'s blocks
    xi: ca.SX           # FIM target position, m
    a: ca.SX            # admission (variable or data), N M
    scale: ca.SX        # D_t
    scale_prev: ca.SX   # D_{t-1}


class _Rows:
    """The rows of one slot, in the order they are added, with their bounds and kinds."""

    def __init__(self):
        self.g, self.lo, self.hi, self.kinds = [], [], [], []

    def add(self, expr, lo: float, hi: float, kind: str) -> None:
        expr = ca.vec(expr)
        self.g.append(expr)
        self.lo.extend([lo] * expr.numel())
        self.hi.extend([hi] * expr.numel())
        self.kinds.extend([kind] * expr.numel())


def _covariance(s: _Slot, v, scale):
    D = ca.diag(scale)
    if s.options.cholesky:
        chol = from_tril(v, symmetric=False)
        return D @ chol @ chol.T @ D
    return D @ from_tril(v, symmetric=True) @ D


def _pcrb(s: _Slot, rows: _Rows):
    """The lifted recursion (eq. pcrb_update) as 21 scaled rows; returns the slot's rho_t / T."""
    F, Q, _ = model.dynamics(s.sc)
    cov = _covariance(s, s.cur["cov"], s.scale)
    cov_prev = _covariance(s, s.prev["cov"], s.scale_prev)
    j_meas = model.measurement_fim(s.qs, s.xi, [s.cur["delta"][n] for n in range(s.sc.n)], s.sc.radio)
    D_inv = ca.diag(1 / s.scale)
    res = D_inv @ posterior_residual(cov, predict_covariance(cov_prev, F, Q), j_meas) @ D_inv
    rows.add(ca.vertcat(*[res[i, j] for i, j in zip(*TRIL, strict=True)]), 0.0, 0.0, "pcrb")
    return model.trace(cov) / s.horizon


def _flow(s: _Slot):
    """(N, M) WPT flows a_nm p_nm, W (the power block itself in the linear relaxed form)."""
    e, N, M = s.sc.energy, s.sc.n, s.sc.m
    if s.relaxed and s.options.relaxed_flow == "linear":
        return ca.reshape(s.cur["p"] * e.p_wpt_max, M, N).T
    return ca.reshape(s.a * s.cur["p"] * e.p_wpt_max, M, N).T


def _batteries(s: _Slot, rows: _Rows) -> None:
    """Eqs. muav_battery, cuav_battery, kJ."""
    sc, eps = s.sc, s.options.hover_eps
    flow = _flow(s)
    for n in range(sc.n):
        v2 = model.speed_squared(s.qs[n], s.q_prev[n], sc.tau) + eps
        rows.add(model.muav_battery_step(s.prev["bm"][n] * ENERGY, v2, ca.sum2(flow[n, :]), sc) / ENERGY
                 - s.cur["bm"][n], 0.0, 0.0, "battery")
    for m in range(sc.m):
        v2 = model.speed_squared(s.us[m], s.u_prev[m], sc.tau) + eps
        rows.add(model.cuav_battery_step(s.prev["bc"][m] * ENERGY, v2, ca.sum1(flow[:, m]), sc) / ENERGY
                 - s.cur["bc"][m], 0.0, 0.0, "battery")


def _rate(s: _Slot, rows: _Rows) -> None:
    """C1: uplink rate R_n / R_th >= 1."""
    r = s.sc.radio
    rate_scale = positive(r.rate_min, 1e6)                                    # bit/s
    for n in range(s.sc.n):
        rows.add(model.uplink_rate(s.qs[n], s.cur["delta"][n], r) / rate_scale, r.rate_min / rate_scale, ca.inf,
                 "C1")


def _wpt(s: _Slot, rows: _Rows):
    """C5a (relaxed), C5b, C4b, C4c (relaxed); returns the admission tie-break."""
    sc, o = s.sc, s.options
    N, M = sc.n, sc.m
    wpt2 = sc.energy.d_wpt ** 2
    for n in range(N):
        for m in range(M):
            k = n * M + m
            gap = (model.sumsq(s.qs[n] - s.us[m]) - wpt2) / wpt2
            if s.relaxed:
                rows.add(s.cur["p"][k] - s.a[k], -ca.inf, 0.0, "C5a")
                rows.add(s.a[k] * gap, -ca.inf, o.c5b_relaxation, "C5b")
            else:
                rows.add(gap, -ca.inf, 0.0, "C5b")          # kept only where the pair is admitted (`NLP.rows`)
    if not (s.relaxed and M):
        return 0
    A = ca.reshape(s.a, M, N).T
    rows.add(ca.sum1(A).T, -ca.inf, 1.0, "C4b")
    rows.add(ca.sum2(A), -ca.inf, 1.0, "C4c")
    return o.admission_weight * ca.sum1(s.a) / s.horizon


def _motion(s: _Slot, rows: _Rows):
    """C6a, C6b: speed limits; returns the CUAV-motion tie-break."""
    sc, fl, o = s.sc, s.sc.fleet, s.options
    step_m2 = positive(fl.v_max_muav * sc.tau, LENGTH) ** 2                  # m^2
    step_c2 = positive(fl.v_max_cuav * sc.tau, LENGTH) ** 2
    tie = 0
    for n in range(sc.n):
        rows.add(model.sumsq(s.qs[n] - s.q_prev[n]) / step_m2, -ca.inf, (fl.v_max_muav * sc.tau) ** 2 / step_m2,
                 "C6a")
    for m in range(sc.m):
        rows.add(model.sumsq(s.us[m] - s.u_prev[m]) / step_c2, -ca.inf, (fl.v_max_cuav * sc.tau) ** 2 / step_c2,
                 "C6b")
        tie += o.cuav_motion_weight * model.sumsq(s.us[m] - s.u_prev[m]) / LENGTH ** 2 / s.horizon
    return tie


def _separation(s: _Slot, rows: _Rows) -> None:
    """C7a, C7b: pairwise separation within each tier."""
    fl = s.sc.fleet
    safe2 = positive(fl.d_safe, LENGTH) ** 2
    for kind, pts in (("C7a", s.qs), ("C7b", s.us)):
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                rows.add(model.sumsq(pts[i] - pts[j]) / safe2, fl.d_safe ** 2 / safe2, ca.inf, kind)


def data_sizes(sc: Scenario, mode: str) -> dict[str, int]:
    """The slot data d_t by block: FIM target position (m), fixed admission, D_t, D_{t-1}."""
    return {"xi": 3} | ({"a": sc.n * sc.m} if mode == "fixed" else {}) | {"scale": 6, "scale_prev": 6}


def _slot(sc: Scenario, horizon: int, mode: str, o: OCPOptions, lay: Layout):
    """The per-slot SX functions and the slot's row bounds and kinds."""
    relaxed = mode == "relaxed"
    nx = lay.per_slot
    z = ca.SX.sym("z", 2 * nx)                                                 # [x_{t-1}; x_t]
    dsz = data_sizes(sc, mode)
    d = ca.SX.sym("d", sum(dsz.values()))
    data = Layout(1, dsz).split(d)
    prev, cur = lay.split(z[:nx]), lay.split(z[nx:])
    alt = sc.fleet.altitude

    def points(v, count):
        return [ca.vertcat(LENGTH * v[2 * k], LENGTH * v[2 * k + 1], alt) for k in range(count)]

    s = _Slot(sc, o, horizon, relaxed, points(cur["q"], sc.n), points(cur["u"], sc.m), points(prev["q"], sc.n),
              points(prev["u"], sc.m), cur, prev, data["xi"], cur["a"] if relaxed else data["a"], data["scale"],
              data["scale_prev"])
    rows = _Rows()
    objective = _pcrb(s, rows)
    _batteries(s, rows)
    _rate(s, rows)
    tie = _wpt(s, rows)
    tie = tie + _motion(s, rows)
    _separation(s, rows)
    g = ca.vertcat(*rows.g)
    f = objective + tie
    sigma, lam = ca.SX.sym("sigma"), ca.SX.sym("lam", g.numel())
    hess = ca.triu(ca.hessian(sigma * f + ca.dot(lam, g), z)[0])
    fns = {"slot": ca.Function("slot", [z, d], [f, objective, g], ["z", "d"], ["f", "objective", "g"]),
           "grad": ca.Function("slot_grad", [z, d], [ca.gradient(f, z)], ["z", "d"], ["grad"]),
           "jac": ca.Function("slot_jac", [z, d], [ca.jacobian(g, z)], ["z", "d"], ["jac"]),
           "hess": ca.Function("slot_hess", [z, d, sigma, lam], [hess], ["z", "d", "sigma", "lam"], ["hess"])}
    return fns, np.array(rows.lo, dtype=float), np.array(rows.hi, dtype=float), np.array(rows.kinds)


def _compiled(fns: dict[str, ca.Function]) -> dict[str, ca.Function]:
    """`fns` compiled with gcc (-O1) in a temporary folder (CasADi writes the C next to the current directory)."""
    folder = tempfile.mkdtemp(prefix="rhao-bench-jit-")
    opts = {"jit": True, "compiler": "shell", "jit_cleanup": True, "jit_options": {"flags": ["-O1"], "verbose": False}}
    try:
        with contextlib.chdir(folder):
            return {k: ca.Function(f.name(), f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out(), opts)
                    for k, f in fns.items()}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# The NLP
# ---------------------------------------------------------------------------------------------

@dataclass
class NLP:
    """Problem (P) over `horizon` slots in one admission mode, as per-slot functions and index maps.

    The NLP's parameter vector is [vec(d_1 .. d_T); x_0]: every slot's data (`data_sizes`, column-major)
    and slot 0's block (`ocp.plan_vector.slot_zero`).  Its rows are slot-major, each slot's in the order
    of the constraint groups (pcrb, battery, C1, C5a/C5b, C4b, C4c, C6a, C6b, C7a, C7b); `rows` says which
    exist for a given admission.

    Attributes
    ----------
    sc, horizon, mode, options
        What it was built from.
    layout : Layout
        The decision vector.
    data : Layout
        The slot data (one slot's: `data.per_slot` entries).
    slot : dict of str to casadi.Function
        ``slot`` (z, d) -> (f_t, rho_t / T, g_t), ``grad``, ``jac``, ``hess`` (z, d, sigma, lam) -> triu.
    kinds, lbg, ubg : ndarray (T rows per slot,)
        Kind and bounds of every potential row.
    lbx, ubx : ndarray (layout.size,)
        Variable bounds (`_bounds`); in fixed mode ``ubx`` of ``p`` is 1, the solve lowers it to a.
    scale : ndarray (T, 6)
        The nominal covariance scale (`nominal_scale`).
    """
    sc: Scenario
    horizon: int
    mode: str
    options: OCPOptions
    layout: Layout
    data: Layout
    slot: dict
    kinds: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    scale: np.ndarray

    @property
    def n_params(self) -> int:
        return self.horizon * self.data.per_slot + self.layout.per_slot

    def rows(self, admission: np.ndarray | None = None) -> np.ndarray:
        """Indices of the rows that exist: all of them in relaxed mode and on small NLPs; in fixed mode with at
        least `DROP_UNUSED_ROWS` potential C5b rows, all but the C5b rows of the pairs that `admission`
        (T + 1, N, M; row 0 ignored) does not admit."""
        every = np.arange(self.kinds.size)
        if self.mode == "relaxed" or self.horizon * self.sc.n * self.sc.m < DROP_UNUSED_ROWS:
            return every
        return every[~self._unused(admission)]

    def upper(self, rows: np.ndarray, admission: np.ndarray | None = None) -> np.ndarray:
        """The upper bounds of `rows` for a solve with `admission`: the C5b rows of pairs it does not admit,
        where they exist, are unbounded."""
        ubg = self.ubg.copy()
        if self.mode == "fixed":
            ubg[self._unused(admission)] = np.inf
        return ubg[rows]

    def _unused(self, admission) -> np.ndarray:
        """Mask of the C5b rows of the pairs `admission` does not admit (fixed mode)."""
        c5b = self.kinds == "C5b"
        c5b[c5b] = np.asarray(admission)[1: self.horizon + 1].ravel() <= 0
        return c5b

    def parameters(self, fim_path: np.ndarray, admission: np.ndarray | None, scale: np.ndarray,
                   x0: np.ndarray) -> np.ndarray:
        """The parameter vector of a solve: the FIM path (>= T + 1, 3; m), the fixed admission (T + 1, N, M),
        the covariance scale D_t (T, 6) and slot 0's block `x0`."""
        T = self.horizon
        blocks = [np.asarray(fim_path, dtype=float)[1: T + 1]]
        if self.mode == "fixed":
            blocks.append(np.asarray(admission, dtype=float)[1: T + 1].reshape(T, -1))
        scale = np.asarray(scale, dtype=float)
        blocks += [scale, np.vstack([np.ones((1, 6)), scale[:-1]])]
        return np.concatenate([np.hstack(blocks).ravel(), np.asarray(x0, dtype=float)])

    def functions(self, rows: np.ndarray) -> dict[str, ca.Function]:
        """The NLP restricted to `rows`, as CasADi functions of (x, p): ``nlp`` -> (f, g) (f with the
        tie-breaks), ``objective`` -> (1/T) sum_t tr(P_t), and Ipopt's derivatives ``grad_f`` -> (f, grad_f_x),
        ``jac_g`` -> (g, jac_g_x), ``hess_lag`` (x, p, lam_f, lam_g) -> triu_hess_gamma_x_x: the mapped
        per-slot blocks scattered by constant index maps."""
        T, nx, lay = self.horizon, self.layout.per_slot, self.layout
        rows = np.asarray(rows, dtype=np.int64)
        ngs = self.kinds.size // T
        x, p = ca.MX.sym("x", lay.size), ca.MX.sym("p", self.n_params)
        X = ca.reshape(x, nx, T)
        D = ca.reshape(p[: T * self.data.per_slot], self.data.per_slot, T)
        Z = ca.vertcat(ca.horzcat(p[T * self.data.per_slot:], X[:, : T - 1]), X)
        f_row, obj_row, G = self.slot["slot"].map(T)(Z, D)
        f, g = ca.sum2(f_row), ca.vec(G)[rows.tolist()]
        GZ = self.slot["grad"].map(T)(Z, D)
        grad = ca.vec(GZ[nx:, :] + ca.horzcat(GZ[:nx, 1:], ca.MX.zeros(nx, 1)))
        jac = ca.MX(*self._scatter(self.slot["jac"].sparsity_out(0), rows, ngs, self.slot["jac"].map(T)(Z, D)))
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", rows.size)
        where = np.full(T * ngs, rows.size)                        # each potential row's multiplier, or 0
        where[rows] = np.arange(rows.size)
        lam = ca.reshape(ca.vertcat(lam_g, ca.MX(1, 1))[where.tolist()], ngs, T)
        hess = ca.MX(*self._scatter(self.slot["hess"].sparsity_out(0), None, ngs,
                                    self.slot["hess"].map(T)(Z, D, lam_f, lam)))
        return {"nlp": ca.Function("nlp", [x, p], [f, g], ["x", "p"], ["f", "g"]),
                "objective": ca.Function("objective", [x, p], [ca.sum2(obj_row)], ["x", "p"], ["objective"]),
                "grad_f": ca.Function("nlp_grad_f", [x, p], [f, grad], ["x", "p"], ["f", "grad_f_x"]),
                "jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
                "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"],
                                        ["triu_hess_gamma_x_x"])}

    def _scatter(self, block: ca.Sparsity, rows: np.ndarray | None, ngs: int, mapped: ca.MX):
        """(global sparsity, its nonzeros) of the T horizontally stacked per-slot blocks `mapped` (each of
        sparsity `block`, columns z_t = [x_{t-1}; x_t]).  Jacobian (`rows` given): block rows are slot t's
        rows, kept where listed in `rows`; Hessian (`rows` None): block rows are z_t too, and the two
        blocks meeting at x_t x_t are summed.  Slot 1's x_0 entries are data and dropped."""
        T, nx = self.horizon, self.layout.per_slot
        r, c = (np.asarray(v, dtype=np.int64) for v in block.get_triplet())
        t = np.repeat(np.arange(T), r.size)
        r, c = np.tile(r, T), np.tile(c, T)
        src = np.arange(r.size)
        col = np.where(c < nx, (t - 1) * nx + c, t * nx + c - nx)
        if rows is None:
            row, keep = np.where(r < nx, (t - 1) * nx + r, t * nx + r - nx), (t > 0) | (r >= nx)
            n_rows = self.layout.size
        else:
            where = np.full(T * ngs, -1)
            where[rows] = np.arange(rows.size)
            row = where[t * ngs + r]
            keep, n_rows = (row >= 0) & ((t > 0) | (c >= nx)), rows.size
        row, col, src = row[keep], col[keep], src[keep]
        sp, to_nz = ca.Sparsity.triplet(n_rows, self.layout.size, row.tolist(), col.tolist(), True)
        to_nz = np.asarray(to_nz, dtype=np.int64)
        values = ca.vertcat(mapped.nz[:], ca.MX(1, 1))             # a trailing zero for "no second block"
        first, second = np.full(sp.nnz(), r.size), np.full(sp.nnz(), r.size)
        order = np.argsort(to_nz, kind="stable")
        nz, k = to_nz[order], src[order]
        lead = np.r_[True, nz[1:] != nz[:-1]]
        first[nz[lead]] = k[lead]
        second[nz[~lead]] = k[~lead]                               # at most two blocks share an entry
        nonzeros = values[first.tolist()]
        if np.any(~lead):
            nonzeros = nonzeros + values[second.tolist()]
        return sp, nonzeros


def _bounds(sc: Scenario, lay: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Variable bounds: C2, C3, C8, the admission box, 0 <= p <= 1 (units of P^max), and a
    non-negative diagonal of L (or of P: it keeps tr P > 0 where the equations do not hold)."""
    e = sc.energy
    lbx = np.full(lay.size, -np.inf)
    ubx = np.full(lay.size, np.inf)
    for name, lo, hi in (("delta", 0.0, 1.0), ("p", 0.0, 1.0), ("a", 0.0, 1.0),
                         ("bm", 0.0, e.muav_battery_max / ENERGY), ("bc", 0.0, e.cuav_battery_max / ENERGY)):
        if name in lay.index:
            lbx[lay.index[name]] = lo
            ubx[lay.index[name]] = hi
    lbx[lay.index["cov"][:, TRIL[0] == TRIL[1]]] = 0.0
    return lbx, ubx


def transcribe(sc: Scenario, horizon: int, mode: str, options: OCPOptions | None = None) -> NLP:
    """Problem (P) over `horizon` slots in admission `mode` (``"relaxed"``: a in [0, 1] a decision variable,
    with C4b, C4c, C5a, C5b; ``"fixed"``: a is data of each solve), as an `NLP`.

    Pure: the same arguments give the same NLP; nothing is solved, cached or written.
    """
    o = OCPOptions() if options is None else options
    mode = choose(Mode, mode, "mode")
    T = int(horizon)
    lay = Layout(T, slot_sizes(sc, mode))
    fns, lo, hi, kinds = _slot(sc, T, mode, o, lay)
    if o.jit:
        fns = _compiled(fns)
    lbx, ubx = _bounds(sc, lay)
    return NLP(sc, T, mode, o, lay, Layout(1, data_sizes(sc, mode)), fns, np.tile(kinds, T), np.tile(lo, T),
               np.tile(hi, T), lbx, ubx, nominal_scale(sc, T))
