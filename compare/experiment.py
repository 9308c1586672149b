"""One comparison task per Monte-Carlo run: every method on the same realisation, then the OCP.

A task is a pure function of (scenario, seed, run, methods, OCP settings), so its rows are the same
whichever process computes them; `run_tasks` returns results in run order for any `--jobs`.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ocp import Scenario, draw_realisation, evaluate, lower_bound
from ocp.plan import Plan, check_plan
from ocp.reference import solve_references
from ocp.transcription import OCPOptions
from rhao import make_policy, method_name
from rhao import run as run_policy

from .executors import execute, open_executor
from .isolation import fault, run_isolated
from .settings import BOUND_ROW, Role, Settings
from .tables import (
    CONSTRAINT_COLUMNS,
    PER_SLOT_COLUMNS,
    TRAJECTORY_COLUMNS,
    candidate_columns,
    constraint_rows,
    error_row,
    per_slot_rows,
    run_row,
    trajectory_rows,
)

# the bound columns of a run without a bound (its status says why)
NO_BOUND = {"lower_bound": np.nan, "bound_correction": np.nan, "bound_gap": np.nan}


@dataclass(frozen=True)
class Task:
    """Everything one run needs: the scenario, the run index and the settings; picklable, so it can go to
    another process."""
    scenario: Scenario
    run: int
    settings: Settings


@dataclass
class RunResult:
    run: int
    trajectories: pd.DataFrame
    per_slot: pd.DataFrame
    runs: pd.DataFrame
    timing: pd.DataFrame
    constraints: pd.DataFrame


def run_task(task: Task) -> RunResult:
    """Run every method of `task` on its realisation and score each plan with the one evaluator.

    Each closed-loop method flies ``task.replicas`` trajectories, replica k starting its estimator at
    `Realisation.initial_estimate(k)`; ``runs`` and ``constraints`` hold a row per replica, the trajectory and
    per-slot tables replica 0's.  The reference and the bound are the realisation's, shared by every replica: the
    reference starts from replica 0's RHAO plan (and the best feasible replica-0 plan's schedule), and its rows
    carry replica 0.

    A method that raises (a bug, a solver crash, a plan the evaluator rejects) does not stop the run:
    its row in ``runs.csv`` has status ``error: <type>: <message>``, no scores and ``feasible = False``,
    and the other methods are scored as usual.  The OCP needs RHAO's plan, so it shares RHAO's error.
    With ``task.bound`` the run's certified lower bound (`ocp.lower_bound`) is computed too, also with
    ``--ocp none``: every row of the run carries it (`_bound_columns`).  A plan whose score is not finite has
    status ``error: numerical: ...`` (`tables.run_row`); numpy's floating-point warnings, which would say the
    same once per operation on stderr, are silenced.
    """
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return _run_task(task)


def _run_task(task: Task) -> RunResult:
    sc, s = task.scenario, task.settings
    real = draw_realisation(sc, s.seed, task.run)
    scored, times = {}, {}                        # (row name, replica) -> (plan, metrics) or error status
    produced = set()                              # the row names whose replica 0 came back as a plan
    needed = {method_name(m): m for m in s.methods}   # row name -> method (``module:Class`` -> its `name`)
    roles = s.roles()
    shown = set(needed)
    provenance = {}                               # reference candidate -> its provenance columns
    modes = s.ocp.modes
    # the bound first: it tells the reference's multi-starts when a plan is good enough to stop
    bound = _bound_columns(sc, real) if s.bound else \
        {**NO_BOUND, "bound_status": "not computed (--no-bound)"}
    if s.bound:
        times[BOUND_ROW] = bound.pop("bound_time")
    good_enough = bound["lower_bound"] * (1 + s.ocp_gap_tol) if np.isfinite(bound["lower_bound"]) else -np.inf
    if modes and "rhao" not in needed:
        needed["rhao"] = "rhao"                   # the OCP's warm start and fixed admission come from RHAO
    for name, method in needed.items():
        count = s.replicas if name in shown else 1
        t0 = time.perf_counter()
        flown = closed_loops(name, method, sc, real, count, s.method_time_limit)
        times[name] = (time.perf_counter() - t0) / count
        for k, plan in enumerate(flown):
            scored[name, k] = _score(plan, real, sc)
        if isinstance(flown[0], Plan):
            produced.add(name)
    if modes:
        names = list(s.ocp.rows)
        if isinstance(scored["rhao", 0], str):
            scored.update({(n, 0): f"error: no RHAO plan to start from ({scored['rhao', 0]})" for n in names})
        else:
            t0 = time.perf_counter()
            try:
                refs = solve_references(sc, real, scored["rhao", 0][0], modes, s.information,
                                        schedule_starts=_best_feasible(scored), starts=s.ocp_starts,
                                        options=OCPOptions(max_wall_time=s.ocp_time_limit,
                                                           max_iter=s.ocp_max_iter), good_enough=good_enough)
            except Exception as exc:
                scored.update({(n, 0): fault(exc) for n in names})
                times.update({n: time.perf_counter() - t0 for n in names})
            else:
                for cand in refs.candidates:
                    scored[cand.name, 0] = _score(cand.plan, real, sc)
                    provenance[cand.name] = candidate_columns(cand)
                    produced.add(cand.name)
                    times[cand.name] = cand.plan.info.wall_time
    traj, slots, rows, checks = [], [], [], []
    # the methods that produced a replica-0 plan first, then those that did not, each in the order they ran
    first = [name for (name, k) in scored if k == 0 and roles.get(name) in (Role.METHOD, Role.REFERENCE)]
    wanted = sorted(first, key=lambda n: n not in produced)
    for name in wanted:
        for k in range(s.replicas if name in shown else 1):
            if (name, k) not in scored:
                continue
            result = scored[name, k]
            if isinstance(result, str):
                rows.append(error_row(name, task.run, result) | {"replica": k})
                continue
            plan, m = result
            if k == 0:
                traj.append(trajectory_rows(name, task.run, plan, m, real.target_positions))
                slots.append(per_slot_rows(name, task.run, m))
            rows.append(run_row(name, task.run, plan, m, sc) | provenance.get(name, {}) | {"replica": k})
            checks.append(constraint_rows(name, task.run, m, k))
    runs = pd.DataFrame(rows)
    runs.insert(2, "replica", runs.pop("replica"))
    for col, value in bound.items():
        runs[col] = value
    timing = pd.DataFrame([{"method": k, "run": task.run, "wall_time": times.get(k, np.nan)}
                           for k in dict.fromkeys(wanted + [BOUND_ROW] * s.bound)])
    return RunResult(task.run, _concat(traj, TRAJECTORY_COLUMNS), _concat(slots, PER_SLOT_COLUMNS), runs, timing,
                     _concat(checks, CONSTRAINT_COLUMNS))


def closed_loops(name: str, method: str, sc: Scenario, real, replicas: int, time_limit: float) -> list[Plan | str]:
    """`method`'s plans on `real`, replicas 0..`replicas` - 1, flown in a child process of their own
    (`compare.isolation`): per replica the plan (not yet checked) or its error status.  A method that raises
    costs that replica; one that ends its process (an exit, a signal, memory) or takes more than `time_limit` s
    to start or to decide a slot costs that replica and the ones after it."""
    def fly(channel) -> None:
        try:
            policy = make_policy(method, sc)
        except BaseException as exc:  # noqa: BLE001 - SystemExit and KeyboardInterrupt too: the method's failure
            for _ in range(replicas):
                channel.send(fault(exc))
            return
        for k in range(replicas):
            try:
                plan = run_policy(sc, real, policy, replica=k,
                                  on_slot=lambda t, k=k: channel.tick(f"slot {t} of replica {k}"))
                channel.send(plan.to_record())
            except BaseException as exc:  # noqa: BLE001 - as above
                channel.send(fault(exc))

    values, ended = run_isolated(fly, time_limit)
    flown: list[Plan | str] = []
    for value in values[:replicas]:
        if isinstance(value, str) and value.startswith("error: "):
            flown.append(" ".join(value.split())[:300])
            continue
        try:
            flown.append(Plan.from_record(value, name))
        except ValueError as exc:
            flown.append(f"error: the method's process sent a malformed plan: {exc}")
    reason = f"error: {ended}" if ended else "error: the method's process sent no plan"
    return flown + [reason] * (replicas - len(flown))


def _score(plan: Plan | str, real, sc: Scenario) -> tuple[Plan, object] | str:
    """A plan checked (`ocp.plan.check_plan`) and scored once, as it arrives, before anything else reads it;
    an error status as it is, and a plan that fails the check or the evaluator becomes one."""
    if isinstance(plan, str):
        return plan
    try:
        check_plan(plan, sc)
        return plan, evaluate(plan, real.target_positions, sc)
    except Exception as exc:
        return fault(exc)


def _bound_columns(sc: Scenario, real) -> dict:
    """The run's certified lower bound (`ocp.lower_bound`) as the columns every row of the run carries:
    ``lower_bound`` (NaN unless certified), ``bound_status`` ("certified (<Clarabel's status>)" or "not
    certified (...)"), ``bound_correction`` (Clarabel's dual objective minus the verified bound) and
    ``bound_gap`` (Clarabel's duality gap); ``bound_time`` goes to timing.csv.  A solver that raises is a
    status, not a crash."""
    t0 = time.perf_counter()
    try:
        b = lower_bound(sc, real)
    except Exception as exc:
        return {**NO_BOUND, "bound_status": f"not certified ({fault(exc)})", "bound_time": time.perf_counter() - t0}
    status = f"{'certified' if b.certified else 'not certified'} ({b.status}{', second solve' if b.retried else ''})"
    return {"lower_bound": b.value, "bound_status": status,
            "bound_correction": b.correction, "bound_gap": b.duality_gap, "bound_time": b.wall_time}


def _best_feasible(scored: dict) -> list[Plan]:
    """The run's feasible heuristic replica-0 plan with the lowest mean rho (none if none is feasible): its
    schedule is one of the reference's bases (`ocp.reference.solve_references`).  Reads the scores of `_score`:
    no plan is evaluated here."""
    feasible = [(result[1].mean_rho, name) for (name, k), result in scored.items()
                if k == 0 and not isinstance(result, str) and result[1].feasible]
    return [scored[min(feasible)[1], 0][0]] if feasible else []


def _concat(frames: list[pd.DataFrame], columns: list[str]) -> pd.DataFrame:
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)


def run_tasks(tasks: list[Task], jobs: int = 1, on_done: Callable[[RunResult], None] | None = None,
              executor: Executor | None = None) -> list[RunResult]:
    """Run tasks in `jobs` processes (or on a given executor); results in task order.

    `on_done` is called in this process as each run finishes (in completion order).  The executor and the
    worker policy are `compare.executors`'s: on Ctrl-C (or any exception) here the workers are terminated at
    once and the exception propagates; a worker that dies (killed, out of memory) raises
    `concurrent.futures.process.BrokenProcessPool` here, after the runs already passed to `on_done`.
    """
    done: dict[int, RunResult] = {}
    with contextlib.ExitStack() as stack:
        if executor is None:
            executor = stack.enter_context(open_executor(jobs, tasks=len(tasks)))
        for res in execute(run_task, tasks, executor):
            done[res.run] = res
            if on_done:
                on_done(res)
    return [done[t.run] for t in tasks]
