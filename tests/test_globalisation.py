"""The OCP's globalisation on scripted iterates: the acceptance rule, the best-iterate record and the trust
region's radius updates and stopping rules (`ocp.whole_horizon`), with Ipopt replaced by a script."""

from types import SimpleNamespace

import numpy as np
import pytest

from ocp.transcription import LENGTH, OCPOptions
from ocp.whole_horizon import Iterate, _BestIterate, trust_region

TOL = 1e-6


def _it(f, violation=0.0, x=(0.0, 0.0, 0.0, 0.0), success=False, iterations=5, status="Solve_Succeeded"):
    return Iterate(np.array(x, float), None, None, f, violation, status, success, iterations)


# --- the acceptance rule -----------------------------------------------------------------------------------

def test_a_feasible_iterate_beats_an_infeasible_one_whatever_its_objective():
    assert _it(100.0).better_than(_it(1.0, violation=1e-3), TOL)
    assert not _it(1.0, violation=1e-3).better_than(_it(100.0), TOL)


def test_between_feasible_iterates_the_objective_decides_with_the_margin():
    assert _it(9.0).better_than(_it(10.0), TOL)
    assert not _it(11.0).better_than(_it(10.0), TOL)
    assert _it(10.0).better_than(_it(10.0), TOL)                       # a tie counts as not worse
    # margin +1e-6: must improve by 1e-6 relative; margin -1e-6: a rise of 1e-6 relative is tolerated
    assert not _it(10.0 - 5e-6).better_than(_it(10.0), TOL, margin=1e-6)
    assert _it(10.0 - 2e-5).better_than(_it(10.0), TOL, margin=1e-6)
    assert _it(10.0 + 5e-6).better_than(_it(10.0), TOL, margin=-1e-6)
    assert not _it(10.0 + 2e-5).better_than(_it(10.0), TOL, margin=-1e-6)


def test_between_infeasible_iterates_the_smaller_residual_wins():
    assert _it(50.0, violation=1e-4).better_than(_it(1.0, violation=1e-2), TOL)
    assert not _it(1.0, violation=1e-2).better_than(_it(50.0, violation=1e-4), TOL)
    assert not _it(1.0, violation=1e-4).better_than(_it(1.0, violation=1e-4), TOL)
    assert _it(5.0, violation=TOL).better_than(_it(1.0, violation=2 * TOL), TOL)   # the tolerance is feasible


# --- the best-iterate record -------------------------------------------------------------------------------

def test_the_callback_keeps_the_lowest_feasible_iterate_and_stops_at_the_limit():
    cb = _BestIterate(2, 1, 0, TOL)
    lbx, ubx = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    cb.reset(lbx, ubx, np.array([0.0]), np.array([0.0]), max_iter=4)
    script = [  # x, f, g
        ([0.5, 0.5], 3.0, 0.0),        # 0: feasible
        ([0.2, 0.1], 1.0, 0.5),        # 1: lower, but g breaks 0 <= g <= 0
        ([0.9, 0.0], 2.0, 1e-7),       # 2: feasible within tol, lower than 0
        ([1.5, 0.0], 0.5, 0.0),        # 3: lower, but x outside its bounds
        ([0.0, 0.0], 2.5, 0.0),        # 4: feasible, higher than 2
    ]
    stops = []
    for x, f, g in script:
        stops.append(cb.eval([np.array(x), np.array([f]), np.array([g]), np.zeros(2), np.zeros(1), np.zeros(0)])[0])
    f, x, _, _, k = cb.best
    assert (f, k) == (2.0, 2) and x.tolist() == [0.9, 0.0]
    assert stops == [0, 0, 0, 0, 1]                                     # iteration 4 reaches max_iter = 4
    cb.reset(lbx, ubx, np.array([0.0]), np.array([0.0]))
    assert cb.best is None and cb.iteration == -1


# --- the trust region ---------------------------------------------------------------------------------------

def _fake(script, radius_m=LENGTH, max_iter=1000, start=None, max_wall_time=600.0):
    """What `trust_region` takes: a box solve that returns the scripted iterates in turn and records the box it
    was given, the start, the options and a trace; positions are x[0:3]."""
    start = start or _it(10.0, iterations=0, status="")
    boxes = []
    queue = list(script)

    def solve(current, box_lbx, box_ubx, deadline, budget):
        boxes.append((box_lbx[:3].copy(), box_ubx[:3].copy(), current.x[:3].copy(), budget))
        return queue.pop(0)

    fake = SimpleNamespace(solve=solve, start=start, trace=[],
                           options=OCPOptions(trust_radius=radius_m, max_iter=max_iter, max_wall_time=max_wall_time))
    return fake, boxes


def _run(fake):
    return trust_region(fake.solve, fake.start, np.full(4, -np.inf), np.full(4, np.inf), np.arange(3), fake.options,
                        fake.trace)


def test_a_rejected_solve_quarters_the_radius_and_a_touching_one_doubles_it():
    script = [_it(12.0, x=(0.3, 0, 0, 0)),                          # worse: rejected
              _it(9.0, x=(0.25, 0, 0, 0)),                          # better, at the box's edge (0.25): accepted
              _it(8.0, x=(0.35, 0, 0, 0), success=True)]            # better, inside the box, converged
    fake, boxes = _fake(script)
    out = _run(fake)
    assert [t["accepted"] for t in fake.trace] == [False, True, True]
    assert [t["radius_m"] for t in fake.trace] == pytest.approx([LENGTH, LENGTH / 4, LENGTH / 2])
    assert [t["touches"] for t in fake.trace] == [False, True, False]
    # the box of solve 2 is centred on the start again; that of solve 3 on the accepted iterate
    assert boxes[1][2].tolist() == [0, 0, 0] and boxes[1][1].tolist() == pytest.approx([0.25] * 3)
    assert boxes[2][2].tolist() == [0.25, 0, 0] and boxes[2][1].tolist() == pytest.approx([0.75, 0.5, 0.5])
    assert out.success and out.f == 8.0 and out.iterations == 15 and out.status == "Solve_Succeeded"


def test_a_converged_solve_that_touches_its_box_is_not_a_solution():
    script = [_it(9.0, x=(1.0, 0, 0, 0), success=True),             # converged on the box's edge: go on
              _it(8.9, x=(1.5, 0, 0, 0), success=True)]             # converged inside the doubled box
    fake, _ = _fake(script)
    out = _run(fake)
    assert [t["radius_m"] for t in fake.trace] == pytest.approx([LENGTH, 2 * LENGTH])
    assert out.success and out.f == 8.9


def test_from_an_infeasible_start_a_smaller_residual_is_accepted():
    start = _it(1.0, violation=1e-2, iterations=0, status="")
    script = [_it(5.0, violation=1e-3, x=(0.1, 0, 0, 0)),           # still infeasible, but less: accepted
              _it(7.0, violation=1e-1, x=(0.2, 0, 0, 0)),           # more infeasible: rejected
              _it(6.0, x=(0.1, 0.1, 0, 0), success=True)]           # feasible, converged inside
    fake, boxes = _fake(script, start=start)
    out = _run(fake)
    assert [t["accepted"] for t in fake.trace] == [True, False, True]
    assert out.success and out.violation == 0.0 and out.f == 6.0


def test_the_budget_and_the_stall_end_the_loop_with_their_status():
    worse = [_it(11.0, iterations=40) for _ in range(3)]
    fake, boxes = _fake(worse, max_iter=100)
    out = _run(fake)
    assert out.status == "Maximum_Iterations_Exceeded" and not out.success and out.f == 10.0
    assert [b[3] for b in boxes] == [100, 60, 20]                    # each solve gets what is left of the budget
    stall = [_it(11.0, iterations=1) for _ in range(10)]            # every solve rejected: 100 m / 4^k < 1 mm
    fake, _ = _fake(stall)
    out = _run(fake)
    assert out.status == "Trust_Region_Stalled (last solve: Solve_Succeeded)" and len(fake.trace) == 9
    same = [_it(10.0, iterations=1)]                                # accepted but did not move: stalled
    fake, _ = _fake(same)
    assert _run(fake).status.startswith("Trust_Region_Stalled")


def test_the_trace_records_every_solve():
    script = [_it(12.0, violation=1e-3, x=(0.3, 0, 0, 0), iterations=4, status="Infeasible_Problem_Detected"),
              _it(8.0, x=(0.2, 0, 0, 0), success=True, iterations=6)]
    fake, _ = _fake(script)
    _run(fake)
    assert fake.trace == [
        {"radius_m": pytest.approx(LENGTH), "status": "Infeasible_Problem_Detected", "iterations": 4,
         "objective": 12.0, "violation": 1e-3, "touches": False, "accepted": False},
        {"radius_m": pytest.approx(LENGTH / 4), "status": "Solve_Succeeded", "iterations": 6, "objective": 8.0,
         "violation": 0.0, "touches": False, "accepted": True}]


def test_the_wall_time_limit_ends_the_loop_with_its_status():
    fake, _ = _fake([_it(9.0, x=(1.0, 0, 0, 0), iterations=3)], max_wall_time=0.0)
    out = _run(fake)
    assert out.status == "Maximum_WallTime_Exceeded" and not out.success and out.f == 9.0 and out.iterations == 3


def test_the_callback_counts_the_tolerance_as_feasible_and_keeps_the_multipliers():
    cb = _BestIterate(2, 1, 0, TOL)
    cb.reset(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), np.array([0.0]), np.array([0.0]))
    lam_x, lam_g = np.array([0.25, -0.5]), np.array([3.0])
    cb.eval([np.array([0.1, 0.2]), np.array([4.0]), np.array([TOL]), lam_x, lam_g, np.zeros(0)])
    f, x, kept_x, kept_g, k = cb.best
    assert (f, k) == (4.0, 0) and x.tolist() == [0.1, 0.2]
    np.testing.assert_array_equal(kept_x, lam_x)
    np.testing.assert_array_equal(kept_g, lam_g)
    lam_x[0] = 9.0                                                       # copies, not views
    assert kept_x[0] == 0.25
