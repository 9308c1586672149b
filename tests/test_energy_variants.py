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


@pytest.fixture(scope="module")
def loops():
    out = {}
    for name in ("rhao", "rhao-follow", "rhao-energy"):
        policy = make_policy(name, SC)
        out[name] = [simulate(SC, draw_realisation(SC, 0, run), policy).plan for run in range(3)]
    return out


def test_variants_fly_the_muavs_as_rhao_does_and_keep_the_cuav_constraints(loops):
    """Blocks 1 and 3 do not feed Block 2, so the MUAV paths are RHAO's bit for bit; the followers keep C6b
    and C7b."""
    for name in ("rhao-follow", "rhao-energy"):
        for run, (ours, base) in enumerate(zip(loops[name], loops["rhao"], strict=True)):
            np.testing.assert_array_equal(ours.muav, base.muav)
            m = evaluate(ours, draw_realisation(SC, 0, run).target_positions, SC)
            table = m.constraint_table().set_index("constraint")
            for c in ("C4a", "C4b", "C4c", "C5a", "C5b", "C6b", "C7b", "C3"):
                assert table.loc[c, "violated_slots"] == 0, (name, run, c)


def test_following_removes_rhaos_dry_runs_here(loops):
    """On the first three runs RHAO runs a MUAV dry on every run; CUAVs that follow the formation (rhao-follow,
    and rhao-energy, which adds the earlier trigger and the criticality cost) remove some of those dry runs."""
    dry = {name: sum(bool((battery_trajectories(SC, plan)[0] < 0).any()) for plan in plans)
           for name, plans in loops.items()}
    assert dry["rhao"] == 3 and dry["rhao-follow"] < 3 and dry["rhao-energy"] < 3, dry
