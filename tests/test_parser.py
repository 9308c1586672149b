"""`compare.parser`: the command line of both commands made from the settings' fields; argparse's errors as one-line
`UsageError`s, an unknown option named with the closest known one, no abbreviations, only the options given
returned, and ``--help`` answered without the heavy imports."""

import subprocess
import sys
from pathlib import Path

import pytest

from compare.errors import UsageError
from compare.parser import parse


def error_of(argv):
    with pytest.raises(UsageError) as info:
        parse(argv)
    assert "\n" not in str(info.value)
    return str(info.value)


def test_parser_errors_are_usage_errors_of_one_line():
    assert parse(["--horizon", "3", "--jobs=2"]).given == {"horizon": 3, "jobs": 2}
    assert error_of(["--horizon", "x"]) == "argument --horizon: invalid int value: 'x'"
    assert error_of(["--worker"]) == "unrecognized arguments: --worker (did you mean --worker-timeout?)"
    assert error_of(["--jo=3"]) == "unrecognized arguments: --jo (did you mean --jobs?)"
    assert error_of(["--jobs=1=2"]) == "argument --jobs: invalid int value: '1=2'"   # the name ends at the first =
    assert error_of(["--zzzzzz", "1"]) == "unrecognized arguments: --zzzzzz"           # nothing close enough
    # an abbreviation is an unknown option, not the option it abbreviates
    assert error_of(["--hor", "3"]).startswith("unrecognized arguments: --hor")
    assert error_of(["sweep", "N=2", "--ocp-time", "3"]).startswith("unrecognized arguments: --ocp-time")
    with pytest.raises(UsageError):
        parse(["-q"])


def test_the_sweep_takes_its_grid_after_the_double_dash_too():
    assert parse(["sweep", "--seed", "1", "--", "N=2"]).given == {"seed": 1, "grid": ["N=2"]}


def test_parse_reads_sys_argv_by_default(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["compare", "--jobs", "5"])
    assert parse().given == {"jobs": 5}
    monkeypatch.setattr(sys, "argv", ["compare", "--jbs", "5"])
    assert error_of(None) == "unrecognized arguments: --jbs (did you mean --jobs?)"


def test_both_commands_have_every_option_of_the_settings():
    for argv in ([], ["sweep", "N=2"]):
        given = parse([*argv, "--config", "c.toml", "--no-bound", "--quiet", "--yes", "--scheduler", "tcp://h:1",
                       "--out", "o", "--resume", "o"]).given
        assert given["config"] == Path("c.toml") and given["bound"] is False and given["quiet"] and given["yes"]
        assert given["scheduler"] == "tcp://h:1" and given["out"] == given["resume"] == Path("o")


def test_help_answers_without_the_heavy_imports():
    """``compare --help`` imports neither numpy, CasADi, CVXPY nor pandas (it answered in 0.2 s of 2.1 s before)."""
    code = ("import sys\nfrom compare.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('numpy', 'casadi', 'cvxpy', 'pandas', 'scipy', 'matplotlib') if m in sys.modules]\n"
            "print('heavy:', heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parent.parent)
    assert out.returncode == 0 and "usage: compare" in out.stdout and out.stdout.endswith("heavy: []\n"), out
