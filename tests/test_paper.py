"""configs/paper.toml: the paper's scenario, written out in full, loads, validates and runs."""

import tomllib
from dataclasses import fields
from pathlib import Path

from compare.cli import main
from ocp import Scenario, load_scenario
from ocp.scenario import SECTIONS, scenario_to_dict

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.toml"


def test_paper_config_writes_every_field_and_differs_from_the_defaults_only_in_vertical_noise():
    data = tomllib.loads(PAPER.read_text())
    for f in fields(Scenario):
        assert f.name in data, f.name
        if f.name in SECTIONS:
            assert set(data[f.name]) == {g.name for g in fields(SECTIONS[f.name])}, f.name
    sc = load_scenario(PAPER)
    assert sc == Scenario().replace(**{"target.vertical_noise": True})
    assert scenario_to_dict(sc)["target"]["vertical_noise"] is True


def test_paper_config_runs_through_compare(tmp_path):
    out = tmp_path / "paper"
    assert main(["--config", str(PAPER), "--ocp", "none", "--no-bound", "--runs", "1", "--horizon", "3",
                 "--methods", "rhao,b2-deflect", "--quiet", "--out", str(out)]) == 0
    assert (out / "report.md").is_file() and "vertical_noise = true" in (out / "scenario.toml").read_text()


def test_no_method_can_keep_a_muav_above_b_trig_for_the_papers_horizon():
    """The paper's "WPT sustains all MUAVs above B_trig for T = 60": from B_init = 12 kJ even the minimum
    power (126 W propulsion at ~10.2 m/s, plus P_tx) reaches B_trig = 6 kJ after ~47 s, and Block 1 admits a
    MUAV only below B_trig, so every MUAV crosses it (docs/paper.md, benchmarks/paper_checks.py)."""
    import numpy as np

    from ocp import model
    sc = load_scenario(PAPER)
    v = np.linspace(0, sc.fleet.v_max_muav, 25001)
    power = model.propulsion_power(v ** 2, sc.propulsion) + sc.radio.p_tx
    seconds = (sc.energy.muav_battery_init - sc.energy.b_trig) / power.min()
    assert 47.0 < seconds < 47.5 and seconds < sc.horizon * sc.tau
    assert abs(v[np.argmin(power)] - 10.2) < 0.05


def test_delta_one_half_gives_up_about_half_of_the_fim_everywhere():
    """The paper's "delta = 0.5 sacrifices up to 40 % of the FIM": the FIM is linear in delta, and delta* is
    above 0.985 over the whole 1 km x 1 km area at H, so delta = 0.5 gives up 1 - 0.5 / delta* > 49 %."""
    import numpy as np

    from ocp import model
    sc = load_scenario(PAPER)
    xs = np.linspace(0, 1000, 21)
    d = np.array([model.delta_opt(np.array([x, y, sc.fleet.altitude]), sc.radio) for x in xs for y in xs])
    assert d.min() > 0.985 and 1 - 0.5 / d.min() > 0.49
