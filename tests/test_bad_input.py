"""Bad configuration files through the real CLI: exit status 2, one line naming the field, the value and
what is allowed, no traceback, nothing written.  One table, one mechanism (`ocp.scenario` validation).
The same path from the shell: `tests/test_compare.py::test_malformed_config_from_the_shell`."""

import pytest

from compare.cli import main

# (TOML text, the field the message must name, what the message must say is allowed)
BAD_CONFIGS = [
    # unknown keys, with a did-you-mean suggestion
    ("horizn = 10\n", "horizn", "did you mean 'horizon'"),
    ("[energy]\nb_trigg = 5000\n", "energy.b_trigg", "did you mean 'b_trig'"),
    ("[fleat]\nn_muav = 3\n", "fleat", "did you mean 'fleet'"),
    ("[fleet]\nnmuav = 3\n", "fleet.nmuav", "did you mean 'n_muav'"),
    ("[energy.extra]\nx = 1\n", "energy.extra", "allowed in [energy]: b_trig, cuav_battery_init, cuav_battery_max, "
     "d_wpt, depleted, harvest_power, muav_battery_init, muav_battery_max, p_wpt_max, wpt_efficiency"),
    # wrong types
    ('horizon = "10"\n', "horizon", "1 <= value"),
    ("horizon = 2.5\n", "horizon", "expected an integer"),
    ("tau = true\n", "tau", "tau = True: expected a number, allowed 0.001 <= value <= 3600"),
    ("tau = 1979-05-27\n", "tau", "0.001 <= value <= 3600"),
    ("tau = [1.0]\n", "tau", "0.001 <= value <= 3600"),
    ("[tau]\nx = 1\n", "tau", "0.001 <= value <= 3600"),
    ("fleet = 3\n", "fleet", "[fleet] table"),
    ('[target]\nvertical_noise = "no"\n', "target.vertical_noise", "true or false"),
    ('[target]\ninitial_position = "here"\n', "target.initial_position", "list of 3 numbers"),
    ("[target]\ninitial_velocity = [7, 4]\n", "target.initial_velocity", "list of 3 numbers"),
    ("[fleet]\nmuav_initial_xy = [[0, 1, 2]]\n", "fleet.muav_initial_xy",
     "expected a list of [x, y] pairs (m), or [] for the default layout"),
    ('[radio]\nbs_position = [0, "a", 0]\n', "radio.bs_position[1]", "-1e+06 <= value <= 1e+06"),
    # NaN and infinities
    ("tau = nan\n", "tau", "0.001 <= value <= 3600"),
    ("[fleet]\nformation_phase_deg = nan\n", "fleet.formation_phase_deg", "must be finite, allowed any finite value"),
    ("tau = inf\n", "tau", "0.001 <= value <= 3600"),
    ("[radio]\np_tx = -inf\n", "radio.p_tx", "1e-09 <= value <= 10000"),
    ("[radio]\nrate_min = nan\n", "radio.rate_min", "0 <= value"),
    ("[target]\ninitial_position = [nan, 300, 50]\n", "target.initial_position[0]", "-1e+06 <= value <= 1e+06"),
    ("[energy]\nmuav_battery_max = inf\n", "energy.muav_battery_max", "0 < value"),
    # out of range
    ("horizon = 0\n", "horizon", "1 <= value <= 100000"),
    ("horizon = 1000000000\n", "horizon", "1 <= value <= 100000"),
    ("tau = 0\n", "tau", "0.001 <= value <= 3600"),
    ("tau = -1\n", "tau", "0.001 <= value <= 3600"),
    ("runs = 0\n", "runs", "1 <= value"),
    ("[fleet]\nn_muav = 0\n", "fleet.n_muav", "1 <= value <= 1000"),
    ("[fleet]\nn_cuav = -1\n", "fleet.n_cuav", "0 <= value <= 1000"),
    ("[fleet]\nn_muav = 100000\n", "fleet.n_muav", "1 <= value <= 1000"),
    ("[radio]\np_tx = -1\n", "radio.p_tx", "1e-09 <= value <= 10000"),
    ("[energy]\np_wpt_max = -5\n", "energy.p_wpt_max", "0 <= value"),
    ("[energy]\nharvest_power = -200\n", "energy.harvest_power", "0 <= value"),
    ("[propulsion]\np0 = -1\n", "propulsion.p0", "0 <= value"),
    ("[energy]\nmuav_battery_max = 0\n", "energy.muav_battery_max", "0 < value"),
    ("[energy]\ncuav_battery_max = -1\n", "energy.cuav_battery_max", "0 < value"),
    ("[energy]\nwpt_efficiency = 0\n", "energy.wpt_efficiency", "0 < value <= 1"),
    ("[energy]\nwpt_efficiency = 1.5\n", "energy.wpt_efficiency", "0 < value <= 1"),
    ("[energy]\nb_trig = 0\n", "energy.b_trig", "0 < value"),
    ("[energy]\nb_trig = 20000\n", "energy.b_trig", "0 < value < energy.muav_battery_max (20000)"),
    ("[energy]\nmuav_battery_init = 30000\n", "energy.muav_battery_init", "value <= energy.muav_battery_max"),
    ("[energy]\ncuav_battery_init = 90000\n", "energy.cuav_battery_init", "value <= energy.cuav_battery_max"),
    ("[energy]\nmuav_battery_init = -1\n", "energy.muav_battery_init", "0 <= value"),
    ("[target]\nprior_position_std = 0\n", "target.prior_position_std", "0.001 <= value <= 1e+06"),
    # in range for a type, out of range for float64 or the physics (docs/scenario.md)
    ("[target]\nprior_position_std = 1e200\n", "target.prior_position_std", "0.001 <= value <= 1e+06"),
    ("[target]\nprior_velocity_std = 1e-200\n", "target.prior_velocity_std", "0.001 <= value <= 1e+06"),
    ("[radio]\np_tx = 1e300\n", "radio.p_tx", "1e-09 <= value <= 10000"),
    ("[radio]\nnoise_power = 1e-300\n", "radio.noise_power", "1e-30 <= value <= 1000"),
    ("[fleet]\nv_max_muav = 1e300\n", "fleet.v_max_muav", "0 <= value <= 1000"),
    ("[energy]\nharvest_power = 1e308\n", "energy.harvest_power", "0 <= value <= 1e+06"),
    ("tau = 1e-300\n", "tau", "0.001 <= value <= 3600"),
    ("[target]\ninitial_velocity = [1e300, 0, 0]\n", "target.initial_velocity[0]", "-10000 <= value <= 10000"),
    # a count written as a float
    ("horizon = 5.0\n", "horizon", "expected an integer"),
    ("[fleet]\nn_muav = 1e3\n", "fleet.n_muav", "expected an integer"),
    ("runs = 1e0\n", "runs", "expected an integer"),
    # inconsistent geometry
    ("[fleet]\nformation_radius = 5\n", "fleet.d_safe", ">= fleet.d_safe (20 m) and > 0; widen "
     "fleet.formation_radius or set fleet.muav_initial_xy"),
    ("[fleet]\nmuav_initial_xy = [[0, 0], [10, 0], [300, 0]]\n", "fleet.d_safe", ">= fleet.d_safe (20 m)"),
    ("[fleet]\nd_safe = 0\nmuav_initial_xy = [[0, 0], [0, 0], [300, 0]]\n", "fleet.d_safe", "and > 0"),
    ("[fleet]\ncuav_ring_radius = 1\n", "fleet.d_safe", ">= fleet.d_safe (20 m) and > 0; widen "
     "fleet.cuav_ring_radius or set fleet.cuav_initial_xy"),
    ("[fleet]\ncuav_initial_xy = [[0, 0]]\n", "fleet.cuav_initial_xy", "exactly fleet.n_cuav (2) or none"),
    ("[fleet]\nmuav_initial_xy = [[0, 0]]\n", "fleet.muav_initial_xy",
     "has 1 points: allowed exactly fleet.n_muav (3) or none"),
    ("[fleet]\naltitude = 0\n", "fleet.altitude", "> radio.bs_position[2] (0 m)"),
    ("[fleet]\naltitude = 50\n", "fleet.altitude", "any value but target.initial_position[2] (50 m): a MUAV above the "
     "target would be at zero range"),
    # not a TOML file at all
    ("horizon = = 3\n", "bad.toml", "not valid TOML"),
]


@pytest.mark.parametrize("text, field, allowed", BAD_CONFIGS, ids=[f"{i:02d}" for i in range(len(BAD_CONFIGS))])
def test_bad_config_exits_2_in_one_line_and_writes_nothing(text, field, allowed, tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "results"
    assert main(["--config", str(cfg), "--out", str(out), "--horizon", "2", "--runs", "1", "--quiet"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.count("\n") == 0 and err.startswith("compare: error: "), err
    assert field in err and allowed in err, err
    assert "Traceback" not in err and captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]      # no results, no temporary folder


def _fields():
    """Every scalar numeric field of the scenario with its declared bounds (`ocp.scenario` metadata)."""
    from dataclasses import fields

    from ocp import Scenario
    from ocp.scenario import SECTIONS
    out = [(f.name, f) for f in fields(Scenario) if f.name not in SECTIONS]
    out += [(f"{name}.{g.name}", g) for name, cls in SECTIONS.items() for g in fields(cls)]
    return [(path, f) for path, f in out if (f.type if isinstance(f.type, str) else f.type.__name__) in ("int", "float")
            and (f.metadata["lo"] is not None or f.metadata["hi"] is not None)]


def _outside(f):
    """(value just outside each declared bound, the bound's text) for a field."""
    m, integer = f.metadata, (f.type if isinstance(f.type, str) else f.type.__name__) == "int"
    cases = []
    for end, side, is_open in (("lo", -1, m["lo_open"]), ("hi", 1, m["hi_open"])):
        bound = m[end]
        if bound is None:
            continue
        value = bound if is_open else bound + side * (1 if integer else max(1.0, abs(bound)) * 1e-3)
        cases.append(int(value) if integer else float(value))
    return cases


def _toml(path, value):
    section, _, key = path.rpartition(".")
    line = f"{key} = {value!r}\n"
    return f"[{section}]\n{line}" if section else line


@pytest.mark.parametrize("path, f", _fields(), ids=[p for p, _ in _fields()])
def test_every_bounded_field_just_outside_its_range_is_refused_by_name(path, f, tmp_path, capsys):
    """Each declared bound of each scalar field, crossed by the smallest step, through the real CLI: one line
    naming the field, the value and the allowed range (open bounds crossed by landing on them)."""
    m = f.metadata
    left = "" if m["lo"] is None else f"{m['lo']:g} {'<' if m['lo_open'] else '<='} "
    right = "" if m["hi"] is None else f" {'<' if m['hi_open'] else '<='} {m['hi']:g}"
    cases = _outside(f)
    assert cases
    for value in cases:
        cfg = tmp_path / "bad.toml"
        cfg.write_text(_toml(path, value))
        assert main(["--config", str(cfg), "--out", str(tmp_path / "results"), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert err == f"compare: error: {path} = {value!r}: out of range, allowed {left}value{right}", err
        assert not (tmp_path / "results").exists()


@pytest.mark.parametrize("path, f", _fields(), ids=[p for p, _ in _fields()])
def test_a_closed_bound_itself_is_not_out_of_range(path, f):
    """The value at a closed bound passes the field's own check (a cross-field check may still refuse it, by
    another message)."""
    from ocp import Scenario, ScenarioError
    m = f.metadata
    integer = (f.type if isinstance(f.type, str) else f.type.__name__) == "int"
    for end, is_open in (("lo", m["lo_open"]), ("hi", m["hi_open"])):
        if m[end] is None or is_open:
            continue
        value = int(m[end]) if integer else float(m[end])
        if path in ("horizon", "runs") and end == "hi":
            continue                                # a valid but enormous experiment: fine to build, slow to draw
        try:
            Scenario().replace(**{path: value})
        except ScenarioError as exc:
            assert f"{path} = {value!r}: out of range" not in str(exc), exc


def test_config_that_cannot_be_read(tmp_path, capsys):
    assert main(["--config", str(tmp_path), "--out", str(tmp_path / "results"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot be read" in err and "\n" not in err
    (tmp_path / "latin1.toml").write_bytes("# caf\xe9\nhorizon = 3\n".encode("latin-1"))
    assert main(["--config", str(tmp_path / "latin1.toml"), "--out", str(tmp_path / "results"), "--quiet"]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize("special", ["/dev/zero", "/dev/null"])
def test_a_config_that_is_not_a_regular_file_is_not_read(special, tmp_path, capsys):
    assert main(["--config", special, "--out", str(tmp_path / "results"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"compare: error: config file '{special}' cannot be read: not a regular file"
    assert not any(tmp_path.iterdir())


def test_a_huge_config_is_not_read(tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * 200_000)                     # 2 MB of comments: valid TOML, but no scenario
    assert main(["--config", str(big), "--out", str(tmp_path / "results"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot be read" in err and "allowed at most 1048576" in err and "\n" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.toml"]
