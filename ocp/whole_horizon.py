"""Solving the whole-horizon NLP (`ocp.transcription.transcribe`) with Ipopt and MUMPS: `WholeHorizonOCP`.

The NLP is transcribed once per (scenario, horizon, admission mode, options) and re-solved with new data
(the target path the FIM is evaluated on, a fixed admission schedule, the initial state) and new warm
starts.  In fixed mode on large NLPs the C5b rows exist only for admitted pairs (`ocp.transcription.NLP.rows`),
so each schedule's row set gets its own Ipopt solver, created from the same per-slot functions in a fraction of
a second and kept for reuse.
Every solution leaves as a `Plan` scored by `ocp.evaluate`.

Globalisation: `WholeHorizonOCP.solve` runs Ipopt inside a trust region on the positions
(`OCPOptions.trust_radius`, `trust_region`) and keeps the best feasible iterate of each Ipopt solve
(`_BestIterate`); a solve succeeds only at a point strictly inside its box, i.e. at a local solution of
the unboxed NLP.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import plan_vector
from .evaluate import CONSTRAINTS, InitialState, Metrics, evaluate
from .modes import Mode
from .plan import Plan, SolveInfo
from .scenario import Scenario
from .transcription import LENGTH, NLP, OCPOptions, admission_fractionality, transcribe

SOLVERS_KEPT = 8            # Ipopt solvers (row sets) a fixed-mode OCP keeps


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
        Ipopt's multipliers (lam_x, lam_g) at the iterate, to warm-start a later solve of the same NLP
        (in fixed mode: with the same schedule, whose rows lam_g matches).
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


def worst_residual(x, g, lbx, ubx, lbg, ubg) -> float:
    """Largest violation of the NLP's bounds lbg <= g <= ubg and lbx <= x <= ubx (0 when all hold)."""
    return float(max(np.max(lbg - g, initial=0.0), np.max(g - ubg, initial=0.0),
                     np.max(lbx - x, initial=0.0), np.max(x - ubx, initial=0.0)))


@dataclass
class Iterate:
    """A decision vector with its multipliers, NLP objective and worst residual."""
    x: np.ndarray
    lam_x: np.ndarray | None
    lam_g: np.ndarray | None
    f: float
    violation: float
    status: str = ""
    success: bool = False
    iterations: int = 0

    def better_than(self, other: Iterate, tol: float, margin: float = 0.0) -> bool:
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
        if worst_residual(x, g, *self.bounds) <= self.tol and (self.best is None or f[0] < self.best[0]):
            self.best = (f[0], x.copy(), np.asarray(arg[3]).ravel().copy(), np.asarray(arg[4]).ravel().copy(),
                         self.iteration)
        return [int(self.iteration >= self.max_iter or time.perf_counter() > self.deadline)]


@dataclass
class Solver:
    """Ipopt on the NLP restricted to one row set, with what a solve needs beside it."""
    rows: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray                      # every C5b row bounded; a solve lifts those of pairs it does not admit
    ipopt: ca.Function
    merit: ca.Function                   # (x, p) -> (objective + tie-breaks, g)
    objective: ca.Function               # (x, p) -> (1/T) sum_t tr(P_t)
    best: _BestIterate
    options: dict                        # what `ipopt` was created with


def create_solver(nlp: NLP, rows: np.ndarray) -> Solver:
    """Ipopt (MUMPS) on `nlp` restricted to `rows`, with the per-slot derivatives scattered by `NLP.functions`."""
    o, relaxed = nlp.options, nlp.mode == "relaxed"
    fns = nlp.functions(rows)
    ipopt = {"linear_solver": "mumps", "tol": o.tol, "constr_viol_tol": o.constr_viol_tol,
             "acceptable_constr_viol_tol": o.acceptable_constr_viol_tol, "acceptable_tol": 1e-5,
             "acceptable_compl_inf_tol": 1e-6, "max_iter": o.max_iter, "max_wall_time": o.max_wall_time,
             "mu_init": (1e-10 if relaxed else 1e-4) if o.mu_init is None else o.mu_init,
             "hessian_approximation": o.hessian.value, "bound_push": o.bound_push, "bound_frac": o.bound_push,
             "slack_bound_push": o.bound_push, "slack_bound_frac": o.bound_push,
             "print_level": o.print_level, "sb": "yes"} | dict(o.ipopt)
    best = _BestIterate(nlp.layout.size, rows.size, nlp.n_params, o.acceptable_constr_viol_tol)
    # NaN/inf evaluations end the solve with Ipopt's status (e.g. Invalid_Number_Detected, in the run's
    # status column) instead of printing a CasADi warning per evaluation to stderr
    opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False, "iteration_callback": best,
            "show_eval_warnings": False, "grad_f": fns["grad_f"], "jac_g": fns["jac_g"]}
    if o.hessian == "exact":
        opts["hess_lag"] = fns["hess_lag"]
    # MUMPS factorises through casadi's bundled OpenBLAS, which reads its thread count when Ipopt's
    # plugin first loads (at the first nlpsol of the process).  On 2 cores, with one comparison
    # process per core, its default threads cost 2-3x wall time (T = 60: 4.4 s -> 1.3 s, sys time
    # 0.77 s -> 0.11 s); a value the user exported wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    x, p = fns["nlp"].mx_in()
    f, g = fns["nlp"](x, p)
    solver = ca.nlpsol("whole_horizon", "ipopt", {"x": x, "p": p, "f": f, "g": g}, opts)
    return Solver(rows, nlp.lbg[rows], nlp.ubg[rows], solver, fns["nlp"], fns["objective"], best, opts)


def evaluate_iterate(solver: Solver, x, lam_x, lam_g, p, lbx, ubx, ubg, status: str = "", success: bool = False,
                     iterations: int = 0) -> Iterate:
    """`x` with its NLP objective (tie-breaks included) and worst residual against the true bounds."""
    f, g = (np.asarray(v).ravel() for v in solver.merit(x, p))
    viol = worst_residual(x, g, lbx, ubx, solver.lbg, ubg)
    return Iterate(x, lam_x, lam_g, float(f[0]), viol, status, success, iterations)


def ipopt_solve(solver: Solver, start: Iterate, p, lbx, box_lbx, box_ubx, ubx, ubg, deadline: float, max_iter: int,
                tol: float) -> Iterate:
    """One Ipopt solve from `start` within [box_lbx, box_ubx]: its final iterate, or the best feasible one it
    passed (`_BestIterate`) where that is better; both scored against the true bounds [lbx, ubx]."""
    warm = {} if start.lam_x is None else {"lam_x0": start.lam_x, "lam_g0": start.lam_g}
    solver.best.reset(box_lbx, box_ubx, solver.lbg, ubg, deadline, max_iter)
    sol = solver.ipopt(x0=start.x, p=p, lbx=box_lbx, ubx=box_ubx, lbg=solver.lbg, ubg=ubg, **warm)
    stats = solver.ipopt.stats()
    status = stats["return_status"]
    if status == "User_Requested_Stop":
        status = "Maximum_WallTime_Exceeded" if time.perf_counter() > deadline else "Maximum_Iterations_Exceeded"
    final = evaluate_iterate(solver, np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_x"]).ravel(),
                             np.asarray(sol["lam_g"]).ravel(), p, lbx, ubx, ubg, status, bool(stats["success"]),
                             int(stats["iter_count"]))
    if solver.best.best is not None:
        _, x, lam_x, lam_g, k = solver.best.best
        best = evaluate_iterate(solver, x, lam_x, lam_g, p, lbx, ubx, ubg,
                                f"{status} (best feasible iterate {k} returned)", final.success, final.iterations)
        if best.better_than(final, tol, margin=1e-6):
            return best
    return final


# one box solve: (current iterate, box lbx, box ubx, deadline, iteration budget) -> its iterate
BoxSolve = Callable[[Iterate, np.ndarray, np.ndarray, float, int], Iterate]


def trust_region(solve: BoxSolve, current: Iterate, lbx: np.ndarray, ubx: np.ndarray, positions: np.ndarray,
                 options: OCPOptions, trace: list) -> Iterate:
    """Ipopt inside a trust region on the positions, re-centred on every improving solve.

    Each solve keeps the MUAV and CUAV positions (`positions`, indices of x) within
    `OCPOptions.trust_radius` (a box, in m) of the current iterate.  A solve is accepted if it is feasible
    (NLP residuals within acceptable_constr_viol_tol) and does not raise the NLP objective, or, from an
    infeasible iterate, if it lowers the worst residual; then the box is re-centred there and doubled if the
    solution touches it.  A rejected solve quarters the radius.  The loop ends when a solve converges
    strictly inside its box (a local solution of the unboxed NLP: ``success``; a rise of 1e-6 relative is
    accepted, so a start that is already a solution converges), when the budget (max_iter, max_wall_time,
    summed over the solves) is spent, or when the radius falls below 1 mm (``Trust_Region_Stalled``).
    Without a radius: one unboxed solve, returned as it ends.  `trace` gets one record per solve.
    """
    o = options
    deadline = time.perf_counter() + o.max_wall_time
    radius = None if o.trust_radius is None else o.trust_radius / LENGTH
    iterations, status, success = 0, "", False
    while True:
        box_lbx, box_ubx = lbx, ubx
        if radius is not None:
            box_lbx, box_ubx = lbx.copy(), ubx.copy()
            box_lbx[positions] = np.maximum(lbx[positions], current.x[positions] - radius)
            box_ubx[positions] = np.minimum(ubx[positions], current.x[positions] + radius)
        new = solve(current, box_lbx, box_ubx, deadline, o.max_iter - iterations)
        iterations += new.iterations
        status = new.status
        if radius is None:
            return dataclasses.replace(new, iterations=iterations)
        touches = np.max(np.abs(new.x[positions] - current.x[positions]), initial=0.0) > radius * (1 - 1e-3)
        accepted = new.better_than(current, o.acceptable_constr_viol_tol, margin=-1e-6)
        trace.append({"radius_m": radius * LENGTH, "status": new.status, "iterations": new.iterations,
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


class WholeHorizonOCP:
    """Problem (P) over `horizon` slots as one NLP, transcribed once and re-solved per realisation.

    Parameters
    ----------
    sc : Scenario
    horizon : int, optional
        Number of slots T (default sc.horizon).
    mode : Mode or str
        ``"relaxed"``: admission a in [0, 1] is a decision variable, with C4b, C4c, C5a, C5b.
        ``"fixed"``: admission is data of each solve and is kept exactly.
    options : OCPOptions, optional

    Attributes
    ----------
    nlp : NLP
        The transcription (`ocp.transcription.transcribe`).
    trace : list of dict
        One record per trust-region solve of the last `solve`.
    stats : dict
        Ipopt's statistics of the last Ipopt run of the last `solve` (its timers, counts and status).
    """

    def __init__(self, sc: Scenario, horizon: int | None = None, mode: Mode | str = Mode.RELAXED,
                 options: OCPOptions | None = None):
        self.nlp = transcribe(sc, sc.horizon if horizon is None else int(horizon), mode, options)
        self.sc, self.horizon, self.mode, self.options = sc, self.nlp.horizon, self.nlp.mode, self.nlp.options
        self._solvers: OrderedDict[bytes, Solver] = OrderedDict()
        self.trace: list[dict] = []
        self.stats: dict = {}

    def solver(self, admission: np.ndarray | None = None) -> Solver:
        """The Ipopt solver of the rows that exist for `admission` (fixed mode), created on first use."""
        rows = self.nlp.rows(admission)
        key = rows.tobytes()
        if key not in self._solvers:
            self._solvers[key] = create_solver(self.nlp, rows)
            if len(self._solvers) > SOLVERS_KEPT:
                self._solvers.popitem(last=False)
        self._solvers.move_to_end(key)
        return self._solvers[key]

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
            Multipliers (lam_x, lam_g) of an earlier solution of this NLP with the same rows
            (`OCPSolution.duals`), used as Ipopt's initial multipliers; meaningful only with the
            ``warm_start_init_point`` option.
        initial : InitialState, optional
            The state at slot 0: positions, charges and P[0] (default: the scenario's layout, charges
            and J0^-1).  The returned plan starts there (row 0) and is scored from it.

        Returns
        -------
        OCPSolution
        """
        nlp, sc, T = self.nlp, self.sc, self.horizon
        truth = np.asarray(truth)[: T + 1]
        fim_path = truth if fim_path is None else np.asarray(fim_path)[: T + 1]
        ubx = nlp.ubx.copy()
        if self.mode == "fixed":
            admission = np.array(start.admission if admission is None else admission, dtype=float)
            if admission.shape != (T + 1, sc.n, sc.m) or np.any((admission < 0) | (admission > 1)):
                raise ValueError(f"admission must have shape {(T + 1, sc.n, sc.m)} with entries in [0, 1]")
            admission[0] = 0.0
            ubx[nlp.layout.index["p"]] = admission[1:].reshape(T, -1)                    # C5a: p <= a P^max
        else:
            admission = None
        if initial is not None and _same_state(initial, InitialState.default(sc)):
            initial = None                                  # the scenario's own start, with J0 itself
        solver = self.solver(admission)
        scale = plan_vector.covariance_scale(nlp, start, fim_path, initial)
        p = nlp.parameters(fim_path, admission, scale,
                           plan_vector.slot_zero(nlp, InitialState.default(sc) if initial is None else initial))
        x0 = np.clip(plan_vector.initial_guess(nlp, start, fim_path, initial, scale), nlp.lbx, ubx)
        if duals is not None and (duals[0].shape != x0.shape or duals[1].shape != solver.lbg.shape):
            raise ValueError("duals must be (lam_x, lam_g) of a solve of this NLP with the same rows")
        lam_x, lam_g = (None, None) if duals is None else duals
        ubg, tol = nlp.upper(solver.rows, admission), self.options.acceptable_constr_viol_tol
        positions = np.concatenate([nlp.layout.index["q"].ravel(), nlp.layout.index["u"].ravel()])

        def box_solve(current, box_lbx, box_ubx, deadline, budget):
            return ipopt_solve(solver, current, p, nlp.lbx, box_lbx, box_ubx, ubx, ubg, deadline, budget, tol)

        tic = time.perf_counter()
        self.trace = []
        current = evaluate_iterate(solver, x0, lam_x, lam_g, p, nlp.lbx, ubx, ubg)
        result = trust_region(box_solve, current, nlp.lbx, ubx, positions, self.options, self.trace)
        wall = time.perf_counter() - tic
        self.stats = solver.ipopt.stats()
        plan = plan_vector.plan_of(nlp, result.x, admission, method or f"ocp-{self.mode}", initial)
        metrics = evaluate(plan, truth, sc, initial=initial)
        plan.info = SolveInfo(status=result.status, iterations=result.iterations, wall_time=wall,
                              slots=_slot_records(metrics))
        frac_max, frac_count = admission_fractionality(plan.admission, metrics.tol)
        return OCPSolution(plan=plan, metrics=metrics, objective=float(solver.objective(result.x, p)),
                           success=result.success, max_fractional=frac_max, n_fractional=frac_count,
                           duals=None if result.lam_x is None else (result.lam_x, result.lam_g))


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
