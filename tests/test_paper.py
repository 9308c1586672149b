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
