"""`compare.experiment`'s pieces: `Task` from the parsed command line (and the fingerprint that covers every
setting a result depends on), `compare.isolation.fault`, `_bound_columns`, `_best_feasible`, `_concat`,
`run_tasks`' ordering (a module-level fake task function, in this process and in two worker processes), and
`run_task` on one-slot scenarios: its rows recomputed from the public pieces (`rhao.run`, `ocp.evaluate`,
`ocp.lower_bound`), which rows and timings a run shows, how a failing method, a failing evaluation and a
failing reference become statuses, and what it passes to the reference."""

import dataclasses
import math
import os
import pickle
import time
import warnings

import numpy as np
import pandas as pd
import pytest

from compare import experiment
from compare.checkpoint import task_fingerprint
from compare.executors import InProcess
from compare.experiment import (
    RunResult,
    Task,
    _best_feasible,
    _bound_columns,
    _concat,
    run_task,
    run_tasks,
)
from compare.isolation import fault as _fault
from compare.parser import parse
from compare.settings import OCPChoice, Selection, Settings, resumable
from compare.tables import CONSTRAINT_COLUMNS, PER_SLOT_COLUMNS, TRAJECTORY_COLUMNS
from ocp import Scenario, draw_realisation, evaluate, lower_bound
from ocp.modes import Mode
from ocp.reference import Reference
from ocp.transcription import OCPOptions
from rhao import make_policy
from rhao import run as run_policy

SC1 = Scenario().replace(horizon=1, runs=2)


def test_a_task_is_picklable_and_frozen():
    t = Task(SC1, 1, Settings(seed=3, methods=("rhao",)))
    assert pickle.loads(pickle.dumps(t)) == t
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.run = 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.settings.seed = 2


def test_a_task_from_the_command_line():
    parsed = parse(["--seed", "11", "--methods", "b1-static, rhao-mm", "--ocp", "relaxed", "--information",
                    "nominal", "--ocp-time-limit", "7.5", "--ocp-max-iter", "21", "--no-bound", "--ocp-starts", "3",
                    "--ocp-gap-tol", "0.25", "--horizon", "1", "--runs", "2"])
    sc = Selection(**parsed.of(Selection)).scenario()
    t = Task(sc, 1, Settings(**parsed.of(Settings)))
    assert t == Task(SC1, 1, Settings(seed=11, methods=("b1-static", "rhao-mm"), ocp=OCPChoice.RELAXED,
                                      information="nominal", ocp_time_limit=7.5, ocp_max_iter=21, bound=False,
                                      ocp_starts=3, ocp_gap_tol=0.25))
    assert t.settings.methods == ("b1-static", "rhao-mm") and t.settings.ocp.modes == (Mode.RELAXED,)
    assert Settings(**parse([]).of(Settings)) == Settings()


def test_the_fingerprint_covers_every_result_field_but_not_the_resumable_ones():
    base = Task(SC1, 0, Settings(seed=1, methods=("rhao",), ocp="fixed", ocp_time_limit=5.0, ocp_max_iter=9,
                                 ocp_starts=2, ocp_gap_tol=0.1))
    changed = {"seed": 2, "methods": ("rhao", "b1-static"), "ocp": "both", "information": "nominal",
               "ocp_time_limit": 6.0, "ocp_max_iter": 10, "bound": False, "ocp_starts": 3, "ocp_gap_tol": 0.2,
               "replicas": 2}
    assert set(changed) | set(resumable()) >= {f.name for f in dataclasses.fields(Settings)}
    prints = {task_fingerprint(Task(SC1, 0, base.settings.replace(**{k: v}))) for k, v in changed.items()}
    prints |= {task_fingerprint(Task(SC1.replace(horizon=2), 0, base.settings)),
               task_fingerprint(Task(SC1, 1, base.settings))}
    assert len(prints) == len(changed) + 2 and task_fingerprint(base) not in prints
    again = Task(SC1, 0, base.settings.replace(method_time_limit=1.0))          # --resume may change it
    assert task_fingerprint(again) == task_fingerprint(base)


def test_fault_is_one_line():
    assert _fault(ValueError("bad value")) == "error: ValueError: bad value"
    assert _fault(RuntimeError("two\n  lines\tand  tabs ")) == "error: RuntimeError: two lines and tabs"
    assert _fault(KeyError()) == "error: KeyError"
    assert _fault(ZeroDivisionError("  \n ")) == "error: ZeroDivisionError"
    long = _fault(OSError("x" * 500))
    assert long == "error: OSError: " + "x" * 200
    assert _fault(SystemExit(3)) == "error: SystemExit: called sys.exit(3)"


class FakeBound:
    value, status, certified, retried, correction, duality_gap, wall_time = 71.5, "AlmostSolved", True, False, 2e-5, \
        3e-6, 0.25


def test_bound_columns(monkeypatch):
    real = draw_realisation(SC1, 0, 0)
    got = _bound_columns(SC1, real)
    b = lower_bound(SC1, real)
    assert set(got) == {"lower_bound", "bound_status", "bound_correction", "bound_gap", "bound_time"}
    assert (got["lower_bound"], got["bound_status"]) == (b.value, f"certified ({b.status})") and got["bound_time"] > 0
    assert got["bound_gap"] == pytest.approx(b.duality_gap, abs=1e-9)
    assert got["bound_correction"] == pytest.approx(b.correction, abs=1e-9)
    seen = []
    monkeypatch.setattr(experiment, "lower_bound", lambda sc, r: seen.append((sc, r)) or FakeBound())
    assert _bound_columns(SC1, real) == {"lower_bound": 71.5, "bound_status": "certified (AlmostSolved)",
                                         "bound_correction": 2e-5, "bound_gap": 3e-6, "bound_time": 0.25}
    assert seen == [(SC1, real)]

    class Uncertified(FakeBound):
        certified, retried, value, status = False, True, math.nan, "MaxIterations"

    monkeypatch.setattr(experiment, "lower_bound", lambda sc, r: Uncertified())
    got = _bound_columns(SC1, real)
    assert got["bound_status"] == "not certified (MaxIterations, second solve)" and math.isnan(got["lower_bound"])

    def broken(sc, r):
        raise ArithmeticError("clarabel\nfell over")

    monkeypatch.setattr(experiment, "lower_bound", broken)
    got = _bound_columns(SC1, real)
    assert got["bound_status"] == "not certified (error: ArithmeticError: clarabel fell over)"
    assert math.isnan(got["lower_bound"]) and math.isnan(got["bound_gap"]) and 0 <= got["bound_time"] < 1
    assert math.isnan(got["bound_correction"])


class Scored:
    def __init__(self, mean_rho, feasible):
        self.mean_rho, self.feasible = mean_rho, feasible


def test_best_feasible_is_the_lowest_feasible_mean_rho_of_replica_0(monkeypatch):
    """From the scores of the run (plan, metrics) or error statuses; nothing is evaluated again."""
    monkeypatch.setattr(experiment, "evaluate", lambda *a: pytest.fail("evaluated again"))
    scored = {("a", 0): ("A", Scored(3.0, True)), ("b", 0): ("B", Scored(1.0, False)),
              ("c", 0): ("C", Scored(2.0, True)), ("c", 1): ("C1", Scored(0.5, True)),
              ("d", 0): ("D", Scored(2.5, True)), ("x", 0): "error: Boom"}
    assert _best_feasible(scored) == ["C"]
    tie = {("e", 0): ("E", Scored(2.0, True)), ("c", 0): ("C", Scored(2.0, True))}   # a tie: the first name in order
    assert _best_feasible(tie) == ["C"]
    assert _best_feasible({("b", 0): ("B", Scored(1.0, False)), ("x", 0): "error: Boom"}) == []
    assert _best_feasible({}) == []


def test_best_feasible_on_real_plans():
    real = draw_realisation(SC1, 0, 0)
    plans = {m: run_policy(SC1, real, make_policy(m, SC1)) for m in ("b1-static", "rhao", "b3-greedy")}
    scores = {m: evaluate(p, real.target_positions, SC1) for m, p in plans.items()}
    best = min((s.mean_rho, m) for m, s in scores.items() if s.feasible)[1]
    assert _best_feasible({(m, 0): (plans[m], scores[m]) for m in plans}) == [plans[best]]


def test_concat():
    empty = _concat([], ["a", "b"])
    assert list(empty.columns) == ["a", "b"] and len(empty) == 0
    df = _concat([pd.DataFrame({"a": [1, 2]}, index=[7, 8]), pd.DataFrame({"a": [3]}, index=[7])], ["a"])
    assert df["a"].tolist() == [1, 2, 3] and df.index.tolist() == [0, 1, 2]


# ---------------------------------------------------------------------------------------------
# run_tasks
# ---------------------------------------------------------------------------------------------


def fake_run_task(task):
    """Module level, so that a worker process can unpickle it; the result says which process computed it."""
    return RunResult(task.run, *(pd.DataFrame({"seed": [task.settings.seed], "pid": [os.getpid()]}) for _ in range(5)))


class Reversed(InProcess):
    """Finishes the tasks last to first."""

    def results(self, fn, tasks):
        yield from super().results(fn, tasks[::-1])


def test_run_tasks_returns_results_in_task_order(monkeypatch):
    monkeypatch.setattr(experiment, "run_task", fake_run_task)
    tasks = [Task(SC1, r, Settings(seed=5, methods=("rhao",))) for r in (2, 0, 1)]
    finished = []
    out = run_tasks(tasks, on_done=lambda res: finished.append(res.run))
    assert [r.run for r in out] == [2, 0, 1] and finished == [2, 0, 1]
    assert {r.runs["pid"].iloc[0] for r in out} == {os.getpid()}                # by default, in this process
    finished.clear()
    out = run_tasks(tasks, on_done=lambda res: finished.append(res.run), executor=Reversed())
    assert [r.run for r in out] == [2, 0, 1] and finished == [1, 0, 2]         # on_done in completion order
    assert all(r.runs["seed"].tolist() == [5] for r in out)
    assert run_tasks([]) == []
    out = run_tasks(tasks, jobs=2)                                              # two worker processes
    assert [r.run for r in out] == [2, 0, 1] and os.getpid() not in {r.runs["pid"].iloc[0] for r in out}
    one = run_tasks(tasks[:1], jobs=2)                                          # one task: no pool for it
    assert one[0].run == 2 and one[0].runs["pid"].iloc[0] == os.getpid()


# ---------------------------------------------------------------------------------------------
# run_task on one slot
# ---------------------------------------------------------------------------------------------


def expected_rows(task, name):
    real = draw_realisation(task.scenario, task.settings.seed, task.run)
    plan = run_policy(task.scenario, real, make_policy(name, task.scenario))
    return plan, evaluate(plan, real.target_positions, task.scenario)


def test_closed_loop_rows_recomputed_from_the_public_pieces():
    sc = SC1
    task = Task(sc, 1, Settings(seed=4, methods=("b3-greedy", "b1-static"), ocp="none", bound=False, replicas=1))
    t0 = time.perf_counter()
    res = run_task(task)
    elapsed = time.perf_counter() - t0
    assert res.run == 1
    assert res.runs["method"].tolist() == ["b3-greedy", "b1-static"] and (res.runs["run"] == 1).all()
    for name in task.settings.methods:
        plan, m = expected_rows(task, name)
        row = res.runs.set_index("method").loc[name]
        assert row["mean_rho"] == m.mean_rho and row["feasible"] == m.feasible and row["status"] == "ok"
        assert row["min_muav_battery"] == m.min_muav_battery
        slots = res.per_slot[res.per_slot["method"] == name]
        assert slots["rho"].tolist()[1:] == m.rho[1:].tolist()
        traj = res.trajectories[(res.trajectories["method"] == name) & (res.trajectories["kind"] == "muav")]
        assert np.array_equal(traj.sort_values(["index", "slot"])[["x", "y", "z"]].to_numpy(),
                              plan.muav.transpose(1, 0, 2).reshape(-1, 3))
    n, k = sc.fleet.n_muav, sc.fleet.n_cuav
    assert len(res.trajectories) == 2 * (sc.horizon + 1) * (1 + n + k)
    assert list(res.trajectories.columns) == TRAJECTORY_COLUMNS and list(res.per_slot.columns) == PER_SLOT_COLUMNS
    assert list(res.constraints.columns) == CONSTRAINT_COLUMNS
    rows = len(expected_rows(task, "b1-static")[1].constraint_table())
    assert res.constraints.groupby("method").size().to_dict() == {"b1-static": rows, "b3-greedy": rows}
    assert res.runs["lower_bound"].isna().all() and res.runs["bound_gap"].isna().all()
    assert (res.runs["bound_status"] == "not computed (--no-bound)").all()
    for frame in (res.trajectories, res.per_slot, res.constraints):
        assert (frame["run"] == 1).all()
    assert res.timing["method"].tolist() == ["b3-greedy", "b1-static"] and (res.timing["run"] == 1).all()
    assert ((res.timing["wall_time"] > 0) & (res.timing["wall_time"] <= elapsed)).all()


def test_the_bound_is_on_every_row_and_timed_last():
    task = Task(SC1, 0, Settings(methods=("b1-static", "rhao"), ocp="none", bound=True, replicas=1))
    res = run_task(task)
    b = lower_bound(SC1, draw_realisation(SC1, 0, 0))
    assert res.runs["lower_bound"].tolist() == [b.value, b.value]
    assert (res.runs["bound_status"] == f"certified ({b.status})").all()
    assert res.runs["bound_gap"].tolist() == pytest.approx([b.duality_gap] * 2, abs=1e-9)
    assert res.timing["method"].tolist() == ["b1-static", "rhao", "lower-bound"]
    assert (res.timing["wall_time"] > 0).all()                     # the bound's own time, not a NaN
    assert "bound_time" not in res.runs.columns
    assert res.runs["lower_bound"].iloc[0] <= res.runs["mean_rho"].min()


def test_the_reference_needs_rhao_but_shows_only_what_was_asked(monkeypatch):
    task = Task(SC1.replace(runs=1), 0,
                Settings(methods=("b1-static",), ocp="both", bound=False, ocp_starts=0, replicas=1))
    t0 = time.perf_counter()
    res = run_task(task)
    elapsed = time.perf_counter() - t0
    # the closed-loop rows, then the references in the order `solve_references` returns them
    assert res.runs["method"].tolist() == ["b1-static", "ocp-fixed", "ocp-relaxed", "ocp-rounded"]
    assert res.timing["method"].tolist() == ["b1-static", "ocp-fixed", "ocp-relaxed", "ocp-rounded"]
    assert set(res.per_slot["method"]) == set(res.trajectories["method"]) == set(res.runs["method"])
    # each its own wall time: the method's, each reference's solve time (`plan.info.wall_time`)
    assert ((res.timing["wall_time"] > 0) & (res.timing["wall_time"] <= elapsed)).all()
    fixed = Task(SC1, 0, Settings(methods=("b1-static", "rhao"), ocp="fixed", bound=False, ocp_starts=0, replicas=1))
    assert run_task(fixed).runs["method"].tolist() == ["b1-static", "rhao", "ocp-fixed"]


def test_what_the_reference_is_given(monkeypatch):
    seen = {}

    def fake_solve(sc, real, rhao_plan, modes, information, **kw):
        seen.update(sc=sc, real=real, rhao=rhao_plan, modes=modes, information=information, **kw)
        return Reference(())

    monkeypatch.setattr(experiment, "solve_references", fake_solve)
    monkeypatch.setattr(experiment, "lower_bound", lambda sc, r: FakeBound())
    task = Task(SC1, 1, Settings(methods=("b1-static",), ocp="relaxed", information="nominal", ocp_time_limit=3.5,
                                 ocp_max_iter=17, bound=True, ocp_starts=2, ocp_gap_tol=0.5, replicas=1))
    res = run_task(task)
    real = draw_realisation(SC1, 0, 1)
    rhao_plan, _ = expected_rows(task, "rhao")
    assert seen["sc"] == SC1 and np.array_equal(seen["real"].target_positions, real.target_positions)
    assert np.array_equal(seen["rhao"].muav, rhao_plan.muav)
    assert (seen["modes"], seen["information"], seen["starts"]) == (("relaxed",), "nominal", 2)
    assert seen["options"] == OCPOptions(max_wall_time=3.5, max_iter=17)
    assert seen["good_enough"] == pytest.approx(71.5 * 1.5, rel=1e-15)
    assert len(seen["schedule_starts"]) == 1 and res.runs["method"].tolist() == ["b1-static"]
    monkeypatch.setattr(experiment, "lower_bound", lambda sc, r: type("B", (FakeBound,), {"value": math.nan})())
    run_task(task)
    assert seen["good_enough"] == -math.inf                        # no certified bound: never good enough
    run_task(dataclasses.replace(task, settings=task.settings.replace(bound=False)))
    assert seen["good_enough"] == -math.inf


class Boom(Exception):
    pass


def test_a_method_that_raises_is_a_status_and_the_reference_shares_rhaos(monkeypatch):
    def failing(sc, real, policy, replica=0, **kw):
        if policy.name in ("rhao", "b3-greedy"):
            raise Boom(f"{policy.name}\nbroke")
        return run_policy(sc, real, policy)

    monkeypatch.setattr(experiment, "run_policy", failing)
    task = Task(SC1, 0, Settings(methods=("b3-greedy", "b1-static", "rhao"), ocp="both", bound=False, replicas=1))
    res = run_task(task)
    runs = res.runs.set_index("method")
    # the methods with plans, then the errors in the order they arose
    assert runs.index.tolist() == ["b1-static", "b3-greedy", "rhao", "ocp-relaxed", "ocp-fixed", "ocp-rounded"]
    assert runs.loc["b3-greedy", "status"] == "error: Boom: b3-greedy broke"
    assert runs.loc["rhao", "status"] == "error: Boom: rhao broke"
    for name in ("ocp-relaxed", "ocp-fixed", "ocp-rounded"):
        assert runs.loc[name, "status"] == "error: no RHAO plan to start from (error: Boom: rhao broke)"
    assert not runs.loc[["b3-greedy", "rhao", "ocp-fixed"], "feasible"].any()
    assert runs.loc["b1-static", "status"] == "ok" and runs.loc["b1-static", "feasible"]
    assert set(res.trajectories["method"]) == {"b1-static"}
    assert res.timing["method"].tolist() == ["b1-static", "b3-greedy", "rhao", "ocp-relaxed", "ocp-fixed",
                                             "ocp-rounded"]
    t = res.timing.set_index("method")["wall_time"]
    assert t[["b1-static", "b3-greedy", "rhao"]].notna().all() and t[["ocp-fixed", "ocp-rounded"]].isna().all()


def test_a_reference_that_raises_is_a_status_of_each_of_its_rows(monkeypatch):
    def broken(*a, **kw):
        raise MemoryError("no room")

    monkeypatch.setattr(experiment, "solve_references", broken)
    res = run_task(Task(SC1, 0, Settings(methods=("rhao",), ocp="both", bound=False, replicas=1)))
    runs = res.runs.set_index("method")
    assert runs.index.tolist() == ["rhao", "ocp-relaxed", "ocp-fixed", "ocp-rounded"]
    assert (runs.loc[["ocp-relaxed", "ocp-fixed", "ocp-rounded"], "status"] == "error: MemoryError: no room").all()
    t = res.timing.set_index("method")["wall_time"]
    assert ((t[["ocp-relaxed", "ocp-fixed", "ocp-rounded"]] >= 0) & (t[["ocp-relaxed", "ocp-fixed", "ocp-rounded"]]
                                                                      < 1)).all()


def test_an_evaluation_that_raises_is_a_status(monkeypatch):
    real_evaluate = experiment.evaluate
    calls = []

    def once_broken(plan, target, sc):
        calls.append(plan)
        if len(calls) == 1:
            raise FloatingPointError("bad plan")
        return real_evaluate(plan, target, sc)

    monkeypatch.setattr(experiment, "evaluate", once_broken)
    res = run_task(Task(SC1, 0, Settings(methods=("b1-static", "rhao"), ocp="none", bound=False, replicas=1)))
    runs = res.runs.set_index("method")
    assert runs.index.tolist() == ["b1-static", "rhao"]              # each in its place
    assert runs.loc["b1-static", "status"] == "error: FloatingPointError: bad plan"
    assert runs.loc["rhao", "status"] == "ok" and set(res.per_slot["method"]) == {"rhao"}


def test_run_task_silences_numpy(monkeypatch, tmp_path):
    seen = tmp_path / "seen"                                      # the policy flies in a child process

    def probe(sc, real, policy, replica=0, **kw):
        with open(seen, "a") as f:
            f.write(f"{policy}\n")
        np.float64(1.0) / np.float64(0.0)                        # would warn
        warnings.warn("runtime", RuntimeWarning, stacklevel=1)    # silenced too
        return run_policy(sc, real, policy)

    monkeypatch.setattr(experiment, "run_policy", probe)
    with warnings.catch_warnings(), np.errstate(all="raise"):        # whatever the caller's settings
        warnings.simplefilter("error")
        a = run_task(Task(SC1, 0, Settings(methods=("b1-static",), ocp="none", bound=False, replicas=1)))
        b = run_task(Task(SC1, 0, Settings(methods=("b1-static",), ocp="none", bound=False, replicas=1)))
    assert len(seen.read_text().split("\n")) == 3
    assert a.runs["status"].tolist() == b.runs["status"].tolist() == ["ok"]


def test_run_task_silences_only_runtime_warnings(monkeypatch):
    def probe(sc, real, policy, replica=0, **kw):
        warnings.warn("numpy said so", RuntimeWarning, stacklevel=1)
        warnings.warn("a policy's own warning", UserWarning, stacklevel=1)
        return run_policy(sc, real, policy)

    monkeypatch.setattr(experiment, "run_policy", probe)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_task(Task(SC1, 0, Settings(methods=("b1-static",), ocp="none", bound=False, replicas=1)))
    assert [(w.category, str(w.message)) for w in caught] == [(UserWarning, "a policy's own warning")]
    assert res.runs["status"].tolist() == ["ok"]


def test_run_rows_are_scored_against_the_scenario(monkeypatch):
    """`run_row` gets the scenario, so a charge below zero counts as depletion only beyond C2's tolerance."""
    seen = []
    real = experiment.run_row
    monkeypatch.setattr(experiment, "run_row", lambda *a: seen.append(a[4]) or real(*a))
    run_task(Task(SC1, 0, Settings(methods=("b1-static", "rhao"), ocp="none", bound=False, replicas=1)))
    assert seen == [SC1, SC1]


def test_a_module_class_method_keeps_its_spec_and_shows_its_name(tmp_path, monkeypatch):
    (tmp_path / "exp_policy_for_test.py").write_text(
        "from rhao.baselines import B1Static\n\nclass Mine(B1Static):\n    name = 'mine-exp-test'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    settings = Settings(methods=("exp_policy_for_test:Mine", "b1-static"), ocp="none", bound=False, replicas=1)
    res = run_task(Task(SC1, 0, settings))
    assert res.runs["method"].tolist() == ["mine-exp-test", "b1-static"]
    assert res.runs["mean_rho"].iloc[0] == res.runs["mean_rho"].iloc[1]       # the same rule as B1


def test_a_run_where_every_method_fails_has_empty_tables_with_their_columns(monkeypatch):
    def failing(sc, real, policy, replica=0, **kw):
        raise Boom("no")

    monkeypatch.setattr(experiment, "run_policy", failing)
    res = run_task(Task(SC1, 3, Settings(methods=("b1-static", "rhao"), ocp="none", bound=False, replicas=1)))
    assert res.runs["status"].tolist() == ["error: Boom: no"] * 2 and res.runs["run"].tolist() == [3, 3]
    for frame, columns in ((res.trajectories, TRAJECTORY_COLUMNS), (res.per_slot, PER_SLOT_COLUMNS),
                           (res.constraints, CONSTRAINT_COLUMNS)):
        assert len(frame) == 0 and list(frame.columns) == columns
