"""Valid edge scenarios run end to end; an unreachable R_th is reported as infeasible per method, with its reason."""

import numpy as np
import pandas as pd
import pytest

from compare.cli import main
from compare.settings import BASELINES

RUN = ["--horizon", "4", "--runs", "1", "--replicas", "1", "--quiet"]


def _compare(tmp_path, toml, *extra):
    cfg = tmp_path / "edge.toml"
    cfg.write_text(toml)
    out = tmp_path / "results"
    assert main([*RUN, "--config", str(cfg), "--out", str(out), *extra]) == 0
    return out, pd.read_csv(out / "runs.csv"), (out / "report.md").read_text()


@pytest.mark.parametrize("toml, n, m, ocp", [
    ("[fleet]\nn_cuav = 0\n", 3, 0, "both"),                  # M = 0: no charging at all, no admission variables
    ("[fleet]\nn_muav = 1\nn_cuav = 1\n", 1, 1, "fixed"),     # N = 1: no collision pairs
])
def test_fleet_edge_cases_run_with_the_reference(toml, n, m, ocp, tmp_path):
    out, runs, _ = _compare(tmp_path, toml, "--ocp", ocp)
    refs = {"ocp-relaxed", "ocp-fixed", "ocp-rounded"} if ocp == "both" else {"ocp-fixed"}
    assert set(runs["method"]) == {*BASELINES, *refs}
    assert not runs["status"].str.startswith("error").any()
    assert np.isfinite(runs["mean_rho"]).all()
    muavs, cuavs = pd.read_csv(out / "muavs.csv"), pd.read_csv(out / "cuavs.csv")
    assert muavs["muav"].nunique() == n and cuavs["cuav"].nunique() == m
    if m == 0:
        assert cuavs.empty and (muavs["wpt_power"] == 0).all() and muavs["wpt_from"].isna().all()


@pytest.mark.slow                          # suite time: make test-all runs it
def test_a_target_that_leaves_the_area(tmp_path):
    out, runs, _ = _compare(tmp_path, "area = [400.0, 400.0]\n[target]\ninitial_velocity = [40.0, 30.0, 0.0]\n",
                            "--ocp", "none")
    target = pd.read_csv(out / "target.csv")
    assert target["x"].iloc[-1] > 400 and target["y"].iloc[-1] > 400        # it left the 400 m x 400 m area
    assert np.isfinite(runs["mean_rho"]).all() and (out / "paths.png").stat().st_size > 0


def test_batteries_that_run_out_are_reported_with_the_muav_and_slot(tmp_path):
    out, runs, report = _compare(tmp_path, "[energy]\nmuav_battery_init = 800\nb_trig = 500\n", "--ocp", "none")
    rhao = runs.set_index("method").loc["rhao"]
    constraints = pd.read_csv(out / "constraints.csv").query("method == 'rhao'").set_index("constraint")
    assert not rhao["feasible"] and constraints.loc["C2", "violated_slots"] > 0
    assert (rhao["depleted_muav"], rhao["depletion_slot"]) == (0, 4)
    per_muav = pd.read_csv(out / "muavs.csv").query("method == 'rhao' and slot == 4")
    assert per_muav.set_index("muav").loc[0, "battery"] < 0
    assert "| rhao | 1/1 | C2 (MUAV battery): 0 | run 0: muav 0 slot 4 |" in report


@pytest.mark.slow                          # suite time: make test-all runs it
def test_an_unreachable_rate_is_infeasible_for_every_method_and_the_comparison_completes(tmp_path, capsys):
    out, runs, report = _compare(tmp_path, "[radio]\nrate_min = 1e9\n")
    err = capsys.readouterr().err
    assert "warning: radio.rate_min = 1e+09 bit/s exceeds the largest uplink capacity" in err
    assert len(runs) == len(BASELINES) + 3 and not runs["feasible"].any()
    c1 = pd.read_csv(out / "constraints.csv").query("constraint == 'C1'")
    assert len(c1) == len(runs) and (c1["violated_slots"] == 4).all()          # C1 broken in every slot
    assert (runs["worst_constraint"] == "C1").all()
    assert runs["gap"].isna().all()                                             # no feasible reference
    assert "**Scenario infeasible (C1, uplink rate):**" in report
    for method in runs["method"]:
        assert f"| {method} | 1/1 | C1 (uplink rate): 0" in report
    ocp = runs[runs["method"].str.startswith("ocp-")]
    assert not ocp["status"].isin(["Solve_Succeeded", "Solved_To_Acceptable_Level"]).any()   # and it says so
