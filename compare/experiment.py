"""One comparison task per Monte-Carlo run: every method on the same realisation, then the OCP.

A task is a pure function of (scenario, seed, run, methods, OCP settings), so its rows are the same
whichever process computes them; `run_tasks` returns results in run order for any `--jobs`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass

import pandas as pd

from ocp import Scenario, draw_realisation, evaluate
from ocp.reference import solve_references
from ocp.transcription import OCPOptions
from rhao import make_policy
from rhao import run as run_policy

from .tables import per_slot_rows, run_row, trajectory_rows

BASELINES = ("rhao", "b1-static", "b2-fixed-delta", "b3-greedy", "b4-random")
OCP_CHOICES = ("both", "relaxed", "fixed", "none")


@dataclass(frozen=True)
class Task:
    """Everything one run needs; picklable, so it can go to another process."""
    scenario: Scenario
    seed: int
    run: int
    methods: tuple[str, ...]
    ocp: str = "both"
    information: str = "clairvoyant"
    ocp_time_limit: float = 60.0
    ocp_max_iter: int = 300


@dataclass
class RunResult:
    run: int
    trajectories: pd.DataFrame
    per_slot: pd.DataFrame
    runs: pd.DataFrame
    timing: pd.DataFrame


@functools.lru_cache(maxsize=16)
def _policy(name: str, sc: Scenario):
    """Policies are built once per (method, scenario) in each process and reset per realisation."""
    return make_policy(name, sc)


def ocp_modes(choice: str) -> tuple[str, ...]:
    return {"both": ("relaxed", "fixed"), "relaxed": ("relaxed",), "fixed": ("fixed",), "none": ()}[choice]


def run_task(task: Task) -> RunResult:
    """Run every method of `task` on its realisation and score each plan with the one evaluator."""
    sc = task.scenario
    real = draw_realisation(sc, task.seed, task.run)
    plans, times = {}, {}
    needed = list(task.methods)
    if ocp_modes(task.ocp) and "rhao" not in needed:
        needed.append("rhao")                     # the OCP's warm start and fixed admission come from RHAO
    for name in needed:
        t0 = time.perf_counter()
        plans[name] = run_policy(sc, real, _policy(name, sc))
        times[name] = time.perf_counter() - t0
    if ocp_modes(task.ocp):
        refs = solve_references(sc, real, plans["rhao"], ocp_modes(task.ocp), task.information,
                                options=OCPOptions(max_wall_time=task.ocp_time_limit, max_iter=task.ocp_max_iter))
        for name, plan in refs.items():
            plans[name] = plan
            times[name] = plan.info.wall_time
    traj, slots, rows = [], [], []
    for name, plan in plans.items():
        if name not in task.methods and not name.startswith("ocp-"):
            continue
        m = evaluate(plan, real.target_positions, sc)
        traj.append(trajectory_rows(name, task.run, plan, m, real.target_positions))
        slots.append(per_slot_rows(name, task.run, m))
        rows.append(run_row(name, task.run, plan, m))
    timing = pd.DataFrame([{"method": k, "run": task.run, "wall_time": v} for k, v in times.items()
                           if k in task.methods or k.startswith("ocp-")])
    return RunResult(task.run, pd.concat(traj, ignore_index=True), pd.concat(slots, ignore_index=True),
                     pd.DataFrame(rows), timing)


def run_tasks(tasks: list[Task], jobs: int = 1, on_done: Callable[[RunResult], None] | None = None,
              executor: Executor | None = None) -> list[RunResult]:
    """Run tasks in `jobs` processes (or on a given executor); results in task order."""
    done: dict[int, RunResult] = {}

    def collect(results: Iterable[RunResult]):
        for res in results:
            done[res.run] = res
            if on_done:
                on_done(res)

    if executor is not None:
        collect(executor.map(run_task, tasks))
    elif jobs <= 1:
        collect(map(run_task, tasks))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(run_task, t) for t in tasks]
            from concurrent.futures import as_completed
            collect(f.result() for f in as_completed(futures))
    return [done[t.run] for t in tasks]
