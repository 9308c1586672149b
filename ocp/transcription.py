"""Whole-horizon transcription of problem (P): one sparse NLP, solved by Ipopt (MUMPS).

`WholeHorizonOCP` builds the NLP once per (scenario, horizon, admission mode) and re-solves it
with new parameter values (the target path the FIM is evaluated on, a fixed admission schedule)
and new warm starts.  Every solution leaves as a `Plan` scored by `ocp.evaluate`.

Transcription
-------------
Decision variables per slot t = 1..T (all scaled to be of order one):

=========  ==============================================  ===========================
``q``      MUAV horizontal positions                        units of ``LENGTH`` (100 m)
``u``      CUAV horizontal positions                        units of ``LENGTH``
``delta``  time splits                                      -
``p``      WPT powers p_nm                                  units of P_wpt^max
``a``      admission a_nm (relaxed mode only)               -
``bm``     MUAV charge B_n[t]                               kJ
``bc``     CUAV charge B_m^c[t]                             kJ
``cov``    posterior covariance P_t = J[t]^-1, lifted       D_t^-1 P_t D_t^-1 (21 entries)
=========  ==============================================  ===========================

The PCRB recursion (eq. pcrb_update) is *lifted*: with the prediction covariance
Pp_t = F P_{t-1} F^T + Q and the measurement FIM J_M,t (`model.measurement_fim` on symbols),
P_t = (Pp_t^-1 + J_M,t)^-1 is the unique symmetric solution of the Sylvester equation

    P_t + (Pp_t J_M,t P_t + P_t J_M,t Pp_t) / 2 = Pp_t

(its operator X -> B X + X B^T, B = (I + Pp_t J_M,t) / 2, has eigenvalues >= 1), so 21 local
bilinear equations per slot replace a dense chain of 6x6 inverses, and the objective
(1/T) sum_t tr(P_t) = (1/T) sum_t rho_t is linear.  D_t = diag(sqrt(diag P_t)) of a reference plan
(the formation following the nominal target path) scales the covariances, which range from ~200 m^2
down to ~0.05 (m/s)^2.

Constraints, scaled: C1 as R_n / R_th >= 1; C2, C3 and C8 as variable bounds; the battery
recursions as equalities in kJ; C4b, C4c linear; C5a as p - a <= 0 (relaxed) or the bound p <= a
(fixed); C5b as a (||q - u||^2 - d_wpt^2) / d_wpt^2 <= 0 (relaxed) or, for the admitted pairs only,
(||q - u||^2 - d_wpt^2) / d_wpt^2 <= 0 (fixed); C6 as ||step||^2 / (v_max tau)^2 <= 1; C7 as
||q_n - q_n'||^2 / d_safe^2 >= 1.

Hover smoothing: `model.propulsion_power` contains v2^1.5, whose Hessian in the positions is 0/0 at
hover.  The NLP passes v2 + `OCPOptions.hover_eps` (default 1e-8 (m/s)^2), which changes the power
by at most 1.4e-8 W (the induced term's slope) - about 1e-6 J over 60 slots, well below every
tolerance; the evaluator, which scores every plan, uses the exact physics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import model
from .evaluate import CONSTRAINTS, Metrics, battery_trajectories, evaluate, pcrb_trajectory
from .plan import Plan, SolveInfo
from .realisation import Realisation
from .scenario import Scenario

MODES = ("relaxed", "fixed")
INFORMATION = ("clairvoyant", "nominal")
LENGTH = 100.0     # m, position scale of the NLP
ENERGY = 1e3       # J, battery scale of the NLP (kJ)
_TRIL = np.tril_indices(6)


@dataclass(frozen=True)
class OCPOptions:
    """Solver settings of `WholeHorizonOCP`.

    Attributes
    ----------
    tol : float
        Ipopt's `tol` (scaled KKT error); also its `constr_viol_tol`.
    max_iter : int
        Ipopt iteration limit; hitting it returns status ``Maximum_Iterations_Exceeded``.
    max_wall_time : float
        Ipopt wall-time limit, s; hitting it returns ``Maximum_WallTime_Exceeded``.
    mu_init : float
        Initial barrier parameter; small values keep a good warm start close to where it is.
    bound_push : float
        Ipopt's bound_push, bound_frac and their slack counterparts: how far the start is moved
        off its bounds (Ipopt's default 1e-2 would move delta* ~ 0.99 and break the warm start).
    hessian : str
        ``"exact"`` or ``"limited-memory"`` (L-BFGS).
    hover_eps : float
        Added to the squared speed inside the propulsion power, (m/s)^2 (see the module docstring).
    admission_weight : float
        Relaxed mode: the NLP minimises mean rho + admission_weight (1/T) sum a, m^2 per admitted
        pair and slot.  Where energy does not bind, rho does not depend on a, and without this
        tie-break the interior-point iterates drift to the barrier's centre a = 1/2 and never settle
        (C5b's product makes a = 0 a degenerate point); with it, unneeded admissions go to zero.
        Biases the relaxed mean rho by at most N M admission_weight.  `OCPSolution.objective`
        excludes it.
    cuav_motion_weight : float
        The NLP also minimises cuav_motion_weight (1/T) sum ||u[t] - u[t-1]||^2 / (100 m)^2, m^2: CUAV
        positions enter rho only through C5b, so without it a CUAV that charges nobody spans flat
        directions (zero Hessian, zero gradient at hover) that cost Ipopt regularisation and wild steps.
        Excluded from `OCPSolution.objective`.
    jit : bool
        Compile the NLP's functions to C with gcc before the first solve.
    print_level : int
        Ipopt's print level (0 = silent).
    ipopt : dict
        Further Ipopt options, passed through verbatim.
    """
    tol: float = 1e-6
    constr_viol_tol: float = 1e-9
    max_iter: int = 3000
    max_wall_time: float = 600.0
    mu_init: float = 1e-3
    bound_push: float = 1e-8
    hessian: str = "exact"
    hover_eps: float = 1e-8
    admission_weight: float = 1e-5
    cuav_motion_weight: float = 1e-6
    muav_accel_weight: float = 0.0
    eliminate_delta: bool = False
    cholesky: bool = False
    jit: bool = False
    print_level: int = 0
    ipopt: dict = field(default_factory=dict)


@dataclass
class OCPSolution:
    """One solve of the whole-horizon NLP, scored by the evaluator.

    Attributes
    ----------
    plan : Plan
        The returned iterate (also after a failed or truncated solve).  ``plan.info.status`` is Ipopt's
        return status, ``plan.info.slots[t - 1]`` holds slot t's ``rho`` and its worst constraint
        residual from `ocp.evaluate` (``worst_constraint``, ``worst_residual``).
    metrics : Metrics
        ``evaluate(plan, truth, sc)``: the only scores that count.
    objective : float
        The NLP's own objective (1/T) sum_t tr(P_t) at the iterate, mixed units m^2 + (m/s)^2.
    success : bool
        Ipopt converged (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``).
    max_fractional : float
        max over slots and pairs of min(a, 1 - a); zero for a binary admission.
    n_fractional : int
        Number of admission entries with min(a, 1 - a) above the evaluator's tolerance.
    """
    plan: Plan
    metrics: Metrics
    objective: float
    success: bool
    max_fractional: float
    n_fractional: int

    @property
    def feasible(self) -> bool:
        """Every constraint of (P), C4a's integrality included, holds within the evaluator's tolerance."""
        return self.metrics.feasible

    @property
    def worst_violation(self) -> tuple[str, float]:
        """(constraint, residual) of the largest evaluated residual."""
        return self.metrics.worst_violation()


def predict_covariance(p_prev, f, q):
    """Prediction covariance F P[t-1] F^T + Q = J_p[t]^-1 (the braced term of eq. pcrb_update).

    The inverse-free counterpart of `model.predict_fim`; a test checks that
    ``inv(predict_covariance(inv(J))) == model.predict_fim(J)``.
    """
    return f @ p_prev @ f.T + q


def posterior_residual(p, p_pred, j_meas):
    """P + (Pp J_M P + P J_M Pp) / 2 - Pp: zero exactly at P = (Pp^-1 + J_M)^-1 (eq. pcrb_update)."""
    cross = p_pred @ j_meas @ p
    return p + (cross + cross.T) / 2 - p_pred


def target_path(sc: Scenario, realisation: Realisation, information: str = "clairvoyant",
                horizon: int | None = None) -> np.ndarray:
    """Target positions the FIM is evaluated on, shape (T + 1, 3), m.

    Parameters
    ----------
    sc : Scenario
    realisation : Realisation
    information : str
        ``"clairvoyant"``: the realised true path.  ``"nominal"``: the prior-mean prediction without
        measurements, xi_hat[t] = [F^t (zeta[0] + e0)]_{1:3}.
    horizon : int, optional
        Number of slots T (default: the realisation's).
    """
    T = realisation.horizon if horizon is None else horizon
    if information == "clairvoyant":
        return realisation.target_positions[: T + 1].copy()
    if information == "nominal":
        F = model.transition_matrix(sc.tau)
        states = [sc.target_initial_state + realisation.prior_error]
        for _ in range(T):
            states.append(F @ states[-1])
        return np.array(states)[:, :3]
    raise ValueError(f"information = {information!r}: allowed one of {', '.join(INFORMATION)}")


def nominal_target_path(sc: Scenario, horizon: int) -> np.ndarray:
    """Noise-free target path [F^t zeta[0]]_{1:3}, shape (T + 1, 3), m."""
    F = model.transition_matrix(sc.tau)
    states = [sc.target_initial_state]
    for _ in range(horizon):
        states.append(F @ states[-1])
    return np.array(states)[:, :3]


def following_plan(sc: Scenario, path: np.ndarray, horizon: int | None = None, method: str = "follow") -> Plan:
    """MUAVs translate with the target's horizontal motion (capped at v_max), CUAVs hover, no WPT.

    A cheap, usually feasible moving plan: the formation keeps its shape (C7a), cruising near the
    target's speed costs less propulsion power than hovering, and delta = delta* keeps C1 tight.

    Parameters
    ----------
    sc : Scenario
    path : ndarray (>= T + 1, 3)
        Target positions to follow, m.
    horizon : int, optional
        Number of slots T (default sc.horizon).
    method : str
        The plan's name.
    """
    plan = Plan.empty(method, sc, horizon)
    step_max = sc.fleet.v_max_muav * sc.tau
    for t in range(1, plan.horizon + 1):
        step = np.zeros(3)
        step[:2] = path[t, :2] - path[t - 1, :2]
        length = np.linalg.norm(step)
        if length > step_max:
            step *= step_max / length
        plan.muav[t] = plan.muav[t - 1] + step
        plan.delta[t] = [float(model.delta_opt(q, sc.radio)) for q in plan.muav[t]]
    return plan


def admission_fractionality(admission: np.ndarray, tol: float) -> tuple[float, int]:
    """(max min(a, 1 - a), count of entries with min(a, 1 - a) > tol) over slots 1..T."""
    frac = np.minimum(admission[1:], 1 - admission[1:])
    return (float(frac.max()) if frac.size else 0.0), int(np.sum(frac > tol))


def _tril6(v):
    rows = [[0] * 6 for _ in range(6)]
    for k, (i, j) in enumerate(zip(*_TRIL, strict=True)):
        rows[i][j] = v[k]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


def _sym6(v):
    """Symmetric 6x6 CasADi matrix from its 21 lower-triangular entries (numpy's tril order)."""
    rows = [[None] * 6 for _ in range(6)]
    for k, (i, j) in enumerate(zip(*_TRIL, strict=True)):
        rows[i][j] = rows[j][i] = v[k]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


def _positive(x: float, unit: float) -> float:
    """`x` as a scale, or `unit` where the scenario sets it to zero."""
    return x if x > 0 else unit


class _Layout:
    """Index bookkeeping of the stacked decision vector (slot-major, blocks in a fixed order)."""

    def __init__(self, horizon: int, sizes: dict[str, int]):
        self.sizes = sizes
        per_slot = sum(sizes.values())
        self.size = horizon * per_slot
        self.index: dict[str, np.ndarray] = {}
        offset = 0
        for name, k in sizes.items():
            self.index[name] = (np.arange(horizon)[:, None] * per_slot + offset + np.arange(k)[None, :])
            offset += k

    def get(self, x: np.ndarray, name: str) -> np.ndarray:
        """Block `name` of x, shape (T, size)."""
        return x[self.index[name]]

    def put(self, x: np.ndarray, name: str, values: np.ndarray) -> None:
        x[self.index[name]] = np.reshape(values, self.index[name].shape)


class WholeHorizonOCP:
    """Problem (P) over `horizon` slots as one NLP, built once and re-solved per realisation.

    Parameters
    ----------
    sc : Scenario
    horizon : int, optional
        Number of slots T (default sc.horizon).
    mode : str
        ``"relaxed"``: admission a in [0, 1] is a decision variable with C4b, C4c, C5a, C5b.
        ``"fixed"``: admission is a parameter of each solve, kept exactly.
    options : OCPOptions, optional
    """

    def __init__(self, sc: Scenario, horizon: int | None = None, mode: str = "relaxed",
                 options: OCPOptions | None = None):
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: allowed one of {', '.join(MODES)}")
        self.sc = sc
        self.horizon = sc.horizon if horizon is None else int(horizon)
        self.mode = mode
        self.options = OCPOptions() if options is None else options
        F, Q, J0 = model.dynamics(sc)
        self._F, self._Q, self._P0 = F, Q, np.linalg.inv(J0)
        reference = following_plan(sc, nominal_target_path(sc, self.horizon), self.horizon)
        cov = np.linalg.inv(pcrb_trajectory(sc, reference.muav, reference.delta,
                                            nominal_target_path(sc, self.horizon)))
        self._cov_scale = np.sqrt(np.einsum("tii->ti", cov[1:]))          # (T, 6): D_t
        self._build()

    # -----------------------------------------------------------------------------------------
    # NLP construction
    # -----------------------------------------------------------------------------------------
    def _build(self) -> None:
        sc, T, N, M = self.sc, self.horizon, self.sc.n, self.sc.m
        relaxed = self.mode == "relaxed"
        e, fl, r = sc.energy, sc.fleet, sc.radio
        H = fl.altitude
        elim = self.options.eliminate_delta
        sizes = {"q": 2 * N, "u": 2 * M, "p": N * M} if elim else {"q": 2 * N, "u": 2 * M, "delta": N, "p": N * M}
        if relaxed:
            sizes["a"] = N * M
        sizes.update(bm=N, bc=M, cov=21)
        self.layout = lay = _Layout(T, sizes)
        x = ca.SX.sym("x", lay.size)
        xi = ca.SX.sym("xi", 3, T)                                         # target path slots 1..T, m
        a_par = ca.SX.sym("a", N * M, T)                                   # fixed-mode admission
        block = {name: [x[lay.index[name][t].tolist()] for t in range(T)] for name in sizes}

        rate_scale = _positive(r.rate_min, 1e6)                            # bit/s
        step_m = _positive(fl.v_max_muav * sc.tau, LENGTH) ** 2            # m^2
        step_c = _positive(fl.v_max_cuav * sc.tau, LENGTH) ** 2
        safe = _positive(fl.d_safe, LENGTH) ** 2
        wpt2 = e.d_wpt ** 2
        point = lambda v, k: ca.vertcat(LENGTH * v[2 * k], LENGTH * v[2 * k + 1], H)  # noqa: E731 - 3-D m

        g, lbg, ubg, kinds = [], [], [], []

        def add(expr, lo, hi, kind):
            expr = ca.vec(expr)
            g.append(expr)
            lbg.extend([lo] * expr.numel())
            ubg.extend([hi] * expr.numel())
            kinds.extend([kind] * expr.numel())

        objective, tie_break = 0, 0
        cov_prev = ca.DM(self._P0)
        q_prev = [ca.DM(v) for v in sc.muav_initial]
        u_prev = [ca.DM(v) for v in sc.cuav_initial]
        bm_prev = [e.muav_battery_init / ENERGY] * N
        bc_prev = [e.cuav_battery_init / ENERGY] * M
        for t in range(T):
            qs = [point(block["q"][t], n) for n in range(N)]
            us = [point(block["u"][t], m) for m in range(M)]
            delta = [model.delta_opt(q, r) for q in qs] if elim else block["delta"][t]
            p = block["p"][t] * e.p_wpt_max                                # W
            a = block["a"][t] if relaxed else a_par[:, t]
            flow = ca.reshape(a * p, M, N).T                               # (N, M): a_nm p_nm, W

            # -- PCRB, lifted (eq. pcrb_update) -------------------------------------------------
            D, D_inv = ca.DM(np.diag(self._cov_scale[t])), ca.DM(np.diag(1 / self._cov_scale[t]))
            if self.options.cholesky:
                Lc = _tril6(block["cov"][t])
                cov = D @ (Lc @ Lc.T) @ D
            else:
                cov = D @ _sym6(block["cov"][t]) @ D
            j_meas = model.measurement_fim(qs, xi[:, t], [delta[n] for n in range(N)], r)
            res = D_inv @ posterior_residual(cov, predict_covariance(cov_prev, self._F, self._Q), j_meas) @ D_inv
            add(ca.vertcat(*[res[i, j] for i, j in zip(*_TRIL, strict=True)]), 0.0, 0.0, "pcrb")
            objective += model.trace(cov) / T
            cov_prev = cov

            # -- batteries (eqs. muav_battery, cuav_battery), kJ ---------------------------------
            for n in range(N):
                v2 = model.speed_squared(qs[n], q_prev[n], sc.tau) + self.options.hover_eps
                step = model.muav_battery_step(bm_prev[n] * ENERGY, v2, ca.sum2(flow[n, :]), sc) / ENERGY
                add(step - block["bm"][t][n], 0.0, 0.0, "battery")
            for m in range(M):
                v2 = model.speed_squared(us[m], u_prev[m], sc.tau) + self.options.hover_eps
                step = model.cuav_battery_step(bc_prev[m] * ENERGY, v2, ca.sum1(flow[:, m]), sc) / ENERGY
                add(step - block["bc"][t][m], 0.0, 0.0, "battery")
            bm_prev = [block["bm"][t][n] for n in range(N)]
            bc_prev = [block["bc"][t][m] for m in range(M)]

            # -- C1: uplink rate ---------------------------------------------------------------
            for n in range(N):
                if elim:
                    add(model.uplink_capacity(qs[n], r) / rate_scale, r.rate_min / rate_scale, ca.inf, "C1")
                else:
                    add(model.uplink_rate(qs[n], delta[n], r) / rate_scale, r.rate_min / rate_scale, ca.inf, "C1")

            # -- C4b, C4c, C5a, C5b: admission and WPT -----------------------------------------
            for n in range(N):
                for m in range(M):
                    k = n * M + m
                    gap = (model.sumsq(qs[n] - us[m]) - wpt2) / wpt2
                    if relaxed:
                        add(block["p"][t][k] - a[k], -ca.inf, 0.0, "C5a")
                        add(a[k] * gap, -ca.inf, 0.0, "C5b")
                    else:
                        add(gap, -ca.inf, 0.0, "C5b")
            if relaxed and M:
                tie_break += self.options.admission_weight * ca.sum1(a) / T
                A = ca.reshape(a, M, N).T
                add(ca.sum1(A).T, -ca.inf, 1.0, "C4b")
                add(ca.sum2(A), -ca.inf, 1.0, "C4c")

            # -- C6: speed limits; C7: separation ------------------------------------------------
            for n in range(N):
                add(model.sumsq(qs[n] - q_prev[n]) / step_m, -ca.inf, fl.v_max_muav ** 2 * sc.tau ** 2 / step_m, "C6a")
            for m in range(M):
                tie_break += self.options.cuav_motion_weight * model.sumsq(us[m] - u_prev[m]) / LENGTH ** 2 / T
                add(model.sumsq(us[m] - u_prev[m]) / step_c, -ca.inf, fl.v_max_cuav ** 2 * sc.tau ** 2 / step_c, "C6b")
            for group, pts in (("C7a", qs), ("C7b", us)):
                for i in range(len(pts)):
                    for j in range(i + 1, len(pts)):
                        add(model.sumsq(pts[i] - pts[j]) / safe, fl.d_safe ** 2 / safe, ca.inf, group)
            if t >= 1 and self.options.muav_accel_weight:
                for n in range(N):
                    acc = qs[n] - 2 * q_prev[n] + q_prev2[n]
                    tie_break += self.options.muav_accel_weight * model.sumsq(acc) / LENGTH ** 2 / T
            q_prev2 = q_prev
            q_prev, u_prev = qs, us

        params = ca.vertcat(ca.vec(xi)) if relaxed else ca.vertcat(ca.vec(xi), ca.vec(a_par))
        nlp = {"x": x, "p": params, "f": objective + tie_break, "g": ca.vertcat(*g)}
        self._nlp = nlp
        self._objective = ca.Function("objective", [x], [objective])
        self._lbg = np.array(lbg, dtype=float)
        self._ubg = np.array(ubg, dtype=float)
        self._kinds = np.array(kinds)
        self._c5b_rows = np.flatnonzero(self._kinds == "C5b")
        self._lbx, self._ubx = self._bounds()
        o = self.options
        ipopt = {"linear_solver": "mumps", "tol": o.tol, "constr_viol_tol": o.constr_viol_tol, "max_iter": o.max_iter,
                 "max_wall_time": o.max_wall_time, "mu_init": o.mu_init, "hessian_approximation": o.hessian,
                 "print_level": o.print_level, "sb": "yes",
                 # keep a warm start where it is: Ipopt's default pushes x 1e-2 off its bounds
                 "bound_push": o.bound_push, "bound_frac": o.bound_push,
                 "slack_bound_push": o.bound_push, "slack_bound_frac": o.bound_push} | o.ipopt
        opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
        if o.jit:
            opts |= {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}}
        self.solver = ca.nlpsol("whole_horizon", "ipopt", nlp, opts)

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds: C2, C3, C8, the admission box, 0 <= p <= 1 (units of P^max), diag P >= 0."""
        e, lay = self.sc.energy, self.layout
        lbx = np.full(lay.size, -np.inf)
        ubx = np.full(lay.size, np.inf)
        for name, lo, hi in (("delta", 0.0, 1.0), ("p", 0.0, 1.0), ("a", 0.0, 1.0),
                             ("bm", 0.0, e.muav_battery_max / ENERGY), ("bc", 0.0, e.cuav_battery_max / ENERGY)):
            if name in lay.index:
                lbx[lay.index[name]] = lo
                ubx[lay.index[name]] = hi
        # variances are positive: keeps iterates out of the spurious indefinite-P solutions with tr(P) < 0
        lbx[lay.index["cov"][:, _TRIL[0] == _TRIL[1]]] = 0.0
        return lbx, ubx

    # -----------------------------------------------------------------------------------------
    # Plans <-> decision vectors
    # -----------------------------------------------------------------------------------------
    def initial_guess(self, plan: Plan, fim_path: np.ndarray) -> np.ndarray:
        """Decision vector of `plan`, lifted variables included (numpy recursions on `fim_path`).

        Parameters
        ----------
        plan : Plan
            Over this OCP's horizon.
        fim_path : ndarray (>= T + 1, 3)
            Target positions the FIM is evaluated on, m.
        """
        sc, T, lay = self.sc, self.horizon, self.layout
        if plan.horizon != T:
            raise ValueError(f"plan '{plan.method}' has horizon {plan.horizon}, the OCP {T}")
        x = np.zeros(lay.size)
        delta = np.clip(plan.delta, 0.0, 1.0)
        if self.options.eliminate_delta:
            delta[1:] = model.delta_opt(plan.muav[1:], sc.radio) if False else [[float(model.delta_opt(q, sc.radio)) for q in row] for row in plan.muav[1:]]
        lay.put(x, "q", plan.muav[1:, :, :2] / LENGTH)
        lay.put(x, "u", plan.cuav[1:, :, :2] / LENGTH)
        if "delta" in lay.index:
            lay.put(x, "delta", delta[1:])
        lay.put(x, "p", plan.wpt_power[1:] / _positive(sc.energy.p_wpt_max, 1.0))
        if "a" in lay.index:
            lay.put(x, "a", plan.admission[1:])
        bm, bc = battery_trajectories(sc, plan)
        lay.put(x, "bm", bm[1:] / ENERGY)
        lay.put(x, "bc", bc[1:] / ENERGY)
        cov = np.linalg.inv(pcrb_trajectory(sc, plan.muav, delta, np.asarray(fim_path)[: T + 1]))[1:]
        scaled = cov / (self._cov_scale[:, :, None] * self._cov_scale[:, None, :])
        if self.options.cholesky:
            scaled = np.linalg.cholesky(scaled)
        lay.put(x, "cov", scaled[:, _TRIL[0], _TRIL[1]])
        return x

    def _plan(self, x: np.ndarray, admission: np.ndarray | None, method: str) -> Plan:
        sc, T, lay = self.sc, self.horizon, self.layout
        plan = Plan.empty(method, sc, T)
        plan.muav[1:, :, :2] = lay.get(x, "q").reshape(T, sc.n, 2) * LENGTH
        plan.cuav[1:, :, :2] = lay.get(x, "u").reshape(T, sc.m, 2) * LENGTH
        if "delta" in lay.index:
            plan.delta[1:] = np.clip(lay.get(x, "delta"), 0.0, 1.0)         # undo Ipopt's 1e-8 bound relaxation
        else:
            plan.muav[1:, :, :2] = lay.get(x, "q").reshape(T, sc.n, 2) * LENGTH
            plan.delta[1:] = [[float(model.delta_opt(q, sc.radio)) for q in row] for row in plan.muav[1:]]
        a = np.clip(lay.get(x, "a"), 0.0, 1.0).reshape(T, sc.n, sc.m) if admission is None else admission[1:]
        plan.admission[1:] = a
        plan.wpt_power[1:] = np.clip(lay.get(x, "p").reshape(T, sc.n, sc.m), 0.0, a) * sc.energy.p_wpt_max
        return plan

    # -----------------------------------------------------------------------------------------
    # Solve
    # -----------------------------------------------------------------------------------------
    def solve(self, start: Plan, truth: np.ndarray, fim_path: np.ndarray | None = None,
              admission: np.ndarray | None = None, method: str | None = None) -> OCPSolution:
        """Solve from `start` and score the result against `truth`; never raises on solver failure.

        Parameters
        ----------
        start : Plan
            Warm start: every primal value, the lifted covariances and batteries recomputed from it.
        truth : ndarray (>= T + 1, 3)
            True target positions, m: what the plan is scored on.
        fim_path : ndarray (>= T + 1, 3), optional
            Target positions the NLP's FIM is evaluated on (default `truth`: clairvoyant).
        admission : ndarray (T + 1, N, M), optional
            Fixed mode only: the schedule to keep (default ``start.admission``).
        method : str, optional
            Name of the returned plan (default ``"ocp-<mode>"``).

        Returns
        -------
        OCPSolution
        """
        sc, T = self.sc, self.horizon
        truth = np.asarray(truth)[: T + 1]
        fim_path = truth if fim_path is None else np.asarray(fim_path)[: T + 1]
        x0 = self.initial_guess(start, fim_path)
        lbx, ubx, ubg = self._lbx.copy(), self._ubx.copy(), self._ubg.copy()
        params = [fim_path[1:].ravel()]                                  # column-major (3, T) = row-major (T, 3)
        if self.mode == "fixed":
            admission = np.array(start.admission if admission is None else admission, dtype=float)
            if admission.shape != (T + 1, sc.n, sc.m) or np.any((admission < 0) | (admission > 1)):
                raise ValueError(f"admission must have shape {(T + 1, sc.n, sc.m)} with entries in [0, 1]")
            admission[0] = 0.0
            params.append(admission[1:].reshape(T, -1).ravel())
            ubx[self.layout.index["p"]] = admission[1:].reshape(T, -1)   # C5a: p <= a P^max
            ubg[self._c5b_rows] = np.where(admission[1:].ravel() > 0, 0.0, np.inf)  # C5b for admitted pairs
        else:
            admission = None
        x0 = np.clip(x0, lbx, ubx)
        tic = time.perf_counter()
        sol = self.solver(x0=x0, p=np.concatenate(params), lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=ubg)
        wall = time.perf_counter() - tic
        stats = self.solver.stats()
        plan = self._plan(np.asarray(sol["x"]).ravel(), admission, method or f"ocp-{self.mode}")
        metrics = evaluate(plan, truth, sc)
        slots = []
        for t in range(1, T + 1):
            worst = max(CONSTRAINTS, key=lambda c: -np.inf if np.isnan(metrics.residuals[c][t])
                        else metrics.residuals[c][t])
            slots.append({"slot": t, "rho": float(metrics.rho[t]), "worst_constraint": worst,
                          "worst_residual": float(metrics.residuals[worst][t])})
        plan.info = SolveInfo(status=stats["return_status"], iterations=int(stats["iter_count"]),
                              wall_time=wall, slots=slots)
        frac_max, frac_count = admission_fractionality(plan.admission, metrics.tol)
        return OCPSolution(plan=plan, metrics=metrics, objective=float(self._objective(sol["x"])),
                           success=bool(stats["success"]), max_fractional=frac_max, n_fractional=frac_count)
