"""Blocks 3 and 4 (CUAV rendezvous, WPT power) and the energy-aware variants' Blocks 1 and 3 on hand-built
geometry: the flight lengths, the priority rule's ties and holds, each cap of the WPT power, the criticality
cost against brute force and the followers' goal points."""

import itertools

import numpy as np
import pytest

from ocp import Scenario, model
from rhao import Observation, make_policy
from rhao.blocks import assign_chargers, rendezvous, wpt_power

SC = Scenario()
H = SC.fleet.altitude


@pytest.fixture(autouse=True)
def _no_hang():
    """Blocks 3's conflict loop and the followers' loop run until no conflict is left: a loop that cannot
    progress fails its test after 20 s instead of hanging the suite."""
    import signal

    def stuck(*_):
        raise TimeoutError("did not return within 20 s")

    old = signal.signal(signal.SIGALRM, stuck)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)
F, Q, J0 = model.dynamics(SC)


def _p(*xy, z=H):
    return np.array([[x, y, z] for x, y in xy], float)


OFF = np.array([256.0, -64.0, 0.0])            # the follower tests' formation is centred here, not at the origin


def _f(*xy, z=H):
    return _p(*xy, z=z) + OFF


def test_an_assigned_cuav_flies_at_full_speed_or_lands_on_its_muav():
    step = SC.fleet.v_max_cuav * SC.tau                      # 20 m
    cuav = _p((0, 0), (500, 0), (900, 900))
    muav = _p((30, 40), (508, 6), (0, 900))
    new = rendezvous(cuav, muav, [(0, 0), (1, 1)], np.array([1e3, 2e3, 3e3]), SC)
    np.testing.assert_allclose(new[0], [12.0, 16.0, H], rtol=1e-14)        # 50 m away: 20 m along (3, 4)/5
    np.testing.assert_allclose(new[1], [508.0, 6.0, H], rtol=1e-14)        # 10 m away: it arrives
    np.testing.assert_array_equal(new[2], cuav[2])                          # unassigned: hovers
    close = rendezvous(cuav, _p((0.3, 0.4)), [(0, 0)], np.array([1e3]), SC)
    np.testing.assert_allclose(close[0], [0.3, 0.4, H], rtol=1e-14)        # 0.5 m away: it arrives too
    assert np.linalg.norm(new[0] - cuav[0]) == pytest.approx(step)
    # a 3-D gap is flown in 3-D; a CUAV already on its MUAV stays
    up = rendezvous(_p((0, 0)), _p((0, 0), z=H + 60), [(0, 0)], np.array([1e3]), SC)
    np.testing.assert_allclose(up, [[0.0, 0.0, H + 20]])
    np.testing.assert_array_equal(rendezvous(_p((0, 0)), _p((0, 0)), [(0, 0)], np.array([1e3]), SC), _p((0, 0)))
    # the inputs are not changed
    np.testing.assert_array_equal(cuav, _p((0, 0), (500, 0), (900, 900)))


def test_priority_ties_and_a_hovering_cuav():
    """Two CUAVs that would meet: the one serving the lower charge proceeds; on equal charges the second
    holds; a CUAV flying at a hovering one holds (the hovering one cannot give way)."""
    cuav = _p((0, 0), (50, 0))
    muav = _p((45, 0), (5, 0))
    tie = rendezvous(cuav, muav, [(0, 0), (1, 1)], np.array([3e3, 3e3]), SC)
    np.testing.assert_allclose(tie, _p((20, 0), (50, 0)))
    hover = rendezvous(cuav, _p((45, 0)), [(0, 0)], np.array([3e3]), SC)
    np.testing.assert_allclose(hover, _p((20, 0), (50, 0)))               # 30 m apart: no clash, it flies
    close = rendezvous(_p((0, 0), (35, 0)), _p((45, 0)), [(0, 0)], np.array([3e3]), SC)
    np.testing.assert_allclose(close, _p((0, 0), (35, 0)))                # 15 m from the hovering one: holds
    # a CUAV climbing toward its MUAV (every coordinate changes) is moving too: with the lower priority it holds
    climb = rendezvous(cuav, np.array([[45.0, 10.0, H + 20], [5.0, 0.0, H]]), [(0, 0), (1, 1)],
                       np.array([5e3, 1e3]), SC)
    np.testing.assert_allclose(climb, _p((0, 0), (30, 0)))
    # exactly d_safe apart is no conflict (C7b is ||u_m - u_m'|| >= d_safe)
    edge = rendezvous(_p((0, 0), (40, 0)), _p((45, 0)), [(0, 0)], np.array([3e3]), SC)
    np.testing.assert_allclose(edge, _p((20, 0), (40, 0)))


def test_wpt_power_takes_the_smallest_cap():
    sc, e = SC, SC.energy
    q0, q1 = _p((0, 0)), _p((3, 4))                                      # the MUAV flies 5 m (v = 5 m/s)
    u0, u1 = _p((40, 0)), _p((40, 30))                                    # the CUAV flies 30 m; ends 36.06 m away
    v2n, v2m = 25.0 / sc.tau ** 2, 900.0 / sc.tau ** 2
    pn, pm = float(model.propulsion_power(v2n, sc.propulsion)), float(model.propulsion_power(v2m, sc.propulsion))

    def power(bm, bc, s=sc):
        a, p = wpt_power(q0, q1, u0, u1, [(0, 0)], np.array([bm]), np.array([bc]), s)
        assert a.tolist() == [[1.0]]
        return p[0, 0]

    assert power(5e3, 60e3) == e.p_wpt_max                               # the transmitter's limit (C5a)
    room = (e.muav_battery_max - (19.9e3 - (pn + sc.radio.p_tx) * sc.tau)) / (e.wpt_efficiency * sc.tau)
    assert power(19.9e3, 60e3) == pytest.approx(room, rel=1e-12)          # the MUAV's room to B^max (C2)
    spare = (200.0 + (e.harvest_power - pm) * sc.tau) / sc.tau
    assert spare < 200.0 / sc.tau
    assert power(5e3, 200.0) == pytest.approx(spare, rel=1e-12)           # the CUAV's charge after its flight (C3)
    rich = sc.replace(**{"energy.harvest_power": 1000.0})
    assert power(5e3, 200.0, rich) == pytest.approx(200.0 / sc.tau, rel=1e-12)   # B^c / tau (eq. wpt_power)
    assert power(5e3, 10.0, sc.replace(**{"energy.harvest_power": 0.0})) == 0.0    # never negative
    assert power(5e3, 200.0, rich.replace(tau=2.0)) == pytest.approx(100.0, rel=1e-12)   # B^c / tau, tau = 2 s
    assert power(20.5e3, 60e3) == 0.0                                     # a MUAV above B^max gets nothing
    slow = sc.replace(tau=2.0)
    a, p = wpt_power(q0, q1, u0, u1, [(0, 0)], np.array([19.9e3]), np.array([60e3]), slow)
    pn2 = float(model.propulsion_power(25.0 / 4, slow.propulsion))
    assert p[0, 0] == pytest.approx((20e3 - 19.9e3 + (pn2 + 1.0) * 2) / (0.8 * 2), rel=1e-12)


def test_wpt_admits_only_pairs_within_d_wpt_and_only_the_given_pairs():
    muav = _p((0, 0), (200, 0), (400, 0))
    cuav = _p((50, 0), (200, 50.0 + 1e-9), (400, 30))
    a, p = wpt_power(muav, muav, cuav, cuav, [(0, 0), (1, 1)], np.full(3, 5e3), np.full(3, 60e3), SC)
    assert a.tolist() == [[1, 0, 0], [0, 0, 0], [0, 0, 0]]                # 50 m: in (C5b); 50 m + 1 nm: out
    assert p[0, 0] == SC.energy.p_wpt_max and p.sum() == p[0, 0]           # (2, 2) is in range but not a pair
    a, p = wpt_power(muav, muav, cuav, cuav, [(1, 1), (0, 0)], np.full(3, 5e3), np.full(3, 60e3), SC)
    assert a.tolist() == [[1, 0, 0], [0, 0, 0], [0, 0, 0]]                # an out-of-range pair first: the rest still


def _obs(muav, cuav, battery):
    return Observation(1, muav, cuav, np.asarray(battery, float), np.full(len(cuav), 6e4),
                       np.r_[SC.target.initial_position, SC.target.initial_velocity], model.predict_fim(J0, F, Q))


@pytest.mark.parametrize("seed", range(8))
def test_the_criticality_cost_against_brute_force(seed):
    """rhao-crit's matching minimises sum d_nm / (v_max^c tau) + B_n / ((P(0) + P_tx) tau) over the one-to-one
    matchings of min(|candidates|, M) candidates (B_n < B_trig); rhao-energy's the same from B_n < 1.5 B_trig."""
    rng = np.random.default_rng(seed)
    N, M = int(rng.integers(2, 6)), int(rng.integers(1, 4))
    sc = SC.replace(**{"fleet.n_muav": N, "fleet.n_cuav": M})
    muav = np.column_stack([rng.uniform(0, 600, (N, 2)), np.full(N, H)])
    cuav = np.column_stack([rng.uniform(0, 600, (M, 2)), np.full(M, H)])
    b = rng.uniform(0, 10e3, N)
    hover = (sc.propulsion.p0 + sc.propulsion.p1 + sc.radio.p_tx) * sc.tau
    for name, trig in (("rhao-crit", 6e3), ("rhao-energy", 9e3)):
        cand = [n for n in range(N) if b[n] < trig]
        k = min(len(cand), M)

        def cost(pairs):
            return sum(np.linalg.norm(muav[n] - cuav[m]) / (sc.fleet.v_max_cuav * sc.tau) + b[n] / hover
                       for n, m in pairs)

        best = min((cost(list(zip(ns, ms, strict=True))) for ns in itertools.permutations(cand, k)
                    for ms in itertools.permutations(range(M), k)), default=0.0)
        pairs = make_policy(name, sc).admission(_obs(muav, cuav, b))
        assert len(pairs) == k and {n for n, _ in pairs} <= set(cand) and len({m for _, m in pairs}) == k
        assert cost(pairs) == pytest.approx(best, rel=1e-12, abs=1e-12)
    early = make_policy("rhao-early", sc).admission(_obs(muav, cuav, b))
    assert sorted(early) == sorted(assign_chargers(muav, cuav, b, 9e3))


def test_followers_fly_toward_the_formation_radius_on_their_bearing():
    """MUAVs at (+-100, 0) and (0, 0) about the point OFF: centroid OFF, radius 100 m.  CUAV 0 at OFF + (300, 0)
    flies 20 m toward OFF + (100, 0); CUAV 1 at OFF + (0, -60) is inside the radius and holds; CUAV 2
    (assigned) flies to its MUAV as in RHAO; the altitude difference to the centroid is not flown."""
    sc = SC.replace(**{"fleet.n_cuav": 3})
    muav = _f((100, 0), (-100, 0), (0, 0))
    cuav = np.array([[300.0, 0, H + 30], [0, -60, H], [-100, 45, H]]) + OFF
    pol = make_policy("rhao-follow", sc)
    new = pol.cuav_flight(_obs(muav, cuav, [12e3, 3e3, 12e3]), muav, [(1, 2)])
    np.testing.assert_allclose(new, np.array([[280.0, 0, H + 30], [0, -60, H], [-100, 25, H]]) + OFF, rtol=1e-14,
                               atol=1e-12)
    # off-axis: the goal is the point at the radius on the CUAV's own bearing from the centroid
    diag = pol.cuav_flight(_obs(muav, _f((300, 400), (0, -60), (-500, 500)), [12e3] * 3), muav, [])
    np.testing.assert_allclose(diag[0], OFF + [300 - 12.0, 400 - 16.0, H], rtol=1e-14)
    goal = np.array([-100 / np.sqrt(2), 100 / np.sqrt(2)])
    gap = goal - [-500, 500]
    np.testing.assert_allclose(diag[2, :2], OFF[:2] + [-500, 500] + 20 * gap / np.linalg.norm(gap), rtol=1e-12)
    # one short step from the goal: it lands on it
    near = pol.cuav_flight(_obs(muav, _f((110, 0), (0, -60), (-100, 45)), [12e3] * 3), muav, [])
    np.testing.assert_allclose(near[0], OFF + [100.0, 0, H], rtol=1e-14)
    # exactly at the radius: it holds (no step of length 0)
    edge = pol.cuav_flight(_obs(muav, _f((0, 100), (0, -60), (-100, 45)), [12e3] * 3), muav, [])
    np.testing.assert_array_equal(edge[0], OFF + [0.0, 100, H])
    # rhao (no following) leaves the unassigned CUAVs where they are
    plain = make_policy("rhao", sc).cuav_flight(_obs(muav, cuav, [12e3] * 3), muav, [])
    np.testing.assert_array_equal(plain, cuav)


def test_a_follower_yields_to_every_other_cuav():
    """Followers whose steps would come within d_safe of another CUAV hold: CUAV 0 (following) would land 18 m
    from CUAV 1 (inside the radius, hovering) and holds; of two followers that would meet (CUAVs 0 and 1 of
    the second case, mirror images), the first holds and the second flies; a far follower is not affected;
    exactly d_safe apart is no conflict."""
    sc = SC.replace(**{"fleet.n_cuav": 3})
    muav = _f((100, 0), (-100, 0), (0, 0))
    pol = make_policy("rhao-follow", sc)
    far = OFF + _p((300, 300))[0] + 20 * np.array([-1, -1, 0]) / np.sqrt(2)
    new = pol.cuav_flight(_obs(muav, _f((130, 0), (95, 10), (300, 300)), [12e3] * 3), muav, [])
    np.testing.assert_allclose(new, np.array([OFF + [130.0, 0, H], OFF + [95, 10, H], far]), rtol=1e-14)
    pair = pol.cuav_flight(_obs(muav, _f((130, 11), (130, -11), (300, 300)), [12e3] * 3), muav, [])
    goal = np.array([130.0, -11.0]) * 100 / np.hypot(130, 11)
    gap = goal - [130, -11]
    np.testing.assert_allclose(pair[0], OFF + [130, 11, H])
    np.testing.assert_allclose(pair[1, :2], OFF[:2] + [130, -11] + 20 * gap / np.linalg.norm(gap), rtol=1e-14)
    np.testing.assert_allclose(pair[2], far, rtol=1e-14)
    for out in (new, pair):
        for i, j in itertools.combinations(range(3), 2):
            assert np.linalg.norm(out[i] - out[j]) >= sc.fleet.d_safe
    wide = _f((120, 0), (-120, 0), (0, 0))                              # radius 120 m
    edge = pol.cuav_flight(_obs(wide, _f((150, 0), (110, 0), (300, 300)), [12e3] * 3), wide, [])
    np.testing.assert_array_equal(edge[1], OFF + [110.0, 0, H])           # inside the radius: hovers
    assert np.linalg.norm(edge[0] - edge[1]) == sc.fleet.d_safe          # lands exactly d_safe from it
    np.testing.assert_allclose(edge[0], OFF + [130.0, 0, H], rtol=1e-15)


@pytest.mark.parametrize(("shift", "winner"), [(-0.05, 1), (0.05, 0)])
def test_the_criticality_weight_is_the_hover_power(shift, winner):
    """Two candidates, one CUAV: MUAV 0 (1 kJ) 400 m away, MUAV 1 (3 kJ) at the distance where the costs
    d / (v_max^c tau) + B / ((P(0) + P_tx) tau) tie, moved by +-5 cm: the nearer side of the tie wins.  Any
    other hover power (P at 1 m/s, say) moves the tie by about 2 m."""
    sc = SC.replace(**{"fleet.n_cuav": 1})
    hover = (sc.propulsion.p0 + sc.propulsion.p1 + sc.radio.p_tx) * sc.tau
    slots = sc.fleet.v_max_cuav * sc.tau
    tie = 400.0 - slots * (3e3 - 1e3) / hover
    muav = _p((400, 0), (0, tie + shift), (-300, -300))
    pairs = make_policy("rhao-crit", sc).admission(_obs(muav, _p((0, 0)), [1e3, 3e3, 12e3]))
    assert pairs == [(winner, 0)]
def test_rendezvous_returns_when_the_previous_positions_already_clash():
    """Holding cannot separate CUAVs that were already closer than d_safe at t-1 (a custom policy's CUAVs, or
    a direct call): such a pair is left as it was and the other conflicts are still resolved, instead of the
    priority loop holding the same CUAV forever (`_no_hang` fails the test then)."""
    cuav = _p((0, 0), (10, 0), (100, 0), (130, 0))
    muav = _p((0, 0), (0, 0), (0, 0), (105, 0))
    new = rendezvous(cuav, muav, [(3, 3)], np.array([1e3, 1e3, 1e3, 1e3]), SC)
    # CUAVs 0 and 1 hover 10 m apart, as before; CUAV 3 would land 5 m from the hovering CUAV 2: it holds
    np.testing.assert_array_equal(new, cuav)
    moving = rendezvous(cuav, _p((0, 0), (0, 0), (0, 0), (200, 0)), [(3, 3)], np.full(4, 1e3), SC)
    np.testing.assert_allclose(moving, _p((0, 0), (10, 0), (100, 0), (150, 0)))


def test_the_socp_pair_differences_and_a_zero_gradient():
    """The pair differences by the incidence product equal the gathers used for very large swarms; a MUAV
    with no gradient (it does not sense) stays where it is."""
    from rhao.blocks import ClarabelTrajectorySOCP
    sc = SC.replace(**{"fleet.n_muav": 4})
    socp = ClarabelTrajectorySOCP(sc)
    a = np.random.default_rng(0).normal(size=(4, 2))
    want = np.array([a[i] - a[j] for i, j in socp.pairs])
    np.testing.assert_array_equal(socp._pair_difference(a), want)
    socp._incidence = None
    np.testing.assert_array_equal(socp._pair_difference(a), want)
    start = sc.muav_initial[:, :2]
    w = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, -2.0], [0.5, 0.5]])
    new, status = ClarabelTrajectorySOCP(sc).solve(w, start, start)      # the closed form r w_n / ||w_n||, 0 at w_n = 0
    assert status == "optimal"
    np.testing.assert_array_equal(new[1], start[1])
    np.testing.assert_allclose(new[0], start[0] + [25.0, 0.0], rtol=1e-14)
    ip, status = ClarabelTrajectorySOCP(sc, shortcut=False).solve(w, start, start)   # any point of MUAV 1's ball
    assert status == "optimal" and np.sum(w * ip) == pytest.approx(np.sum(w * new), rel=1e-7)
