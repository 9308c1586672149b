"""Scenario defaults, validation, TOML loading, the table in docs/model.md, and realisations."""

from pathlib import Path

import numpy as np
import pytest

from ocp import Scenario, ScenarioError, draw_realisation, load_scenario
from ocp.scenario import defaults_table, scenario_from_dict, scenario_to_dict

ROOT = Path(__file__).resolve().parents[1]


def test_paper_values():
    sc = Scenario()
    assert (sc.horizon, sc.tau, sc.n, sc.m, sc.fleet.altitude, sc.runs) == (60, 1.0, 3, 2, 100.0, 10)
    assert sc.target.initial_position == (300.0, 300.0, 50.0) and sc.target.initial_velocity[:2] == (7.0, 4.0)
    r, e, f = sc.radio, sc.energy, sc.fleet
    assert (r.kappa_s, r.p_tx, r.bandwidth, r.beta0, r.noise_power, r.rate_min) == (5e-9, 1, 10e6, 1e-4, 4e-13, 1e6)
    assert (f.v_max_muav, f.v_max_cuav, f.d_safe) == (25, 20, 20)
    batteries = (e.muav_battery_init, e.muav_battery_max, e.cuav_battery_init, e.cuav_battery_max)
    assert batteries == (12e3, 20e3, 60e3, 80e3)
    assert (e.harvest_power, e.d_wpt, e.p_wpt_max, e.wpt_efficiency, e.b_trig) == (200, 50, 500, 0.8, 6e3)
    # equilateral triangle of radius 150 m centred on the target's start, at altitude H
    q = sc.muav_initial
    np.testing.assert_allclose(np.linalg.norm(q[:, :2] - [300, 300], axis=1), 150)
    np.testing.assert_allclose(q[:, 2], 100)
    sides = [np.linalg.norm(q[i] - q[(i + 1) % 3]) for i in range(3)]
    np.testing.assert_allclose(sides, 150 * np.sqrt(3))


def test_toml_overrides_and_round_trip(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text('horizon = 12\n[energy]\nb_trig = 5000\n[fleet]\nn_muav = 4\n')
    sc = load_scenario(cfg)
    assert (sc.horizon, sc.energy.b_trig, sc.n, sc.muav_initial.shape) == (12, 5000.0, 4, (4, 3))
    assert scenario_from_dict(scenario_to_dict(sc)) == sc
    assert sc.replace(**{"energy.b_trig": 4000.0}).energy.b_trig == 4000.0


@pytest.mark.parametrize("overrides, field", [
    ({"horizon": 0}, "horizon"),
    ({"horizon": 2.5}, "horizon"),
    ({"tau": -1.0}, "tau"),
    ({"tau": float("nan")}, "tau"),
    ({"fleet.n_muav": 0}, "fleet.n_muav"),
    ({"fleet.n_cuav": -1}, "fleet.n_cuav"),
    ({"energy.wpt_efficiency": 1.5}, "energy.wpt_efficiency"),
    ({"energy.wpt_efficiency": 0.0}, "energy.wpt_efficiency"),
    ({"energy.b_trig": 25e3}, "energy.b_trig"),
    ({"energy.muav_battery_init": 30e3}, "energy.muav_battery_init"),
    ({"energy.p_wpt_max": -5.0}, "energy.p_wpt_max"),
    ({"radio.p_tx": float("inf")}, "radio.p_tx"),
    ({"radio.bs_position": [0, 0]}, "radio.bs_position"),
    ({"target.vertical_noise": 1}, "target.vertical_noise"),
    ({"fleet.formation_radius": 5.0}, "d_safe"),
    ({"fleet.muav_initial_xy": [[0, 0], [1, 0], [300, 0]]}, "d_safe"),
    ({"fleet.cuav_initial_xy": [[0, 0]]}, "fleet.cuav_initial_xy"),
    ({"energy.b_trigg": 1.0}, "did you mean 'b_trig'"),
    ({"horizn": 10}, "did you mean 'horizon'"),
])
def test_bad_values_are_rejected_with_the_field_named(overrides, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.").replace("(", r"\(")) as info:
        Scenario().replace(**overrides)
    assert "\n" not in str(info.value)


def test_config_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("horizon = = 3\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)


def test_model_doc_lists_every_default():
    """docs/model.md's table is generated from the scenario metadata; keep it in step."""
    readme = (ROOT / "docs" / "model.md").read_text()
    hint = "regenerate it: python -c 'from ocp.scenario import defaults_table; print(defaults_table())'"
    assert defaults_table() in readme, hint


def test_realisations_are_reproducible_and_independent():
    sc = Scenario()
    a, b = draw_realisation(sc, 3, 1), draw_realisation(sc, 3, 1)
    for name in ("target", "prior_error", "range_noise"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = draw_realisation(sc, 3, 2)
    assert not np.allclose(a.target[1:], c.target[1:])
    # a shorter horizon is a prefix of a longer one; MUAV n's draws do not depend on N
    short = draw_realisation(sc, 3, 1, horizon=10)
    np.testing.assert_array_equal(short.target, a.target[:11])
    wide = draw_realisation(sc.replace(**{"fleet.n_muav": 5, "fleet.formation_radius": 150.0}), 3, 1)
    np.testing.assert_array_equal(wide.range_noise[:, :3], a.range_noise)
    # default: no vertical process noise, so the target stays at its altitude
    np.testing.assert_array_equal(a.target[:, 2], 50.0)
    # policy stream is separate from the truth streams
    assert a.policy_rng().standard_normal() == b.policy_rng().standard_normal()


def test_process_noise_statistics():
    """Velocity increments of the true path have the covariance sigma_q^2 tau per noisy axis."""
    sc = Scenario()
    dv = np.concatenate([np.diff(draw_realisation(sc, 11, r).target[:, 3:], axis=0) for r in range(200)])
    var = dv.var(axis=0)
    assert var[:2] == pytest.approx([0.25, 0.25], rel=0.1)
    assert var[2] == 0.0


def test_param_records_its_metadata_and_defaults():
    """`param` is called at import, while the dataclasses are built; called directly here, its defaults
    (the paper as source, no bounds, closed ends, any length) and every given field are pinned."""
    from ocp.scenario import PAPER, param

    f = param(2.5, "m", "a distance")
    assert f.default == 2.5
    assert dict(f.metadata) == dict(unit="m", doc="a distance", source=PAPER, lo=None, hi=None,
                                    lo_open=False, hi_open=False, length=None)
    g = param((1, 2), "s", "a pair", source="ours", lo=0, hi=9, lo_open=True, hi_open=True, length=2)
    assert g.default == (1, 2)
    assert dict(g.metadata) == dict(unit="s", doc="a pair", source="ours", lo=0, hi=9,
                                    lo_open=True, hi_open=True, length=2)
    # every leaf field of the scenario carries the same eight keys
    import dataclasses
    keys = {"unit", "doc", "source", "lo", "hi", "lo_open", "hi_open", "length"}
    sc, leaves = Scenario(), 0
    for top in dataclasses.fields(sc):
        value = getattr(sc, top.name)
        for leaf in dataclasses.fields(value) if dataclasses.is_dataclass(value) else (top,):
            assert set(leaf.metadata) == keys, leaf.name
            leaves += 1
    assert leaves > 40
