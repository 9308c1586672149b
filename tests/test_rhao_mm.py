"""rhao-mm: RHAO with an Armijo line search on the true rho_t in Block 2 (a descent method)."""

import numpy as np
import pytest

from ocp import Scenario, draw_realisation, evaluate, model
from rhao import RHAO, RHAOMonotone, RHAOSettings, make_policy, simulate
from rhao.blocks import ClarabelTrajectorySOCP, LineSearch, sca_trajectory

SC = Scenario()
SHORT = SC.replace(horizon=20)
SEEDS = (0, 1, 2, 3)
F, Q, J0 = model.dynamics(SC)


def _non_increasing(path) -> bool:
    r = np.asarray(path)
    return bool(np.all(np.diff(r) <= 1e-12 * np.abs(r[:-1])))


@pytest.fixture(scope="module")
def closed_loop():
    """rhao and rhao-mm on the same realisations of the default scenario (20 slots, 4 seeds)."""
    out = {}
    for name in ("rhao", "rhao-mm"):
        policy = make_policy(name, SHORT)
        out[name] = [simulate(SHORT, draw_realisation(SHORT, seed, 0), policy) for seed in SEEDS]
    return out


def test_rhao_mm_is_registered_as_rhao_with_the_line_search_on():
    mm = make_policy("rhao-mm", SC)
    assert isinstance(mm, RHAO) and mm.name == "rhao-ls" and mm.settings.line_search        # rhao-mm: its alias
    assert not RHAOSettings().line_search and not make_policy("rhao", SC).settings.line_search
    # a caller's settings keep their other fields; the line search is what makes it rhao-mm
    assert RHAOMonotone(SC, RHAOSettings(eps=1e-6)).settings == RHAOSettings(eps=1e-6, line_search=True)


def test_rho_never_increases_over_the_sca_iterations_of_rhao_mm(closed_loop):
    for trace in closed_loop["rhao-mm"]:
        for log in trace.plan.info.slots:
            path = log["rho_path"]
            assert _non_increasing(path), (log["slot"], path)
            assert path[-1] <= path[0]
            # one rho per accepted step; a step is a length in (0, 1], 0 only for a final rejected one
            steps = np.asarray(log["steps"])
            assert len(steps) == log["sca_iterations"] and len(path) == 1 + np.count_nonzero(steps)
            assert np.all((steps > 0) & (steps <= 1) | (steps == 0) & (np.arange(len(steps)) == len(steps) - 1))
            assert log["monotone"] and log["stop"] in ("tolerance", "rejected", "stationary", "max_iter")


def test_plain_rhao_does_increase_rho_on_some_slots(closed_loop):
    """The monotonicity test discriminates: RHAO's linear surrogate over the speed ball overshoots."""
    logs = [log for trace in closed_loop["rhao"] for log in trace.plan.info.slots]
    increasing = [log for log in logs if not _non_increasing(log["rho_path"])]
    assert len(increasing) > len(logs) / 2
    assert any(log["rho_path"][-1] > log["rho_path"][0] for log in logs)     # even ends above its start


@pytest.mark.parametrize("name", ["rhao", "rhao-mm"])
def test_plans_keep_c1_and_c4_to_c8(closed_loop, name):
    for seed, trace in zip(SEEDS, closed_loop[name], strict=True):
        r = draw_realisation(SHORT, seed, 0)
        table = evaluate(trace.plan, r.target_positions, SHORT).constraint_table().set_index("constraint")
        for c in ("C1", "C4a", "C4b", "C4c", "C5a", "C5b", "C6a", "C6b", "C7a", "C7b", "C8"):
            assert table.loc[c, "violated_slots"] == 0, (name, seed, c, table.loc[c])


def test_line_search_off_is_rhao_bit_for_bit():
    """With line_search off the Armijo parameters are ignored and the plan is RHAO's exactly."""
    sc = SC.replace(horizon=10)
    r = draw_realisation(sc, 3, 1)
    off = RHAOSettings(line_search=False, armijo=LineSearch(c1=0.4, shrink=0.9, max_backtracks=3))
    a, b = simulate(sc, r, RHAO(sc)), simulate(sc, r, RHAO(sc, off))
    mm = simulate(sc, r, "rhao-mm")
    for field in ("muav", "cuav", "delta", "admission", "wpt_power"):
        np.testing.assert_array_equal(getattr(a.plan, field), getattr(b.plan, field))
    assert [s["rho_path"] for s in a.plan.info.slots] == [s["rho_path"] for s in b.plan.info.slots]
    assert all(s["steps"] == [1.0] * s["sca_iterations"] for s in a.plan.info.slots)
    assert not np.array_equal(a.plan.muav, mm.plan.muav)


@pytest.mark.parametrize("seed", range(12))
def test_line_search_steps_stay_feasible_in_a_tight_swarm(seed):
    """Five MUAVs packed close to d_safe, so the linearised collision rows bind: every accepted point lies
    on a segment between two points of the same linearisation, hence in the speed balls (C6a) and truly
    d_safe apart (C7a), and rho_t decreases monotonically."""
    rng = np.random.default_rng(seed)
    sc = SC.replace(**{"fleet.n_muav": 5, "fleet.formation_radius": 20.0})
    xi = np.array([*rng.uniform(100, 700, 2), 50.0])
    start = sc.muav_initial.copy()
    start[:, :2] += xi[:2] - sc.target.initial_position[:2] + rng.uniform(-1, 1, (5, 2))
    jp = model.predict_fim(np.linalg.inv(np.diag(rng.uniform(0.1, 30, 6))), F, Q)
    socp = ClarabelTrajectorySOCP(sc)
    res = sca_trajectory(socp, jp, xi, start, sc, 1e-6, 30, LineSearch())
    assert _non_increasing(res.rho_path) and res.rho_path[-1] < res.rho_path[0]
    r = sc.fleet.v_max_muav * sc.tau
    assert np.all(np.linalg.norm(res.positions[:, :2] - start[:, :2], axis=1) <= r * (1 + 1e-7))
    gaps = [np.linalg.norm(res.positions[i] - res.positions[j]) for i, j in socp.pairs]
    assert min(gaps) >= sc.fleet.d_safe * (1 - 1e-7)
    np.testing.assert_array_equal(res.delta, [model.delta_opt(q, sc.radio) for q in res.positions])


@pytest.mark.parametrize("bad", [dict(c1=0.0), dict(c1=1.0), dict(shrink=1.0), dict(shrink=0.0),
                                 dict(max_backtracks=-1)])
def test_line_search_settings_are_validated(bad):
    with pytest.raises(ValueError, match="LineSearch"):
        LineSearch(**bad)


@pytest.mark.parametrize(("bad", "field"), [(dict(kernel="fast"), "kernel"), (dict(socp="mosek"), "socp")])
def test_rhao_settings_name_their_bad_field(bad, field):
    with pytest.raises(ValueError, match=f"RHAOSettings.{field} = .*: allowed"):
        RHAOSettings(**bad)
