"""Whole-horizon transcription of problem (P): one sparse NLP, solved by Ipopt with MUMPS.

`WholeHorizonOCP` builds the NLP once per (scenario, horizon, admission mode) and machine (the
built functions are kept in a disk cache, `ocp.solver_cache`) and re-solves it with new parameter
values (the target path the FIM is evaluated on, a fixed admission schedule)
and new warm starts.  Every solution leaves as a `Plan` scored by `ocp.evaluate`.

Decision variables per slot t = 1..T, each scaled to be of order one:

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

The PCRB recursion (eq. pcrb_update) is *lifted*.  With the prediction covariance
Pp_t = F P_{t-1} F^T + Q and the measurement FIM J_M,t (`model.measurement_fim` on symbols),
P_t = J[t]^-1 = (Pp_t^-1 + J_M,t)^-1 is the unique symmetric solution of

    P_t + (Pp_t J_M,t P_t + P_t J_M,t Pp_t) / 2 = Pp_t

(for Pp_t > 0 the operator X -> B X + X B^T, B = (I + Pp_t J_M,t) / 2, has eigenvalues >= 1), so 21
local equations per slot replace the dense chain of 6x6 inverses whose exact Hessian couples every
slot.  By default P_t = D_t L_t L_t^T D_t, the 21 variables being the lower-triangular L_t (diagonal
>= 0), with D_t = diag(sqrt(diag P_t)) of a reference plan (P spans ~200 m^2 down to ~0.05 (m/s)^2);
with ``OCPOptions.cov_scale = "warm-start"`` D_t is that of each solve's warm start, a parameter.
The Cholesky form keeps every iterate's covariance positive semi-definite; with ``cholesky=False``
the variables are the lower triangle of D_t^-1 P_t D_t^-1 itself, and Ipopt can wander into
indefinite covariances where the operator above is singular and stall there ("infeasible").  The
objective (1/T) sum_t tr(P_t) = (1/T) sum_t rho_t is exact whenever the equations hold.

Constraints, scaled: C1 as R_n / R_th >= 1; the battery recursions (eqs. muav_battery, cuav_battery,
evaluated by `model`) as equalities in kJ; C4b, C4c linear; C5a as p - a <= 0 (relaxed) or the bound
p <= a (fixed); C5b as a (||q - u||^2 - d_wpt^2) / d_wpt^2 <= `OCPOptions.c5b_relaxation` (relaxed)
or, for the admitted pairs only, (||q - u||^2 - d_wpt^2) / d_wpt^2 <= 0 (fixed); C6 as
||step||^2 / (v_max tau)^2 <= 1; C7 as ||q_n - q_n'||^2 / d_safe^2 >= 1.

Globalisation: `WholeHorizonOCP.solve` runs Ipopt inside a trust region on the positions
(`OCPOptions.trust_radius`, `WholeHorizonOCP._trust_region`) and keeps the best feasible iterate of
each Ipopt solve (`_BestIterate`); a solve succeeds only at a point strictly inside its box, i.e. at a
local solution of the unboxed NLP.

Hover smoothing: `model.propulsion_power` contains v2^1.5, whose Hessian in the positions is 0/0 at
hover.  The NLP passes v2 + `OCPOptions.hover_eps` (default 1e-8 (m/s)^2) to it; the power changes by
at most 1.4e-8 W (the induced term's slope at hover), i.e. < 1e-5 J over 120 slots.  The evaluator,
which scores every plan, uses the exact physics.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import tempfile
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import model, solver_cache
from .evaluate import CONSTRAINTS, InitialState, Metrics, battery_trajectories, evaluate, pcrb_trajectory
from .plan import Plan, SolveInfo
from .realisation import Realisation
from .scenario import Scenario

MODES = ("relaxed", "fixed")
INFORMATION = ("clairvoyant", "nominal")
LENGTH = 100.0     # m, position unit of the NLP
ENERGY = 1e3       # J, battery unit of the NLP (kJ)
_TRIL = np.tril_indices(6)
# nlpsol option -> the name of the function it replaces (what a cache entry stores besides the NLP)
_DERIVATIVES = {"grad_f": "nlp_grad_f", "jac_g": "nlp_jac_g", "hess_lag": "nlp_hess_l"}


@dataclass(frozen=True)
class OCPOptions:
    """Settings of `WholeHorizonOCP` (hashable, so built NLPs can be cached per setting).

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
    hessian : str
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
    relaxed_flow : str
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
    parametric_initial : bool
        Make the initial state (slot-0 positions, charges and P[0]) parameters of each solve
        (`WholeHorizonOCP.solve`'s ``initial=``) instead of the scenario's constants.  Off by default:
        the constants are folded into the NLP at build time, and the same expressions with symbolic
        values round differently in the last bits, which changes Ipopt's iterates, so the default keeps
        every other solve bit for bit.  `rhao.mpc` builds its windows with it on.
    cov_scale : str
        The covariance scale D_t of the lifting (module docstring).  ``"nominal"`` (default): fixed
        at build time from the formation translating with the noise-free target path from P[0] =
        J0^-1, right for a solve from the scenario's start.  ``"warm-start"``: a parameter of each
        solve, D_t = sqrt(diag P_t) of the warm start's own covariances (from the given initial
        state), for solves that start later in the mission, where P is orders of magnitude smaller
        than the nominal scale (`rhao.mpc`).
    jit : bool
        Compile the NLP's functions to C with gcc before the first solve (never cached on disk).
    cache : bool
        Take the built NLP from the disk cache of `ocp.solver_cache` where it holds this one, and store
        it there after building it (`WholeHorizonOCP.cache_hit` says which); False (or building inside
        ``ocp.solver_cache.enabled(False)``) builds it afresh and writes nothing.  Either way the solves
        are bit for bit the same.
    print_level : int
        Ipopt's print level (0 = silent).
    ipopt : tuple of (str, value)
        Further Ipopt options, passed through verbatim.

    Both tie-breaks are excluded from `OCPSolution.objective`; the evaluator never sees them.
    """
    tol: float = 1e-6
    constr_viol_tol: float = 1e-9
    acceptable_constr_viol_tol: float = 1e-6
    max_iter: int = 3000
    max_wall_time: float = 600.0
    trust_radius: float | None = 5.0
    mu_init: float | None = None
    bound_push: float = 1e-8
    hessian: str = "exact"
    hover_eps: float = 1e-8
    admission_weight: float = 1e-3
    c5b_relaxation: float = 1e-6
    relaxed_flow: str = "product"
    cuav_motion_weight: float = 1e-3
    admission_snap: float = 1e-4
    cholesky: bool = True
    parametric_initial: bool = False
    cov_scale: str = "nominal"
    jit: bool = False
    cache: bool = True
    print_level: int = 0
    ipopt: tuple = ()


@dataclass
class OCPSolution:
    """One solve of the whole-horizon NLP, scored by the evaluator.

    Attributes
    ----------
    plan : Plan
        The returned iterate, also after a failed or truncated solve.  ``plan.info.status`` is Ipopt's
        return status; ``plan.info.slots[t - 1]`` holds slot t's ``rho`` and its worst evaluated
        constraint residual (``worst_constraint``, ``worst_residual``).
    metrics : Metrics
        ``evaluate(plan, truth, sc)``: the only scores that count.
    objective : float
        The NLP's objective (1/T) sum_t tr(P_t) at the iterate (tie-breaks excluded), m^2 + (m/s)^2.
    success : bool
        Ipopt converged (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``).
    max_fractional : float
        max over slots and pairs of min(a, 1 - a); zero for a binary admission.
    n_fractional : int
        Number of admission entries with min(a, 1 - a) above the evaluator's tolerance.
    duals : (ndarray, ndarray), optional
        Ipopt's multipliers (lam_x, lam_g) at the iterate, to warm-start a later solve of the same NLP.
    """
    plan: Plan
    metrics: Metrics
    objective: float
    success: bool
    max_fractional: float
    n_fractional: int
    duals: tuple[np.ndarray, np.ndarray] | None = None

    def worst_violation(self, ignore: tuple[str, ...] = ()) -> tuple[str, float]:
        """(constraint, residual) of the largest evaluated residual, skipping the names in `ignore`."""
        return self.metrics.worst_violation(ignore)

    def feasible(self, ignore: tuple[str, ...] = ()) -> bool:
        """Every constraint of (P) but those in `ignore` holds within the evaluator's tolerance, and the
        evaluated score is numerically sound (`Metrics.fault`)."""
        return not self.metrics.fault and self.worst_violation(ignore)[1] <= self.metrics.tol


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


def _from_tril(v, symmetric: bool):
    """6x6 CasADi matrix from its 21 lower-triangular entries (numpy's tril order), mirrored if `symmetric`."""
    rows = [[0] * 6 for _ in range(6)]
    for k, (i, j) in enumerate(zip(*_TRIL, strict=True)):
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
    information : str
        ``"clairvoyant"``: the realised true path.  ``"nominal"``: the prior-mean prediction the
        estimator makes without measurements, xi_hat[t] = [F^t (zeta[0] + e0)]_{1:3}.
    horizon : int, optional
        Number of slots T (default: the realisation's).
    """
    T = realisation.horizon if horizon is None else horizon
    if information == "clairvoyant":
        return realisation.target_positions[: T + 1].copy()
    if information == "nominal":
        return prior_mean_path(sc, sc.target_initial_state + realisation.prior_error, T)
    raise ValueError(f"information = {information!r}: allowed one of {', '.join(INFORMATION)}")


def admission_fractionality(admission: np.ndarray, tol: float) -> tuple[float, int]:
    """(max min(a, 1 - a), count of entries with min(a, 1 - a) > tol) over slots 1..T."""
    frac = np.minimum(admission[1:], 1 - admission[1:])
    return (float(frac.max()) if frac.size else 0.0), int(np.sum(frac > tol))


def _positive(x: float, unit: float) -> float:
    """`x` as a scale, or `unit` where the scenario sets it to zero."""
    return x if x > 0 else unit


class _Layout:
    """Index bookkeeping of the stacked decision vector (slot-major, blocks in insertion order)."""

    def __init__(self, horizon: int, sizes: dict[str, int]):
        per_slot = sum(sizes.values())
        self.size = horizon * per_slot
        self.index: dict[str, np.ndarray] = {}
        offset = 0
        for name, k in sizes.items():
            self.index[name] = np.arange(horizon)[:, None] * per_slot + offset + np.arange(k)[None, :]
            offset += k

    def get(self, x: np.ndarray, name: str) -> np.ndarray:
        """Block `name` of x, shape (T, size)."""
        return x[self.index[name]]

    def put(self, x: np.ndarray, name: str, values) -> None:
        x[self.index[name]] = np.reshape(values, self.index[name].shape)


def _worst_residual(x, g, lbx, ubx, lbg, ubg) -> float:
    """Largest violation of the NLP's bounds lbg <= g <= ubg and lbx <= x <= ubx (0 when all hold)."""
    return float(max(np.max(lbg - g, initial=0.0), np.max(g - ubg, initial=0.0),
                     np.max(lbx - x, initial=0.0), np.max(x - ubx, initial=0.0)))


@dataclass
class _Iterate:
    """A decision vector with its multipliers, NLP objective and worst residual (`WholeHorizonOCP._iterate`)."""
    x: np.ndarray
    lam_x: np.ndarray | None
    lam_g: np.ndarray | None
    f: float
    violation: float
    status: str = ""
    success: bool = False
    iterations: int = 0

    def better_than(self, other: _Iterate, tol: float, margin: float = 0.0) -> bool:
        """Feasible (worst residual <= tol) and `other` infeasible or self.f <= other.f - margin |other.f|
        (a negative margin tolerates a rise); both infeasible: a smaller worst residual."""
        if self.violation <= tol:
            return other.violation > tol or self.f <= other.f - margin * abs(other.f)
        return other.violation > tol and self.violation < other.violation


class _BestIterate(ca.Callback):
    """Ipopt's iteration callback: keeps the iterate with the lowest NLP objective among those whose
    constraints hold within `tol` (bounds included), with its multipliers.

    Ipopt is not monotone in the objective: from a feasible warm start it can pass near-optimal
    feasible iterates and then wander (at T = 120 one fixed-mode solve from a plan with mean rho 1.372
    ended at 5.07 after 1064 iterations).  `WholeHorizonOCP.solve` returns the recorded iterate when
    it scores better than the final one.
    """

    def __init__(self, nx: int, ng: int, np_: int, tol: float):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.np, self.tol = nx, ng, np_, tol
        self.reset(np.zeros(nx), np.zeros(nx), np.zeros(ng), np.zeros(ng))
        self.construct("best_iterate", {})

    def reset(self, lbx, ubx, lbg, ubg, deadline: float = np.inf, max_iter: float = np.inf) -> None:
        """Forget the recorded iterate; the bounds of the next solve, and when to stop it
        (`time.perf_counter` value, iterations): Ipopt then returns ``User_Requested_Stop``."""
        self.bounds = (lbx, ubx, lbg, ubg)
        self.deadline, self.max_iter = deadline, max_iter
        self.best, self.iteration = None, -1

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        size = {"f": 1, "x": self.nx, "lam_x": self.nx, "g": self.ng, "lam_g": self.ng, "lam_p": self.np}
        return ca.Sparsity.dense(size.get(ca.nlpsol_out(i), 0), 1)

    def eval(self, arg):
        self.iteration += 1
        x, f, g = (np.asarray(arg[k]).ravel() for k in (0, 1, 2))
        if _worst_residual(x, g, *self.bounds) <= self.tol and (self.best is None or f[0] < self.best[0]):
            self.best = (f[0], x.copy(), np.asarray(arg[3]).ravel().copy(), np.asarray(arg[4]).ravel().copy(),
                         self.iteration)
        return [int(self.iteration >= self.max_iter or time.perf_counter() > self.deadline)]


class WholeHorizonOCP:
    """Problem (P) over `horizon` slots as one NLP, built once and re-solved per realisation.

    Parameters
    ----------
    sc : Scenario
    horizon : int, optional
        Number of slots T (default sc.horizon).
    mode : str
        ``"relaxed"``: admission a in [0, 1] is a decision variable, with C4b, C4c, C5a, C5b.
        ``"fixed"``: admission is a parameter of each solve and is kept exactly.
    options : OCPOptions, optional

    Attributes
    ----------
    cache_hit : bool
        The NLP came from the disk cache (`ocp.solver_cache`) instead of being built here.
    """

    def __init__(self, sc: Scenario, horizon: int | None = None, mode: str = "relaxed",
                 options: OCPOptions | None = None):
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: allowed one of {', '.join(MODES)}")
        self.sc = sc
        self.horizon = sc.horizon if horizon is None else int(horizon)
        self.mode = mode
        self.options = OCPOptions() if options is None else options
        if self.options.relaxed_flow not in ("product", "linear"):
            raise ValueError(f"relaxed_flow = {self.options.relaxed_flow!r}: allowed 'product' or 'linear'")
        self._linear_flow = mode == "relaxed" and self.options.relaxed_flow == "linear"
        F, Q, J0 = model.dynamics(sc)
        self._F, self._Q, self._P0 = F, Q, np.linalg.inv(J0)
        # covariance scale D_t: the formation translating with the noise-free target path
        path = prior_mean_path(sc, sc.target_initial_state, self.horizon)
        muav = sc.muav_initial[None] + np.pad(path[:, :2] - path[0, :2], ((0, 0), (0, 1)))[:, None]
        delta = np.array([[float(model.delta_opt(q, sc.radio)) for q in row] for row in muav])
        cov = np.linalg.inv(pcrb_trajectory(sc, muav, delta, path))
        self._cov_scale = np.sqrt(np.einsum("tii->ti", cov[1:]))           # (T, 6)
        self._build()

    # -----------------------------------------------------------------------------------------
    # NLP construction
    # -----------------------------------------------------------------------------------------
    def _sizes(self) -> dict[str, int]:
        """Decision variables per slot, by block (the order of `_Layout`)."""
        N, M = self.sc.n, self.sc.m
        return {"q": 2 * N, "u": 2 * M, "delta": N, "p": N * M} | ({"a": N * M} if self.mode == "relaxed" else {}) \
            | {"bm": N, "bc": M, "cov": 21}

    def _build(self) -> None:
        """The NLP and its Ipopt solver: from the disk cache (`ocp.solver_cache`) where it holds this NLP,
        else formulated here (and stored there, unless ``OCPOptions.cache`` is off)."""
        o = self.options
        self.layout = _Layout(self.horizon, self._sizes())
        material = solver_cache.key_material(self.sc, self.horizon, self.mode, o) \
            if o.cache and not o.jit and solver_cache.is_enabled() else None
        entry = None if material is None else solver_cache.load(material)
        self.cache_hit = entry is not None
        if entry is not None:
            functions, arrays = entry
            self._lbg, self._ubg, self.kinds = arrays["lbg"], arrays["ubg"], arrays["kinds"]
        else:
            functions = self._formulate()
        self._c5b_rows = np.flatnonzero(self.kinds == "C5b")
        self._lbx, self._ubx = self._bounds()
        self._objective = functions["objective"]
        self._merit = functions["nlp"]                  # (x, p) -> (objective + tie-breaks, g)
        self.solver = self._create_solver(functions)
        if material is not None and entry is None:
            derivatives = {name: self.solver.get_function(name) for name in _DERIVATIVES.values()
                           if self.solver.has_function(name)}
            solver_cache.store(material, functions | derivatives,
                               {"lbg": self._lbg, "ubg": self._ubg, "kinds": self.kinds})

    def _formulate(self) -> dict[str, ca.Function]:
        """Formulate the NLP symbolically: sets the constraint bounds and kinds; returns the functions
        ``nlp`` (x, p) -> (f, g), f with the tie-breaks, and ``objective`` (x, p) -> (1/T) sum_t tr(P_t)."""
        sc, T, N, M, o = self.sc, self.horizon, self.sc.n, self.sc.m, self.options
        relaxed = self.mode == "relaxed"
        e, fl, r = sc.energy, sc.fleet, sc.radio
        sizes = self._sizes()
        lay = self.layout
        x = ca.SX.sym("x", lay.size)
        xi = ca.SX.sym("xi", 3, T)                                          # FIM target path, m
        a_fixed = ca.SX.sym("a", N * M, T)                                  # fixed-mode admission
        # the initial state (slot 0), a parameter of each solve (`InitialState`)
        q0, u0 = ca.SX.sym("q0", 2, N), ca.SX.sym("u0", 2, M)               # horizontal positions, m
        bm0, bc0 = ca.SX.sym("bm0", N), ca.SX.sym("bc0", M)                 # charges, kJ
        p0 = ca.SX.sym("p0", 21)                                            # tril of P[0]
        per_solve_scale = o.cov_scale == "warm-start"
        scale = ca.SX.sym("scale", 6, T) if per_solve_scale else None       # D_t (warm-start scale)
        block = {name: [x[lay.index[name][t].tolist()] for t in range(T)] for name in sizes}

        rate_scale = _positive(r.rate_min, 1e6)                             # bit/s
        step_m2 = _positive(fl.v_max_muav * sc.tau, LENGTH) ** 2            # m^2
        step_c2 = _positive(fl.v_max_cuav * sc.tau, LENGTH) ** 2
        safe2 = _positive(fl.d_safe, LENGTH) ** 2
        wpt2 = e.d_wpt ** 2

        def point(v, k):                                                     # 3-D position, m
            return ca.vertcat(LENGTH * v[2 * k], LENGTH * v[2 * k + 1], fl.altitude)

        g, lbg, ubg, kinds = [], [], [], []

        def add(expr, lo, hi, kind):
            expr = ca.vec(expr)
            g.append(expr)
            lbg.extend([lo] * expr.numel())
            ubg.extend([hi] * expr.numel())
            kinds.extend([kind] * expr.numel())

        objective, tie_break = 0, 0
        if o.parametric_initial:
            cov_prev = _from_tril(p0, symmetric=True)
            q_prev = [ca.vertcat(q0[0, n], q0[1, n], fl.altitude) for n in range(N)]
            u_prev = [ca.vertcat(u0[0, m], u0[1, m], fl.altitude) for m in range(M)]
            bm_prev = [bm0[n] for n in range(N)]
            bc_prev = [bc0[m] for m in range(M)]
        else:                                                              # the scenario's, folded in
            cov_prev = ca.DM(self._P0)
            q_prev = [ca.DM(v) for v in sc.muav_initial]
            u_prev = [ca.DM(v) for v in sc.cuav_initial]
            bm_prev = [e.muav_battery_init / ENERGY] * N
            bc_prev = [e.cuav_battery_init / ENERGY] * M
        for t in range(T):
            qs = [point(block["q"][t], n) for n in range(N)]
            us = [point(block["u"][t], m) for m in range(M)]
            delta = block["delta"][t]
            a = block["a"][t] if relaxed else a_fixed[:, t]
            if relaxed and o.relaxed_flow == "linear":                    # block p holds the flow w = a p
                flow = ca.reshape(block["p"][t] * e.p_wpt_max, M, N).T
            else:
                flow = ca.reshape(a * block["p"][t] * e.p_wpt_max, M, N).T    # (N, M): a_nm p_nm, W

            # -- PCRB, lifted (eq. pcrb_update) ---------------------------------------------------
            if per_solve_scale:
                D, D_inv = ca.diag(scale[:, t]), ca.diag(1 / scale[:, t])
            else:
                D, D_inv = ca.DM(np.diag(self._cov_scale[t])), ca.DM(np.diag(1 / self._cov_scale[t]))
            if o.cholesky:
                chol = _from_tril(block["cov"][t], symmetric=False)
                cov = D @ chol @ chol.T @ D
            else:
                cov = D @ _from_tril(block["cov"][t], symmetric=True) @ D
            j_meas = model.measurement_fim(qs, xi[:, t], [delta[n] for n in range(N)], r)
            res = D_inv @ posterior_residual(cov, predict_covariance(cov_prev, self._F, self._Q), j_meas) @ D_inv
            add(ca.vertcat(*[res[i, j] for i, j in zip(*_TRIL, strict=True)]), 0.0, 0.0, "pcrb")
            objective += model.trace(cov) / T
            cov_prev = cov

            # -- batteries (eqs. muav_battery, cuav_battery), kJ -----------------------------------
            for n in range(N):
                v2 = model.speed_squared(qs[n], q_prev[n], sc.tau) + o.hover_eps
                add(model.muav_battery_step(bm_prev[n] * ENERGY, v2, ca.sum2(flow[n, :]), sc) / ENERGY
                    - block["bm"][t][n], 0.0, 0.0, "battery")
            for m in range(M):
                v2 = model.speed_squared(us[m], u_prev[m], sc.tau) + o.hover_eps
                add(model.cuav_battery_step(bc_prev[m] * ENERGY, v2, ca.sum1(flow[:, m]), sc) / ENERGY
                    - block["bc"][t][m], 0.0, 0.0, "battery")
            bm_prev = [block["bm"][t][n] for n in range(N)]
            bc_prev = [block["bc"][t][m] for m in range(M)]

            # -- C1: uplink rate ----------------------------------------------------------------
            for n in range(N):
                add(model.uplink_rate(qs[n], delta[n], r) / rate_scale, r.rate_min / rate_scale, ca.inf, "C1")

            # -- C4b, C4c, C5a, C5b: admission and WPT ------------------------------------------
            for n in range(N):
                for m in range(M):
                    k = n * M + m
                    gap = (model.sumsq(qs[n] - us[m]) - wpt2) / wpt2
                    if relaxed:
                        add(block["p"][t][k] - a[k], -ca.inf, 0.0, "C5a")
                        add(a[k] * gap, -ca.inf, o.c5b_relaxation, "C5b")
                    else:
                        add(gap, -ca.inf, 0.0, "C5b")       # upper bound lifted per solve where a = 0
            if relaxed and M:
                A = ca.reshape(a, M, N).T
                add(ca.sum1(A).T, -ca.inf, 1.0, "C4b")
                add(ca.sum2(A), -ca.inf, 1.0, "C4c")
                tie_break += o.admission_weight * ca.sum1(a) / T

            # -- C6: speed limits; C7: separation --------------------------------------------------
            for n in range(N):
                add(model.sumsq(qs[n] - q_prev[n]) / step_m2, -ca.inf, (fl.v_max_muav * sc.tau) ** 2 / step_m2,
                    "C6a")
            for m in range(M):
                add(model.sumsq(us[m] - u_prev[m]) / step_c2, -ca.inf, (fl.v_max_cuav * sc.tau) ** 2 / step_c2,
                    "C6b")
                tie_break += o.cuav_motion_weight * model.sumsq(us[m] - u_prev[m]) / LENGTH ** 2 / T
            for kind, pts in (("C7a", qs), ("C7b", us)):
                for i in range(len(pts)):
                    for j in range(i + 1, len(pts)):
                        add(model.sumsq(pts[i] - pts[j]) / safe2, fl.d_safe ** 2 / safe2, ca.inf, kind)
            q_prev, u_prev = qs, us

        params = [ca.vec(xi)] + ([] if relaxed else [ca.vec(a_fixed)]) \
            + ([ca.vec(q0), ca.vec(u0), bm0, bc0, p0] if o.parametric_initial else []) \
            + ([ca.vec(scale)] if per_solve_scale else [])
        params = ca.vertcat(*params)
        self._lbg, self._ubg = np.array(lbg, dtype=float), np.array(ubg, dtype=float)
        self.kinds = np.array(kinds)                                        # constraint name per row of g
        return {"nlp": ca.Function("nlp", [x, params], [objective + tie_break, ca.vertcat(*g)], ["x", "p"], ["f", "g"]),
                "objective": ca.Function("objective", [x, params], [objective])}

    def _create_solver(self, functions: dict[str, ca.Function]) -> ca.Function:
        """Ipopt on ``functions["nlp"]``, with the derivative functions among `functions` (a cache entry)
        instead of generating them."""
        o, relaxed = self.options, self.mode == "relaxed"
        nlp = functions["nlp"]
        ipopt = {"linear_solver": "mumps", "tol": o.tol, "constr_viol_tol": o.constr_viol_tol,
                 "acceptable_constr_viol_tol": o.acceptable_constr_viol_tol, "acceptable_tol": 1e-5,
                 "acceptable_compl_inf_tol": 1e-6, "max_iter": o.max_iter, "max_wall_time": o.max_wall_time,
                 "mu_init": (1e-10 if relaxed else 1e-4) if o.mu_init is None else o.mu_init,
                 "hessian_approximation": o.hessian, "bound_push": o.bound_push, "bound_frac": o.bound_push,
                 "slack_bound_push": o.bound_push, "slack_bound_frac": o.bound_push,
                 "print_level": o.print_level, "sb": "yes"} | dict(o.ipopt)
        self._best = _BestIterate(nlp.nnz_in(0), nlp.nnz_out(1), nlp.nnz_in(1), o.acceptable_constr_viol_tol)
        # NaN/inf evaluations end the solve with Ipopt's status (e.g. Invalid_Number_Detected, in the run's
        # status column) instead of printing a CasADi warning per evaluation to stderr
        opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False, "iteration_callback": self._best,
                "show_eval_warnings": False}
        opts |= {option: functions[name] for option, name in _DERIVATIVES.items() if name in functions}
        # MUMPS factorises through casadi's bundled OpenBLAS, which reads its thread count when Ipopt's
        # plugin first loads (at the first nlpsol of the process).  On 2 cores, with one comparison
        # process per core, its default threads cost 2-3x wall time (T = 60: 4.4 s -> 1.3 s, sys time
        # 0.77 s -> 0.11 s); a value the user exported wins.
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        folder = os.getcwd()
        if o.jit:
            opts |= {"jit": True, "compiler": "shell", "jit_cleanup": True,
                     "jit_options": {"flags": ["-O1"], "verbose": False}}
            # CasADi writes the generated C next to the current directory: build in a temporary folder instead
            folder = tempfile.mkdtemp(prefix="rhao-bench-jit-")
        self.solver_options = opts                      # what `solver` was created with (benchmarks reuse it)
        with contextlib.chdir(folder):
            solver = ca.nlpsol("whole_horizon", "ipopt", nlp, opts)
        if o.jit:
            shutil.rmtree(folder, ignore_errors=True)            # the compiled code is loaded by now
        return solver

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds: C2, C3, C8, the admission box, 0 <= p <= 1 (units of P^max), and a
        non-negative diagonal of L (or of P: it keeps tr P > 0 where the equations do not hold)."""
        e, lay = self.sc.energy, self.layout
        lbx = np.full(lay.size, -np.inf)
        ubx = np.full(lay.size, np.inf)
        for name, lo, hi in (("delta", 0.0, 1.0), ("p", 0.0, 1.0), ("a", 0.0, 1.0),
                             ("bm", 0.0, e.muav_battery_max / ENERGY), ("bc", 0.0, e.cuav_battery_max / ENERGY)):
            if name in lay.index:
                lbx[lay.index[name]] = lo
                ubx[lay.index[name]] = hi
        lbx[lay.index["cov"][:, _TRIL[0] == _TRIL[1]]] = 0.0
        return lbx, ubx

    # -----------------------------------------------------------------------------------------
    # Plans <-> decision vectors
    # -----------------------------------------------------------------------------------------
    def initial_guess(self, plan: Plan, fim_path: np.ndarray, initial: InitialState | None = None,
                      scale: np.ndarray | None = None) -> np.ndarray:
        """Decision vector of `plan`; batteries and covariance factors by the numpy recursions.

        Parameters
        ----------
        plan : Plan
            Over this OCP's horizon; row 0 is ignored (the start is `initial`).
        fim_path : ndarray (>= T + 1, 3)
            Target positions the FIM is evaluated on, m.
        initial : InitialState, optional
            Slot 0's positions, charges and P[0] (default: the scenario's, `InitialState.default`).
        scale : ndarray (T, 6), optional
            The covariance scale D_t (default: `covariance_scale(plan, fim_path, initial)`).
        """
        sc, T, lay = self.sc, self.horizon, self.layout
        if plan.horizon != T:
            raise ValueError(f"plan '{plan.method}' has horizon {plan.horizon}, the OCP {T}")
        x = np.zeros(lay.size)
        delta = np.clip(plan.delta, 0.0, 1.0)
        lay.put(x, "q", plan.muav[1:, :, :2] / LENGTH)
        lay.put(x, "u", plan.cuav[1:, :, :2] / LENGTH)
        lay.put(x, "delta", delta[1:])
        power = plan.wpt_power[1:] / _positive(sc.energy.p_wpt_max, 1.0)
        lay.put(x, "p", power * plan.admission[1:] if self._linear_flow else power)
        if "a" in lay.index:
            lay.put(x, "a", plan.admission[1:])
        plan = plan if initial is None else self._started(plan, initial)
        bm, bc = battery_trajectories(sc, plan, initial)
        lay.put(x, "bm", bm[1:] / ENERGY)
        lay.put(x, "bc", bc[1:] / ENERGY)
        cov = self._covariances(plan, delta, fim_path, initial)
        scale = self.covariance_scale(plan, fim_path, initial) if scale is None else scale
        scaled = cov / (scale[:, :, None] * scale[:, None, :])
        if self.options.cholesky:
            scaled = np.linalg.cholesky(scaled)
        lay.put(x, "cov", scaled[:, _TRIL[0], _TRIL[1]])
        return x

    def _started(self, plan: Plan, initial: InitialState) -> Plan:
        """`plan` with row 0's positions replaced by `initial`'s (a copy; `plan` itself if they agree)."""
        if np.array_equal(plan.muav[0], initial.muav) and np.array_equal(plan.cuav[0], initial.cuav):
            return plan
        muav, cuav = plan.muav.copy(), plan.cuav.copy()
        muav[0], cuav[0] = initial.muav, initial.cuav
        return Plan(plan.method, muav, cuav, plan.delta, plan.admission, plan.wpt_power, plan.info)

    def _covariances(self, plan: Plan, delta: np.ndarray, fim_path: np.ndarray,
                     initial: InitialState | None) -> np.ndarray:
        """P_t = J[t]^-1 for t = 1..T of `plan` from `initial`'s P[0] (default J0^-1) by the numpy
        recursion, (T, 6, 6)."""
        j0 = None if initial is None else np.linalg.inv(initial.covariance)
        return np.linalg.inv(pcrb_trajectory(self.sc, plan.muav, delta, np.asarray(fim_path)[: self.horizon + 1],
                                             j0))[1:]

    def covariance_scale(self, plan: Plan, fim_path: np.ndarray, initial: InitialState | None = None) -> np.ndarray:
        """D_t for a solve from `plan` (T, 6): the build-time nominal scale, or with
        ``OCPOptions.cov_scale = "warm-start"`` sqrt(diag P_t) of `plan` itself from `initial`."""
        if self.options.cov_scale != "warm-start":
            return self._cov_scale
        plan = plan if initial is None else self._started(plan, initial)
        cov = self._covariances(plan, np.clip(plan.delta, 0.0, 1.0), fim_path, initial)
        return np.sqrt(np.einsum("tii->ti", cov))

    def _plan(self, x: np.ndarray, admission: np.ndarray | None, method: str,
              initial: InitialState | None = None) -> Plan:
        sc, T, lay = self.sc, self.horizon, self.layout
        plan = Plan.empty(method, sc, T)
        if initial is not None:
            plan.muav[0], plan.cuav[0] = initial.muav, initial.cuav
        plan.muav[1:, :, :2] = lay.get(x, "q").reshape(T, sc.n, 2) * LENGTH
        plan.cuav[1:, :, :2] = lay.get(x, "u").reshape(T, sc.m, 2) * LENGTH
        # clipping undoes Ipopt's 1e-8 relaxation of the bounds
        plan.delta[1:] = np.clip(lay.get(x, "delta"), 0.0, 1.0)
        if admission is None:
            a = np.clip(lay.get(x, "a"), 0.0, 1.0).reshape(T, sc.n, sc.m)
            a[a < self.options.admission_snap] = 0.0
        else:
            a = admission[1:]
        plan.admission[1:] = a
        p = lay.get(x, "p").reshape(T, sc.n, sc.m)
        if self._linear_flow:                              # p = w / a, so that the plan's flow a p is the NLP's w
            p = np.divide(np.clip(p, 0.0, a), a, out=np.zeros_like(a), where=a > 0)
        plan.wpt_power[1:] = np.clip(p, 0.0, 1.0 if self._linear_flow else a) * sc.energy.p_wpt_max
        return plan

    # -----------------------------------------------------------------------------------------
    # Solve
    # -----------------------------------------------------------------------------------------
    def solve(self, start: Plan, truth: np.ndarray, fim_path: np.ndarray | None = None,
              admission: np.ndarray | None = None, method: str | None = None,
              duals: tuple[np.ndarray, np.ndarray] | None = None,
              initial: InitialState | None = None) -> OCPSolution:
        """Solve from `start` and score the result against `truth`; never raises on solver failure.

        Parameters
        ----------
        start : Plan
            Warm start: every primal value; the lifted covariances and batteries are recomputed from it.
        truth : ndarray (>= T + 1, 3)
            True target positions, m: what the returned plan is scored on.
        fim_path : ndarray (>= T + 1, 3), optional
            Target positions the NLP's FIM is evaluated on (default `truth`: clairvoyant).
        admission : ndarray (T + 1, N, M), optional
            Fixed mode only: the schedule to keep (default ``start.admission``); row 0 is ignored.
        method : str, optional
            Name of the returned plan (default ``"ocp-<mode>"``).
        duals : (ndarray, ndarray), optional
            Multipliers (lam_x, lam_g) of an earlier solution of this NLP (`OCPSolution.duals`), used
            as Ipopt's initial multipliers; meaningful only with the ``warm_start_init_point`` option.
        initial : InitialState, optional
            The state at slot 0: positions, charges and P[0] (default: the scenario's layout, charges
            and J0^-1).  The returned plan starts there (row 0) and is scored from it.

        Returns
        -------
        OCPSolution
        """
        sc, T, lay = self.sc, self.horizon, self.layout
        truth = np.asarray(truth)[: T + 1]
        fim_path = truth if fim_path is None else np.asarray(fim_path)[: T + 1]
        ubx, ubg = self._ubx.copy(), self._ubg.copy()
        params = [fim_path[1:].ravel()]                      # column-major (3, T) = row-major (T, 3)
        if self.mode == "fixed":
            admission = np.array(start.admission if admission is None else admission, dtype=float)
            if admission.shape != (T + 1, sc.n, sc.m) or np.any((admission < 0) | (admission > 1)):
                raise ValueError(f"admission must have shape {(T + 1, sc.n, sc.m)} with entries in [0, 1]")
            admission[0] = 0.0
            params.append(admission[1:].ravel())
            ubx[lay.index["p"]] = admission[1:].reshape(T, -1)                        # C5a: p <= a P^max
            ubg[self._c5b_rows] = np.where(admission[1:].ravel() > 0, 0.0, np.inf)    # C5b where admitted
        else:
            admission = None
        if initial is not None and _same_state(initial, InitialState.default(sc)):
            initial = None                                  # the scenario's own start, with J0 itself
        if self.options.parametric_initial:
            params.append(self._initial_params(InitialState.default(sc) if initial is None else initial))
        elif initial is not None:
            raise ValueError("this OCP was built with the scenario's initial state folded in; "
                             "build it with OCPOptions(parametric_initial=True) to solve from another one")
        scale = self.covariance_scale(start, fim_path, initial)
        if self.options.cov_scale == "warm-start":
            params.append(scale.ravel())                    # column-major (6, T) = row-major (T, 6)
        x0 = np.clip(self.initial_guess(start, fim_path, initial, scale), self._lbx, ubx)
        p = np.concatenate(params)
        tic = time.perf_counter()
        result = self._trust_region(x0, p, ubx, ubg, duals)
        wall = time.perf_counter() - tic
        plan = self._plan(result.x, admission, method or f"ocp-{self.mode}", initial)
        metrics = evaluate(plan, truth, sc, initial=initial)
        plan.info = SolveInfo(status=result.status, iterations=result.iterations, wall_time=wall,
                              slots=_slot_records(metrics))
        frac_max, frac_count = admission_fractionality(plan.admission, metrics.tol)
        return OCPSolution(plan=plan, metrics=metrics, objective=float(self._objective(result.x, p)),
                           success=result.success, max_fractional=frac_max, n_fractional=frac_count,
                           duals=None if result.lam_x is None else (result.lam_x, result.lam_g))

    def _trust_region(self, x0: np.ndarray, p: np.ndarray, ubx: np.ndarray, ubg: np.ndarray,
                      duals: tuple[np.ndarray, np.ndarray] | None) -> _Iterate:
        """Ipopt inside a trust region on the positions, re-centred on every improving solve.

        Each solve keeps the MUAV and CUAV positions within `OCPOptions.trust_radius` (a box, in m) of
        the current iterate.  A solve is accepted if it is feasible (NLP residuals within
        acceptable_constr_viol_tol) and does not raise the NLP objective, or, from an infeasible iterate,
        if it lowers the worst residual; then the box is re-centred there and doubled if the solution
        touches it.  A rejected solve quarters the radius.  The loop ends when a solve converges strictly
        inside its box (a local solution of the unboxed NLP: ``success``; a rise of 1e-6 relative is
        accepted, so a start that is already a solution converges), when the budget
        (max_iter, max_wall_time, summed over the solves) is spent, or when the radius falls below 1 mm
        (``Trust_Region_Stalled``).  Without a radius: one unboxed solve, returned as it ends.
        """
        o = self.options
        deadline = time.perf_counter() + o.max_wall_time
        pos = np.concatenate([self.layout.index["q"].ravel(), self.layout.index["u"].ravel()])
        radius = None if o.trust_radius is None else o.trust_radius / LENGTH
        lam_x, lam_g = (None, None) if duals is None else duals
        current = self._iterate(x0, lam_x, lam_g, p, ubx, ubg)
        iterations, status, success = 0, "", False
        self.trace = []                      # one record per solve, for diagnostics and benchmarks
        while True:
            lbx, box_ubx = self._lbx, ubx
            if radius is not None:
                lbx, box_ubx = self._lbx.copy(), ubx.copy()
                lbx[pos] = np.maximum(lbx[pos], current.x[pos] - radius)
                box_ubx[pos] = np.minimum(box_ubx[pos], current.x[pos] + radius)
            new = self._ipopt(current, p, lbx, box_ubx, ubx, ubg, deadline, o.max_iter - iterations)
            iterations += new.iterations
            status = new.status
            if radius is None:
                return dataclasses.replace(new, iterations=iterations)
            touches = np.max(np.abs(new.x[pos] - current.x[pos]), initial=0.0) > radius * (1 - 1e-3)
            accepted = new.better_than(current, self.options.acceptable_constr_viol_tol, margin=-1e-6)
            self.trace.append({"radius_m": radius * LENGTH, "status": new.status, "iterations": new.iterations,
                               "objective": new.f, "violation": new.violation, "touches": bool(touches),
                               "accepted": bool(accepted)})
            moved = True
            if accepted:
                moved = not np.array_equal(new.x, current.x)
                current = new
                if new.success and not touches:
                    success = True
                    break
                radius *= 2 if touches else 1
            else:
                radius /= 4
            late = time.perf_counter() > deadline
            if late or iterations >= o.max_iter:
                status = "Maximum_WallTime_Exceeded" if late else "Maximum_Iterations_Exceeded"
                break
            if not moved or radius * LENGTH < 1e-3:
                status = f"Trust_Region_Stalled (last solve: {status})"
                break
        return dataclasses.replace(current, status=status, success=success, iterations=iterations)

    def _iterate(self, x, lam_x, lam_g, p, ubx, ubg, status: str = "", success: bool = False,
                 iterations: int = 0) -> _Iterate:
        """`x` with its NLP objective (tie-breaks included) and worst residual against the true bounds."""
        f, g = (np.asarray(v).ravel() for v in self._merit(x, p))
        viol = _worst_residual(x, g, self._lbx, ubx, self._lbg, ubg)
        return _Iterate(x, lam_x, lam_g, float(f[0]), viol, status, success, iterations)

    def _ipopt(self, start: _Iterate, p, lbx, ubx, true_ubx, ubg, deadline: float, max_iter: int) -> _Iterate:
        """One Ipopt solve from `start` within [lbx, ubx]: its final iterate, or the best feasible one
        it passed (`_BestIterate`) where that is better."""
        warm = {} if start.lam_x is None else {"lam_x0": start.lam_x, "lam_g0": start.lam_g}
        self._best.reset(lbx, ubx, self._lbg, ubg, deadline, max_iter)
        sol = self.solver(x0=start.x, p=p, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=ubg, **warm)
        stats = self.solver.stats()
        status = stats["return_status"]
        if status == "User_Requested_Stop":
            status = "Maximum_WallTime_Exceeded" if time.perf_counter() > deadline else "Maximum_Iterations_Exceeded"
        final = self._iterate(np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_x"]).ravel(),
                              np.asarray(sol["lam_g"]).ravel(), p, true_ubx, ubg, status, bool(stats["success"]),
                              int(stats["iter_count"]))
        if self._best.best is not None:
            _, x, lam_x, lam_g, k = self._best.best
            best = self._iterate(x, lam_x, lam_g, p, true_ubx, ubg, f"{status} (best feasible iterate {k} returned)",
                                 final.success, final.iterations)
            if best.better_than(final, self.options.acceptable_constr_viol_tol, margin=1e-6):
                return best
        return final

    def _initial_params(self, initial: InitialState) -> np.ndarray:
        """The parameters of slot 0: positions (m), charges (kJ), the lower triangle of P[0]."""
        sc = self.sc
        muav, cuav = np.asarray(initial.muav, dtype=float), np.asarray(initial.cuav, dtype=float)
        cov = np.asarray(initial.covariance, dtype=float)
        if muav.shape != (sc.n, 3) or cuav.shape != (sc.m, 3) or cov.shape != (6, 6):
            raise ValueError(f"initial state: positions must be ({sc.n}, 3) and ({sc.m}, 3), the covariance (6, 6)")
        return np.concatenate([muav[:, :2].ravel(), cuav[:, :2].ravel(),
                               np.asarray(initial.muav_battery, dtype=float) / ENERGY,
                               np.asarray(initial.cuav_battery, dtype=float) / ENERGY, cov[_TRIL]])


def _same_state(a: InitialState, b: InitialState) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
               for f in ("muav", "cuav", "muav_battery", "cuav_battery", "covariance"))


def _slot_records(metrics: Metrics) -> list[dict]:
    """Per slot t = 1..T: rho_t and the worst evaluated constraint residual."""
    records = []
    for t in range(1, len(metrics.rho)):
        values = {c: metrics.residuals[c][t] for c in CONSTRAINTS if not np.isnan(metrics.residuals[c][t])}
        worst = max(values, key=values.get)
        records.append({"slot": t, "rho": float(metrics.rho[t]), "worst_constraint": worst,
                        "worst_residual": float(values[worst])})
    return records
