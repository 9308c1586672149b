"""The options `compare` and `compare sweep` share (`compare.options`): the parent parser's defaults and types,
`check`'s one-line refusal of every bad value (the exact text, at each end of each allowed range),
`check_executor`, `parse_methods`, `first_difference` and the help formatter.  No comparison runs."""

import argparse
import math
import os
import sys
import textwrap

import pytest

from compare.engine import CLUSTER_HINT, UsageError
from compare.experiment import BASELINES, DEFAULT_GAP_TOL
from compare.options import (
    MAX_STARTS,
    MAX_WORKER_TIMEOUT,
    HelpFormatter,
    check,
    check_executor,
    common_parser,
    first_difference,
    parse_methods,
    resumable_flags,
)
from ocp import Scenario
from ocp.reference import DEFAULT_STARTS
from rhao.simulate import METHOD_NAMES

I64 = 2 ** 63 - 1
I32 = 2 ** 31 - 1


def parse(*argv):
    """Parsed arguments of a command built on the common parser, as `compare` builds its own."""
    p = argparse.ArgumentParser(parents=[common_parser()], allow_abbrev=False)
    p.error = lambda message: (_ for _ in ()).throw(UsageError(message))
    return p.parse_args(list(argv))


def refusal(*argv) -> str:
    with pytest.raises(UsageError) as info:
        check(parse(*argv))
    text = str(info.value)
    assert "\n" not in text
    return text


def test_the_defaults_of_every_common_option():
    a = parse()
    assert vars(a) == {
        "horizon": None, "runs": None, "seed": 0, "methods": ",".join(BASELINES), "ocp": "both",
        "information": "clairvoyant", "ocp_time_limit": 60.0, "ocp_max_iter": 3000, "ocp_starts": DEFAULT_STARTS,
        "ocp_gap_tol": DEFAULT_GAP_TOL, "method_time_limit": 600.0, "replicas": 4, "bound": True,
        "config": None, "jobs": 1,
        "scheduler": None, "worker_timeout": 120.0, "quiet": False, "yes": False}
    assert DEFAULT_GAP_TOL == 0.02 and DEFAULT_STARTS == 4


def test_the_types_flags_and_choices():
    a = parse("--horizon", "3", "--runs", "2", "--seed", "5", "--ocp-time-limit", "1.5", "--ocp-max-iter", "7",
              "--ocp-starts", "2", "--ocp-gap-tol", "0.5", "--no-bound", "--jobs", "2",
              "--worker-timeout", "3", "--quiet", "--yes", "--ocp", "fixed", "--information", "nominal",
              "--config", "x.toml", "--scheduler", "tcp://h:1", "--methods", "rhao")
    assert (a.horizon, a.runs, a.seed, a.ocp_max_iter, a.ocp_starts, a.jobs) == (3, 2, 5, 7, 2, 2)
    assert all(type(v) is int for v in (a.horizon, a.runs, a.seed, a.ocp_max_iter, a.ocp_starts, a.jobs))
    assert (a.ocp_time_limit, a.ocp_gap_tol, a.worker_timeout) == (1.5, 0.5, 3.0)
    assert type(a.worker_timeout) is float and type(a.ocp_time_limit) is float and type(a.ocp_gap_tol) is float
    assert (a.bound, a.quiet, a.yes) == (False, True, True)
    assert (a.ocp, a.information, a.scheduler, a.methods) == ("fixed", "nominal", "tcp://h:1", "rhao")
    assert isinstance(a.config, os.PathLike) and str(a.config) == "x.toml"
    assert parse("--bound").bound is True
    for choice in ("both", "relaxed", "fixed", "none"):
        assert parse("--ocp", choice).ocp == choice
    for bad in (["--horizon", "2.5"], ["--jobs", "x"], ["--hor", "3"], ["--ocp-time", "3"]):   # no abbreviation
        with pytest.raises(UsageError):
            parse(*bad)
    assert refusal("--ocp", "all") == "--ocp = 'all': allowed one of both, relaxed, fixed, none"   # `check`'s, as
    assert refusal("--information", "oracle") == "--information = 'oracle': allowed one of clairvoyant, nominal"


@pytest.mark.parametrize("argv, message", [
    (["--horizon", "0"], "--horizon = 0: allowed an integer >= 1"),
    (["--horizon", "-3"], "--horizon = -3: allowed an integer >= 1"),
    (["--runs", "0"], "--runs = 0: allowed an integer >= 1"),
    (["--seed", "-1"], f"--seed = -1: allowed an integer from 0 to {I64} (a TOML integer, written to scenario.toml)"),
    (["--seed", str(I64 + 1)],
     f"--seed = {I64 + 1}: allowed an integer from 0 to {I64} (a TOML integer, written to scenario.toml)"),
    (["--ocp-time-limit", "0"], "--ocp-time-limit = 0.0: allowed a number > 0 (seconds)"),
    (["--ocp-time-limit", "-1"], "--ocp-time-limit = -1.0: allowed a number > 0 (seconds)"),
    (["--ocp-time-limit", "nan"], "--ocp-time-limit = nan: allowed a number > 0 (seconds)"),
    (["--ocp-max-iter", "0"], f"--ocp-max-iter = 0: allowed an integer from 1 to {I32} (Ipopt's int)"),
    (["--ocp-max-iter", str(I32 + 1)], f"--ocp-max-iter = {I32 + 1}: allowed an integer from 1 to {I32} (Ipopt's int)"),
    (["--jobs", "0"], "--jobs = 0: allowed an integer from 1 to 1024"),
    (["--jobs", "1025"], "--jobs = 1025: allowed an integer from 1 to 1024"),
    (["--worker-timeout", "0"], "--worker-timeout = 0.0: allowed a number of seconds > 0 and <= 604800"),
    (["--worker-timeout", "604800.5"], "--worker-timeout = 604800.5: allowed a number of seconds > 0 and <= 604800"),
    (["--worker-timeout", "nan"], "--worker-timeout = nan: allowed a number of seconds > 0 and <= 604800"),
    (["--ocp-starts", "-1"], "--ocp-starts = -1: allowed an integer from 0 to 1000"),
    (["--ocp-starts", "1001"], "--ocp-starts = 1001: allowed an integer from 0 to 1000"),
    (["--ocp-gap-tol", "-0.5"], "--ocp-gap-tol = -0.5: allowed a finite number >= 0 (a fraction of the bound)"),
    (["--ocp-gap-tol", "inf"], "--ocp-gap-tol = inf: allowed a finite number >= 0 (a fraction of the bound)"),
    (["--ocp-gap-tol", "nan"], "--ocp-gap-tol = nan: allowed a finite number >= 0 (a fraction of the bound)"),
    (["--methods", ""], f"--methods: empty; allowed a comma list of {METHOD_NAMES}"),
    (["--methods", " , ,"], f"--methods: empty; allowed a comma list of {METHOD_NAMES}"),
    (["--methods", "rhao,nope"], f"--methods: unknown method 'nope'; allowed a comma list of {METHOD_NAMES}"),
    (["--methods", "mpc-0"], f"--methods: unknown method 'mpc-0'; allowed a comma list of {METHOD_NAMES}"),
    (["--scheduler", "tcp://h:1", "--jobs", "2"],
     "--jobs and --scheduler: allowed one of them (the cluster decides its own workers)"),
    (["--scheduler", "ftp://h:1"],
     "--scheduler 'ftp://h:1': unknown protocol 'ftp'; allowed tcp, tls, inproc, ucx, ws, wss "
     "(allowed an address such as tcp://10.0.0.5:8786)"),
])
def test_every_bad_value_is_one_line_naming_the_option_and_its_range(argv, message):
    assert refusal(*argv) == message


def test_the_ends_of_every_range_are_accepted():
    sc = check(parse("--horizon", "1", "--runs", "1", "--seed", str(I64), "--ocp-time-limit", "1e-9",
                     "--ocp-max-iter", str(I32), "--jobs", "1024", "--worker-timeout", str(MAX_WORKER_TIMEOUT),
                     "--ocp-starts", str(MAX_STARTS), "--ocp-gap-tol", "0"))
    assert (sc.horizon, sc.runs) == (1, 1)
    assert MAX_WORKER_TIMEOUT == 7 * 86400 and MAX_STARTS == 1000
    check(parse("--seed", "0", "--ocp-max-iter", "1", "--ocp-starts", "0", "--worker-timeout", "1e-9",
                "--ocp-gap-tol", "1e300"))


def test_the_checks_come_in_order_first_bad_option_named():
    # horizon before runs before seed before the time limit before max-iter before the executor before starts ...
    chain = [("--horizon", "0"), ("--runs", "0"), ("--seed", "-1"), ("--ocp-time-limit", "0"), ("--ocp-max-iter", "0"),
             ("--jobs", "0"), ("--ocp-starts", "-1"), ("--ocp-gap-tol", "-1"), ("--methods", ",")]
    for i, (flag, _) in enumerate(chain):
        argv = [x for pair in chain[i:] for x in pair]
        assert refusal(*argv).startswith(flag), (flag, argv)


def test_the_scenario_with_the_horizon_and_runs_given(tmp_path):
    default = Scenario()
    assert (default.horizon, default.runs) == (60, 10)
    sc = check(parse())
    assert sc == default
    assert check(parse("--horizon", "7")) == default.replace(horizon=7)
    assert check(parse("--runs", "3")) == default.replace(runs=3)
    assert check(parse("--horizon", "7", "--runs", "3")) == default.replace(horizon=7, runs=3)
    cfg = tmp_path / "c.toml"
    cfg.write_text("horizon = 5\nruns = 4\n[fleet]\nn_muav = 2\n")
    from_file = check(parse("--config", str(cfg)))
    assert (from_file.horizon, from_file.runs, from_file.fleet.n_muav) == (5, 4, 2)
    assert check(parse("--config", str(cfg), "--runs", "2")) == from_file.replace(runs=2)


def test_methods_are_normalised_to_a_tuple():
    a = parse("--methods", " rhao , b1-static,,rhao,mpc-3 ")
    check(a)
    assert a.methods == ("rhao", "b1-static", "mpc-3")
    a = parse()
    a.methods = ["b3-greedy", "rhao"]                     # the API passes a sequence
    check(a)
    assert a.methods == ("b3-greedy", "rhao")


def test_parse_methods():
    assert parse_methods("rhao") == ("rhao",)
    assert parse_methods(" b2-deflect ,rhao, b2-deflect,, rhao-mm ,") == ("b2-deflect", "rhao", "rhao-mm")
    assert parse_methods("") == () and parse_methods(" , ") == ()
    assert parse_methods(",".join(BASELINES)) == BASELINES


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
    a = parse("--methods", f"rhao,{own_module}:Hover")
    check(a)
    assert a.methods == ("rhao", f"{own_module}:Hover")
    assert sys.path[0] == first and sys.path[1] == str(tmp_path)      # after the script's folder, as `python -m`
    assert sys.path.count(str(tmp_path)) == 1
    check(parse("--methods", f"{own_module}:Hover"))                  # already there: not added twice
    assert sys.path.count(str(tmp_path)) == 1


def test_built_in_methods_leave_sys_path_alone(own_module):
    before = list(sys.path)
    check(parse("--methods", "rhao,b1-static"))
    assert sys.path == before


def test_two_methods_of_one_name_are_refused(own_module):
    assert refusal("--methods", f"{own_module}:Hover,rhao,{own_module}:Alias") == (
        f"--methods: '{own_module}:Alias' and '{own_module}:Hover' are both named 'hover-options-test'")


def test_a_spec_that_does_not_import_names_its_module(own_module):
    assert refusal("--methods", "no_such_module_xyz:Thing") == (
        f"--methods: 'no_such_module_xyz:Thing': cannot import module 'no_such_module_xyz'; allowed a comma list of "
        f"{METHOD_NAMES}")


def ns(**kw):
    base = {"jobs": 1, "worker_timeout": 120.0, "scheduler": None}
    return argparse.Namespace(**{**base, **kw})


def test_check_executor_alone():
    check_executor(ns())
    check_executor(ns(jobs=1024, worker_timeout=MAX_WORKER_TIMEOUT))
    check_executor(ns(scheduler="tcp://10.0.0.5:8786"))
    check_executor(ns(scheduler="inproc://x"))
    for kw, message in [
        ({"jobs": 0}, "--jobs = 0: allowed an integer from 1 to 1024"),
        ({"worker_timeout": -1.0}, "--worker-timeout = -1.0: allowed a number of seconds > 0 and <= 604800"),
        ({"worker_timeout": math.inf}, "--worker-timeout = inf: allowed a number of seconds > 0 and <= 604800"),
        ({"scheduler": "tcp://a b"},
         "--scheduler 'tcp://a b': contains white space; allowed an address such as tcp://10.0.0.5:8786"),
        ({"scheduler": ""}, "--scheduler '': empty; allowed an address such as tcp://10.0.0.5:8786"),
        ({"scheduler": "tcp://h:1", "jobs": 3},
         "--jobs and --scheduler: allowed one of them (the cluster decides its own workers)"),
    ]:
        with pytest.raises(UsageError) as info:
            check_executor(ns(**kw))
        assert str(info.value) == message
    # the address is checked before the pairing with --jobs
    with pytest.raises(UsageError, match="unknown protocol"):
        check_executor(ns(scheduler="ftp://h:1", jobs=2))


def test_a_scheduler_without_dask_distributed(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)        # `import distributed` raises ImportError
    with pytest.raises(UsageError) as info:
        check_executor(ns(scheduler="tcp://h:1"))
    assert str(info.value) == f"--scheduler needs Dask distributed: {CLUSTER_HINT}"
    assert CLUSTER_HINT == "pip install 'rhao-bench[cluster]'"
    check_executor(ns())                                         # without --scheduler nothing is imported


def test_first_difference():
    assert first_difference({}, {}) == ""
    assert first_difference({"a": 1, "b": {"c": 2}}, {"a": 1, "b": {"c": 2}}) == ""
    assert first_difference({"a": 1}, {"a": 2}) == "a = 1, the interrupted run's 2"
    assert first_difference({"a": "x"}, {"a": "y"}) == "a = 'x', the interrupted run's 'y'"
    # keys in sorted order, nested keys dotted, the first one that differs
    mine = {"z": 1, "fleet": {"n_muav": 3, "v_max": 25.0}, "b": {"q": [1, 2]}}
    stored = {"z": 2, "fleet": {"n_muav": 3, "v_max": 20.0}, "b": {"q": [1, 2]}}
    assert first_difference(mine, stored) == "fleet.v_max = 25.0, the interrupted run's 20.0"
    assert first_difference(mine, stored, "p.") == "p.fleet.v_max = 25.0, the interrupted run's 20.0"
    assert first_difference({"a": {"b": {"c": 1}}}, {"a": {"b": {"c": 0}}}) == "a.b.c = 1, the interrupted run's 0"
    # a key on one side only, a table against a value
    assert first_difference({"a": 1, "n": 0}, {"a": 1}) == "n = 0, the interrupted run's None"
    assert first_difference({"a": 1}, {"a": 1, "n": 0}) == "n = None, the interrupted run's 0"
    assert first_difference({"t": {"x": 1}}, {"t": 5}) == "t = {'x': 1}, the interrupted run's 5"
    # an equal nested table does not stop the search
    assert first_difference({"a": {"x": 1}, "b": 1}, {"a": {"x": 1}, "b": 2}) == "b = 1, the interrupted run's 2"


def test_the_help_shows_a_default_once():
    fmt = HelpFormatter("prog")
    actions = {a.dest: a for a in common_parser()._actions}

    def shown(dest):
        return fmt._get_help_string(actions[dest]) % vars(actions[dest])

    assert shown("ocp_max_iter").endswith("scored and reported as such (default: 3000)")
    assert shown("worker_timeout").endswith("connect, s (default: 120.0)")
    assert shown("ocp").endswith("(default: both)")
    # the help text states it already, or there is no default to show
    assert shown("horizon") == "mission horizon T in slots (default: the scenario's, 60)"
    assert shown("bound").endswith("(default: on)") and "(default: True)" not in shown("bound")
    assert shown("quiet") == "no progress bar and no summary table"          # default False
    assert shown("scheduler").endswith("needs pip install 'rhao-bench[cluster]'")      # default None
    suppressed = argparse.Action(["--x"], "x", default=argparse.SUPPRESS, help="hidden")
    assert fmt._get_help_string(suppressed) == "hidden"
    assert fmt._get_help_string(argparse.Action(["--y"], "y", default=3)) == " (default: %(default)s)"


def test_a_default_of_zero_is_shown():
    """0 == False in Python: a zero default is a default to show, not a flag's False."""
    actions = {a.dest: a for a in common_parser()._actions}
    fmt = HelpFormatter("prog")
    assert fmt._get_help_string(actions["seed"]) % vars(actions["seed"]) == (
        "experiment seed; run r uses SeedSequence([seed, r]) (default: 0)")
    assert fmt._get_help_string(argparse.Action(["--z"], "z", default=0.0, help="z")) == "z (default: %(default)s)"
    assert fmt._get_help_string(argparse.Action(["--f"], "f", default=False, help="f")) == "f"


HELP = {   # what `compare --help` and `compare sweep --help` say of each common option: (metavar, text)
    "--horizon": (None, "mission horizon T in slots (default: the scenario's, 60)"),
    "--runs": (None, "Monte-Carlo realisations (per grid point in a sweep; default: the scenario's, 10)"),
    "--seed": (None, "experiment seed; run r uses SeedSequence([seed, r])"),
    "--methods": (None, f"comma list of closed-loop methods, of {METHOD_NAMES}: e.g. mpc-5, or mypkg.mymod:MyPolicy "
                        "for any importable rhao.Policy subclass (docs/methods.md)"),
    "--ocp": ("{both,relaxed,fixed,none}", "whole-horizon reference: relaxed and/or fixed admission (plus the "
                                           "rounded repair); none: no gaps (a sweep plots the ratio to each run's "
                                           "best method instead)"),
    "--information": ("{clairvoyant,nominal}", "what the OCP plans on: the realised target path (clairvoyant) or "
                                               "the prior-mean path"),
    "--ocp-time-limit": (None, "Ipopt wall-time limit per OCP solve, s; a truncated solve is scored and reported as "
                               "such"),
    "--ocp-max-iter": (None, "Ipopt iteration limit per OCP solve; a truncated solve is scored and reported as such"),
    "--ocp-starts": ("K", "diverse formations in the reference's multi-start of fixed-mode solves, besides the "
                          "pursuit plan and the best heuristic's schedule (ocp.reference.diverse_starts)"),
    "--ocp-gap-tol": ("TOL", "stop the reference's multi-starts once a feasible plan is within this fraction above "
                             "the run's certified lower bound (0: solve every start; without --bound every start is "
                             "solved)"),
    "--method-time-limit": ("S", "wall-time limit of a closed-loop method for its start and for each slot's "
                                 "decision, s (0: none); a method over it gets an error row for the run "
                                 "(docs/faults.md)"),
    "--replicas": ("R", "closed-loop trajectories per run and method: replica k >= 1 starts the estimator perturbed "
                        "by a relative 1e-12, so the spread says how much of a trajectory is chance; the reference "
                        "and the bound are shared"),
    "--bound": (None, "compute each run's certified lower bound on (P) (ocp.lower_bound), so every gap is a bracket "
                      "(default: on)"),
    "--config": (None, "TOML file of scenario overrides"),
    "--jobs": (None, "parallel worker processes (results identical to --jobs 1)"),
    "--scheduler": ("ADDRESS", "run the tasks on the Dask distributed cluster at ADDRESS (e.g. tcp://10.0.0.5:8786) "
                               "instead of local processes; needs pip install 'rhao-bench[cluster]'"),
    "--worker-timeout": ("S", "with --scheduler: how long to wait for the first worker to connect, s"),
    "--quiet": (None, "no progress bar and no summary table"),
    "--yes": (None, "run even above 1,000,000 agent-slots, sum of (N + M) T over the runs (docs/scenario.md)"),
}


def test_the_help_of_every_common_option():
    actions = common_parser()._actions
    assert [a.option_strings[0] for a in actions] == list(HELP)
    for a in actions:
        assert (a.metavar, a.help) == HELP[a.option_strings[0]], a.option_strings[0]
    assert [a.option_strings for a in actions if len(a.option_strings) > 1] == [["--bound", "--no-bound"]]
    usage = argparse.ArgumentParser(prog="p", parents=[common_parser()], add_help=False).format_usage()
    for flag, meta in (("--ocp-starts", "K"), ("--ocp-gap-tol", "TOL"), ("--scheduler", "ADDRESS"),
                       ("--worker-timeout", "S"), ("--horizon", "HORIZON"), ("--ocp", "{both,relaxed,fixed,none}"),
                       ("--information", "{clairvoyant,nominal}")):
        assert f"[{flag} {meta}]" in usage
    assert "[--quiet]" in usage and "[--bound | --no-bound]" in usage and "[--yes]" in usage


def test_the_resumable_options_as_the_help_names_them():
    assert resumable_flags() == "--jobs, --scheduler, --worker-timeout, --quiet, --yes and --method-time-limit"
