"""Every valid scenario gives a finite score or a named error (docs/scenario.md).

Hypothesis draws scenario fields within their declared ranges (boundaries included, log-uniform over positive
ranges): each draw is either rejected by the scenario with a `ScenarioError` naming a field, or every method
runs on it to a finite score with a non-error status (`ocp.evaluate.numerical_fault` turns anything else into
``error: numerical: ...``).  Short horizon, no OCP and no bound, so that a few dozen draws take seconds;
the OCP and the bound are in the slow variant."""

import math
import re
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from compare.experiment import Task, run_task
from compare.settings import BASELINES, Settings
from ocp import Scenario, ScenarioError
from ocp.scenario import SECTIONS, ranges_table

FIELDS = {f.name: f for f in fields(Scenario) if f.name not in SECTIONS}
FIELDS.update({f"{name}.{g.name}": g for name, cls in SECTIONS.items() for g in fields(cls)})
# Kept at the test's size: the horizon and runs are fixed below, the fleet small (each MUAV is a SOCP block);
# the explicit layouts are drawn through the radii instead.
SKIP = {"horizon", "runs", "fleet.muav_initial_xy", "fleet.cuav_initial_xy"}
SMALL_INT = {"fleet.n_muav": (1, 5), "fleet.n_cuav": (0, 4)}
NAMES = sorted(set(FIELDS) - SKIP)


def _type(name: str) -> str:
    t = FIELDS[name].type
    return t if isinstance(t, str) else t.__name__


def _number(name: str):
    m = FIELDS[name].metadata
    lo = -1e6 if m["lo"] is None else float(m["lo"])          # unbounded: the phases, in degrees
    hi = 1e6 if m["hi"] is None else float(m["hi"])
    magnitude = st.floats(math.log10(lo) if lo > 0 else -12, math.log10(hi)).map(lambda e: 10.0 ** e)
    values = st.one_of(st.just(lo), st.just(hi), st.just(0.0), magnitude, magnitude.map(lambda v: -v))
    return values.filter(lambda v: (lo < v if m["lo_open"] else lo <= v) and (v < hi if m["hi_open"] else v <= hi))


def _value(name: str):
    kind, m = _type(name), FIELDS[name].metadata
    if kind == "bool":
        return st.booleans()
    if kind == "str":
        return st.sampled_from(m["lo"])
    if kind == "int":
        return st.integers(*SMALL_INT.get(name, (m["lo"], m["hi"])))
    if kind.startswith("tuple[float"):
        return st.lists(_number(name), min_size=m["length"], max_size=m["length"])
    return _number(name)


CHANGES = st.lists(st.sampled_from(NAMES), min_size=1, max_size=5, unique=True).flatmap(
    lambda names: st.fixed_dictionaries({n: _value(n) for n in names}))
FIELD_NAMED = re.compile(r"^(grid point .*: )?(\w+(\.\w+)?(\[\d+\])?( =|:| has)|unknown scenario field)")


def _finite_or_named(changes: dict, **task) -> None:
    try:
        sc = Scenario().replace(horizon=3, runs=1, **changes)
    except ScenarioError as exc:
        assert FIELD_NAMED.match(str(exc)) and "\n" not in str(exc), str(exc)
        return
    runs = run_task(Task(sc, 0, Settings(methods=BASELINES, **task))).runs
    broken = runs[~np.isfinite(runs["mean_rho"].astype(float)) | runs["status"].str.startswith("error")]
    assert broken.empty, f"{changes}: {list(zip(broken['method'], broken['status'], strict=True))}"


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(changes=CHANGES)
def test_every_valid_draw_gives_finite_scores_or_a_named_error(changes, capsys):
    _finite_or_named(changes, ocp="none", bound=False)
    assert capsys.readouterr().err == ""                       # and no solver chatter on stderr


def _bounds(name: str) -> list:
    """The field's extreme allowed values (just inside an open bound; the fleet at the test's size)."""
    kind, m = _type(name), FIELDS[name].metadata
    if kind == "bool":
        return [True, False]
    if kind == "str":
        return list(m["lo"])
    if kind == "int":
        return list(SMALL_INT.get(name, (m["lo"], m["hi"])))
    lo = -1e6 if m["lo"] is None else (math.nextafter(m["lo"], math.inf) if m["lo_open"] else m["lo"])
    hi = 1e6 if m["hi"] is None else (math.nextafter(m["hi"], -math.inf) if m["hi_open"] else m["hi"])
    return [[v] * m["length"] for v in (lo, hi)] if m["length"] else [lo, hi]


@pytest.mark.parametrize("name", NAMES)
def test_every_field_at_the_ends_of_its_range_gives_finite_scores_or_a_named_error(name, capsys):
    for value in _bounds(name):
        _finite_or_named({name: value}, ocp="none", bound=False)
    assert capsys.readouterr().err == ""


@pytest.mark.slow
@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(changes=CHANGES)
def test_every_valid_draw_gives_finite_scores_with_the_ocp_and_the_bound(changes):
    _finite_or_named(changes, ocp="both", bound=True, ocp_starts=0)


@pytest.mark.parametrize("name", [n for n in NAMES if _type(n) in ("int", "float") or _type(n).startswith("tuple[f")])
def test_just_outside_every_declared_range_is_rejected_naming_the_field(name):
    m = FIELDS[name].metadata
    below = [] if m["lo"] is None else [m["lo"] if m["lo_open"] else (m["lo"] - 1 if _type(name) == "int"
                                                                      else m["lo"] - max(abs(m["lo"]), 1) * 1e-9)]
    above = [] if m["hi"] is None else [m["hi"] if m["hi_open"] else (m["hi"] + 1 if _type(name) == "int"
                                                                      else m["hi"] * (1 + 1e-9) + 1e-300)]
    assert below or above or name.endswith("phase_deg"), f"{name} has no declared range"
    for v in below + above:
        value = [v] * m["length"] if m["length"] else ([[v, v]] * 2 if "initial_xy" in name else v)
        with pytest.raises(ScenarioError, match=re.escape(name)):
            Scenario().replace(**{name: value})


def test_the_docs_list_every_range():
    """docs/scenario.md's table is generated from the same metadata as validation; keep it in step."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "scenario.md").read_text()
    assert ranges_table() in text, "regenerate it: python -c 'from ocp.scenario import ranges_table; ...'"
