"""One slot of each baseline (B1-B4, b2-deflect) against its rule written out here: the positions, the split,
the admission pairs, B4's draws replayed from its seed, and one slot of WPT bookkeeping by hand."""

import itertools

import numpy as np
import pytest

from ocp import Scenario, model
from rhao import Observation, make_policy
from rhao.baselines import deflect, nearest_neighbour_pairs, toward
from rhao.blocks import assign_chargers

SC = Scenario()
F, Q, J0 = model.dynamics(SC)
H = SC.fleet.altitude


def _obs(muav, cuav, bm=None, bc=None, xi=(400.0, 300.0, 50.0), t=1):
    muav, cuav = np.asarray(muav, float), np.asarray(cuav, float)
    bm = np.full(len(muav), 12e3) if bm is None else np.asarray(bm, float)
    bc = np.full(len(cuav), 60e3) if bc is None else np.asarray(bc, float)
    return Observation(t, muav, cuav, bm, bc, np.array([*xi, 0, 0, 0]), model.predict_fim(J0, F, Q))


def _delta_by_hand(q):
    """eq. delta_opt: 1 - R_min / (B log2(1 + P beta0 / (d^2 sigma^2))), clipped to [0, 1]."""
    r = SC.radio
    d2 = np.sum((np.asarray(q) - np.asarray(r.bs_position)) ** 2, axis=1)
    cap = r.bandwidth * np.log2(1 + r.p_tx * r.beta0 / d2 / r.noise_power)
    return np.clip(1 - r.rate_min / cap, 0, 1)


def test_toward_moves_at_most_step_along_the_horizontal_bearing():
    start = np.array([10.0, 20.0, 100.0])
    np.testing.assert_allclose(toward(start, np.array([40.0, 60.0, 7.0]), 25.0), [25.0, 40.0, 100.0])   # 3-4-5
    np.testing.assert_allclose(toward(start, np.array([13.0, 24.0]), 25.0), [13.0, 24.0, 100.0])        # reaches it
    np.testing.assert_array_equal(toward(start, start[:2], 25.0), start)                                # already there
    np.testing.assert_allclose(toward(start, np.array([40.0, 60.0]), 0.0), start)


def test_nearest_neighbour_serves_the_most_critical_first():
    """MUAV 1 (1 kJ) picks first and takes CUAV 0, 40 m from it, leaving MUAV 0 (3 kJ) CUAV 1, 200 m away
    (240 m in all); MUAV 2 is above B_trig.  The Hungarian matching pairs them the other way (60 + 100 m)."""
    q = np.array([[0.0, 0, H], [100.0, 0, H], [500.0, 0, H]])
    u = np.array([[60.0, 0, H], [200.0, 0, H]])
    b = np.array([3e3, 1e3, 9e3])
    assert nearest_neighbour_pairs(q, u, b, 6e3) == [(1, 0), (0, 1)]
    assert sorted(assign_chargers(q, u, b, 6e3)) == [(0, 0), (1, 1)]
    # more candidates than CUAVs: the least charged ones get them; equal charges in index order
    q4 = np.array([[0.0, 0, H], [100.0, 0, H], [200.0, 0, H], [300.0, 0, H]])
    assert nearest_neighbour_pairs(q4, u, np.array([5e3, 2e3, 2e3, 4e3]), 6e3) == [(1, 0), (2, 1)]
    assert nearest_neighbour_pairs(q4, u, np.full(4, 6e3), 6e3) == []          # B_n < B_trig, strictly
    assert nearest_neighbour_pairs(q4, u[:0], np.zeros(4), 6e3) == []


@pytest.mark.parametrize("seed", range(6))
def test_nearest_neighbour_matches_its_rule_on_random_instances(seed):
    rng = np.random.default_rng(seed)
    N, M = int(rng.integers(1, 6)), int(rng.integers(0, 4))
    q, u = rng.uniform(0, 500, (N, 3)), rng.uniform(0, 500, (M, 3))
    b = rng.uniform(0, 12e3, N)
    free, want = list(range(M)), []
    for n in sorted(range(N), key=lambda n: b[n]):
        if b[n] < 6e3 and free:
            m = free[int(np.argmin([np.linalg.norm(q[n] - u[k]) for k in free]))]
            free.remove(m)
            want.append((n, m))
    assert nearest_neighbour_pairs(q, u, b, 6e3) == want


def test_b1_holds_its_positions_with_delta_star_and_nearest_neighbour_pairs():
    pol = make_policy("b1-static", SC)
    muav = [[0.0, 150, H], [130, -75, H], [-130, -75, H]]
    cuav = [[0.0, 130, H], [-250.0, -250, H]]
    dec = pol.step(_obs(muav, cuav, bm=[5e3, 12e3, 4e3]))
    np.testing.assert_array_equal(dec.muav, muav)
    np.testing.assert_allclose(dec.delta, _delta_by_hand(muav), rtol=1e-12)
    assert dec.log["pairs"] == [(2, 1), (0, 0)]


def test_b2_flies_at_full_speed_toward_the_estimate_with_delta_one_half():
    pol = make_policy("b2-fixed-delta", SC)
    muav = np.array([[0.0, 0, H], [400.0, 290, H], [700.0, 700, H]])
    dec = pol.step(_obs(muav, [[0.0, 300, H], [50.0, 50, H]], bm=[1e3, 12e3, 12e3], xi=(400.0, 300.0, 50.0)))
    step = SC.fleet.v_max_muav * SC.tau
    np.testing.assert_allclose(dec.muav, [[20.0, 15.0, H], [400.0, 300.0, H], [685.0, 680.0, H]], rtol=1e-12)
    assert step == 25.0
    np.testing.assert_array_equal(dec.delta, [0.5, 0.5, 0.5])
    assert dec.log["pairs"] == [(0, 1)]                              # Block 1: MUAV 0, to the nearer CUAV 1


def test_b3_and_b2_deflect_steer_around_the_muavs_already_placed():
    """Target estimate between them: MUAV 0 flies its greedy step to x = 25; MUAV 1's greedy step (x = 35) is
    10 m from it, so it stops on the d_safe circle around MUAV 0 on its own line of flight (x = 45, the
    nearest point to its greedy step)."""
    muav = np.array([[0.0, 0, H], [60.0, 0, H]])
    obs = _obs(muav, [[0.0, 300, H]], xi=(30.0, 0.0, 50.0))
    sc = SC.replace(**{"fleet.n_muav": 2, "fleet.n_cuav": 1})
    for name, delta in (("b3-greedy", None), ("b2-deflect", 0.5)):
        dec = make_policy(name, sc).step(obs)
        np.testing.assert_allclose(dec.muav, [[25.0, 0, H], [25.0 + 20.0 * (1 + 1e-9), 0, H]], rtol=1e-12)
        want = _delta_by_hand(dec.muav) if delta is None else np.full(2, delta)
        np.testing.assert_allclose(dec.delta, want, rtol=1e-12)
        assert dec.log["c7a_unresolved"] == []


def test_deflect_reports_the_gap_and_keeps_the_altitude():
    placed = [np.array([5.0, 0, 77.0])]
    out, gap = deflect(np.array([0.0, 0, 77.0]), np.array([5.0, 0, 77.0]), placed, 10.0, 20.0)
    assert out[2] == 77.0
    assert gap == pytest.approx(np.linalg.norm(out[:2] - placed[0][:2]))
    # the disk of radius 20 around (5, 0) covers the speed disk of radius 10: of the candidates (the goal,
    # hovering, the goal's projections on the circles) hovering keeps the largest gap, 5 m < d_safe
    np.testing.assert_array_equal(out[:2], [0.0, 0.0])
    assert gap == pytest.approx(5.0)
    free, inf = deflect(np.array([0.0, 0, 77.0]), np.array([3.0, 4.0, 77.0]), [], 10.0, 20.0)
    np.testing.assert_array_equal(free, [3.0, 4.0, 77.0])
    assert inf == np.inf


@pytest.mark.parametrize(("n", "m", "seed"), [(3, 2, 0), (2, 4, 1), (4, 4, 7), (5, 1, 11), (3, 0, 3)])
def test_b4_draws_replay_from_its_seed_and_stay_in_their_sets(n, m, seed):
    sc = SC.replace(**{"fleet.n_muav": n, "fleet.n_cuav": m})
    pol = make_policy("b4-random", sc)
    muav = np.column_stack([np.arange(n) * 100.0, np.zeros(n), np.full(n, H)])
    cuav = np.column_stack([np.arange(m) * 100.0, np.full(m, 40.0), np.full(m, H)])
    pol.reset(np.random.default_rng(seed))
    decs = [pol.step(_obs(muav, cuav)) for _ in range(3)]
    rng = np.random.default_rng(seed)
    for dec in decs:
        heading, speed = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, sc.fleet.v_max_muav, n)
        delta = rng.uniform(0, 1, n)
        k = min(n, m)
        pairs = list(zip(rng.permutation(n)[:k].tolist(), rng.permutation(m)[:k].tolist(), strict=True))
        move = np.column_stack([speed * np.cos(heading), speed * np.sin(heading)]) * sc.tau
        np.testing.assert_allclose(dec.muav[:, :2], muav[:, :2] + move, rtol=1e-13, atol=1e-12)
        np.testing.assert_array_equal(dec.muav[:, 2], H)
        np.testing.assert_array_equal(dec.delta, delta)
        assert dec.log["pairs"] == pairs
        # the allowed sets: speed in [0, v_max], delta in [0, 1), a one-to-one matching of min(N, M) pairs
        assert np.all(np.linalg.norm(dec.muav - muav, axis=1) <= sc.fleet.v_max_muav * sc.tau * (1 + 1e-12))
        assert np.all((dec.delta >= 0) & (dec.delta < 1))
        assert len({a for a, _ in pairs}) == len({b for _, b in pairs}) == len(pairs) == k
    # another seed, other draws; the same seed again, the same ones
    pol.reset(np.random.default_rng(seed + 1))
    assert not np.array_equal(pol.step(_obs(muav, cuav)).delta, decs[0].delta)
    pol.reset(np.random.default_rng(seed))
    np.testing.assert_array_equal(pol.step(_obs(muav, cuav)).muav, decs[0].muav)


def test_b4_matching_is_uniform_over_the_one_to_one_matchings():
    """N = 2, M = 2: both matchings ({(0,0),(1,1)} and {(0,1),(1,0)}) come out about equally often."""
    sc = SC.replace(**{"fleet.n_muav": 2, "fleet.n_cuav": 2})
    pol = make_policy("b4-random", sc)
    pol.reset(np.random.default_rng(5))
    obs = _obs([[0.0, 0, H], [100.0, 0, H]], [[0.0, 40, H], [100.0, 40, H]])
    counts = {}
    for _ in range(400):
        key = tuple(sorted(pol.step(obs).log["pairs"]))
        counts[key] = counts.get(key, 0) + 1
    assert set(counts) == {((0, 0), (1, 1)), ((0, 1), (1, 0))}
    assert min(counts.values()) > 160


def test_one_wpt_slot_by_hand():
    """B1, MUAV 0 at 5 kJ (< B_trig), CUAV 0 10 m away: the CUAV flies onto it (10 m < v_max^c tau = 20 m),
    is within d_wpt, and sends min(P_wpt^max, B^c / tau, room, spare) = 500 W."""
    sc = SC.replace(**{"fleet.n_muav": 1, "fleet.n_cuav": 1})
    pol = make_policy("b1-static", sc)
    dec = pol.step(_obs([[0.0, 0, H]], [[6.0, 8.0, H]], bm=[5e3], bc=[60e3]))
    np.testing.assert_allclose(dec.cuav, [[0.0, 0, H]], atol=1e-12)
    assert dec.admission.tolist() == [[1.0]]
    assert dec.wpt_power.tolist() == [[500.0]]
    # the MUAV battery room binds: 19.8 kJ before the slot, hover costs (P0 + P1 + P_tx) tau = 169.4842 J
    hover = (sc.propulsion.p0 + sc.propulsion.p1 + sc.radio.p_tx) * sc.tau
    room_case = make_policy("b1-static", sc.replace(**{"energy.b_trig": 19.9e3}))
    dec = room_case.step(_obs([[0.0, 0, H]], [[6.0, 8.0, H]], bm=[19.8e3], bc=[60e3]))
    room = (20e3 - 19.8e3 + hover) / (0.8 * sc.tau)
    assert dec.wpt_power[0, 0] == pytest.approx(room, rel=1e-12)
    assert model.muav_battery_step(19.8e3, 0.0, dec.wpt_power[0, 0], sc) == pytest.approx(20e3, rel=1e-12)
    # the CUAV's charge binds: B^c / tau (300 W), or without harvest what its 10 m flight leaves (C3)
    poor = room_case.step(_obs([[0.0, 0, H]], [[6.0, 8.0, H]], bm=[1e3], bc=[300.0]))
    assert poor.wpt_power[0, 0] == pytest.approx(300.0, rel=1e-12)
    dark = sc.replace(**{"energy.harvest_power": 0.0, "energy.b_trig": 19.9e3})
    poor = make_policy("b1-static", dark).step(_obs([[0.0, 0, H]], [[6.0, 8.0, H]], bm=[1e3], bc=[300.0]))
    spare = 300.0 - float(model.propulsion_power(100.0, sc.propulsion)) * sc.tau
    assert 0 < spare < 300.0
    assert poor.wpt_power[0, 0] == pytest.approx(spare / sc.tau, rel=1e-12)
    flat = make_policy("b1-static", dark).step(_obs([[0.0, 0, H]], [[6.0, 8.0, H]], bm=[1e3], bc=[50.0]))
    assert flat.admission[0, 0] == 1 and flat.wpt_power[0, 0] == 0.0          # nothing to spare: p = 0


@pytest.mark.parametrize("name", ["b1-static", "b2-fixed-delta", "b3-greedy", "b2-deflect"])
def test_deterministic_baselines_ignore_the_random_stream(name):
    pol = make_policy(name, SC)
    obs = _obs(SC.muav_initial, SC.cuav_initial, bm=[5e3, 12e3, 3e3])
    pol.reset(np.random.default_rng(1))
    a = pol.step(obs)
    pol.reset(np.random.default_rng(2))
    b = pol.step(obs)
    for f in ("muav", "delta", "cuav", "admission", "wpt_power"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_every_admitted_pair_is_within_d_wpt_and_one_to_one():
    rng = np.random.default_rng(4)
    for name in ("b1-static", "b2-fixed-delta", "b3-greedy", "b4-random"):
        pol = make_policy(name, SC)
        for _ in range(20):
            muav = np.column_stack([rng.uniform(-100, 100, (3, 2)), np.full(3, H)])
            cuav = np.column_stack([muav[:2, :2] + rng.uniform(-40, 40, (2, 2)), np.full(2, H)])
            dec = pol.step(_obs(muav, cuav, bm=rng.uniform(0, 8e3, 3)))
            for n, m in itertools.product(range(3), range(2)):
                if dec.admission[n, m]:
                    assert np.linalg.norm(dec.muav[n] - dec.cuav[m]) <= SC.energy.d_wpt
                else:
                    assert dec.wpt_power[n, m] == 0
            assert np.all(dec.admission.sum(axis=0) <= 1) and np.all(dec.admission.sum(axis=1) <= 1)


def _nearest_on_boundaries(start, goal, placed, step, d_safe, k=20000):
    """The nearest feasible point to `goal` when `goal` is infeasible lies on a boundary circle of the feasible
    set (the speed circle or a d_safe circle) or is a corner: sample every circle densely."""
    circles = [(start[:2], step)] + [(p[:2], d_safe) for p in placed]
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    pts = np.concatenate([c + r * np.column_stack([np.cos(ang), np.sin(ang)]) for c, r in circles])
    ok = np.linalg.norm(pts - start[:2], axis=1) <= step * (1 + 1e-9)
    for p in placed:
        ok &= np.linalg.norm(pts - p[:2], axis=1) >= d_safe * (1 - 1e-9)
    return float(np.min(np.linalg.norm(pts[ok] - goal[:2], axis=1)))


@pytest.mark.parametrize("offset", [0.0, 1e-13, 0.3, 0.9])
@pytest.mark.parametrize("angle", [0.3, 2.0, 4.4])
def test_deflection_of_a_goal_on_or_next_to_a_placed_muav(offset, angle):
    """The greedy goal (nearly) on top of an already placed MUAV: the answer is on its d_safe circle, as near to
    the goal as any point of the feasible set (the radial projection when the goal is off the centre)."""
    start = np.array([0.0, 0.0, H])
    p = np.array([5.0, 0.0, H])
    goal = p + offset * np.array([np.cos(angle), np.sin(angle), 0.0])
    q, gap = deflect(start, goal, [p], 25.0, 20.0)
    assert gap == pytest.approx(20.0, rel=1e-8) and gap >= 20.0
    best = _nearest_on_boundaries(start, goal, [p], 25.0, 20.0)
    assert np.linalg.norm(q - goal) <= best + 1e-6
    if offset > 1e-12:
        np.testing.assert_allclose(q[:2], p[:2] + 20.0 * (1 + 1e-9) * (goal - p)[:2] / offset, rtol=1e-9)


def test_circle_crossings_of_tangent_secant_and_apart_circles():
    from rhao.baselines import _circle_crossings
    c1, c2 = np.array([1.0, 2.0]), np.array([4.0, 6.0])                 # 5 m apart
    two = _circle_crossings(c1, 3.0, c2, 4.0)                          # a 3-4-5 triangle: crossings at right angles
    assert len(two) == 2
    for x in two:
        assert np.linalg.norm(x - c1) == pytest.approx(3.0) and np.linalg.norm(x - c2) == pytest.approx(4.0)
    np.testing.assert_allclose(two, [[0.16, 4.88], [4.0, 2.0]], rtol=1e-12)   # a = 1.8, h = 2.4 along (-0.8, 0.6)
    touch = _circle_crossings(np.zeros(2), 2.0, np.array([5.0, 0.0]), 3.0)   # externally tangent
    np.testing.assert_allclose(touch, [[2.0, 0.0], [2.0, 0.0]])
    inner = _circle_crossings(np.zeros(2), 5.0, np.array([2.0, 0.0]), 3.0)   # internally tangent
    np.testing.assert_allclose(inner, [[5.0, 0.0], [5.0, 0.0]])
    assert _circle_crossings(np.zeros(2), 2.0, np.array([5.1, 0.0]), 3.0) == []      # apart
    assert _circle_crossings(np.zeros(2), 5.0, np.array([1.9, 0.0]), 3.0) == []      # one inside the other
    assert _circle_crossings(np.zeros(2), 2.0, np.zeros(2), 2.0) == []               # the same centre
