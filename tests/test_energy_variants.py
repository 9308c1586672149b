"""The energy-aware variants of RHAO (ours): Block 1 and Block 3 changes only."""

import numpy as np
import pytest

from ocp import Scenario, draw_realisation, evaluate
from ocp.evaluate import battery_trajectories
from rhao import Observation, make_policy, simulate

SC = Scenario()


def _obs(battery, muav=None, cuav=None):
    muav = SC.muav_initial if muav is None else muav
    cuav = SC.cuav_initial if cuav is None else cuav
    return Observation(1, muav, cuav, np.asarray(battery, float), np.full(len(cuav), 6e4),
                       np.r_[SC.target.initial_position, SC.target.initial_velocity], np.eye(6))


def test_the_early_trigger_admits_from_one_and_a_half_b_trig():
    b = [8.9e3, 9.1e3, 12e3]
    assert make_policy("rhao", SC).admission(_obs(b)) == []
    assert [n for n, _ in make_policy("rhao-early", SC).admission(_obs(b))] == [0]


def test_the_criticality_cost_keeps_the_most_critical_muavs():
    """Three candidates, two CUAVs next to MUAVs 1 and 2: the distance-only Hungarian drops MUAV 0, the most
    critical one; the criticality-weighted cost serves it (and the next most critical)."""
    muav = SC.muav_initial
    cuav = muav[[1, 2]] + np.array([5.0, 0.0, 0.0])
    b = [1.0e3, 5.5e3, 5.9e3]
    plain = make_policy("rhao", SC).admission(_obs(b, muav, cuav))
    crit = make_policy("rhao-crit", SC).admission(_obs(b, muav, cuav))
    assert sorted(n for n, _ in plain) == [1, 2]
    assert sorted(n for n, _ in crit) == [0, 1]
    # with no more candidates than CUAVs the per-MUAV term changes nothing
    b2 = [1.0e3, 5.5e3, 12e3]
    assert sorted(make_policy("rhao", SC).admission(_obs(b2, muav, cuav))) == \
        sorted(make_policy("rhao-crit", SC).admission(_obs(b2, muav, cuav)))


TRAJECTORIES = [(run, replica) for run in range(6) for replica in range(2)]


@pytest.fixture(scope="module")
def loops():
    """Each method's plans on runs 0-5, replicas 0 and 1 (whether faithful RHAO runs a MUAV dry on one trajectory
    is chance: its closed loop is chaotic, so dry runs are counted as a rate over trajectories)."""
    out = {}
    for name in ("rhao", "rhao-follow", "rhao-energy"):
        policy = make_policy(name, SC)
        out[name] = [simulate(SC, draw_realisation(SC, 0, run), policy, replica=replica).plan
                     for run, replica in TRAJECTORIES]
    return out


def test_variants_fly_the_muavs_as_rhao_does_and_keep_the_cuav_constraints(loops):
    """Blocks 1 and 3 do not feed Block 2, so on the same realisation and replica the MUAV paths are RHAO's bit for
    bit (the same inputs to the same arithmetic); the followers keep C6b and C7b."""
    for name in ("rhao-follow", "rhao-energy"):
        for (run, _), ours, base in zip(TRAJECTORIES, loops[name], loops["rhao"], strict=True):
            np.testing.assert_array_equal(ours.muav, base.muav)
            m = evaluate(ours, draw_realisation(SC, 0, run).target_positions, SC)
            table = m.constraint_table().set_index("constraint")
            for c in ("C4a", "C4b", "C4c", "C5a", "C5b", "C6b", "C7b", "C3"):
                assert table.loc[c, "violated_slots"] == 0, (name, run, c)


def test_following_removes_rhaos_dry_runs(loops):
    """RHAO runs a MUAV dry on most trajectories (measured: 18 of 24 over runs 0-5 and 4 replicas, every replica of
    runs 0, 4 and 5); CUAVs that follow the formation (rhao-follow, and rhao-energy, which adds the earlier
    trigger and the criticality cost) remove nearly all of them (measured: 0 of 24).  As rates with a margin."""
    dry = {name: sum(bool((battery_trajectories(SC, plan)[0] < 0).any()) for plan in plans)
           for name, plans in loops.items()}
    n = len(TRAJECTORIES)
    assert dry["rhao"] >= n / 2 and dry["rhao-follow"] <= 1 and dry["rhao-energy"] <= 1, dry
