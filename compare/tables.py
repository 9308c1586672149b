"""Tables of a comparison: per-run rows from `Metrics`, gaps to the reference, summaries with CIs.

Everything here is computed from `Metrics` (and the plans' own logs for status and iterations);
nothing recomputes physics.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ocp import Metrics, Plan, Scenario
from ocp.transcription import admission_fractionality

from . import statistics

OCP_PREFIX = "ocp-"          # the reference candidates' row names; no method may take it (`rhao.simulate.RESERVED`)
TRAJECTORY_COLUMNS = ["method", "run", "slot", "kind", "index", "x", "y", "z", "delta", "wpt_from", "wpt_power",
                      "battery"]


def trajectory_rows(method: str, run: int, plan: Plan, metrics: Metrics, target: np.ndarray) -> pd.DataFrame:
    """One row per (slot, agent): the true target, every MUAV and every CUAV.

    For a MUAV, `wpt_from` is the CUAV with the largest admission in that slot (empty if none) and
    `wpt_power` is sum_m a_nm p_nm, the power sent to it (W, before efficiency), so that the battery
    column recomputes from the others even for a fractional (relaxed) admission.  For a CUAV,
    `wpt_power` is the power it sends, sum_n a_nm p_nm.
    """
    T1, N, M = plan.admission.shape
    flow = plan.admission * plan.wpt_power
    frames = [pd.DataFrame({"slot": np.arange(T1), "kind": "target", "index": 0, "x": target[:T1, 0],
                            "y": target[:T1, 1], "z": target[:T1, 2]})]
    for n in range(N):
        a = plan.admission[:, n, :]
        src = pd.array(a.argmax(axis=1) if M else np.zeros(T1, int), dtype="Int64")
        src[a.max(axis=1, initial=0.0) <= 0] = pd.NA
        frames.append(pd.DataFrame({
            "slot": np.arange(T1), "kind": "muav", "index": n, "x": plan.muav[:, n, 0], "y": plan.muav[:, n, 1],
            "z": plan.muav[:, n, 2], "delta": plan.delta[:, n],
            "wpt_from": src,
            "wpt_power": flow[:, n, :].sum(axis=1), "battery": metrics.muav_battery[:, n]}))
    for m in range(M):
        frames.append(pd.DataFrame({
            "slot": np.arange(T1), "kind": "cuav", "index": m, "x": plan.cuav[:, m, 0], "y": plan.cuav[:, m, 1],
            "z": plan.cuav[:, m, 2], "wpt_power": flow[:, :, m].sum(axis=1), "battery": metrics.cuav_battery[:, m]}))
    df = pd.concat(frames, ignore_index=True)
    df.insert(0, "run", run)
    df.insert(0, "method", method)
    return df.reindex(columns=TRAJECTORY_COLUMNS).sort_values(["slot", "kind", "index"], kind="stable",
                                                              key=_kind_order)


def split_trajectories(traj: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The tidy tables of a `trajectory_rows` frame: ``target`` (one path per run: every method sees the
    same), ``muavs`` and ``cuavs`` (each agent's own columns only)."""
    target = traj[traj["kind"] == "target"].drop_duplicates(["run", "slot"])[["run", "slot", "x", "y", "z"]]
    muavs = traj[traj["kind"] == "muav"].rename(columns={"index": "muav"}).drop(columns="kind")
    cuavs = traj[traj["kind"] == "cuav"].rename(columns={"index": "cuav"}).drop(columns=["kind", "delta", "wpt_from"])
    return {"target": target.sort_values(["run", "slot"], kind="stable").reset_index(drop=True),
            "muavs": muavs.reset_index(drop=True), "cuavs": cuavs.reset_index(drop=True)}


def join_trajectories(t: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """The inverse of `split_trajectories` (the target's rows repeated for every method)."""
    methods = t["muavs"][["method", "run"]].drop_duplicates()
    target = methods.merge(t["target"], on="run").assign(kind="target", index=0)
    frames = [target, t["muavs"].rename(columns={"muav": "index"}).assign(kind="muav"),
              t["cuavs"].rename(columns={"cuav": "index"}).assign(kind="cuav")]
    return pd.concat(frames, ignore_index=True).reindex(columns=TRAJECTORY_COLUMNS)


def _kind_order(col: pd.Series) -> pd.Series:
    return col.map({"target": 0, "muav": 1, "cuav": 2}) if col.name == "kind" else col


PER_SLOT_COLUMNS = ["method", "run", "slot", "rho", "pos_bound", "min_muav_battery", "min_cuav_battery"]


def per_slot_rows(method: str, run: int, metrics: Metrics) -> pd.DataFrame:
    T1 = len(metrics.rho)
    return pd.DataFrame({
        "method": method, "run": run, "slot": np.arange(T1), "rho": metrics.rho, "pos_bound": metrics.pos_bound,
        "min_muav_battery": metrics.muav_battery.min(axis=1),
        "min_cuav_battery": metrics.cuav_battery.min(axis=1) if metrics.cuav_battery.shape[1] else np.nan})


def run_row(method: str, run: int, plan: Plan, metrics: Metrics, sc: Scenario | None = None) -> dict:
    """The scores of one (method, run) that do not need the other methods.

    ``max_fractional`` is max min(a, 1 - a) over the admission (0 for a binary schedule) and
    ``fractional_admissions`` the number of entries above the evaluator's tolerance: how far a
    relaxed OCP solution is from a binary one.  For a whole-horizon reference, ``starts`` counts the
    solves of its multi-start (`ocp.reference.solve_references`), ``starts_feasible`` the feasible ones and
    ``start_spread`` = worst / best - 1 of their evaluated mean rho: how far apart the local optima the
    starts reached are.  ``depleted_muav`` and ``depletion_slot`` name the first (slot, MUAV) whose
    charge is below zero by more than the evaluator's tolerance (C2's residual above `metrics.tol`;
    pass `sc` for B^max, else any negative charge counts); empty if none.  Which constraints are violated,
    in how many slots and by how much, is `constraint_rows`.
    """
    worst_c, worst_r = metrics.worst_violation()
    floor = -metrics.tol * sc.energy.muav_battery_max if sc is not None else 0.0
    depleted = np.argwhere(metrics.muav_battery < floor)
    frac_max, frac_count = admission_fractionality(plan.admission, metrics.tol)
    optima = np.asarray(plan.info.local_optima, dtype=float)
    found = optima[np.isfinite(optima)]
    status = plan.info.status
    if metrics.fault:                           # the one numerical-health check (`ocp.evaluate.numerical_fault`)
        status = f"error: numerical: {metrics.fault}" + (f" (solver: {status})" if status != "ok" else "")
    return {
        "method": method, "run": run, "mean_rho": metrics.mean_rho, "mean_pos_bound": metrics.mean_pos_bound,
        "min_muav_battery": metrics.min_muav_battery, "feasible": bool(metrics.feasible),
        "worst_constraint": worst_c, "worst_residual": worst_r,
        "violated_constraints": int((metrics.constraint_table()["violated_slots"] > 0).sum()),
        "depleted_muav": int(depleted[0][1]) if len(depleted) else None,
        "depletion_slot": int(depleted[0][0]) if len(depleted) else None,
        "status": status, "iterations": int(plan.info.iterations),
        "max_fractional": frac_max, "fractional_admissions": frac_count,
        "socp_failures": int(sum(s.get("socp_failures", 0) for s in plan.info.slots)),
        "starts": len(optima), "starts_feasible": len(found),
        "start_spread": float(found.max() / found.min() - 1) if len(found) else np.nan,
    }


def candidate_columns(candidate) -> dict:
    """The provenance of a reference candidate (`ocp.reference.Candidate`) as the columns of its row: the
    start its solve began from, how its admission was treated, and whether it is the rounded relaxed one."""
    return {"started_from": candidate.start, "admission_mode": candidate.admission, "rounded": candidate.rounded}


CONSTRAINT_COLUMNS = ["method", "run", "replica", "constraint", "violated_slots", "worst_residual", "worst_slot"]


def constraint_rows(method: str, run: int, metrics: Metrics, replica: int = 0) -> pd.DataFrame:
    """One row per constraint of `ocp.CONSTRAINTS` (the paper's C1-C8, then the altitudes Ha, Hb): slots violating
    it (residual above the evaluator's tolerance), its worst residual (dimensionless, `ocp.evaluate`) and that
    residual's slot (empty where it does not apply)."""
    table = metrics.constraint_table().rename(columns={"worst": "worst_residual"})
    table["worst_slot"] = pd.array(table["worst_slot"].where(table["worst_slot"] >= 1), dtype="Int64")
    table.insert(0, "replica", replica)
    table.insert(0, "run", run)
    table.insert(0, "method", method)
    return table.reindex(columns=CONSTRAINT_COLUMNS)


def error_row(method: str, run: int, status: str) -> dict:
    """The row of a (method, run) that raised instead of producing a plan: no scores, not feasible."""
    return {"method": method, "run": run, "mean_rho": np.nan, "mean_pos_bound": np.nan, "min_muav_battery": np.nan,
            "feasible": False, "worst_constraint": "", "worst_residual": np.nan, "violated_constraints": 0,
            "depleted_muav": None, "depletion_slot": None, "status": status, "iterations": 0, "socp_failures": 0}


def add_gaps(runs: pd.DataFrame) -> pd.DataFrame:
    """Gaps of every row to its run's reference and certified lower bound.

    Per run, the reference is the lowest evaluated mean rho among that run's *feasible* OCP plans (the best
    plan found, not proven optimal) and ``lower_bound`` the certified bound below every feasible plan
    (`ocp.lower_bound`).  The optimum lies in [lower_bound, reference], so a method's true gap to the
    optimum lies in [gap, gap_to_bound]:

    * gap = mean_rho / reference - 1, gap_to_bound = mean_rho / lower_bound - 1 (likewise pos_gap for the
      position bound, against the reference only);
    * excess = mean_rho - reference and excess_to_bound = mean_rho - lower_bound, m^2: absolute gaps,
      which slot 1 (a large share of every plan's mean rho, nearly the same for every method: `slot_one_share`)
      does not shrink the way it shrinks a relative gap;
    * reference_slack = reference / lower_bound - 1: how far the reference itself can be from the optimum;
    * ratio_to_rhao = mean_rho / RHAO's on the same run and replica (the reference's rows: replica 0).
    """
    out = runs.copy()
    if "lower_bound" not in out:
        out["lower_bound"] = np.nan
    if "replica" not in out:
        out["replica"] = 0
    ocp = out[out["method"].map(is_candidate) & out["feasible"].astype(bool)]
    best = ocp.loc[ocp.groupby("run")["mean_rho"].idxmin()] if len(ocp) else ocp
    ref = best.set_index("run")
    out["reference"] = out["run"].map(ref["method"]) if len(ref) else ""
    out["reference"] = out["reference"].fillna("")
    ref_rho = out["run"].map(ref["mean_rho"]) if len(ref) else np.nan
    ref_pos = out["run"].map(ref["mean_pos_bound"]) if len(ref) else np.nan
    out["gap"] = out["mean_rho"] / ref_rho - 1
    out["gap_to_bound"] = out["mean_rho"] / out["lower_bound"] - 1
    out["excess"] = out["mean_rho"] - ref_rho
    out["excess_to_bound"] = out["mean_rho"] - out["lower_bound"]
    out["reference_slack"] = ref_rho / out["lower_bound"] - 1
    out["pos_gap"] = out["mean_pos_bound"] / ref_pos - 1
    rhao = out[out["method"] == "rhao"].set_index(["run", "replica"])["mean_rho"]
    key = pd.MultiIndex.from_frame(out[["run", "replica"]])
    out["ratio_to_rhao"] = out["mean_rho"].to_numpy() / rhao.reindex(key).to_numpy() if len(rhao) else np.nan
    # a feasible plan that beats the reference on a run is flagged, not hidden (an infeasible one has no gap to
    # the optimum: it does not compete with the reference)
    out["beats_reference"] = (out["gap"] < -1e-9) & out["feasible"].astype(bool)
    return out


REFERENCE = "reference"       # the row name of the reference in the report's tables (`reference_rows`)


def is_candidate(method) -> bool:
    """A row of the whole-horizon reference's candidates (``ocp-fixed``, ``ocp-relaxed``, ``ocp-rounded``)."""
    return str(method).startswith(OCP_PREFIX)


def reference_rows(runs: pd.DataFrame) -> pd.DataFrame:
    """The reference of each run as rows of its own, named `REFERENCE`: per run, the row of the candidate
    `add_gaps` chose (runs without a feasible candidate have none); ``candidate`` names it."""
    chosen = runs[(runs["reference"] != "") & (runs["method"] == runs["reference"])]
    return chosen.assign(candidate=chosen["method"], method=REFERENCE).reset_index(drop=True)


SUMMARY_MEANS = ("mean_rho", "mean_pos_bound", "gap", "gap_to_bound", "excess", "excess_to_bound", "pos_gap",
                 "ratio_to_rhao", "reference_slack")
# a gap to (P)'s optimum exists only for a feasible plan: these means are over the feasible trajectories
FEASIBLE_ONLY = ("gap", "gap_to_bound", "excess", "excess_to_bound", "pos_gap")


def summary(runs: pd.DataFrame, order: list[str]) -> pd.DataFrame:
    """One row per method over its trajectories (runs x replicas; `compare.statistics`).

    Means with 95 % intervals that resample runs and, nested, replicas (the gaps over feasible trajectories
    only, the infeasible ones counted beside them); feasible and dry rates over trajectories with exact
    intervals; the spread across replicas (how much of a trajectory is chance); worst battery.
    """
    rows = []
    for method in order:
        g = runs[runs["method"] == method]
        if g.empty:
            continue
        run = g["run"].to_numpy()
        feasible = g["feasible"].astype(bool).to_numpy()
        dry = g["depleted_muav"].notna().to_numpy() if "depleted_muav" in g else np.zeros(len(g), dtype=bool)
        row = {"method": method, "runs": int(g["run"].nunique()), "trajectories": len(g)}
        for col in SUMMARY_MEANS:
            values = g[col].to_numpy(float)
            if col in FEASIBLE_ONLY:
                values = np.where(feasible, values, np.nan)
            m, lo, hi = statistics.mean_ci(values, run)
            row.update({col: m, f"{col}_ci_low": lo, f"{col}_ci_high": hi})
        for name, hit in (("feasible", feasible), ("dry", dry)):
            rate, lo, hi = statistics.rate_ci(int(hit.sum()), len(hit))
            row.update({f"{name}_trajectories": int(hit.sum()), f"{name}_rate": rate,
                        f"{name}_rate_ci_low": lo, f"{name}_rate_ci_high": hi})
        spread = statistics.replica_spread(g["mean_rho"].to_numpy(float), run)
        flips = g.groupby("run")["feasible"].agg(lambda f: f.astype(bool).nunique() > 1)
        row.update({"infeasible_trajectories": int((~feasible).sum()),
                    "replica_spread": float(np.nanmedian(spread)) if np.isfinite(spread).any() else np.nan,
                    "replica_spread_max": float(np.nanmax(spread)) if np.isfinite(spread).any() else np.nan,
                    "runs_flipping": int(flips.sum()),
                    "runs_with_bound": int(g.loc[np.isfinite(g["lower_bound"].to_numpy(float)), "run"].nunique()),
                    "min_muav_battery": float(g["min_muav_battery"].min()),
                    "trajectories_beating_reference": int(g["beats_reference"].sum()),
                    "iterations": float(g["iterations"].mean())})
        rows.append(row)
    return pd.DataFrame(rows)


def slot_one_share(per_slot: pd.DataFrame, runs: pd.DataFrame) -> float:
    """The mean over runs of slot 1's share of the reference's mean rho, rho_1 / (T mean_rho): the part of
    every relative gap's denominator that no method changes (NaN without a reference)."""
    ref = runs.groupby("run")["reference"].first() if "reference" in runs else pd.Series(dtype=str)
    ref = ref[ref.fillna("") != ""]
    if ref.empty or per_slot.empty:
        return np.nan
    rows = per_slot[per_slot["method"] == per_slot["run"].map(ref)]
    first = rows[rows["slot"] == 1].set_index("run")["rho"]
    return float((first / rows[rows["slot"] >= 1].groupby("run")["rho"].sum()).mean())


def sort_runs(df: pd.DataFrame, order: list[str]) -> pd.DataFrame:
    rank = {m: i for i, m in enumerate(order)}
    keys = ["method", "run"] + ["replica"] * ("replica" in df)
    return df.sort_values(keys, key=lambda c: c.map(rank) if c.name == "method" else c,
                          kind="stable").reset_index(drop=True)


def scenario_summary(sc: Scenario) -> str:
    return (f"T = {sc.horizon}, tau = {sc.tau:g} s, N = {sc.n}, M = {sc.m}, H = {sc.fleet.altitude:g} m, "
            f"B_trig = {sc.energy.b_trig / 1e3:g} kJ")
