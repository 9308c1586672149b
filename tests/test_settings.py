"""`compare.settings`: the settings objects are checked when they are built, a mode is an enum whose typo fails
naming the allowed values, the command line and the records round-trip through them, the methods are resolved
(plug-ins imported from the current folder, two of one name refused), and `first_difference`.  No comparison runs."""

import dataclasses
import math
import os
import sys
import textwrap

import pytest

from compare.errors import UsageError
from compare.parser import parse
from compare.settings import (
    BASELINES,
    CLUSTER_HINT,
    MAX_STARTS,
    MAX_WORKER_TIMEOUT,
    Execution,
    OCPChoice,
    Role,
    Selection,
    Settings,
    first_difference,
    resumable,
)
from ocp import Scenario
from ocp.modes import CovScale, Hessian, Information, Mode, RelaxedFlow
from ocp.transcription import OCPOptions, target_path, transcribe
from rhao.simulate import METHOD_NAMES

I64 = 2 ** 63 - 1
I32 = 2 ** 31 - 1


def refusal(cls, **kw) -> str:
    with pytest.raises(UsageError) as info:
        cls(**kw)
    text = str(info.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("cls, field, value, allowed", [
    (Settings, "ocp", "all", "both, relaxed, fixed, none"),
    (Settings, "ocp", "Both", "both, relaxed, fixed, none"),
    (Settings, "information", "oracle", "clairvoyant, nominal"),
])
def test_a_typo_in_a_mode_fails_at_construction_naming_the_allowed_values(cls, field, value, allowed):
    assert refusal(cls, **{field: value}) == f"--{field} = {value!r}: allowed one of {allowed}"


@pytest.mark.parametrize("field, value, allowed", [
    ("cov_scale", "warmstart", "nominal, warm-start"),
    ("hessian", "lbfgs", "exact, limited-memory"),
    ("relaxed_flow", "bilinear", "product, linear"),
])
def test_a_typo_in_an_ocp_option_fails_at_construction(field, value, allowed):
    with pytest.raises(ValueError) as info:
        OCPOptions(**{field: value})
    assert str(info.value) == f"OCPOptions.{field} = {value!r}: allowed one of {allowed}"


def test_the_ocp_choices_are_enums_and_their_strings_are_accepted():
    o = OCPOptions(cov_scale="warm-start", hessian="limited-memory", relaxed_flow="linear")
    assert (o.cov_scale, o.hessian, o.relaxed_flow) == (CovScale.WARM_START, Hessian.LIMITED_MEMORY,
                                                       RelaxedFlow.LINEAR)
    assert o == OCPOptions(cov_scale=CovScale.WARM_START, hessian=Hessian.LIMITED_MEMORY,
                           relaxed_flow=RelaxedFlow.LINEAR) and hash(o) == hash(dataclasses.replace(o))
    assert OCPOptions().cov_scale == "nominal"                      # a str: the records hold the plain value
    sc = Scenario().replace(horizon=1)
    with pytest.raises(ValueError, match=r"^mode = 'fix': allowed one of relaxed, fixed$"):
        transcribe(sc, 1, "fix")
    with pytest.raises(ValueError, match=r"^information = 'oracle': allowed one of clairvoyant, nominal$"):
        target_path(sc, None, "oracle", horizon=1)


def test_the_reference_rows_and_the_roles_come_from_the_settings_not_from_names():
    assert [c.modes for c in OCPChoice] == [(Mode.RELAXED, Mode.FIXED), (Mode.RELAXED,), (Mode.FIXED,), ()]
    assert [c.rows for c in OCPChoice] == [("ocp-relaxed", "ocp-fixed", "ocp-rounded"),
                                           ("ocp-relaxed", "ocp-rounded"), ("ocp-fixed",), ()]
    roles = Settings(methods=("rhao", "mpc-3"), ocp="fixed").roles()
    assert roles == {"rhao": Role.METHOD, "mpc-3": Role.METHOD, "ocp-fixed": Role.REFERENCE,
                     "lower-bound": Role.BOUND}
    assert Settings(methods=("b1-static",), ocp="none", bound=False).roles() == {"b1-static": Role.METHOD}


I = "allowed an integer from"


@pytest.mark.parametrize("cls, kw, message", [
    (Selection, {"horizon": 0}, "--horizon = 0: allowed an integer >= 1"),
    (Selection, {"runs": 2.5}, "--runs = 2.5: allowed an integer >= 1"),
    (Settings, {"seed": -1}, f"--seed = -1: {I} 0 to {I64} (a TOML integer, written to scenario.toml)"),
    (Settings, {"seed": I64 + 1}, f"--seed = {I64 + 1}: {I} 0 to {I64} (a TOML integer, written to scenario.toml)"),
    (Settings, {"ocp_time_limit": 0.0}, "--ocp-time-limit = 0.0: allowed a number > 0 (seconds)"),
    (Settings, {"ocp_time_limit": math.nan}, "--ocp-time-limit = nan: allowed a number > 0 (seconds)"),
    (Settings, {"ocp_max_iter": I32 + 1}, f"--ocp-max-iter = {I32 + 1}: {I} 1 to {I32} (Ipopt's int)"),
    (Settings, {"ocp_starts": MAX_STARTS + 1}, f"--ocp-starts = {MAX_STARTS + 1}: {I} 0 to {MAX_STARTS}"),
    (Settings, {"ocp_gap_tol": math.inf}, "--ocp-gap-tol = inf: allowed a finite number >= 0 (a fraction of the "
                                          "bound)"),
    (Settings, {"replicas": True}, "--replicas = True: allowed an integer from 1 to 1000"),
    (Settings, {"bound": "no"}, "--bound = 'no': allowed true or false (--bound or --no-bound)"),
    (Settings, {"method_time_limit": -1}, "--method-time-limit = -1: allowed a number of seconds from 0 (no limit) "
                                          "to 604800"),
    (Settings, {"methods": ""}, f"--methods: empty; allowed a comma list of {METHOD_NAMES}"),
    (Settings, {"methods": "rhao,nope"}, f"--methods: unknown method 'nope'; allowed a comma list of {METHOD_NAMES}"),
    (Settings, {"methods": "mpc-0"}, f"--methods: unknown method 'mpc-0'; allowed a comma list of {METHOD_NAMES}"),
    (Settings, {"methods": "a b:C"}, f"--methods: 'a b:C' is not package.module:Class; allowed a comma list of "
                                     f"{METHOD_NAMES}"),
    (Execution, {"jobs": 0}, "--jobs = 0: allowed an integer from 1 to 1024"),
    (Execution, {"worker_timeout": MAX_WORKER_TIMEOUT + 1}, "--worker-timeout = 604801.0: allowed a number of "
                                                            "seconds > 0 and <= 604800"),
    (Execution, {"scheduler": "tcp://a b"}, "--scheduler 'tcp://a b': contains white space; allowed an address "
                                            "such as tcp://10.0.0.5:8786"),
    (Execution, {"scheduler": "tcp://h:1", "jobs": 3}, "--jobs and --scheduler: allowed one of them (the cluster "
                                                       "decides its own workers)"),
])
def test_a_value_out_of_range_is_one_line_naming_the_option_and_its_range(cls, kw, message):
    assert refusal(cls, **kw) == message


def test_the_ends_of_every_range_are_accepted():
    Settings(seed=I64, ocp_time_limit=1e-9, ocp_max_iter=I32, ocp_starts=MAX_STARTS, ocp_gap_tol=0.0,
             method_time_limit=0.0, replicas=1000)
    Settings(seed=0, ocp_max_iter=1, ocp_starts=0, ocp_gap_tol=1e300)
    Execution(jobs=1024, worker_timeout=MAX_WORKER_TIMEOUT)
    Execution(scheduler="inproc://x")
    assert Selection(horizon=1, runs=1).scenario() == Scenario().replace(horizon=1, runs=1)


def test_the_settings_are_frozen_and_a_replace_is_checked_again():
    s = Settings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3
    assert s.replace(seed=3).seed == 3 and s.seed == 0
    with pytest.raises(UsageError, match="--ocp = 'all'"):
        s.replace(ocp="all")


def test_the_methods_are_normalised_to_a_tuple():
    assert Settings(methods=" rhao , b1-static,,rhao,mpc-3 ").methods == ("rhao", "b1-static", "mpc-3")
    assert Settings(methods=["b3-greedy", "rhao"]).methods == ("b3-greedy", "rhao")
    assert Settings().methods == BASELINES


def test_the_command_line_maps_onto_the_settings_and_back():
    """Every option of the parser is a field, with the field's default; a record read back gives the same
    settings, and the enums are their strings in the record."""
    assert Settings(**parse([]).of(Settings)) == Settings()
    argv = ["--seed", "7", "--methods", "rhao,mpc-4", "--ocp", "relaxed", "--information", "nominal",
            "--ocp-time-limit", "3", "--ocp-max-iter", "11", "--ocp-starts", "0", "--ocp-gap-tol", "0",
            "--method-time-limit", "2.5", "--replicas", "2", "--no-bound"]
    s = Settings(**parse(argv).of(Settings))
    assert s == Settings(seed=7, methods=("rhao", "mpc-4"), ocp=OCPChoice.RELAXED, information=Information.NOMINAL,
                         ocp_time_limit=3.0, ocp_max_iter=11, ocp_starts=0, ocp_gap_tol=0.0, method_time_limit=2.5,
                         replicas=2, bound=False)
    record = s.record()
    assert record["ocp"] == "relaxed" and type(record["ocp"]) is str and record["methods"] == ["rhao", "mpc-4"]
    assert Settings.from_record(record) == s
    assert Settings.from_record(s.record(resumable=False)) == s.replace(method_time_limit=600.0)
    assert set(resumable()) == {"method_time_limit", "jobs", "scheduler", "worker_timeout", "quiet", "yes"}


def test_a_typo_on_the_command_line_is_one_line_exit_2_naming_the_allowed_values(capsys, tmp_path):
    from compare.cli import main

    assert main(["--ocp", "maybe", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == "compare: error: --ocp = 'maybe': allowed one of both, relaxed, fixed, none\n"
    assert main(["sweep", "N=2", "--information", "oracle", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == ("compare sweep: error: --information = 'oracle': allowed one of clairvoyant, "
                                       "nominal\n")
    assert list(tmp_path.iterdir()) == []


def test_the_help_shows_each_default_once(capsys):
    with pytest.raises(SystemExit):
        parse(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: 0.02)" in text and "(default: both)" in text and text.count("(default: both)") == 1
    assert "default: the scenario's, 60" in text and "(default: None)" not in text and "(default: False)" not in text


MODULE = '''
import numpy as np
from rhao import Policy


class Hover(Policy):
    name = "hover-options-test"

    def step(self, obs):
        raise NotImplementedError


Alias = Hover
'''


@pytest.fixture
def own_module(tmp_path, monkeypatch):
    (tmp_path / "own_policies_for_options.py").write_text(textwrap.dedent(MODULE))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", os.getcwd(), str(tmp_path))])
    yield "own_policies_for_options"
    sys.modules.pop("own_policies_for_options", None)


def test_a_module_class_method_is_found_in_the_current_folder(own_module, tmp_path):
    first = sys.path[0]
    s = Settings(methods=f"rhao,{own_module}:Hover")
    assert own_module not in sys.modules                               # built: nothing imported yet
    s.resolve_methods()
    assert s.method_rows() == ["rhao", "hover-options-test"]
    assert sys.path[0] == first and sys.path[1] == str(tmp_path)      # after the script's folder, as `python -m`
    Settings(methods=f"{own_module}:Hover").resolve_methods()          # already there: not added twice
    assert sys.path.count(str(tmp_path)) == 1


def test_built_in_methods_leave_sys_path_alone(own_module):
    before = list(sys.path)
    Settings(methods="rhao,b1-static").resolve_methods()
    assert sys.path == before


def test_two_methods_of_one_name_are_refused(own_module):
    with pytest.raises(UsageError) as info:
        Settings(methods=f"{own_module}:Hover,rhao,{own_module}:Alias").resolve_methods()
    assert str(info.value) == (f"--methods: '{own_module}:Alias' and '{own_module}:Hover' are both named "
                               "'hover-options-test'")


def test_a_spec_that_does_not_import_names_its_module(own_module):
    with pytest.raises(UsageError) as info:
        Settings(methods="no_such_module_xyz:Thing").resolve_methods()
    assert str(info.value) == (f"--methods: 'no_such_module_xyz:Thing': cannot import module 'no_such_module_xyz'; "
                               f"allowed a comma list of {METHOD_NAMES}")


def test_a_scheduler_without_dask_distributed(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)        # `import distributed` raises ImportError
    with pytest.raises(UsageError) as info:
        Execution(scheduler="tcp://h:1").check_cluster()
    assert str(info.value) == f"--scheduler needs Dask distributed: {CLUSTER_HINT}"
    Execution().check_cluster()                                  # without --scheduler nothing is imported


def test_first_difference():
    assert first_difference({}, {}) == ""
    assert first_difference({"a": 1, "b": {"c": 2}}, {"a": 1, "b": {"c": 2}}) == ""
    assert first_difference({"a": 1}, {"a": 2}) == "a = 1, the interrupted run's 2"
    mine = {"z": 1, "fleet": {"n_muav": 3, "v_max": 25.0}, "b": {"q": [1, 2]}}
    stored = {"z": 2, "fleet": {"n_muav": 3, "v_max": 20.0}, "b": {"q": [1, 2]}}
    assert first_difference(mine, stored) == "fleet.v_max = 25.0, the interrupted run's 20.0"   # sorted, dotted
    assert first_difference({"a": 1, "n": 0}, {"a": 1}) == "n = 0, the interrupted run's None"
    assert first_difference({"t": {"x": 1}}, {"t": 5}) == "t = {'x': 1}, the interrupted run's 5"
