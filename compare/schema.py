"""The one schema of a comparison's tables: every column's type, unit and meaning.

The CSVs are written through it (`conform`: column order and types), ``datapackage.json`` is written from it
(`datapackage`: a Frictionless Data Package with a Table Schema per CSV), and docs/outputs.md quotes it
(`markdown`; a test checks the two agree).  Values are SI in every file (m, s, W, J); a gap is a fraction
(0.137 is 13.7 %), as the unit says.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from .tables import FEASIBLE_ONLY, SUMMARY_MEANS


@dataclass(frozen=True)
class Field:
    name: str
    type: str               # a Table Schema type: string, integer, number, boolean
    unit: str               # "" for a name, a count or an index
    description: str


def _f(name, type_, unit, description) -> Field:
    return Field(name, type_, unit, description)


RHO_UNIT = "m^2 + (m/s)^2"           # tr(J^-1) sums position (m^2) and velocity ((m/s)^2) variances
METHOD = _f("method", "string", "", "a closed-loop method, or a candidate of the run's whole-horizon reference: "
            "ocp-fixed (admission fixed to RHAO's schedule), ocp-relaxed (relaxed to [0, 1]), ocp-rounded (the "
            "relaxed admission rounded, or the base where better)")
RUN = _f("run", "integer", "", "the Monte-Carlo realisation r (common to every method; seeded by [seed, r])")
REPLICA = _f("replica", "integer", "", "replica k of the run: its estimator starts perturbed by a relative 1e-12 "
             "(k >= 1; 0 is unperturbed, and the reference's and the bound's rows carry 0)")
SLOT = _f("slot", "integer", "", "slot t; 0 is the initial state, 1..T the decided slots")
XYZ = [_f(c, "number", "m", f"{c} position") for c in "xyz"]
FRACTION = "1"

TABLES: dict[str, tuple[str, list[Field]]] = {
    "target": ("The realised (true) target path of each run, the same for every method.", [
        RUN, SLOT, *XYZ]),
    "muavs": ("One row per (method, run, slot, MUAV): position at the end of the slot, time split, WPT and charge.", [
        METHOD, RUN, SLOT, _f("muav", "integer", "", "MUAV index n"), *XYZ,
        _f("delta", "number", FRACTION, "sensing share delta_n of the slot (the rest is uplink)"),
        _f("wpt_from", "integer", "", "the CUAV with the largest admission a_nm in the slot; empty if none"),
        _f("wpt_power", "number", "W", "power sent to this MUAV, sum_m a_nm p_nm (before the efficiency zeta)"),
        _f("battery", "number", "J", "charge B_n[t] after the slot (below zero when the plan runs it dry)")]),
    "cuavs": ("One row per (method, run, slot, CUAV): position, power sent and charge.", [
        METHOD, RUN, SLOT, _f("cuav", "integer", "", "CUAV index m"), *XYZ,
        _f("wpt_power", "number", "W", "power this CUAV sends, sum_n a_nm p_nm"),
        _f("battery", "number", "J", "charge after the slot")]),
    "per_slot": ("One row per (method, run, slot): sensing quality and the lowest charge of each tier.", [
        METHOD, RUN, SLOT,
        _f("rho", "number", RHO_UNIT, "rho_t = tr(J[t]^-1), the PCRB trace (eq. pcrb_metric)"),
        _f("pos_bound", "number", "m", "sqrt of the position block's trace of J[t]^-1: the PCRB position bound"),
        _f("min_muav_battery", "number", "J", "lowest MUAV charge after the slot"),
        _f("min_cuav_battery", "number", "J", "lowest CUAV charge after the slot (empty with no CUAV)")]),
    "runs": ("One row per (method, run, replica): scores from the one evaluator, the bracket, feasibility, solver "
             "status.", [
        METHOD, RUN, REPLICA,
        _f("mean_rho", "number", RHO_UNIT, "(1/T) sum_t rho_t, the objective of (P)"),
        _f("mean_pos_bound", "number", "m", "mean PCRB position bound over slots 1..T"),
        _f("min_muav_battery", "number", "J", "lowest MUAV charge over the horizon"),
        _f("feasible", "boolean", "", "every residual of C1-C8, Ha and Hb at most 1e-6 and the score numerically "
           "sound"),
        _f("worst_constraint", "string", "", "the constraint with the largest residual (constraints.csv has all)"),
        _f("worst_residual", "number", FRACTION, "its residual, scaled as in ocp.evaluate (<= 1e-6 is satisfied)"),
        _f("violated_constraints", "integer", "", "how many of C1-C8, Ha and Hb are violated in some slot "
           "(constraints.csv)"),
        _f("depleted_muav", "integer", "", "the first MUAV whose charge goes below zero; empty if none"),
        _f("depletion_slot", "integer", "", "the slot in which it does; empty if none"),
        _f("status", "string", "", "solver or method status; 'error: ...' for a method that failed: it raised, "
           "ended its process, broke --method-time-limit or returned an invalid plan (no scores)"),
        _f("iterations", "integer", "", "solver iterations (Ipopt for the OCP, SOCPs for RHAO)"),
        _f("max_fractional", "number", FRACTION, "max min(a, 1 - a) over the admission: 0 for a binary schedule"),
        _f("fractional_admissions", "integer", "", "admission entries strictly between 0 and 1 (above tolerance)"),
        _f("socp_failures", "integer", "", "slots where RHAO's SOCP failed and the safe action was taken"),
        _f("starts", "integer", "", "OCP rows: solves of the reference's multi-start (it stops within --ocp-gap-tol "
                                    "of the bound)"),
        _f("starts_feasible", "integer", "", "OCP rows: the feasible ones"),
        _f("start_spread", "number", FRACTION, "OCP rows: worst / best - 1 of the feasible starts' mean rho"),
        _f("started_from", "string", "", "OCP rows: the start of the candidate's returned solve (the base: the best "
           "feasible solve of the multi-start)"),
        _f("admission_mode", "string", "", "OCP rows: the candidate's admission: fixed to RHAO's schedule, relaxed "
           "to [0, 1], fixed to the rounded relaxed one, or fixed to the base's"),
        _f("rounded", "boolean", "", "OCP rows: its admission is the relaxed solution's, rounded"),
        _f("lower_bound", "number", RHO_UNIT, "the run's certified lower bound on (P) (ocp.lower_bound); empty "
           "unless certified"),
        _f("bound_status", "string", "", "'certified (S)' or 'not certified (S)', S Clarabel's status or the "
           "fault; 'not computed (--no-bound)'"),
        _f("bound_correction", "number", RHO_UNIT, "Clarabel's dual objective minus the certified bound: what "
           "verifying its dual iterate costs (docs/reference.md)"),
        _f("bound_gap", "number", RHO_UNIT, "Clarabel's duality gap (primal - dual objective) at the bound"),
        _f("reference", "string", "", "the run's reference: the candidate (OCP row) that is its best feasible plan "
           "found, the lowest mean rho (not certified optimal: lower_bound is the certified side)"),
        _f("gap", "number", FRACTION, "mean_rho / reference - 1: the low end of the bracket of the true gap"),
        _f("gap_to_bound", "number", FRACTION, "mean_rho / lower_bound - 1: the high end of the bracket"),
        _f("excess", "number", RHO_UNIT, "mean_rho - reference"),
        _f("excess_to_bound", "number", RHO_UNIT, "mean_rho - lower_bound"),
        _f("reference_slack", "number", FRACTION, "reference / lower_bound - 1: how far the reference can be from "
           "the optimum"),
        _f("pos_gap", "number", FRACTION, "mean_pos_bound / the reference's - 1"),
        _f("ratio_to_rhao", "number", FRACTION, "mean_rho / RHAO's on the same run"),
        _f("beats_reference", "boolean", "", "gap below -1e-9: the method beat the best plan found")]),
    "constraints": ("One row per (method, run, replica, constraint C1-C8, Ha, Hb): how often and how badly it is "
                    "violated.", [
        METHOD, RUN, REPLICA, _f("constraint", "string", "", "the constraint's label: the paper's C1 ... C8, or "
                                 "Ha / Hb, the model's fixed altitude H of the MUAVs / CUAVs (abs(z - H) / H, "
                                 "ocp.evaluate)"),
        _f("violated_slots", "integer", "", "slots whose residual is above 1e-6"),
        _f("worst_residual", "number", FRACTION, "the largest residual over slots 1..T (scaled, ocp.evaluate); "
           "empty where the constraint does not apply"),
        _f("worst_slot", "integer", "", "the slot of that residual")]),
    "timing": ("Wall time per (method, run); machine-dependent, so apart from the byte-reproducible tables.", [
        _f("method", "string", "", "a method, an OCP row, or lower-bound (the certified bound's solve)"), RUN,
        _f("wall_time", "number", "s", "wall time of the method on the run")]),
}

def _summary_fields() -> list[Field]:
    runs = {f.name: f for f in TABLES["runs"][1]}
    out = [METHOD, _f("runs", "integer", "", "realisations of the method"),
           _f("trajectories", "integer", "", "its trajectories: runs x replicas")]
    for col in SUMMARY_MEANS:
        f = runs[col]
        over = "feasible trajectories" if col in FEASIBLE_ONLY else "trajectories"
        out += [_f(col, "number", f.unit, f"mean over {over} of {col}: {f.description}"),
                _f(f"{col}_ci_low", "number", f.unit, f"low end of the 95 % bootstrap interval of {col}'s mean "
                   "(runs resampled, their replicas nested; compare.statistics)"),
                _f(f"{col}_ci_high", "number", f.unit, "high end of that interval")]
    for name, what in (("feasible", "whose plan is feasible"), ("dry", "that run a MUAV's battery below zero")):
        out += [_f(f"{name}_trajectories", "integer", "", f"trajectories {what}"),
                _f(f"{name}_rate", "number", FRACTION, f"{name}_trajectories / trajectories"),
                _f(f"{name}_rate_ci_low", "number", FRACTION, "low end of its exact (Clopper-Pearson) 95 % interval"),
                _f(f"{name}_rate_ci_high", "number", FRACTION, "high end of that interval")]
    out += [_f("infeasible_trajectories", "integer", "", "trajectories left out of the gaps' means (not feasible)"),
            _f("replica_spread", "number", FRACTION, "median over runs of (max - min) / mean of mean_rho across the "
               "run's replicas: how much of a trajectory is chance (0: none)"),
            _f("replica_spread_max", "number", FRACTION, "the largest such spread over runs"),
            _f("runs_flipping", "integer", "", "runs whose replicas disagree on feasibility"),
            _f("runs_with_bound", "integer", "", "runs with a certified lower bound"),
            _f("min_muav_battery", "number", "J", "lowest MUAV charge over every trajectory"),
            _f("trajectories_beating_reference", "integer", "", "trajectories where the method beat the reference"),
            _f("iterations", "number", "", "mean solver iterations per trajectory")]
    return out


TABLES["summary"] = ("One row per method over its trajectories: means and rates with 95 % intervals, the spread "
                     "across replicas.", _summary_fields())
FILES = ("target", "muavs", "cuavs", "per_slot", "runs", "constraints", "summary", "timing")   # written in this order

_PANDAS = {"string": "string", "integer": "Int64", "number": "float64", "boolean": "boolean"}


def conform(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """`df` with exactly the schema's columns of table `name`, in its order and types (integers nullable)."""
    fields = TABLES[name][1]
    extra = set(df.columns) - {f.name for f in fields}
    if extra:
        raise ValueError(f"{name}: columns {sorted(extra)} are not in compare.schema")
    out = df.reindex(columns=[f.name for f in fields])
    return out.astype({f.name: _PANDAS[f.type] for f in fields})


def datapackage(names=FILES) -> dict:
    """The Frictionless Data Package descriptor of a comparison's CSVs (``datapackage.json``)."""
    resources = []
    for name in names:
        title, fields = TABLES[name]
        schema_fields = []
        for f in fields:
            field = {"name": f.name, "type": f.type, "description": f.description}
            if f.unit:
                field["unit"] = f.unit            # a custom property: Table Schema has no unit of its own
            schema_fields.append(field)
        resources.append({"name": name.replace("_", "-"), "path": f"{name}.csv", "profile": "tabular-data-resource",
                          "format": "csv", "mediatype": "text/csv", "encoding": "utf-8", "description": title,
                          "schema": {"fields": schema_fields, "missingValues": [""]}})
    return {"profile": "tabular-data-package", "name": "rhao-bench-comparison",
            "title": "A rhao-bench comparison: RHAO, its variants, B1-B4 and the whole-horizon reference",
            "licenses": [{"name": "MIT", "path": "https://opensource.org/licenses/MIT"}],
            "resources": resources}


def markdown(name: str) -> str:
    """Table `name`'s fields as a Markdown table (docs/outputs.md)."""
    lines = ["| column | type | unit | meaning |", "|---|---|---|---|"]
    for f in TABLES[name][1]:
        lines.append(f"| `{f.name}` | {f.type} | {f.unit} | {f.description} |")
    return "\n".join(lines)
