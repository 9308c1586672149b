"""The grid of `compare sweep`: ``FIELD=V1,V2,...`` arguments -> {dotted scenario field: values} -> one validated
scenario per point (`parse_grid`, `grid_points`)."""

from __future__ import annotations

import dataclasses
import difflib
import itertools
from dataclasses import fields
from typing import TYPE_CHECKING, Any

from .errors import UsageError

if TYPE_CHECKING:
    from ocp import Scenario

# Short names a researcher types; the CSV and the figures always use the dotted scenario name.
ALIASES = {"N": "fleet.n_muav", "M": "fleet.n_cuav", "T": "horizon", "R_th": "radio.rate_min",
           "d_wpt": "energy.d_wpt", "B_trig": "energy.b_trig"}
NOT_SWEPT = {"runs": "the number of realisations is --runs, the same at every point"}



def _scenario_fields() -> dict[str, dataclasses.Field]:
    """Every scenario field by its dotted name (``horizon``, ``fleet.n_muav``, ...)."""
    from ocp.scenario import SECTIONS, Scenario

    out = {f.name: f for f in fields(Scenario) if f.name not in SECTIONS}
    for name, cls in SECTIONS.items():
        out.update({f"{name}.{f.name}": f for f in fields(cls)})
    return out


def _type_name(f: dataclasses.Field) -> str:
    return f.type if isinstance(f.type, str) else f.type.__name__


def resolve_field(name: str) -> str:
    """The dotted scenario name of a sweep field (aliases allowed); UsageError if it cannot be swept."""
    known = _scenario_fields()
    canonical = ALIASES.get(name, name)
    if canonical in NOT_SWEPT:
        raise UsageError(f"sweep field '{name}' cannot be swept: {NOT_SWEPT[canonical]}")
    if canonical not in known:
        close = difflib.get_close_matches(name, [*known, *ALIASES], n=1, cutoff=0.5)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise UsageError(f"sweep field '{name}' is not a scenario field{hint}; allowed: the dotted names of the "
                         f"scenario table in docs/model.md (e.g. fleet.n_muav, energy.d_wpt) or {', '.join(ALIASES)}")
    if _type_name(known[canonical]) not in ("int", "float", "bool", "str"):
        raise UsageError(f"sweep field '{canonical}' is a list; allowed: fields holding one number, boolean or "
                         "choice")
    return canonical


def _parse_value(text: str, kind: str) -> Any:
    """`text` in the field's type; text that does not parse is passed on as is, so that the scenario's
    own validation rejects it with the field's allowed range."""
    text = text.strip()
    if kind == "bool":
        return {"true": True, "false": False}.get(text.lower(), text)
    if kind == "str":
        return text
    try:
        return int(text) if kind == "int" else float(text)
    except ValueError:
        pass
    try:
        return float(text)                    # "2.5" for an integer field: "expected an integer, allowed ..."
    except ValueError:
        return text


def parse_grid(specs: list[str]) -> dict[str, list]:
    """``["fleet.n_muav=2,3", "energy.d_wpt=40,50"]`` -> {dotted field: values}, in the order given."""
    if not specs:
        raise UsageError("no sweep field given: allowed one or more FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)")
    known = _scenario_fields()
    grid: dict[str, list] = {}
    for spec in specs:
        name, eq, values = spec.partition("=")
        if not eq or not name.strip():
            raise UsageError(f"sweep '{spec}': expected FIELD=V1,V2,... (e.g. fleet.n_muav=2,3,4,6)")
        field = resolve_field(name.strip())
        if field in grid:
            raise UsageError(f"sweep field '{field}' is given twice: allowed once, with all its values")
        items = values.split(",")
        if not all(v.strip() for v in items):
            raise UsageError(f"sweep field '{field}': empty value in '{values}'; allowed a comma list of values")
        parsed = [_parse_value(v, _type_name(known[field])) for v in items]
        if len(set(map(repr, parsed))) != len(parsed):
            raise UsageError(f"sweep field '{field}': a value is given twice in '{values}'; allowed distinct values")
        grid[field] = parsed
    return grid


def grid_points(base: Scenario, grid: dict[str, list]) -> list[tuple[tuple, Scenario]]:
    """Every grid point (values in the grid's field order) with its validated scenario.

    Each value is first checked on its own, so that the error names the one bad value; then every
    combination, for the cross-field rules (e.g. the initial layout against d_safe)."""
    from ocp import ScenarioError

    for field, values in grid.items():
        for v in values:
            base.replace(**{field: v})
    out = []
    for combo in itertools.product(*grid.values()):
        point = dict(zip(grid, combo, strict=True))
        try:
            out.append((combo, base.replace(**point)))
        except ScenarioError as exc:
            where = ", ".join(f"{k}={v}" for k, v in point.items())
            raise ScenarioError(f"grid point {where}: {exc}") from None
    return out
