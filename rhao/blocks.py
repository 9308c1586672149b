"""The four blocks of RHAO (paper Sec. III), each a small function or object.

Block 1  `assign_chargers`      Hungarian admission (eq. assignment)
Block 2  `TrajectorySOCP`, `sensing_gradient`, `slot_rho`
                                 delta* (eq. delta_opt) and the SCA/SOCP trajectory step
                                 (eqs. pcrb_surr, sensing_grad, coll_lin, C6a)
Block 3  `rendezvous`           CUAV flight toward the assigned MUAV (eq. cuav_traj) and the
                                 priority rule for inter-CUAV conflicts
Block 4  `wpt_power`            WPT power (eq. wpt_power) with our battery caps
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import clarabel
import numpy as np
from scipy import sparse
from scipy.optimize import linear_sum_assignment

from ocp import model
from ocp.scenario import Scenario

# ---------------------------------------------------------------------------------------------
# Block 1 -- charging admission
# ---------------------------------------------------------------------------------------------

def assign_chargers(muav: np.ndarray, cuav: np.ndarray, battery: np.ndarray, b_trig: float,
                    weigh=None) -> list[tuple[int, int]]:
    """Minimum-total-distance one-to-one matching of energy-critical MUAVs to CUAVs (eq. assignment).

    Parameters
    ----------
    muav, cuav : ndarray (N, 3), (M, 3)
        Positions at the end of the previous slot, q_n[t-1] and u_m[t-1], m.
    battery : ndarray (N,)
        MUAV charge B_n[t-1], J; the candidates are {n : B_n < b_trig}.
    b_trig : float
        Trigger threshold, J.
    weigh : callable, optional
        ``weigh(distance, candidates) -> cost``: another cost from the (candidates x M) distance matrix, m,
        and the candidates' indices (the energy-aware variants, `rhao.energy`); default the distance.

    Returns
    -------
    list of (n, m)
        Admitted pairs; at most min(|candidates|, M) of them.
    """
    cand = np.flatnonzero(battery < b_trig)
    if len(cand) == 0 or len(cuav) == 0:
        return []
    cost = np.linalg.norm(muav[cand, None, :] - cuav[None, :, :], axis=-1)
    if weigh is not None:
        cost = weigh(cost, cand)
    rows, cols = linear_sum_assignment(cost)
    return [(int(cand[r]), int(c)) for r, c in zip(rows, cols, strict=True)]


# ---------------------------------------------------------------------------------------------
# Block 2 -- time split and SCA trajectory step
# ---------------------------------------------------------------------------------------------

def delta_star(positions: np.ndarray, sc: Scenario) -> np.ndarray:
    """delta* (eq. delta_opt) for every MUAV at `positions` (N, 3)."""
    return np.asarray(model.delta_opt(np.asarray(positions, dtype=float), sc.radio), dtype=float).reshape(-1)


def slot_rho(j_pred: np.ndarray, positions: np.ndarray, xi: np.ndarray, deltas, sc: Scenario) -> float:
    """rho_t = tr((J_p + sum_n J_Mn)^{-1}) for MUAVs at `positions` sensing a target at `xi`."""
    return float(model.rho(j_pred + model.measurement_fim(np.asarray(positions, dtype=float), xi,
                                                           np.asarray(deltas, dtype=float), sc.radio)))


def sensing_gradient(j_pred: np.ndarray, positions: np.ndarray, xi: np.ndarray, deltas, sc: Scenario,
                     psi: np.ndarray | None = None) -> np.ndarray:
    """w_n = -grad_{q_n} rho_t at fixed delta (eq. sensing_grad), shape (N, 3).

    w_n = (2 c_n / d_n^6) [A e_n - 3 (e_n^T A e_n / d_n^2) e_n], c_n = delta_n P_tx / kappa_s,
    e_n = q_n - xi, A = [Psi^2]_{1:3,1:3}, Psi = J^{-1} (pass `psi` if it is at hand).
    """
    if psi is None:
        psi = np.linalg.inv(j_pred + model.measurement_fim(np.asarray(positions, dtype=float), xi,
                                                           np.asarray(deltas, dtype=float), sc.radio))
    A = (psi @ psi)[:3, :3]
    e = positions - xi
    d2 = np.add.reduce(e * e, axis=1)
    c = np.asarray(deltas) * sc.radio.p_tx / sc.radio.kappa_s
    Ae = e @ A                                           # A symmetric
    quad = np.add.reduce(e * Ae, axis=1)
    return (2 * c / model.power(d2, 3))[:, None] * (Ae - (3 * quad / d2)[:, None] * e)


class TrajectorySOCP:
    """The per-SCA-iteration SOCP of Block 2, built once per scenario (cvxpy DPP), re-solved with Clarabel.

    min_{q}  -sum_n w_n^T q_n                                   (eq. pcrb_surr without its constant)
    s.t.     ||q_n - q_n[t-1]|| <= v_max^m tau                  (C6a)
             2 d_nn'^T (q_n - q_n') >= d_safe^2 + ||d_nn'||^2    (eq. coll_lin, each unordered pair)

    over horizontal positions (the altitude is fixed, so only the x, y parts of w matter).  The
    variables are the displacements q_n - q_n[t-1], of the order of the speed ball, not the absolute
    positions (hundreds of metres), which keeps the interior-point solve well scaled.
    """

    def __init__(self, sc: Scenario):
        import cvxpy as cp  # only this backend needs it; importing cvxpy costs ~1 s per process

        self._cp = cp
        N = sc.n
        self.pairs = [(i, j) for i in range(N) for j in range(i + 1, N)]
        self.x = cp.Variable((N, 2))                       # displacement q_n - q_n[t-1], m (well scaled)
        self.w = cp.Parameter((N, 2))
        self.radius = sc.fleet.v_max_muav * sc.tau
        cons = [cp.norm(self.x[n]) <= self.radius for n in range(N)]
        self.d = cp.Parameter((max(len(self.pairs), 1), 2))
        self.rhs = cp.Parameter(max(len(self.pairs), 1))
        for k, (i, j) in enumerate(self.pairs):
            cons.append(2 * self.d[k] @ (self.x[i] - self.x[j]) >= self.rhs[k])
        self.problem = cp.Problem(cp.Minimize(-cp.sum(cp.multiply(self.w, self.x))), cons)
        assert self.problem.is_dcp(dpp=True)
        self.d_safe = sc.fleet.d_safe

    def solve(self, w: np.ndarray, start: np.ndarray, iterate: np.ndarray) -> tuple[np.ndarray | None, str]:
        """One SOCP: gradient `w` (N, 2), speed-ball centres `start` (N, 2), linearisation point `iterate`.

        Returns the new horizontal positions (or None) and cvxpy's status.
        """
        self.w.value = w / max(float(np.abs(w).max()), 1e-300)     # the argmin does not depend on its scale
        if self.pairs:
            i, j = np.array(self.pairs).T
            d = iterate[i] - iterate[j]
            self.d.value = d
            self.rhs.value = self.d_safe ** 2 + np.sum(d * d, axis=1) - 2 * np.sum(d * (start[i] - start[j]), axis=1)
        else:
            self.d.value = np.zeros((1, 2))
            self.rhs.value = np.zeros(1)
        cp = self._cp
        try:
            self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as exc:
            return None, f"solver_error: {exc}"
        ok = self.problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
        return (start + np.array(self.x.value) if ok else None), str(self.problem.status)


def move_constraints(n: int, pairs: list[tuple[int, int]]):
    """The constraint rows of Block 2's SOCPs in Clarabel's form s = b - A x, x = [x_0; ...; x_{n-1}] the
    horizontal displacements in units of the speed-ball radius: one nonnegative row per collision pair (its four
    values filled in per solve), then one 3-D second-order cone per MUAV, s = (1, x_n).

    Returns (A, perm, values, b, cones): A in CSC with the fixed pattern, ``perm`` mapping CSC slots to
    positions in ``values`` (pair rows first, 4 per pair, zero until a solve writes them; then the cones' -1),
    so that ``values[perm]`` is A's data after an update.
    """
    K = len(pairs)
    rows, cols = [], []
    for k, (i, j) in enumerate(pairs):
        rows += [k] * 4
        cols += [2 * i, 2 * i + 1, 2 * j, 2 * j + 1]
    for m in range(n):
        rows += [K + 3 * m + 1, K + 3 * m + 2]             # s = b - A x = (r, x_n): A = -I, b = 0
        cols += [2 * m, 2 * m + 1]
    A = sparse.coo_matrix((np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=(K + 3 * n, 2 * n)).tocsc()
    perm = A.data.astype(int) - 1                          # CSC slot -> position in the value list
    values = np.zeros(len(rows))
    values[4 * K:] = -1.0
    A.data = values[perm]
    b = np.zeros(K + 3 * n)
    b[K::3] = 1.0
    cones = ([clarabel.NonnegativeConeT(K)] if K else []) + [clarabel.SecondOrderConeT(3)] * n
    return A, perm, values, b, cones


def clarabel_settings(equilibrate: bool = False, iterative_refinement: bool = True) -> clarabel.DefaultSettings:
    """Clarabel's settings for Block 2's SOCPs: quiet, presolve off (`DefaultSolver.update` needs it), zeros kept
    in the sparsity pattern (the values change per solve); equilibration and iterative refinement as given."""
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.presolve_enable = False
    settings.equilibrate_enable = equilibrate
    settings.iterative_refinement_enable = iterative_refinement
    settings.input_sparse_dropzeros = False
    return settings


class ClarabelTrajectorySOCP:
    """The same SOCP as `TrajectorySOCP`, assembled by us and re-solved through Clarabel's own API.

    x = [x_0; ...; x_{N-1}], x_n = (q_n - q_n[t-1]) / r (horizontal displacements in units of the
    speed-ball radius r, 2N).  Rows: one nonnegative row per collision pair, normalised,
    s_k = d_k^T (x_i - x_j) / ||d_k|| - rhs_k / (2 r ||d_k||), with the start positions folded into
    rhs_k; then one 3-D second-order cone per MUAV, s = (1, x_n).  The sparsity pattern
    is fixed at construction, so each solve only updates the values of q, A and b
    (`DefaultSolver.update`, which needs presolve off).  Clarabel's equilibration is off: it is computed
    once, from the data given at construction, and kept for every later update, so with it the answer
    would depend on placeholder values; the data are scaled by hand instead (unit rows, x in units of r,
    the gradient divided by its largest entry), which also halves the interior-point iterations.
    """

    def __init__(self, sc: Scenario, shortcut: bool = True):
        N = sc.n
        self.n = N
        self.shortcut = shortcut
        self.pairs = [(i, j) for i in range(N) for j in range(i + 1, N)]
        self._i, self._j = np.array(self.pairs, dtype=int).reshape(-1, 2).T
        # pair differences a_i - a_j as one product with the +-1 incidence matrix (exact: one rounding per
        # entry, as the subtraction), much cheaper than two gathers; gathers for very large swarms
        self._incidence = None
        if len(self.pairs) * N <= 500_000:
            self._incidence = np.zeros((len(self.pairs), N))
            self._incidence[np.arange(len(self.pairs)), self._i] = 1.0
            self._incidence[np.arange(len(self.pairs)), self._j] = -1.0
        self.radius = sc.fleet.v_max_muav * sc.tau
        self.d_safe = sc.fleet.d_safe
        K = len(self.pairs)
        A, self.perm, self.values, self.b, cones = move_constraints(N, self.pairs)
        self.n_pair_nz = 4 * K
        self._pair_values = self.values[: self.n_pair_nz].reshape(K, 4)   # a view: per pair (-u_k, u_k)
        self.solver = clarabel.DefaultSolver(sparse.csc_matrix((2 * N, 2 * N)), np.zeros(2 * N), A, self.b, cones,
                                             clarabel_settings())

    def _pair_difference(self, a: np.ndarray) -> np.ndarray:
        """a_i - a_j for every pair (i, j), shape (K, 2)."""
        if self._incidence is not None:
            return self._incidence @ a
        return np.take(a, self._i, axis=0) - np.take(a, self._j, axis=0)

    def solve(self, w: np.ndarray, start: np.ndarray, iterate: np.ndarray) -> tuple[np.ndarray | None, str]:
        """As `TrajectorySOCP.solve`.

        Exact shortcut: without the collision rows the optimum is x_n = r w_n / ||w_n|| (a linear
        objective over a ball); when that point satisfies every linearised collision row it is the
        optimum of the whole SOCP, and the interior-point solve is skipped (``shortcut=False`` always
        solves, for benchmarks and tests).
        """
        add = np.add.reduce
        norm = np.sqrt(add(w * w, axis=1, keepdims=True))
        positive = norm > 0
        x = (self.radius * w) / norm if positive.all() else np.divide(self.radius * w, norm, out=np.zeros(w.shape),
                                                                      where=positive)
        d = self._pair_difference(iterate)
        dd = add(d * d, axis=1)
        rhs = self.d_safe ** 2 + dd - 2 * add(d * self._pair_difference(start), axis=1)
        if self.shortcut and (2 * add(d * self._pair_difference(x), axis=1) >= rhs).all():
            return start + x, "optimal"
        nd = np.sqrt(dd)
        unit = d / nd[:, None]
        self._pair_values[:, :2] = -unit
        self._pair_values[:, 2:] = unit
        self.b[: len(rhs)] = -rhs / (2 * self.radius * nd)
        scale = float(np.abs(w).max())                 # the argmin does not depend on the gradient's scale
        self.solver.update(q=-np.ravel(w) / scale, A=self.values[self.perm], b=self.b)
        sol = self.solver.solve()
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            return None, status
        x = self.radius * np.array(sol.x).reshape(self.n, 2)
        return start + x, "optimal" if status == "Solved" else "optimal_inaccurate"


@dataclass(frozen=True)
class LineSearch:
    """Armijo backtracking on the true rho_t along the SCA step (``rhao-mm``; see `sca_trajectory`).

    Attributes
    ----------
    c1 : float
        Sufficient-decrease fraction: a step of length s is accepted when
        rho_t(q + s d) <= rho_t(q) - c1 s w^T d (and rho_t strictly decreases), where w^T d >= 0 is the
        decrease the linear surrogate predicts for the full step d.
    shrink : float
        Backtracking factor, 0 < shrink < 1: the trial lengths are 1, shrink, shrink^2, ...
    max_backtracks : int
        Trials after the full step before the step is rejected (the smallest length is
        shrink^max_backtracks; 0.5^20 ~ 1e-6 of a step at most 50 m long, i.e. ~50 um).
    """
    c1: float = 1e-4
    shrink: float = 0.5
    max_backtracks: int = 20

    def __post_init__(self):
        if not 0 < self.c1 < 1:
            raise ValueError(f"LineSearch.c1 = {self.c1}: allowed 0 < c1 < 1")
        if not 0 < self.shrink < 1:
            raise ValueError(f"LineSearch.shrink = {self.shrink}: allowed 0 < shrink < 1")
        if self.max_backtracks < 0:
            raise ValueError(f"LineSearch.max_backtracks = {self.max_backtracks}: allowed an integer >= 0")


@dataclass
class SCAResult:
    """Outcome of Block 2 for one slot."""
    positions: np.ndarray          # q_n[t], (N, 3)
    delta: np.ndarray              # delta*_n at q_n[t], (N,)
    iterations: int                # SOCPs solved (with the line search: the rejected last one included)
    rho_path: list[float]          # true rho_t (at the predicted target) at q^(0) and each accepted iterate
    surrogate_path: list[float]    # rho~^(0) = rho_t(q^(0)), then rho~^(l) at each accepted point
    status: str
    solve_time: float              # s, inside the SOCP solver calls
    steps: list[float] = field(default_factory=list)   # step length per SOCP: 1 without the line search,
                                                       # the accepted Armijo length with it (0 = rejected)
    stop: str = ""                 # "tolerance", "max_iter", "socp_failed"; with the line search also
                                   # "rejected" (no length in the backtracking passed) or "stationary"
                                   # (the SOCP predicts no decrease: w^T d <= 0)
    socp_failures: int = 0         # failed SOCPs (0 or 1: the SCA stops at the first), see `sca_trajectory`

    @property
    def monotone(self) -> bool:
        """Did rho_t (at the predicted target) not increase at any SCA iteration?"""
        r = self.rho_path                          # ~30 floats: a Python loop beats numpy's call overhead
        return all(b - a <= 1e-12 * max(1.0, abs(a)) for a, b in zip(r[:-1], r[1:], strict=True))


class ArrayPhysics:
    """Block 2's physics on numpy arrays: delta* (`delta_star`), Psi = J^-1 by LAPACK and the closed-form
    gradient (`sensing_gradient`), each over the whole swarm in one call.  The oracle of `rhao.compiled`.

    ``bind(j_pred, xi, delta=None)`` returns the two callables the SCA loops run on, for one slot (prediction FIM
    `j_pred`, predicted target `xi`): ``at(q) -> (delta, rho_t, aux)``, with delta = delta*(q) or the given
    fixed split and `aux` whatever the gradient needs (here Psi), and ``gradient(q, delta, aux) -> w`` (N, 3).
    """

    def __init__(self, sc: Scenario):
        self.sc = sc

    def bind(self, j_pred: np.ndarray, xi: np.ndarray, delta: np.ndarray | None = None):
        sc = self.sc
        fixed = None if delta is None else np.asarray(delta, dtype=float)

        def at(q):
            split = delta_star(q, sc) if fixed is None else fixed
            psi = np.linalg.inv(j_pred + model.measurement_fim(q, xi, split, sc.radio))
            return split, float(psi.trace()), psi

        def gradient(q, split, psi):
            return sensing_gradient(j_pred, q, xi, split, sc, psi)

        return at, gradient


def sca_trajectory(socp: TrajectorySOCP | ClarabelTrajectorySOCP, j_pred: np.ndarray, xi_hat: np.ndarray,
                   start: np.ndarray, sc: Scenario, eps: float, max_iter: int,
                   line_search: LineSearch | None = None, physics=None) -> SCAResult:
    """Block 2 as Algorithm 1 states it: delta* at the iterate, sensing gradient, SOCP, until
    |rho~^(l) - rho~^(l-1)| <= eps or `max_iter` SOCPs.

    The loop runs on callables: ``physics.bind(j_pred, xi_hat)`` gives delta*, rho_t and the gradient at an
    iterate (`ArrayPhysics`, the default; `rhao.compiled.CompiledPhysics`; a test's per-MUAV reference), and
    ``socp.solve(w, start, iterate)`` the SOCP's answer.  Any two such physics and SOCPs run the same loop.

    The SCA starts at q^(0) = q[t-1] = `start`.  Choice (the paper leaves it open): the returned
    delta is delta* at the returned positions, since eq. delta_opt is a function of q_n[t]; the
    value from the last iteration's start point could break C1.

    Solver faults.  A SOCP that raises, returns a non-optimal status (e.g. Clarabel's
    ``NumericalError``, ``MaxIterations``) or non-finite positions ends the slot's SCA with the *safe
    action*: the last accepted iterate of the slot, or, if the first SOCP fails, hovering at q[t-1],
    in both cases with delta* there.  Every such iterate satisfies C6a (it lies in the speed balls) and
    C7a (the linearised separation is a lower bound of the convex ||q_n - q_n'||^2, and hovering
    repeats the previous slot's separations; with the line search, see below).  The failure is counted in
    ``SCAResult.socp_failures`` and the status reads ``socp_failed: <status or exception type>``.
    Only `Exception` is caught: Ctrl-C still stops the run.

    With `line_search` (``rhao-mm``) the SOCP is the same, but its solution q^+ is only a search
    direction d = q^+ - q^(l): the next iterate is q^(l) + s d with the first s in 1, shrink, shrink^2, ...
    that passes the Armijo test on the *true* rho_t (delta* re-evaluated at the trial point, the same
    quantity as `rho_path`); if none passes, the step is rejected and q^(l) is returned.  The loop stops
    when the step is rejected, when w^T d <= 0, when the relative true decrease
    (rho^(l-1) - rho^(l)) / rho^(l-1) is <= eps, or after `max_iter` SOCPs.  rho_t therefore never
    increases across the SCA iterations (strictly decreases at every accepted one).

    Why a line search and not a proximal / trust-region term: it keeps the SOCP (and its exact
    closed-form shortcut) untouched, needs no Lipschitz or curvature constant of rho_t (a proximal term
    makes the surrogate an upper bound only with such a constant, unknown and slot dependent), and a
    backtrack costs one 6x6 inverse instead of an SOCP.

    Feasibility of the accepted point.  Every point of the segment [q^(l), q^+] is feasible:
    (C6a) both ends lie in the convex speed balls around q[t-1]; (C7a) both ends satisfy the SAME
    linearisation at q^(l), 2 d_nn'^T (q_n - q_n') >= d_safe^2 + ||d_nn'||^2 -- q^+ because the SOCP
    imposes it, q^(l) itself because there it reads ||d_nn'||^2 >= d_safe^2, i.e. q^(l) is truly
    collision free (q^(0) = q[t-1] is, by induction, and so is every accepted iterate) -- and a
    half-space is convex; since ||x||^2 >= 2 d^T x - ||d||^2 for all x, the linearised constraint is an
    inner approximation of the true one, so the true C7a holds on the whole segment.  C1 holds through
    delta* at the returned positions, and the WPT range (C5b) is not part of Block 2 at all: Block 4
    admits a pair only within d_wpt of the final positions.
    """
    H = sc.fleet.altitude
    at, gradient = (physics or ArrayPhysics(sc)).bind(j_pred, xi_hat)
    q = start.copy()
    delta, rho, aux = at(q)
    rho_path = [rho]
    surrogate = [rho]                             # rho~^(0): the surrogate at its own expansion point
    steps: list[float] = []
    status, stop, solve_time, it, failures = "optimal", "tolerance", 0.0, 0, 0
    start_xy = start[:, :2]
    while it < max_iter:
        w = gradient(q, delta, aux)
        t0 = time.perf_counter()
        try:
            new_xy, st = socp.solve(w[:, :2], start_xy, q[:, :2])
        except Exception as exc:                  # a solver fault: fall back to the safe action
            new_xy, st = None, type(exc).__name__
        solve_time += time.perf_counter() - t0
        it += 1
        if new_xy is None or not math.isfinite(new_xy.sum()):      # a sum is finite iff every entry is
            status, stop, failures = f"socp_failed: {st if new_xy is None else 'non-finite solution'}", "socp_failed", 1
            break
        new = np.empty_like(q)
        new[:, :2] = new_xy
        new[:, 2] = H
        if line_search is None:
            surrogate.append(rho_path[-1] - float(np.vdot(w, new - q)))       # rho~^(l) at the SOCP solution
            q = new
            delta, rho, aux = at(q)
            rho_path.append(rho)
            steps.append(1.0)
            if abs(surrogate[-1] - surrogate[-2]) <= eps:
                break
            continue
        direction = new - q
        predicted = float(np.vdot(w, direction))  # surrogate decrease of the full step, >= 0 (q^(l) is feasible)
        if predicted <= 0.0:
            steps.append(0.0)
            stop = "stationary"
            break
        s = 1.0
        for _ in range(line_search.max_backtracks + 1):
            trial = q + s * direction
            t_delta, t_rho, t_aux = at(trial)
            if t_rho < rho and t_rho <= rho - line_search.c1 * s * predicted:
                break
            s *= line_search.shrink
        else:
            steps.append(0.0)
            stop = "rejected"
            break
        steps.append(s)
        surrogate.append(rho - s * predicted)
        decrease = rho - t_rho
        q, delta, rho, aux = trial, t_delta, t_rho, t_aux
        rho_path.append(rho)
        if decrease <= eps * rho_path[-2]:
            break
    else:
        status = stop = "max_iter"
    return SCAResult(q, delta, it, rho_path, surrogate, status, solve_time, steps, stop, socp_failures=failures)


# ---------------------------------------------------------------------------------------------
# Block 3 -- CUAV rendezvous
# ---------------------------------------------------------------------------------------------

def rendezvous(cuav_prev: np.ndarray, muav_now: np.ndarray, pairs: list[tuple[int, int]],
               battery: np.ndarray, sc: Scenario) -> np.ndarray:
    """CUAV positions u_m[t] (eq. cuav_traj): assigned CUAVs fly at full speed toward their MUAV's
    new position, the others hover.

    Inter-CUAV conflicts (C7b) by the paper's priority rule: of two CUAVs that would come closer
    than d_safe, the one serving the more energy-critical MUAV (lower B_n) proceeds and the other
    holds its position for the slot.  Our completion of the rule: a hovering (unassigned) CUAV has
    the lowest priority, and if the lower-priority CUAV already holds, the other one holds too;
    this repeats until no conflict is left (positions at t-1 are conflict-free in the closed loop, so it
    terminates there).  A conflict between two CUAVs that both hold was already there at t-1 (a custom
    policy's positions, a direct call): holding cannot resolve it, so it is left as it was.
    """
    new = cuav_prev.copy()
    priority = np.full(len(cuav_prev), np.inf)              # lower = more critical MUAV served
    step = sc.fleet.v_max_cuav * sc.tau
    for n, m in pairs:
        gap = muav_now[n] - cuav_prev[m]
        dist = float(np.linalg.norm(gap))
        if dist > 0:
            new[m] = cuav_prev[m] + min(step, dist) * gap / dist
        priority[m] = battery[n]
    moving = np.any(new != cuav_prev, axis=1)
    while True:
        clash = [(i, j) for i in range(len(new)) for j in range(i + 1, len(new))
                 if (moving[i] or moving[j]) and np.linalg.norm(new[i] - new[j]) < sc.fleet.d_safe]
        if not clash:
            return new
        i, j = clash[0]
        low, high = (i, j) if priority[i] > priority[j] else (j, i)
        hold = low if moving[low] else high
        new[hold] = cuav_prev[hold]
        moving[hold] = False


# ---------------------------------------------------------------------------------------------
# Block 4 -- WPT power
# ---------------------------------------------------------------------------------------------

def wpt_power(muav_prev: np.ndarray, muav_now: np.ndarray, cuav_prev: np.ndarray, cuav_now: np.ndarray,
              pairs: list[tuple[int, int]], b_muav: np.ndarray, b_cuav: np.ndarray,
              sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Admission and WPT power of the slot (eq. wpt_power), with our caps.

    p = min(P_wpt^max, B_m^c[t-1] / tau) when the pair is assigned and ||q_n[t] - u_m[t]|| <= d_wpt,
    else 0.  Our additions (the paper does not state them): p is further capped so that the MUAV
    does not exceed B^max (C2) and the CUAV does not go below zero (C3) at the end of the slot.
    The admission variable a of (P) is set to 1 only for pairs within d_wpt: the Hungarian pairs
    of Block 1 are rendezvous assignments, and C5b forbids a = 1 out of range.

    Returns
    -------
    admission, power : ndarray (N, M)
    """
    N, M = len(muav_now), len(cuav_now)
    a = np.zeros((N, M))
    p = np.zeros((N, M))
    e = sc.energy
    for n, m in pairs:
        if np.linalg.norm(muav_now[n] - cuav_now[m]) > e.d_wpt:
            continue
        v2n = model.speed_squared(muav_now[n], muav_prev[n], sc.tau)
        v2m = model.speed_squared(cuav_now[m], cuav_prev[m], sc.tau)
        room = (e.muav_battery_max - model.muav_battery_step(b_muav[n], v2n, 0.0, sc)) / (e.wpt_efficiency * sc.tau)
        spare = model.cuav_battery_step(b_cuav[m], v2m, 0.0, sc) / sc.tau
        a[n, m] = 1.0
        p[n, m] = max(0.0, min(e.p_wpt_max, b_cuav[m] / sc.tau, room, spare))
    return a, p
