"""The pieces of the whole-horizon reference (`ocp.reference`) that need no NLP: the pursuit plan and its
ring-radius search, the diverse formations, the CUAVs' rendezvous, the rounding of a relaxed admission,
`best_of`'s ranking rule on scripted solutions, and `needs_wpt` against a hand computation."""

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from ocp import Scenario, evaluate, model, static_plan
from ocp import reference as ref
from ocp.plan import SolveInfo
from ocp.whole_horizon import OCPSolution

SC1 = Scenario().replace(horizon=10, **{"fleet.n_muav": 1, "fleet.n_cuav": 1})


def _still_target(sc, xy, horizon):
    """A target hovering at `xy` (its altitude kept), T + 1 rows."""
    return np.tile([xy[0], xy[1], sc.target.initial_position[2]], (horizon + 1, 1))


# ---------------------------------------------------------------------------------------------
# pursuit_plan
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("tau", [1.0, 2.0])
def test_pursuit_closes_in_at_full_speed_then_holds_the_ring(tau):
    """One MUAV 200 m east of a still target, ring radius 50 m: v_max tau per slot due west, then on the ring
    (150 m from the start) for good; delta = delta* every slot; the CUAV hovers, no WPT."""
    SC1 = globals()["SC1"].replace(tau=tau)
    q0 = SC1.muav_initial[0]
    path = _still_target(SC1, q0[:2] - [200.0, 0.0], 10)
    plan = ref.pursuit_plan(SC1, path, 10, radius=50.0, method="chase")
    assert plan.method == "chase" and plan.horizon == 10
    step = SC1.fleet.v_max_muav * tau                                         # 25 or 50 m
    expect_x = q0[0] - np.minimum(step * np.arange(11), 150.0)
    np.testing.assert_allclose(plan.muav[:, 0, 0], expect_x, atol=1e-9)
    np.testing.assert_allclose(plan.muav[:, 0, 1], q0[1], atol=1e-9)
    assert np.all(plan.muav[:, 0, 2] == SC1.fleet.altitude)
    assert np.all(np.isnan(plan.delta[0]))
    for t in range(1, 11):
        assert plan.delta[t, 0] == pytest.approx(float(model.delta_opt(plan.muav[t, 0], SC1.radio)), abs=0)
    np.testing.assert_array_equal(plan.cuav, np.repeat(SC1.cuav_initial[None], 11, axis=0))
    assert not plan.admission.any() and not plan.wpt_power.any()


def test_pursuit_keeps_each_muavs_bearing_and_follows_a_moving_target():
    """Three MUAVs, a target moving 10 m per slot (slower than v_max): after the approach every MUAV sits at
    the target + radius times its own initial bearing, exactly."""
    sc = Scenario().replace(horizon=20)
    xi0 = np.array(sc.target.initial_position, float)
    path = xi0 + np.outer(np.arange(21), [10.0, 0.0, 0.0])
    plan = ref.pursuit_plan(sc, path, 20, radius=60.0)
    assert plan.method == "pursuit"
    rel = sc.muav_initial[:, :2] - xi0[:2]
    bearing = rel / np.linalg.norm(rel, axis=1)[:, None]
    np.testing.assert_allclose(plan.muav[20, :, :2], path[20, :2] + 60.0 * bearing, atol=1e-9)
    steps = np.linalg.norm(np.diff(plan.muav[:, :, :2], axis=0), axis=-1)
    assert steps.max() <= sc.fleet.v_max_muav * sc.tau * (1 + 1e-12)
    assert steps[0].min() == pytest.approx(sc.fleet.v_max_muav * sc.tau)    # the approach is at full speed


@pytest.mark.parametrize("n_muav, r_min", [(1, 10.0), (2, 10.0), (3, 20.0 / (2 * np.sin(np.pi / 3))),
                                           (4, 20.0 / (2 * np.sin(np.pi / 4)))])
def test_the_ring_radius_search_spans_the_closest_safe_ring_to_the_farthest_start(monkeypatch, n_muav, r_min):
    """Without a radius: a bounded search from d_safe / (2 sin(gap / 2)) (neighbouring bearings d_safe apart;
    one MUAV: half a turn) to the largest initial distance, and the plan is the pursuit at the radius found,
    no worse than the search's two ends."""
    sc = Scenario().replace(horizon=4, **{"fleet.n_muav": n_muav})
    path = _still_target(sc, sc.target.initial_position[:2], 4)
    seen = []
    real = ref.minimize_scalar

    def spy(fun, bounds, method, options):
        res = real(fun, bounds=bounds, method=method, options=options)
        seen.append((bounds, float(res.x)))
        return res

    monkeypatch.setattr(ref, "minimize_scalar", spy)
    plan = ref.pursuit_plan(sc, path, 4)
    ((lo, hi), radius), = seen
    assert lo == pytest.approx(r_min, rel=1e-12)
    assert hi == pytest.approx(np.linalg.norm(sc.muav_initial[:, :2] - path[0, :2], axis=1).max(), rel=1e-12)
    assert hi == pytest.approx(sc.fleet.formation_radius)
    fixed = ref.pursuit_plan(sc, path, 4, radius=radius)
    np.testing.assert_array_equal(plan.muav, fixed.muav)
    rho = evaluate(plan, path, sc).mean_rho
    for end in (lo, hi):
        assert rho <= evaluate(ref.pursuit_plan(sc, path, 4, radius=end), path, sc).mean_rho + 1e-9


# ---------------------------------------------------------------------------------------------
# diverse_starts
# ---------------------------------------------------------------------------------------------

def _angle(a):
    return np.angle(np.exp(1j * np.asarray(a)))


@pytest.mark.parametrize("n_muav", [2, 3])
def test_diverse_starts_lay_bearings_out_in_the_documented_sequence(monkeypatch, n_muav):
    """Start k: bearings spread over 360, 180, 120 deg, rotated by 0, 1/2, 1/4, 3/4 of the spacing from MUAV 0's
    bearing, then again at 1/24 of the spacing; each MUAV on the bearing an assignment of least total angular
    distance gives it (brute force over the permutations; any of tied ones)."""
    sc = Scenario().replace(horizon=3, **{"fleet.n_muav": n_muav})
    path = _still_target(sc, sc.target.initial_position[:2] + np.array([15.0, -5.0]), 3)
    calls = []
    monkeypatch.setattr(ref, "_pursuit_with_bearings",
                        lambda sc_, path_, T, bearing, method, radius=None: calls.append((T, bearing, method))
                        or method)
    out = ref.diverse_starts(sc, path, 3, 14)
    assert out == [f"start-{k}" for k in range(14)]
    rel = sc.muav_initial[:, :2] - path[0, :2]
    own = np.arctan2(rel[:, 1], rel[:, 0])
    spreads = [2 * np.pi, np.pi, 2 * np.pi / 3]
    rotations = [0.0, 0.5, 0.25, 0.75]
    for k, (T, bearing, method) in enumerate(calls):
        assert T == 3 and method == f"start-{k}"
        spread, rot = spreads[k % 3], rotations[(k % 12) // 3]
        step = spread / n_muav
        offset = rot * step + (step / 24 if k >= 12 else 0.0)
        pattern = own[0] + offset + step * np.arange(n_muav)
        np.testing.assert_allclose(np.linalg.norm(bearing, axis=1), 1.0, rtol=1e-12)
        got = np.arctan2(bearing[:, 1], bearing[:, 0])

        def cost(perm, pattern=pattern):
            return sum(abs(_angle(own[n] - pattern[perm[n]])) for n in range(n_muav))

        # the assignment is one of least total angular distance (ties, equal to 1e-9 rad, are all accepted)
        chosen = [int(np.argmin(np.abs(_angle(g - pattern)))) for g in got]
        assert sorted(chosen) == list(range(n_muav))
        np.testing.assert_allclose(_angle(got - pattern[chosen]), 0.0, atol=1e-12)
        best = min(cost(perm) for perm in itertools.permutations(range(n_muav)))
        assert cost(chosen) <= best + 1e-9
    assert ref.diverse_starts(sc, path, 3, 0) == []


@pytest.mark.parametrize("n_muav", [2, 3, 4])
def test_tied_assignments_of_the_diverse_starts_do_not_depend_on_the_last_bit(monkeypatch, n_muav):
    """The target path moved by one ulp (as another CPU's arithmetic would move it) gives the same bearings:
    the N = 3 patterns hold exact ties, which are broken on costs in whole nanoradians."""
    sc = Scenario().replace(horizon=3, **{"fleet.n_muav": n_muav})
    path = _still_target(sc, sc.target.initial_position[:2] + np.array([15.0, -5.0]), 3)
    monkeypatch.setattr(ref, "_pursuit_with_bearings",
                        lambda sc_, path_, T, bearing, method, radius=None: bearing)
    base = ref.diverse_starts(sc, path, 3, 14)
    for direction in (np.inf, -np.inf):
        moved = ref.diverse_starts(sc, np.nextafter(path, direction), 3, 14)
        for a, b in zip(base, moved, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# rendezvous_plan
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("tau", [1.0, 2.0])
def test_rendezvous_flies_each_cuav_to_its_next_partner_then_hovers(tau):
    """CUAV 0 is admitted to MUAV 0 in slot 4 only: it flies at v_max^c straight at MUAV 0's slot-4 position,
    arrives there and hovers after; CUAV 1 has no admission and hovers at its start."""
    sc = Scenario().replace(horizon=8, tau=tau, **{"fleet.n_muav": 1, "fleet.n_cuav": 2})
    plan = static_plan(sc, 8)
    plan.muav[1:, 0, 0] += np.arange(1, 9) * 5.0                          # MUAV 0 drifts east 5 m per slot
    admission = np.zeros((9, 1, 2))
    power = np.zeros((9, 1, 2))
    admission[4, 0, 0], power[4, 0, 0] = 1.0, 321.0
    out = ref.rendezvous_plan(plan, admission, power, sc, method="meet")
    assert out.method == "meet"
    np.testing.assert_array_equal(out.muav, plan.muav)
    np.testing.assert_array_equal(out.delta, plan.delta)
    np.testing.assert_array_equal(out.admission, admission)
    np.testing.assert_array_equal(out.wpt_power, power)
    admission[4, 0, 0] = 0.0                                               # copies, not views
    assert out.admission[4, 0, 0] == 1.0
    goal = plan.muav[4, 0, :2]
    u0 = sc.cuav_initial[0, :2]
    dist = np.linalg.norm(goal - u0)
    step = sc.fleet.v_max_cuav * sc.tau
    assert dist > 3 * step                                                # it cannot arrive within 3 slots
    for t in range(9):
        travelled = min(step * min(t, 4), dist) if t <= 4 else min(step * 4, dist)
        np.testing.assert_allclose(out.cuav[t, 0, :2], u0 + travelled * (goal - u0) / dist, atol=1e-9)
    np.testing.assert_array_equal(out.cuav[:, 1], np.repeat(sc.cuav_initial[None, 1], 9, axis=0))
    assert np.all(out.cuav[:, :, 2] == sc.fleet.altitude)
    np.testing.assert_array_equal(plan.cuav, np.repeat(sc.cuav_initial[None], 9, axis=0))   # input untouched


def test_rendezvous_arrives_when_the_partner_is_within_reach():
    """A partner nearer than one step is reached in that step, and the CUAV waits there."""
    sc = Scenario().replace(horizon=3, **{"fleet.n_muav": 1, "fleet.n_cuav": 1})
    plan = static_plan(sc, 3)
    plan.muav[:, 0, :2] = sc.cuav_initial[0, :2] + [12.0, 5.0]           # 13 m from the CUAV
    admission = np.zeros((4, 1, 1))
    admission[2:, 0, 0] = 1.0
    out = ref.rendezvous_plan(plan, admission, 100.0 * admission, sc)
    assert out.method == "rendezvous"
    np.testing.assert_allclose(out.cuav[1:, 0, :2], np.repeat(plan.muav[None, 2, 0, :2], 3, axis=0), atol=1e-12)


# ---------------------------------------------------------------------------------------------
# round_admission
# ---------------------------------------------------------------------------------------------

def _relaxed(sc, admission, power):
    plan = static_plan(sc, len(admission) - 1)
    plan.admission, plan.wpt_power = np.array(admission, float), np.array(power, float)
    return plan


def test_rounding_maximises_the_total_admission_not_greedily():
    """a = [[0.9, 0.8], [0.7, 0.1]]: the largest entry first would keep (0,0) and (1,1) (total 1.0); the
    matching keeps (0,1) and (1,0) (total 1.5), with the powers that keep their flows a p."""
    sc = Scenario().replace(horizon=1, **{"fleet.n_muav": 2, "fleet.n_cuav": 2})
    a = np.zeros((2, 2, 2))
    a[1] = [[0.9, 0.8], [0.7, 0.1]]
    p = np.zeros((2, 2, 2))
    p[1] = 400.0
    admission, power = ref.round_admission(_relaxed(sc, a, p), sc)
    np.testing.assert_array_equal(admission[1], [[0.0, 1.0], [1.0, 0.0]])
    np.testing.assert_allclose(power[1], [[0.0, 0.8 * 400.0], [0.7 * 400.0, 0.0]], rtol=1e-15)
    assert not admission[0].any() and not power[0].any()


def test_rounding_drops_pairs_below_the_power_fraction_and_caps_the_power():
    """Flow a p below 1 % of P^max is dropped however large a is (exactly 1 % is kept); a kept pair's power is
    its flow, capped at P^max."""
    sc = Scenario().replace(horizon=3, **{"fleet.n_muav": 1, "fleet.n_cuav": 1})
    p_max = sc.energy.p_wpt_max
    a = np.array([0.0, 1.0, 0.5, 1.0]).reshape(4, 1, 1)
    p = np.array([0.0, 0.01 * p_max * (1 - 1e-9), 0.02 * p_max, 1.5 * p_max]).reshape(4, 1, 1)
    admission, power = ref.round_admission(_relaxed(sc, a, p), sc)
    np.testing.assert_array_equal(admission.ravel(), [0.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(power.ravel(), [0.0, 0.0, 0.01 * p_max, p_max], rtol=1e-15)
    a_edge, p_edge = a.copy(), p.copy()
    p_edge[1] = 0.01 * p_max                                                # exactly the threshold: kept
    admission, _ = ref.round_admission(_relaxed(sc, a_edge, p_edge), sc)
    assert admission[1, 0, 0] == 1.0
    admission, _ = ref.round_admission(_relaxed(sc, a, p), sc, min_power_fraction=0.05)
    np.testing.assert_array_equal(admission.ravel(), [0.0, 0.0, 0.0, 1.0])


# ---------------------------------------------------------------------------------------------
# best_of, on scripted solutions
# ---------------------------------------------------------------------------------------------

SC2 = Scenario().replace(horizon=4, **{"fleet.n_muav": 2, "fleet.n_cuav": 1})
T2 = 4


def _solution(plan, truth, sc=SC2, status="Solve_Succeeded", iterations=7, wall=0.5):
    plan.info = SolveInfo(status=status, iterations=iterations, wall_time=wall)
    return OCPSolution(plan=plan, metrics=evaluate(plan, truth, sc), objective=np.nan, success=True,
                       max_fractional=0.0, n_fractional=0)


def _fake_ocp(solutions, mode="fixed", sc=SC2):
    calls, queue = [], list(solutions)

    def solve(start, truth, fim_path, admission, method):
        calls.append((start.method, admission, method))
        return queue.pop(0)

    return SimpleNamespace(sc=sc, horizon=T2, mode=mode, solve=solve), calls


def _ring(truth, radius, name):
    return ref.pursuit_plan(SC2, truth, T2, radius=radius, method=name)


def _too_fast(truth, excess, name):
    """The static plan with MUAV 0 jumping `excess` beyond its C6a step in slot 1."""
    plan = static_plan(SC2, T2, name)
    plan.muav[1:, 0, 0] += SC2.fleet.v_max_muav * SC2.tau * (1 + excess)
    plan.delta[1:] = [[float(model.delta_opt(q, SC2.radio)) for q in row] for row in plan.muav[1:]]
    return plan


@pytest.fixture(scope="module")
def truth2():
    xi0 = np.array(SC2.target.initial_position, float)
    return xi0 + np.outer(np.arange(T2 + 1), [6.0, 3.0, 0.0])


def test_best_of_ranks_feasible_solutions_by_mean_rho_on_the_nlp_path(truth2):
    """Among feasible solutions the smallest mean rho on `fim_path` wins, even where the truth ranks them the
    other way; infeasible ones lose whatever their score; wall time and iterations are summed."""
    nominal = truth2 + np.outer(np.arange(T2 + 1), [0.0, -40.0, 0.0])    # an FIM path that drifts off
    cands = {r: _ring(truth2, r, f"r{r:g}") for r in (40.0, 80.0, 120.0, 150.0)}
    on_truth = {r: evaluate(p, truth2, SC2).mean_rho for r, p in cands.items()}
    on_path = {r: evaluate(p, nominal, SC2).mean_rho for r, p in cands.items()}
    # pick two candidates the two paths rank differently
    pair = next((a, b) for a, b in itertools.combinations(cands, 2)
                if (on_truth[a] < on_truth[b]) != (on_path[a] < on_path[b]))
    win = min(pair, key=on_path.get)
    bad = _too_fast(truth2, 0.5, "fast")
    sols = [_solution(bad, truth2, iterations=3, wall=0.25),
            *[_solution(cands[r], truth2, iterations=10 + i, wall=1.0) for i, r in enumerate(pair)]]
    assert not sols[0].feasible() and sols[1].feasible() and sols[2].feasible()
    starts = [static_plan(SC2, T2, f"s{k}") for k in range(3)]
    for s in starts:                                  # starts worse than every solve: none is kept
        s.muav[1:, :, 1] += 100.0
    ocp, calls = _fake_ocp(sols)
    best = ref.best_of(ocp, starts, truth2, nominal, admission=np.zeros((T2 + 1, 2, 1)), method="m")
    assert best.plan.method == f"r{win:g}"
    assert [c[0] for c in calls] == ["s0", "s1", "s2"] and all(c[2] == "m" for c in calls)
    assert best.plan.info.wall_time == 2.25 and best.plan.info.iterations == 3 + 10 + 11


def test_best_of_without_a_feasible_solution_takes_the_smallest_worst_violation(truth2):
    sols = [_solution(_too_fast(truth2, e, f"e{e:g}"), truth2) for e in (0.4, 0.1, 0.3)]
    assert [s.worst_violation()[1] for s in sols] == pytest.approx([0.4, 0.1, 0.3], rel=1e-6)
    starts = [_too_fast(truth2, 0.6, f"s{k}") for k in range(3)]
    ocp, _ = _fake_ocp(sols)
    best = ref.best_of(ocp, starts, truth2)
    assert best.plan.method == "e0.1"
    # a constraint left out of the test makes them feasible: then the mean rho decides
    ocp, _ = _fake_ocp([_solution(_too_fast(truth2, e, f"e{e:g}"), truth2) for e in (0.4, 0.1, 0.3)])
    best = ref.best_of(ocp, starts, truth2, ignore=("C6a",))
    rho = {e: evaluate(_too_fast(truth2, e, ""), truth2, SC2).mean_rho for e in (0.4, 0.1, 0.3)}
    assert best.plan.method == f"e{min(rho, key=rho.get):g}"


def test_best_of_keeps_a_start_clearly_better_than_every_solve(truth2):
    """A feasible start that keeps the schedule and beats the best solve by more than 1e-6 relative replaces
    it, scored like a solution; a start with another schedule (fixed mode) or only 1e-7 better does not."""
    good = _ring(truth2, 60.0, "good-start")
    worse = static_plan(SC2, T2, "solved")
    worse.muav[1:, :, 1] += 60.0
    assert evaluate(good, truth2, SC2).mean_rho < evaluate(worse, truth2, SC2).mean_rho * (1 - 1e-3)
    ocp, _ = _fake_ocp([_solution(worse, truth2, status="Solve_Succeeded", iterations=4, wall=2.0)] * 2)
    best = ref.best_of(ocp, [worse, good], truth2, method="ocp-x")
    assert best.plan.method == "ocp-x" and best.success is False
    np.testing.assert_array_equal(best.plan.muav, good.muav)
    assert best.plan.info.status == "warm start kept (better than every solve; best solve: Solve_Succeeded)"
    assert best.plan.info.wall_time == 4.0 and best.plan.info.iterations == 8
    assert best.metrics.mean_rho == evaluate(good, truth2, SC2).mean_rho
    assert best.objective == evaluate(good, truth2, SC2).mean_rho
    assert (best.max_fractional, best.n_fractional) == (0.0, 0)
    # the default name is the OCP's mode
    ocp, _ = _fake_ocp([_solution(worse, truth2)] * 2)
    assert ref.best_of(ocp, [worse, good], truth2).plan.method == "ocp-fixed"
    # fixed mode: a start whose schedule is not the one kept (the given one, else the first start's) is never
    # returned; row 0 does not count; relaxed mode compares every start
    schedule = np.zeros((T2 + 1, 2, 1))
    schedule[2, 0, 0] = 1.0
    ocp, _ = _fake_ocp([_solution(worse, truth2)] * 2)
    assert ref.best_of(ocp, [worse, good], truth2, admission=schedule).plan.method == "solved"
    first = static_plan(SC2, T2, "first")
    first.admission[3, 1, 0] = 1.0
    ocp, _ = _fake_ocp([_solution(worse, truth2)] * 2)
    assert ref.best_of(ocp, [first, good], truth2).plan.method == "solved"
    row0 = np.zeros((T2 + 1, 2, 1))
    row0[0] = 1.0
    ocp, _ = _fake_ocp([_solution(worse, truth2)] * 2)
    assert ref.best_of(ocp, [worse, good], truth2, admission=row0).plan.method == "ocp-fixed"
    ocp, _ = _fake_ocp([_solution(worse, truth2)] * 2)                   # a start of the kept schedule after one
    assert ref.best_of(ocp, [first, good], truth2, admission=row0).plan.method == "ocp-fixed"   # that is not
    ocp, _ = _fake_ocp([_solution(worse, truth2)] * 2, mode="relaxed")
    assert ref.best_of(ocp, [worse, good], truth2, admission=schedule).plan.method == "ocp-relaxed"
    # a start better by less than 1e-6 relative does not replace the solve
    ocp, _ = _fake_ocp([_solution(_ring(truth2, 60.0, "solved"), truth2)])
    near = _ring(truth2, 60.0, "near")
    assert ref.best_of(ocp, [near], truth2).plan.method == "solved"


def test_best_of_prefers_a_feasible_start_to_infeasible_solves(truth2):
    start = _ring(truth2, 100.0, "feasible-start")
    ocp, _ = _fake_ocp([_solution(_too_fast(truth2, 0.2, "bad"), truth2)])
    best = ref.best_of(ocp, [start], truth2)
    assert best.feasible() and best.plan.info.status.startswith("warm start kept")
    # an infeasible start never replaces anything
    ocp, _ = _fake_ocp([_solution(_too_fast(truth2, 0.2, "bad"), truth2)])
    assert ref.best_of(ocp, [_too_fast(truth2, 0.1, "s")], truth2).plan.method == "bad"


# ---------------------------------------------------------------------------------------------
# needs_wpt
# ---------------------------------------------------------------------------------------------

def _cheapest_power(sc):
    """min over a 1 mm/s grid of [0, v_max] of P_prop, refined by a golden-section-free local grid."""
    v = np.linspace(0.0, sc.fleet.v_max_muav, 25001)
    p = model.propulsion_power(v * v, sc.propulsion)
    k = int(np.argmin(p))
    fine = np.linspace(v[max(k - 1, 0)], v[min(k + 1, len(v) - 1)], 2001)
    return float(model.propulsion_power(fine * fine, sc.propulsion).min())


@pytest.mark.parametrize("changes", [{}, {"energy.muav_battery_init": 3000.0},
                                     {"fleet.v_max_muav": 5.0, "energy.muav_battery_init": 5000.0},
                                     {"fleet.v_max_muav": 0.0, "energy.muav_battery_init": 2000.0},
                                     {"radio.p_tx": 20.0, "energy.muav_battery_init": 4000.0}])
def test_needs_wpt_is_the_initial_charge_against_the_cheapest_flight(changes):
    """B_n[0] < T tau (min_v P_prop(v) + P_tx): the first horizon the charge cannot cover, with the minimum
    over a fine grid of speeds (the cheapest speed is inside (0, v_max), not hover, at the default v_max)."""
    sc = Scenario().replace(**changes)
    per_slot = sc.tau * (_cheapest_power(sc) + sc.radio.p_tx)
    last = int(np.floor(sc.energy.muav_battery_init / per_slot))             # slots the charge covers
    assert not ref.needs_wpt(sc, last) and ref.needs_wpt(sc, last + 1)
    assert not ref.needs_wpt(sc, 0)
    if not changes:
        hover = float(model.propulsion_power(0.0, sc.propulsion)) + sc.radio.p_tx
        assert int(np.floor(sc.energy.muav_battery_init / (sc.tau * hover))) < last   # hover is not the cheapest


def test_build_ocp_is_built_once_per_setting(monkeypatch):
    built = []
    monkeypatch.setattr(ref, "WholeHorizonOCP", lambda *args: built.append(args) or object())
    ref.build_ocp.cache_clear()
    try:
        a = ref.build_ocp(SC1, 3, "fixed")
        assert ref.build_ocp(SC1, 3, "fixed") is a
        assert ref.build_ocp(SC1, 3, "relaxed") is not a
        assert built == [(SC1, 3, "fixed", None), (SC1, 3, "relaxed", None)]
    finally:
        ref.build_ocp.cache_clear()


# ---------------------------------------------------------------------------------------------
# solve_references on a tiny instance: which solves it makes, from which starts, and what it charges
# ---------------------------------------------------------------------------------------------

SCR = Scenario().replace(horizon=2, **{"fleet.n_muav": 1, "fleet.n_cuav": 1})


@pytest.fixture
def solves(monkeypatch):
    """Record every `WholeHorizonOCP.solve` (mode, start, arguments, result); NLPs built afresh."""
    from ocp.whole_horizon import WholeHorizonOCP

    calls = []
    real = WholeHorizonOCP.solve

    def spy(self, start, truth, fim_path=None, admission=None, method=None, **kw):
        sol = real(self, start, truth, fim_path, admission, method, **kw)
        calls.append(SimpleNamespace(mode=self.mode, start=start, truth=np.array(truth), fim_path=fim_path,
                                     admission=None if admission is None else np.array(admission), method=method,
                                     sol=sol, iterations=sol.plan.info.iterations, wall=sol.plan.info.wall_time))
        return sol

    monkeypatch.setattr(WholeHorizonOCP, "solve", spy)
    ref.build_ocp.cache_clear()
    yield calls
    ref.build_ocp.cache_clear()


def _rhao_like(sc, real, T):
    plan = ref.pursuit_plan(sc, real.target_positions, T, radius=sc.fleet.formation_radius, method="rhao")
    return plan


@pytest.mark.parametrize("information", ["clairvoyant", "nominal"])
def test_solve_references_makes_the_documented_solves_and_charges_them(solves, information):
    from ocp import draw_realisation
    from ocp.transcription import target_path

    T = 2
    real = draw_realisation(SCR, 0, 0)
    truth = real.target_positions[: T + 1]
    path = target_path(SCR, real, information, T)
    rhao = _rhao_like(SCR, real, T)
    before = (rhao.info, rhao.muav.copy(), rhao.admission.copy())
    result = ref.solve_references(SCR, real, rhao, information=information, starts=2)
    refs = result.plans
    assert list(refs) == ["ocp-fixed", "ocp-relaxed", "ocp-rounded"]
    assert all(p.method == k for k, p in refs.items())
    assert rhao.info is before[0] and rhao.info.iterations == 0                  # nothing given is changed
    np.testing.assert_array_equal(rhao.muav, before[1])
    np.testing.assert_array_equal(rhao.admission, before[2])
    assert [c.mode for c in solves] == ["fixed"] * 3 + ["fixed"] * 2 + ["relaxed", "fixed"]
    for c in solves:
        np.testing.assert_array_equal(c.truth, truth)
        np.testing.assert_array_equal(c.fim_path, path)
    # the base: the pursuit plan and the diverse formations on the FIM path, without WPT
    bases = solves[:3]
    assert [c.start.method for c in bases] == ["pursuit", "start-0", "start-1"]
    assert all(c.method == "ocp-base" and not c.admission.any() for c in bases)
    np.testing.assert_array_equal(bases[0].start.muav, ref.pursuit_plan(SCR, path, T).muav)
    feasible = [c.sol for c in bases if c.sol.feasible()]
    assert feasible
    base = min(feasible, key=lambda s: evaluate(s.plan, path, SCR).mean_rho)
    optima = tuple(c.sol.metrics.mean_rho if c.sol.feasible() else np.nan for c in bases)
    assert result.base_optima == optima and all(p.info.local_optima == optima for p in refs.values())
    # every candidate says where it came from, and is scored on the true path
    cand = {c.name: c for c in result.candidates}
    assert not cand["ocp-fixed"].rounded and not cand["ocp-relaxed"].rounded
    assert len({c.admission for c in result.candidates}) == 3 and all(c.start for c in result.candidates)
    for c in result.candidates:
        m = evaluate(c.plan, real.target_positions, SCR)
        assert (c.feasible, c.mean_rho) == (bool(m.feasible), m.mean_rho)
    feasible = [c for c in result.candidates if c.feasible]
    assert result.best is (min(feasible, key=lambda c: c.mean_rho) if feasible else None)
    # ocp-fixed: best of the base re-routed to RHAO's schedule, and RHAO's plan, with RHAO's admission
    fixed = solves[3:5]
    assert [c.start.method for c in fixed] == ["rendezvous", "rhao"] and all(c.method == "ocp-fixed" for c in fixed)
    assert all(np.array_equal(c.admission, rhao.admission) for c in fixed)
    np.testing.assert_array_equal(fixed[0].start.muav, base.plan.muav)
    np.testing.assert_array_equal(refs["ocp-fixed"].admission, rhao.admission)
    spent = sum(c.iterations for c in bases)
    spent_wall = sum(c.wall for c in bases)
    assert refs["ocp-fixed"].info.iterations == spent + sum(c.iterations for c in fixed)
    assert refs["ocp-fixed"].info.wall_time == pytest.approx(spent_wall + sum(c.wall for c in fixed), rel=1e-12)
    # ocp-relaxed from the base; ocp-rounded re-solved from its rounding, charged for both
    relaxed, rounded = solves[5], solves[6]
    np.testing.assert_array_equal(relaxed.start.muav, base.plan.muav)
    assert relaxed.method == "ocp-relaxed" and relaxed.admission is None
    assert rounded.start.method == "rounded-start" and rounded.method == "ocp-rounded"
    want_a, want_p = ref.round_admission(relaxed.sol.plan, SCR)
    np.testing.assert_array_equal(rounded.start.admission, want_a)
    np.testing.assert_array_equal(rounded.start.wpt_power, want_p)
    assert refs["ocp-relaxed"].info.iterations == spent + relaxed.iterations
    assert refs["ocp-rounded"].info.iterations == spent + relaxed.iterations + rounded.iterations
    assert refs["ocp-rounded"].info.wall_time == pytest.approx(spent_wall + relaxed.wall + rounded.wall, rel=1e-12)
    # the rounded reference is the better of the rounded re-solve and the base solve, on the FIM path
    cands = [s for s in (rounded.sol, base) if s.feasible()]
    best = min(evaluate(s.plan, path, SCR).mean_rho for s in cands)
    assert evaluate(refs["ocp-rounded"], path, SCR).mean_rho == best
    rounded_cand = cand["ocp-rounded"]
    if rounded_cand.rounded:
        np.testing.assert_array_equal(rounded_cand.plan.admission, want_a)
    else:                                   # the base won: its own plan, with its own schedule
        np.testing.assert_array_equal(rounded_cand.plan.muav, base.plan.muav)
        np.testing.assert_array_equal(rounded_cand.plan.admission, base.plan.admission)


def test_solve_references_in_one_mode_only(solves):
    from ocp import draw_realisation

    real = draw_realisation(SCR, 0, 1)
    refs = ref.solve_references(SCR, real, _rhao_like(SCR, real, 2), modes=("fixed",), starts=0).plans
    assert set(refs) == {"ocp-fixed"} and [c.mode for c in solves] == ["fixed"] * 3
    refs = ref.solve_references(SCR, real, _rhao_like(SCR, real, 2), modes=("relaxed",), starts=0).plans
    assert set(refs) == {"ocp-relaxed", "ocp-rounded"}
    assert [c.mode for c in solves[3:]] == ["fixed", "relaxed", "fixed"]
    longer = SCR.replace(horizon=4)                                         # the horizon argument wins
    refs = ref.solve_references(longer, draw_realisation(longer, 0, 1), _rhao_like(SCR, real, 2), modes=("fixed",),
                                starts=0, horizon=2).plans
    assert refs["ocp-fixed"].horizon == 2


def test_where_wpt_is_needed_the_base_takes_the_first_schedule_start(solves):
    """No MUAV can fly T slots on its charge: the pursuit and diverse starts take the first schedule start's
    schedule, with CUAVs re-routed to it; with no schedule start there is no base solve at all."""
    from ocp import draw_realisation
    from ocp.transcription import target_path

    q0 = Scenario().replace(**{"fleet.n_muav": 1}).muav_initial[0]
    sc = SCR.replace(**{"energy.muav_battery_init": 200.0, "fleet.cuav_initial_xy": [[q0[0] + 30, q0[1]]]})
    assert ref.needs_wpt(sc, 2)
    real = draw_realisation(sc, 0, 0)
    lead = static_plan(sc, 2, "lead")
    lead.admission[1:], lead.wpt_power[1:] = 1.0, 300.0
    refs = ref.solve_references(sc, real, lead, modes=("fixed",), schedule_starts=[lead], starts=1,
                                information="nominal").plans
    bases = solves[:3]
    assert [c.start.method for c in bases] == ["rendezvous", "lead", "rendezvous"]   # pursuit, schedule, formation
    nominal = target_path(sc, real, "nominal", 2)
    for c in solves:
        np.testing.assert_array_equal(c.fim_path, nominal)
        np.testing.assert_array_equal(c.truth, real.target_positions[:3])
    for c in bases:
        assert c.method == "ocp-base"
        np.testing.assert_array_equal(c.start.admission, lead.admission)
        np.testing.assert_array_equal(c.start.wpt_power, lead.wpt_power)
        assert c.admission is None
    assert len(refs["ocp-fixed"].info.local_optima) == 3
    solves.clear()
    refs = ref.solve_references(sc, real, lead, modes=("fixed",), starts=1).plans
    assert [c.start.method for c in solves] == ["rendezvous", "lead"]          # only ocp-fixed's two solves
    np.testing.assert_array_equal(solves[0].start.muav, ref.pursuit_plan(sc, real.target_positions[:3], 2).muav)
    assert refs["ocp-fixed"].info.local_optima == ()


def test_a_solve_exactly_at_good_enough_stops_the_multi_start(solves):
    """`good_enough` is inclusive: a base solve whose mean rho equals it ends the base's multi-start."""
    from ocp import draw_realisation

    real = draw_realisation(SCR, 0, 0)
    rhao = _rhao_like(SCR, real, 2)
    ref.solve_references(SCR, real, rhao, modes=("fixed",), starts=2)
    first_base, fixed = solves[0].sol, [c.sol.metrics.mean_rho for c in solves[3:]]
    assert first_base.feasible() and len(fixed) == 2
    at = first_base.metrics.mean_rho
    solves.clear()
    refs = ref.solve_references(SCR, real, rhao, modes=("fixed",), starts=2, good_enough=at)
    assert refs.base_optima == (at,)
    # the first base solve only, then ocp-fixed's starts: both, unless the first is at or below `at`
    assert len(solves) == 1 + (1 if fixed[0] <= at else 2)


def test_a_horizon_shorter_than_the_scenarios_builds_every_nlp_for_it(solves):
    from ocp import draw_realisation

    sc = SCR.replace(horizon=3)
    real = draw_realisation(sc, 0, 0)
    rhao = _rhao_like(sc, real, 2)
    refs = ref.solve_references(sc, real, rhao, starts=0, horizon=2).plans
    assert {c.mode for c in solves} == {"fixed", "relaxed"}
    assert all(p.horizon == 2 for p in refs.values())
