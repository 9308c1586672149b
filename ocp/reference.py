"""The whole-horizon reference of a run: starts, multi-start solves and the rounded repair.

`solve_references` is what `compare` calls per realisation.  It solves (P) with the admission fixed
to RHAO's schedule; it also solves the binary schedules at hand (no WPT, and those of the plans it is
given) in fixed mode, relaxes the admission from the best of them, rounds the relaxed admission to a
one-to-one binary schedule and re-solves with it fixed, so a binary-feasible reference exists whenever
one of those solves is feasible.  It returns one immutable `Reference`: the candidates (`Candidate`, each
with its start and its admission mode), the base's local optima, and `Reference.best`, the reference.
Every candidate is scored by `ocp.evaluate` against the true target path.  The NLPs are built once per
(scenario, horizon, mode, options) and process (`build_ocp`).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections.abc import Iterator, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment, minimize_scalar

from . import model
from .evaluate import evaluate
from .plan import Plan, SolveInfo
from .realisation import Realisation
from .scenario import Scenario
from .transcription import OCPOptions, admission_fractionality, target_path
from .whole_horizon import OCPSolution, WholeHorizonOCP

DEFAULT_STARTS = 4          # diverse formations in the base's multi-start (`solve_references`)


@functools.lru_cache(maxsize=8)
def build_ocp(sc: Scenario, horizon: int, mode: str, options: OCPOptions | None = None) -> WholeHorizonOCP:
    """The NLP of (`sc`, `horizon`, `mode`, `options`), built once per process and reused."""
    return WholeHorizonOCP(sc, horizon, mode, options)


def pursuit_plan(sc: Scenario, path: np.ndarray, horizon: int | None = None, radius: float | None = None,
                 method: str = "pursuit") -> Plan:
    """MUAVs close in on the target at up to v_max, each keeping its initial bearing, then hold a ring.

    MUAV n heads for xi[t] + radius b_n (horizontally; b_n is its initial bearing from the target)
    with steps of at most v_max tau; delta = delta* (C1 tight); CUAVs hover; no WPT.  A radius equal
    to the formation radius gives the formation translating with the target.

    Parameters
    ----------
    sc : Scenario
    path : ndarray (>= T + 1, 3)
        Target positions to pursue, m.
    horizon : int, optional
        Number of slots T (default sc.horizon).
    radius : float, optional
        Ring radius, m.  Default: the radius minimising the plan's mean rho on `path`, by a bounded
        scalar search between the smallest ring that keeps d_safe between neighbouring bearings and
        the largest initial distance.
    method : str
        The plan's name.
    """
    T = sc.horizon if horizon is None else horizon
    rel = sc.muav_initial[:, :2] - path[0, :2]
    bearing = rel / np.maximum(np.linalg.norm(rel, axis=1), 1e-9)[:, None]
    return _pursuit_with_bearings(sc, path, T, bearing, method, radius)


def _pursuit_with_bearings(sc: Scenario, path: np.ndarray, T: int, bearing: np.ndarray, method: str,
                           radius: float | None = None) -> Plan:
    """`_pursue` on unit bearings (N, 2); radius None: the one minimising mean rho on `path`, by a bounded
    scalar search between the smallest ring that keeps d_safe between neighbouring bearings and the
    largest initial distance to the target."""
    if radius is None:
        angles = np.sort(np.arctan2(bearing[:, 1], bearing[:, 0]))
        gaps = np.diff(np.append(angles, angles[0] + 2 * np.pi)) if sc.n > 1 else np.array([np.pi])
        r_min = sc.fleet.d_safe / (2 * np.sin(min(gaps.min(), np.pi) / 2))
        r_max = max(float(np.linalg.norm(sc.muav_initial[:, :2] - path[0, :2], axis=1).max()), r_min)
        res = minimize_scalar(lambda r: evaluate(_pursue(sc, path, T, bearing, r, method), path, sc).mean_rho,
                              bounds=(r_min, r_max), method="bounded", options={"xatol": 0.5})
        radius = float(res.x)
    return _pursue(sc, path, T, bearing, radius, method)


def _pursue(sc: Scenario, path: np.ndarray, T: int, bearing: np.ndarray, radius: float, method: str) -> Plan:
    plan = Plan.empty(method, sc, T)
    step_max = sc.fleet.v_max_muav * sc.tau                                 # m
    for t in range(1, T + 1):
        step = path[t, :2] + radius * bearing - plan.muav[t - 1, :, :2]
        length = np.linalg.norm(step, axis=1, keepdims=True)
        plan.muav[t, :, :2] = plan.muav[t - 1, :, :2] + step * np.minimum(1.0, step_max / np.maximum(length, 1e-12))
        plan.delta[t] = [float(model.delta_opt(q, sc.radio)) for q in plan.muav[t]]
    return plan


def diverse_starts(sc: Scenario, path: np.ndarray, horizon: int, count: int) -> list[Plan]:
    """`count` pursuit plans (`pursuit_plan`) with the MUAVs' bearings around the target laid out anew.

    Start k takes the k-th pattern of this fixed sequence: bearings spread evenly over 360, 180 or 120 deg
    (N = 2: 180, 90 and 60 deg apart; range-only sensing is blind across the plane of two ranges, and a
    fixed ring keeps that blind direction fixed, so at N = 2 the narrower spreads are the better starts),
    each at rotations 0, 1/2, 1/4 and 3/4 of the spacing from the initial bearing of MUAV 0 (beyond 12
    starts the sequence repeats at offsets of 1/24 of the spacing).  MUAVs are matched to bearings by
    `linear_sum_assignment` on the angular distance from their initial bearings (so their paths do not
    cross), in whole nanoradians so that tied assignments are broken alike on every CPU; each plan's ring
    radius minimises its own mean rho on `path`.  Deterministic: the same
    (scenario, path, count) give the same plans.

    Parameters
    ----------
    sc : Scenario
    path : ndarray (>= T + 1, 3)
        Target positions to pursue, m.
    horizon : int
        Number of slots T.
    count : int
        Number of starts (0 gives none).
    """
    return list(itertools.islice(_diverse(sc, path, horizon), count))


def _diverse(sc: Scenario, path: np.ndarray, horizon: int) -> Iterator[Plan]:
    """The plans of `diverse_starts`, one at a time and without end."""
    rel = sc.muav_initial[:, :2] - path[0, :2]
    own = np.arctan2(rel[:, 1], rel[:, 0])                                  # initial bearings, rad
    patterns = [(spread, rot) for rot in (0.0, 0.5, 0.25, 0.75) for spread in (2 * np.pi, np.pi, 2 * np.pi / 3)]
    for k in itertools.count():
        spread, rot = patterns[k % len(patterns)]
        step = spread / sc.n
        angles = own[0] + (rot + k // len(patterns) / (2 * len(patterns))) * step + step * np.arange(sc.n)
        cost = np.abs(np.angle(np.exp(1j * (own[:, None] - angles[None, :]))))
        # ties (e.g. N = 3 with a pattern symmetric about the own bearings) are exact in real arithmetic but
        # split by the last bit of arctan2 and exp, which differ between CPUs: on costs in whole nanoradians
        # they are exact ties, and linear_sum_assignment breaks them the same way on every machine
        rows, cols = linear_sum_assignment(np.round(cost * 1e9))
        bearing = np.column_stack([np.cos(angles[cols]), np.sin(angles[cols])])[np.argsort(rows)]
        yield _pursuit_with_bearings(sc, path, horizon, bearing, f"start-{k}")


def rendezvous_plan(plan: Plan, admission: np.ndarray, wpt_power: np.ndarray, sc: Scenario,
                    method: str = "rendezvous") -> Plan:
    """`plan`'s MUAVs with CUAVs re-routed to meet them as `admission` schedules, and its powers.

    Each slot, CUAV m flies (at most v_max tau) toward the MUAV of its current or next admitted pair,
    aiming at that MUAV's position in the admitted slot; with no admission ahead it hovers.  A start
    for fixed-mode solves whose schedule differs from the one `plan` was made for.

    Parameters
    ----------
    plan : Plan
        Supplies the MUAV trajectories and time splits.
    admission, wpt_power : ndarray (T + 1, N, M)
        The schedule and its powers, W.
    sc : Scenario
    method : str
        The plan's name.
    """
    out = dataclasses.replace(plan, method=method, cuav=plan.cuav.copy(), admission=admission.copy(),
                              wpt_power=wpt_power.copy())
    step_max = sc.fleet.v_max_cuav * sc.tau                                 # m
    out.cuav[1:] = out.cuav[0]
    for m in range(sc.m):
        slots, partners = np.nonzero(admission[:, :, m])
        for t in range(1, plan.horizon + 1):
            ahead = np.flatnonzero(slots >= t)
            goal = out.muav[slots[ahead[0]], partners[ahead[0]], :2] if ahead.size else out.cuav[t - 1, m, :2]
            step = goal - out.cuav[t - 1, m, :2]
            out.cuav[t, m, :2] = out.cuav[t - 1, m, :2] + step * min(1.0, step_max / max(np.linalg.norm(step), 1e-12))
    return out


def round_admission(plan: Plan, sc: Scenario, min_power_fraction: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Round a relaxed admission to a one-to-one binary schedule, slot by slot.

    Pairs whose relaxed flow a p is below `min_power_fraction` of P^max are dropped; the rest are
    matched by `scipy.optimize.linear_sum_assignment` on a (largest total first).  Kept pairs get the
    power p' = a p, so the relaxed plan's flow a' p' is unchanged.

    Returns
    -------
    admission, wpt_power : ndarray (T + 1, N, M)
        The binary schedule and the matching powers, W.
    """
    flow = plan.admission * plan.wpt_power                                  # W
    admission = np.zeros_like(plan.admission)
    for t in range(1, plan.horizon + 1):
        weight = np.where(flow[t] >= min_power_fraction * sc.energy.p_wpt_max, plan.admission[t], 0.0)
        rows, cols = linear_sum_assignment(weight, maximize=True)
        keep = weight[rows, cols] > 0
        admission[t, rows[keep], cols[keep]] = 1.0
    return admission, np.minimum(flow * admission, sc.energy.p_wpt_max)


def best_of(ocp: WholeHorizonOCP, starts: Sequence[Plan], truth: np.ndarray, fim_path: np.ndarray | None = None,
            admission: np.ndarray | None = None, ignore: tuple[str, ...] = (), method: str | None = None,
            good_enough: float = -np.inf) -> OCPSolution:
    """Solve from the starts in turn and return the best solution, or a start that beats them all.

    Candidates are ranked by mean rho on the NLP's own path `fim_path` (what the solver optimises, so
    a nominal-information reference never peeks at the truth) among those feasible in every
    constraint but `ignore`; without a feasible one, by the smallest worst violation.  A feasible start
    that keeps the schedule (fixed mode) and beats every solve by more than 1e-6 relative is returned
    in their place, its status saying so (local solves are not monotone; the reference is the best
    plan found).  The returned plan's ``info.wall_time`` and ``info.iterations`` are summed over all solves.

    Parameters
    ----------
    ocp : WholeHorizonOCP
    starts : sequence of Plan
        Solved in this order.
    truth, fim_path, admission, method
        As in `WholeHorizonOCP.solve`.
    ignore : tuple of str
        Constraints left out of the feasibility test (``("C4a",)`` for relaxed solutions).
    good_enough : float
        Stop after the first solve that is feasible (but for `ignore`) with an evaluated mean rho on
        `truth` of at most this; the later starts are not solved (`solve_references`).
    """
    return _best(ocp, starts, truth, fim_path, admission, ignore, method, good_enough)[0]


def _best(ocp: WholeHorizonOCP, starts: Sequence[Plan], truth: np.ndarray, fim_path: np.ndarray | None = None,
          admission: np.ndarray | None = None, ignore: tuple[str, ...] = (), method: str | None = None,
          good_enough: float = -np.inf) -> tuple[OCPSolution, int]:
    """`best_of`'s solution and the index in `starts` of the start it came from (solved or kept)."""
    sc, T = ocp.sc, ocp.horizon
    path = np.asarray(truth if fim_path is None else fim_path)[: T + 1]
    solutions, solved = [], []
    for s in starts:
        solutions.append(ocp.solve(s, truth, fim_path, admission, method))
        solved.append(s)
        if _good_enough(solutions[-1], good_enough, ignore):
            break
    wall, iters = sum(s.plan.info.wall_time for s in solutions), sum(s.plan.info.iterations for s in solutions)

    def rank(sol: OCPSolution) -> tuple[int, float]:
        if sol.feasible(ignore):
            return 0, evaluate(sol.plan, path, sc).mean_rho
        return 1, sol.worst_violation(ignore)[1]

    index = min(range(len(solutions)), key=lambda i: rank(solutions[i]))
    best = solutions[index]
    schedule = starts[0].admission if admission is None else admission
    for i, start in enumerate(solved):
        if ocp.mode == "fixed" and not np.array_equal(start.admission[1:], schedule[1:]):
            continue
        kept = _kept_start(start, truth, path, sc, method or f"ocp-{ocp.mode}", best.plan.info)
        # a solve may end up to 1e-6 relative above a start that meets the constraints only within
        # tolerance (`ocp.whole_horizon.trust_region`); the start replaces it only if clearly better
        kept_rank, best_rank = rank(kept), rank(best)
        if kept.feasible(ignore) and (best_rank[0] or kept_rank[1] < best_rank[1] * (1 - 1e-6)):
            best, index = kept, i
    info = dataclasses.replace(best.plan.info, wall_time=wall, iterations=iters)
    return dataclasses.replace(best, plan=dataclasses.replace(best.plan, info=info)), index


def _good_enough(sol: OCPSolution, good_enough: float, ignore: tuple[str, ...] = ()) -> bool:
    """The stop rule of a multi-start: `sol` is feasible (but for `ignore`) and its evaluated mean rho on the
    true path is at most `good_enough`."""
    return sol.feasible(ignore) and sol.metrics.mean_rho <= good_enough


def _kept_start(start: Plan, truth: np.ndarray, path: np.ndarray, sc: Scenario, method: str,
                best: SolveInfo) -> OCPSolution:
    """`start` as a candidate of `best_of`, scored like a solution."""
    metrics = evaluate(start, truth, sc)
    info = SolveInfo(status=f"warm start kept (better than every solve; best solve: {best.status})")
    frac_max, frac_count = admission_fractionality(start.admission, metrics.tol)
    return OCPSolution(plan=dataclasses.replace(start, method=method, info=info), metrics=metrics,
                       objective=evaluate(start, path, sc).mean_rho, success=False,
                       max_fractional=frac_max, n_fractional=frac_count)


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One plan the reference was chosen from, with where it came from.

    Attributes
    ----------
    name : str
        Its row name in ``compare``'s tables: ``"ocp-fixed"``, ``"ocp-relaxed"`` or ``"ocp-rounded"``.
    plan : Plan
        The plan; ``info.wall_time`` and ``info.iterations`` cover every solve behind it (the base's too),
        ``info.local_optima`` is `Reference.base_optima`.
    start : str
        The start its returned solve began from (e.g. ``"RHAO's plan"``, ``"the base (pursuit)"``).
    admission : str
        How its admission was treated: fixed to which schedule, or relaxed to [0, 1].
    rounded : bool
        Its admission is the rounding (`round_admission`) of the relaxed solution's.
    feasible : bool
        Every constraint of (P) holds (`ocp.evaluate` on the true path; C4a included, so a fractional
        relaxed plan is not).
    mean_rho : float
        Its evaluated mean rho on the true path, m^2.
    """
    name: str
    plan: Plan
    start: str
    admission: str
    rounded: bool = False
    feasible: bool = False
    mean_rho: float = np.nan


@dataclasses.dataclass(frozen=True)
class Reference:
    """What `solve_references` returns: the candidates in the order they were solved, and the base's optima.

    ``base_optima`` holds the evaluated mean rho of each solve of the base's multi-start (NaN where
    infeasible): their spread shows how much the reference depends on its starts.  The reference is `best`:
    the feasible candidate with the lowest evaluated mean rho, the best plan found (local solves: not
    certified optimal; the certified side of the bracket is `ocp.lower_bound`)."""
    candidates: tuple[Candidate, ...]
    base_optima: tuple[float, ...] = ()

    @property
    def best(self) -> Candidate | None:
        """The feasible candidate with the lowest mean rho (the first of equals), or None if none is feasible."""
        feasible = [c for c in self.candidates if c.feasible]
        return min(feasible, key=lambda c: c.mean_rho) if feasible else None

    @property
    def plans(self) -> dict[str, Plan]:
        """The candidates' plans by name."""
        return {c.name: c.plan for c in self.candidates}


def solve_references(sc: Scenario, realisation: Realisation, rhao_plan: Plan,
                     modes: Sequence[str] = ("relaxed", "fixed"), information: str = "clairvoyant",
                     schedule_starts: Sequence[Plan] = (), starts: int = DEFAULT_STARTS, horizon: int | None = None,
                     options: OCPOptions | None = None, good_enough: float = -np.inf) -> Reference:
    """The whole-horizon reference of one run: its candidates (`Candidate`) and the base's optima.

    First the *base*: the best feasible of a multi-start of fixed-mode solves.  Its starts, in this
    order, are the pursuit plan on the FIM path, the plans of `schedule_starts` with their own schedules,
    and `starts` diverse formations (`diverse_starts`); the pursuit and diverse starts are without WPT
    (zero admission).  Where `needs_wpt` proves that no plan without WPT exists (T = 120 by default),
    the pursuit and diverse starts take the schedule of the first of `schedule_starts` instead
    (``compare`` passes the run's best feasible heuristic plan), with CUAVs re-routed to it
    (`rendezvous_plan`), or are skipped without one.  Without a feasible solve the base is the pursuit
    plan itself.  The base is not a candidate of its own: it starts the others and is the fallback of
    ``ocp-rounded``.

    * ``ocp-fixed`` (mode ``"fixed"``): admission fixed to RHAO's schedule; best (`best_of`) of the
      starts: the base with CUAVs re-routed to RHAO's rendezvous (`rendezvous_plan`) and RHAO's plan.
    * ``ocp-relaxed`` (mode ``"relaxed"``): admission relaxed to [0, 1], started from the base.  Feasible for
      (P) only where its admission comes out binary.
    * ``ocp-rounded`` (with ``"relaxed"``): the relaxed admission rounded by `round_admission` and
      kept fixed, started from the relaxed solution; or the base solve where that is feasible and
      better (then ``rounded`` is False and ``start`` and ``admission`` name the base's).  Binary-feasible
      whenever either is feasible.

    Both multi-starts (the base's and ocp-fixed's) stop at the first feasible solve whose evaluated mean
    rho on the true path is at most `good_enough`.  ``compare`` passes the run's certified lower bound
    times 1 + ``--ocp-gap-tol``: a start left unsolved could then lower that multi-start's best by at most
    that fraction of the bound, since no plan scores below the bound.

    Nothing given is modified, and every plan returned is new.

    Parameters
    ----------
    sc : Scenario
    realisation : Realisation
        Every plan is scored on its true target path.
    rhao_plan : Plan
        Warm start and admission schedule of ocp-fixed.
    modes : sequence of str
        Any of ``"relaxed"``, ``"fixed"``.
    information : str
        ``"clairvoyant"`` or ``"nominal"``: the path the NLP's FIM is evaluated on (`target_path`).
    schedule_starts : sequence of Plan
        Plans whose own schedules are solved in fixed mode as candidates of the base.
    starts : int
        Number of diverse formations in the base's multi-start (`diverse_starts`).
    horizon : int, optional
        Number of slots T (default sc.horizon).
    options : OCPOptions, optional
    good_enough : float
        The mean rho, m^2, at which a multi-start stops (default: never).
    """
    T = sc.horizon if horizon is None else horizon
    truth = realisation.target_positions[: T + 1]
    path = target_path(sc, realisation, information, T)
    fixed_ocp = build_ocp(sc, T, "fixed", options)
    pursuit = pursuit_plan(sc, path, T)
    bases, origins = [], []
    for (start, admission), origin in _base_starts(sc, path, T, pursuit, rhao_plan, schedule_starts, starts):
        bases.append(fixed_ocp.solve(start, truth, path, admission, method="ocp-base"))
        origins.append(origin)
        if _good_enough(bases[-1], good_enough):
            break
    optima = tuple(b.metrics.mean_rho if b.feasible() else np.nan for b in bases)
    spent = [b.plan.info for b in bases]                           # solves every candidate builds on
    feasible_bases = [i for i, b in enumerate(bases) if b.feasible()]
    k = min(feasible_bases, key=lambda i: evaluate(bases[i].plan, path, sc).mean_rho) if feasible_bases else None
    base_sol = None if k is None else bases[k]
    base = pursuit if base_sol is None else base_sol.plan
    base_start = "the pursuit plan (no feasible base solve)" if k is None else f"the base ({origins[k][0]})"
    out = []

    def candidate(name: str, sol: OCPSolution, before: Sequence[SolveInfo], start: str, admission: str,
                  rounded: bool = False) -> Candidate:
        plan = _charged(dataclasses.replace(sol.plan, method=name), before)
        plan = dataclasses.replace(plan, info=dataclasses.replace(plan.info, local_optima=optima))
        return Candidate(name, plan, start, admission, rounded, bool(sol.metrics.feasible),
                         float(sol.metrics.mean_rho))

    if "fixed" in modes:
        fixed_starts = [rendezvous_plan(base, rhao_plan.admission, rhao_plan.wpt_power, sc), rhao_plan]
        fixed, i = _best(fixed_ocp, fixed_starts, truth, path, admission=rhao_plan.admission, method="ocp-fixed",
                         good_enough=good_enough)
        origin = (f"{base_start}, CUAVs re-routed to RHAO's schedule", "RHAO's plan")[i]
        out.append(candidate("ocp-fixed", fixed, spent, origin, "fixed to RHAO's schedule"))
    if "relaxed" in modes:
        relaxed = best_of(build_ocp(sc, T, "relaxed", options), [base], truth, path,
                          ignore=("C4a",), method="ocp-relaxed")
        out.append(candidate("ocp-relaxed", relaxed, spent, base_start, "relaxed to [0, 1]"))
        admission, power = round_admission(relaxed.plan, sc)
        start = dataclasses.replace(relaxed.plan, method="rounded-start", admission=admission, wpt_power=power)
        rounded = fixed_ocp.solve(start, truth, path, method="ocp-rounded")
        # charged for every solve behind it: the bases, the relaxed solve and the rounded re-solve
        behind = spent + [relaxed.plan.info, rounded.plan.info]
        own = {"wall_time": 0.0, "iterations": 0}
        better = base_sol is not None and base_sol.feasible() and (
            not rounded.feasible()
            or evaluate(base_sol.plan, path, sc).mean_rho < evaluate(rounded.plan, path, sc).mean_rho)
        if better:
            info = dataclasses.replace(base_sol.plan.info, **own)
            out.append(candidate("ocp-rounded", dataclasses.replace(base_sol, plan=dataclasses.replace(
                base_sol.plan, info=info)), behind, f"the base ({origins[k][0]}): better than the rounded re-solve",
                f"fixed to {origins[k][1]}"))
        else:
            info = dataclasses.replace(rounded.plan.info, **own)
            out.append(candidate("ocp-rounded", dataclasses.replace(rounded, plan=dataclasses.replace(
                rounded.plan, info=info)), behind, "the relaxed solution",
                "fixed to the relaxed admission rounded", rounded=True))
    return Reference(tuple(out), optima)


def _base_starts(sc: Scenario, path: np.ndarray, T: int, pursuit: Plan, rhao_plan: Plan,
                 schedule_starts: Sequence[Plan], count: int
                 ) -> Iterator[tuple[tuple[Plan, np.ndarray | None], tuple[str, str]]]:
    """The (start, fixed admission) pairs of the base's multi-start (`solve_references`), in order, each with
    its provenance (which start, which schedule); the diverse formations are built only if the multi-start
    gets that far."""
    wpt = needs_wpt(sc, T)
    if wpt and not schedule_starts:
        formations: Iterator[Plan] = iter(())
    else:
        formations = itertools.chain([pursuit], itertools.islice(_diverse(sc, path, T), count))
    first = next(formations, None)
    zero = np.zeros_like(rhao_plan.admission)

    def formation(plan: Plan) -> tuple[tuple[Plan, np.ndarray | None], tuple[str, str]]:
        name = "pursuit" if plan.method == "pursuit" else f"formation {plan.method.removeprefix('start-')}"
        if not wpt:
            return (plan, zero), (name, "the zero schedule (no WPT)")
        lead = schedule_starts[0]
        return (rendezvous_plan(plan, lead.admission, lead.wpt_power, sc), None), (name, f"{lead.method}'s schedule")

    if first is not None:
        yield formation(first)
    for plan in schedule_starts:
        yield (plan, None), (f"{plan.method}'s plan", f"{plan.method}'s schedule")
    for plan in formations:
        yield formation(plan)


def _charged(plan: Plan, before: Sequence[SolveInfo]) -> Plan:
    """A copy of `plan` with the wall time and iterations of the solves in `before` added to its own."""
    info = dataclasses.replace(plan.info, wall_time=plan.info.wall_time + sum(i.wall_time for i in before),
                               iterations=plan.info.iterations + sum(i.iterations for i in before))
    return dataclasses.replace(plan, info=info)


def needs_wpt(sc: Scenario, horizon: int) -> bool:
    """True when no MUAV can fly `horizon` slots on its initial charge, whatever its speed:
    B_n[0] < T tau (min_v P_prop(v) + P_tx)."""
    v_max = sc.fleet.v_max_muav
    cheapest = minimize_scalar(lambda v: model.propulsion_power(v * v, sc.propulsion), bounds=(0.0, v_max),
                               method="bounded").fun if v_max > 0 else model.propulsion_power(0.0, sc.propulsion)
    return sc.energy.muav_battery_init < horizon * sc.tau * (cheapest + sc.radio.p_tx)
