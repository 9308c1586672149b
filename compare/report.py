"""`report.md` and the terminal summary of a comparison."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ocp import Scenario, model

from . import tables
from .statistics import MIN_INTERVAL_RUNS
from .tables import scenario_summary

# What each constraint of (P) is, for the feasibility table
CONSTRAINT_NAMES = {"C1": "uplink rate", "C2": "MUAV battery", "C3": "CUAV battery", "C4a": "binary admission",
                    "C4b": "one MUAV per CUAV", "C4c": "one CUAV per MUAV", "C5a": "WPT power", "C5b": "WPT range",
                    "C6a": "MUAV speed", "C6b": "CUAV speed", "C7a": "MUAV separation", "C7b": "CUAV separation",
                    "C8": "time split", "Ha": "MUAV altitude", "Hb": "CUAV altitude"}
# Statuses that are not worth a line in the report: a clean solve, and RHAO's SCA stopping at its iteration cap
ROUTINE_STATUSES = {"ok", "optimal", "Solve_Succeeded", "Solved_To_Acceptable_Level", "max_iter"}

# Paper, Sec. IV-C: mean rho (m^2) and mean position bound (m) over 10 runs.  The paper's B2 appears twice:
# beside the literal B2 (b2-fixed-delta) and beside B3's geometry with delta = 0.5 (b2-deflect, docs/paper.md)
PAPER_SETTING = {"horizon": 60, "tau": 1.0, "n": 3, "m": 2}       # the paper's T, tau, N, M (Sec. IV-A)
PAPER = {"rhao": (74.5, 4.5), "b1-static": (400.6, 15.4), "b2-fixed-delta": (1246.8, 22.3),
         "b2-deflect": (1246.8, 22.3), "b3-greedy": (644.8, np.nan), "b4-random": (1204.6, np.nan)}


def format_number(x, spec=".3g"):
    """`x` in `spec`, or "" for a missing or non-finite value (a table cell)."""
    return "" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


_fmt = format_number


def _interval_shown(row) -> bool:
    """Intervals are shown for a method with at least `MIN_INTERVAL_RUNS` runs."""
    return int(row["runs"]) >= MIN_INTERVAL_RUNS


def _ci(row, col, scale=1.0, spec=".3g", own=False):
    """A mean with its interval (`_interval_shown`); with `own`, a quantity measured against the reference, which
    is 0 for the reference's own row by definition and shown as a bare 0."""
    m, lo, hi = row[col], row[f"{col}_ci_low"], row[f"{col}_ci_high"]
    if own and row["method"] == tables.REFERENCE:
        return "0"
    if not np.isfinite(m):
        return ""
    if not (np.isfinite(lo) and np.isfinite(hi) and _interval_shown(row)):
        return _fmt(scale * m, spec)
    return f"{_fmt(scale * m, spec)} [{_fmt(scale * lo, spec)}, {_fmt(scale * hi, spec)}]"


def rate_text(row, name: str) -> str:
    """``k/n [lo, hi] %``: a rate over trajectories with its exact interval, in per cent."""
    k, n = int(row[f"{name}_trajectories"]), int(row["trajectories"])
    lo, hi = row[f"{name}_rate_ci_low"], row[f"{name}_rate_ci_high"]
    shown = np.isfinite(lo) and np.isfinite(hi) and _interval_shown(row)
    return f"{k}/{n}" + (f" [{100 * lo:.3g}, {100 * hi:.3g}] %" if shown else "")


def shown_summary(summary: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """The rows the report and the terminal show: the closed-loop methods of `summary`, then one row for the
    reference (`tables.reference_rows`), not one per candidate."""
    closed = summary[~summary["method"].map(tables.is_candidate)]
    chosen = tables.reference_rows(runs) if "reference" in runs else runs.iloc[:0]
    if chosen.empty:
        return closed.reset_index(drop=True)
    return pd.concat([closed, tables.summary(chosen, [tables.REFERENCE])], ignore_index=True)


def summary_markdown(summary: pd.DataFrame, timing: pd.DataFrame, bound: bool = True) -> str:
    """The summary table; with `bound` False (no run has a certified bound) without the bound's columns.  The
    reference's row (`shown_summary`) has no wall time of its own: its candidates' are in their table."""
    wall = timing.groupby("method")["wall_time"].mean()
    cols = [("mean rho [m^2] (95 % CI)", lambda r: _ci(r, "mean_rho")),
            ("gap to reference [%] (95 % CI)", lambda r: _ci(r, "gap", 100, own=True)),
            ("gap to bound [%] (95 % CI)", lambda r: _ci(r, "gap_to_bound", 100)),
            ("excess over reference [m^2]", lambda r: _ci(r, "excess", own=True)),
            ("excess over bound [m^2]", lambda r: _ci(r, "excess_to_bound")),
            ("position bound [m]", lambda r: _ci(r, "mean_pos_bound")),
            ("ratio to RHAO", lambda r: _fmt(r["ratio_to_rhao"])),
            ("lowest MUAV battery [kJ]", lambda r: _fmt(r["min_muav_battery"] / 1e3, ".2f")),
            ("feasible trajectories (95 % CI)", lambda r: rate_text(r, "feasible")),
            ("ran dry (95 % CI)", lambda r: rate_text(r, "dry")),
            ("replica spread [%]", spread_text),
            ("wall time / trajectory [s]", lambda r: _fmt(wall.get(r["method"], np.nan), ".3g"))]
    if not bound:
        cols = [c for c in cols if "bound [" not in c[0] and "over bound" not in c[0] or "position" in c[0]]
    lines = ["| method | " + " | ".join(c[0] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for _, r in summary.iterrows():
        lines.append(f"| {r['method']} | " + " | ".join(f(r) for _, f in cols) + " |")
    return "\n".join(lines)


def spread_text(row) -> str:
    """The replica spread of a method's mean rho in per cent: median and largest over runs."""
    if not np.isfinite(row["replica_spread"]):
        return ""
    return f"{_fmt(100 * row['replica_spread'], '.2g')} (max {_fmt(100 * row['replica_spread_max'], '.2g')})"


def paper_markdown(summary: pd.DataFrame) -> str:
    ours = summary.set_index("method")
    lines = ["| method | paper mean rho [m^2] | ours | paper position bound [m] | ours | paper ratio to RHAO | ours |",
             "|---|---|---|---|---|---|---|"]
    for method, (rho, pos) in PAPER.items():
        if method not in ours.index:
            continue
        o = ours.loc[method]
        lines.append(f"| {method} | {rho:g} | {_fmt(o['mean_rho'])} | {_fmt(pos)} | {_fmt(o['mean_pos_bound'])} | "
                     f"{rho / PAPER['rhao'][0]:.3g} | {_fmt(o['ratio_to_rhao'])} |")
    return "\n".join(lines)


def bracket_markdown(runs: pd.DataFrame) -> str:
    """Per run: the certified lower bound, the reference, and the reference's own slack (reference / bound - 1)."""
    lines = ["| run | lower bound [m^2] | bound status | reference [m^2] | the candidate it is | "
             "reference slack [%] |", "|---|---|---|---|---|---|"]
    for run, g in runs.groupby("run", sort=True):
        first = g.iloc[0]
        ref = g.loc[g["method"] == first["reference"], "mean_rho"] if first["reference"] else pd.Series(dtype=float)
        lines.append(f"| {run} | {_fmt(first['lower_bound'], '.5g')} | {first.get('bound_status', '')} | "
                     f"{_fmt(float(ref.iloc[0]) if len(ref) else np.nan, '.5g')} | {first['reference']} | "
                     f"{_fmt(100 * first['reference_slack'], '.3g')} |")
    return "\n".join(lines)


def best_uplink_capacity(sc: Scenario) -> float:
    """The largest uplink capacity any position at the altitude H reaches (right above the BS), bit/s."""
    bs = np.asarray(sc.radio.bs_position, dtype=float)
    return float(model.uplink_capacity(np.array([bs[0], bs[1], sc.fleet.altitude]), sc.radio))


def rate_unreachable(sc: Scenario) -> str:
    """A one-line reason when no position can meet R_th (C1 then fails in every slot of every plan), else ''."""
    best = best_uplink_capacity(sc)
    if sc.radio.rate_min <= best:
        return ""
    return (f"radio.rate_min = {sc.radio.rate_min:g} bit/s exceeds the largest uplink capacity any position "
            f"reaches ({best:.4g} bit/s, right above the BS at H = {sc.fleet.altitude:g} m): delta* = 0 and C1 "
            "still fails in every slot of every plan")


def _runs_text(runs) -> str:
    runs = sorted(set(int(r) for r in runs))
    return ", ".join(map(str, runs))


def _trajectory(r) -> str:
    """``run 3`` or, for a replica k >= 1, ``run 3/2``."""
    k = getattr(r, "replica", 0)
    return f"run {r.run}" + (f"/{int(k)}" if not pd.isna(k) and int(k) else "")


def feasibility_markdown(runs: pd.DataFrame, constraints: pd.DataFrame, order: list[str]) -> str:
    """Per method: infeasible trajectories and why, who ran dry when, SOCP fallbacks, unusual solver statuses
    (a trajectory is ``run r`` for replica 0 and ``run r/k`` for replica k)."""
    lines = ["| method | infeasible trajectories | violated constraints: runs | first MUAV to run dry | "
             "SOCP failures (safe action) | solver status: runs |", "|---|---|---|---|---|---|"]
    for method in order:
        g = runs[runs["method"] == method]
        if g.empty:
            continue
        bad = g[~g["feasible"].astype(bool)]
        broken = constraints[(constraints["method"] == method) & (constraints["violated_slots"] > 0)
                             & constraints["run"].isin(bad["run"])]
        reasons = {c: list(v) for c, v in broken.groupby("constraint", sort=False)["run"]}
        reason = "; ".join(f"{c} ({CONSTRAINT_NAMES.get(c, c)}): {_runs_text(v)}" for c, v in reasons.items())
        dry = "; ".join(f"{_trajectory(r)}: muav {r.depleted_muav} slot {r.depletion_slot}" for r in g.itertuples()
                        if not pd.isna(r.depleted_muav))
        socp = int(g["socp_failures"].sum()) if "socp_failures" in g else 0
        statuses: dict[str, list[int]] = {}
        for r in g.itertuples():
            for st in str(r.status).split(","):
                if st not in ROUTINE_STATUSES:
                    statuses.setdefault(st, []).append(r.run)
        status = "; ".join(f"{k}: {_runs_text(v)}" for k, v in statuses.items())
        lines.append(f"| {method} | {len(bad)}/{len(g)} | {reason} | {dry} | {socp or ''} | {status} |")
    return "\n".join(lines)


def _replicas(runs: pd.DataFrame) -> str:
    k = int(runs["replica"].max()) + 1 if "replica" in runs and len(runs) else 1
    return f"{k} replica" + "s" * (k != 1)


def paper_applies(sc: Scenario) -> bool:
    """The paper's table (Sec. IV-C) is comparable: the scenario has the paper's T, tau, N and M."""
    return (sc.horizon, sc.tau, sc.n, sc.m) == tuple(PAPER_SETTING.values())


def _pct(x: float) -> str:
    return f"{_fmt(100 * x)} %"


def answer_markdown(shown: pd.DataFrame, runs: pd.DataFrame) -> str:
    """One sentence per closed-loop method: its feasibility and the bracket of its true gap to the optimum of (P)
    (the gap to the reference, and to the certified bound where there is one), with the excess over the
    reference in m^2 beside it; without a reference, its mean rho."""
    has_ref = bool((runs["reference"] != "").any()) if "reference" in runs else False
    has_bound = bool(np.isfinite(runs["lower_bound"].to_numpy(float)).any()) if "lower_bound" in runs else False
    lines = []
    for _, r in shown.iterrows():
        if r["method"] == tables.REFERENCE:
            continue
        k, n = int(r["feasible_trajectories"]), int(r["trajectories"])
        text = f"**{r['method']}**: feasible on {k}/{n} trajectories"
        if not has_ref:
            text += f"; mean rho {_fmt(r['mean_rho'])} m^2 (no reference: no gap)"
        elif not k or not np.isfinite(r["gap"]):
            text += "; no feasible trajectory, so no gap to the optimum"
        elif has_bound and np.isfinite(r["gap_to_bound"]):
            text += (f"; its true gap to the optimum lies in [{_pct(r['gap'])}, {_pct(r['gap_to_bound'])}] "
                     f"(excess {_fmt(r['excess'])} m^2 over the reference, {_fmt(r['excess_to_bound'])} m^2 over "
                     "the bound)")
        else:
            text += (f"; gap to the reference {_pct(r['gap'])} (excess {_fmt(r['excess'])} m^2): the true gap is at "
                     "least this, and without a bound nothing caps it")
        lines.append("- " + text + ("" if k == n or not has_ref or not k else "; the gap is over the feasible ones")
                     + ".")
    ref = shown[shown["method"] == tables.REFERENCE]
    if len(ref):
        r = ref.iloc[0]
        text = (f"**the reference** (per run the best feasible whole-horizon plan found, not certified optimal) on "
                f"{int(r['runs'])}/{runs['run'].nunique()} runs")
        if has_bound and np.isfinite(r["gap_to_bound"]):
            text += f": at most {_pct(r['gap_to_bound'])} above the optimum on average (its gap to the bound)"
        lines.append("- " + text + ".")
    return "\n".join(lines)


def candidates_markdown(runs: pd.DataFrame, timing: pd.DataFrame | None = None) -> str:
    """Per candidate of the reference: how its admission was treated, the starts its solves came from, on how
    many runs it is feasible and chosen, its mean rho and its solver statuses."""
    lines = ["| candidate | admission | started from: runs | rounded | feasible runs | chosen as the reference: "
             "runs | mean rho [m^2] | wall time / run [s] |", "|---|---|---|---|---|---|---|---|"]
    for name, g in runs[runs["method"].map(tables.is_candidate)].groupby("method", sort=False):
        def counted(col: str, g=g) -> str:
            if col not in g:
                return ""
            values = g[col].astype(object).where(g[col].notna(), "").astype(str)
            return "; ".join(f"{v}: {c}" if len(set(values)) > 1 else v for v, c in values.value_counts().items())
        chosen = int((g["reference"] == name).sum()) if "reference" in g else 0
        wall = (timing.loc[timing["method"] == name, "wall_time"].mean() if timing is not None and len(timing)
                else np.nan)
        lines.append(f"| {name} | {counted('admission_mode')} | {counted('started_from')} | {counted('rounded')} | "
                     f"{int(g['feasible'].astype(bool).sum())}/{len(g)} | {chosen}/{g['run'].nunique()} | "
                     f"{_fmt(g['mean_rho'].mean())} | {_fmt(wall)} |")
    return "\n".join(lines)


def report_markdown(sc: Scenario, tables_: dict[str, pd.DataFrame], command: str, wall: float,
                    versions: dict[str, str]) -> str:
    """``report.md`` from a comparison's tables (`compare.api.Comparison.tables`)."""
    summary, runs, timing = tables_["summary"], tables_["runs"], tables_["timing"]
    flagged = runs[runs["beats_reference"].astype(bool)]
    no_ref = sorted(int(r) for r in set(runs.loc[runs["reference"] == "", "run"]))
    order = list(summary["method"])
    shown = shown_summary(summary, runs)
    n_runs = runs["run"].nunique()
    has_ocp = bool(runs["method"].map(tables.is_candidate).any())
    bounded = np.isfinite(runs["lower_bound"].astype(float))
    has_bound = bool(bounded.any())
    no_bound_asked = "bound_status" in runs and runs["bound_status"].astype(str).str.startswith("not computed").all()
    notes = []
    unreachable = rate_unreachable(sc)
    if unreachable:
        notes.append(f"**Scenario infeasible (C1, uplink rate):** {unreachable}.")
    if len(flagged):
        notes.append("**Reference beaten:** " + ", ".join(
            f"{r.method} on {_trajectory(r)} (gap {100 * r.gap:.3g} %; reference {r.reference})"
            for r in flagged.itertuples())
            + ". The whole-horizon reference is worse than a method on these runs (a local or truncated solve, "
              "or a causal method that beats a nominal plan); the gap is negative and is kept as it is.")
    unbounded = sorted(int(r) for r in set(runs.loc[~bounded, "run"]))
    if unbounded and not no_bound_asked:
        statuses = sorted(set(runs.loc[runs["run"].isin(unbounded), "bound_status"].astype(str)))
        notes.append(f"**No certified lower bound** on runs {unbounded} (status: {'; '.join(statuses)}): their "
                     "gaps to the bound are empty.")
    if not has_ocp:
        notes.append("**No reference** was solved (`--ocp none`): the gaps are empty.")
    elif no_ref:
        notes.append(f"**No feasible reference** on runs {no_ref}: their gaps are empty.")
    socp = int(runs["socp_failures"].sum()) if "socp_failures" in runs else 0
    if socp:
        notes.append(f"**SOCP failures**: {socp} slots fell back to the safe action (the last SOCP solution of "
                     "the slot, or hovering, with delta*); see the table below and `socp_failures` in `runs.csv`.")
    errors = runs[runs["status"].astype(str).str.startswith("error")]
    if len(errors):
        notes.append("**Methods that raised** (no plan, no scores): " + "; ".join(
            f"{r.method} run {r.run}: {r.status}" for r in errors.itertuples()))
    intervals = (f"Intervals (95 %) are shown for a method with at least {MIN_INTERVAL_RUNS} runs; below that, the "
                 "mean alone (summary.csv keeps every interval it can compute).")
    if has_ocp and has_bound:
        frame = """Every plan is scored by the same evaluator against the realised target path.  Two numbers frame
the optimum of (P) on each run:

- the **reference**: the best feasible whole-horizon plan found, the lowest evaluated mean rho among its
  candidates (local solves: not certified optimal), so the optimum is at most the reference;
- the **lower bound**: a verified lower bound on a convex relaxation of (P) (`ocp.lower_bound`: from
  Clarabel's dual iterate, with its residuals paid for over a box that holds every feasible plan), so the
  optimum is at least the bound wherever `bound_status` says certified (docs/reference.md).

A method's true gap to the optimum therefore lies in the bracket [gap to reference, gap to bound], with
gap = mean_rho / reference - 1 and gap to bound = mean_rho / lower_bound - 1."""
    elif has_ocp:
        frame = """Every plan is scored by the same evaluator against the realised target path.  The **reference**
of each run is the best feasible whole-horizon plan found, the lowest evaluated mean rho among its candidates (local
solves: not certified optimal), so the optimum of (P) is at most the reference and a method's true gap to the
optimum is at least its gap to the reference, gap = mean_rho / reference - 1.  No lower bound was computed
(`--no-bound`): nothing caps the true gap from above."""
    else:
        frame = """Every plan is scored by the same evaluator against the realised target path.  No reference was solved
(`--ocp none`) and so there are no gaps: the table compares mean rho."""
    share = tables.slot_one_share(tables_.get("per_slot", pd.DataFrame()), runs) if has_ocp else np.nan
    dilution = ""
    if np.isfinite(share):
        dilution = (f"  Slot 1 is {_pct(share)} of the reference's mean rho here (mean over runs), and nearly the "
                    f"same for every method: it inflates the denominator of every relative gap about "
                    f"{_fmt(1 / (1 - share), '.2g')}-fold, but not an excess (mean_rho - reference, m^2), given "
                    "beside each gap.")
    gaps_over = (" A gap to the optimum exists only for a feasible plan: the gaps are means over feasible "
                 "trajectories, the infeasible ones counted beside them." if has_ocp else "")
    bracket = ""
    if has_ocp and has_bound:
        bracket = f"""Per run, the bracket of the optimum itself (reference slack = reference / lower bound - 1):

{bracket_markdown(runs)}
"""
    candidates = ""
    if has_ocp:
        candidates = f"""## The reference and its candidates

The reference of a run is the feasible candidate with the lowest mean rho; a candidate is not a method of its
own.  Each is a whole-horizon solve of (P) (`ocp.reference.solve_references`, docs/reference.md) started from the
*base*, the best feasible of a multi-start of solves with a binary schedule held fixed: `ocp-fixed` has the
admission **fixed to RHAO's schedule** (RHAO's charging pairs and slots, re-optimising everything else),
`ocp-relaxed` relaxes it to [0, 1] (feasible for (P) only where it comes out binary), and `ocp-rounded` rounds
the relaxed admission and fixes it, or is the base where that is feasible and better.

{candidates_markdown(runs, timing)}
"""
    paper = (f"""## Beside the paper (Sec. IV-C)

{paper_markdown(summary)}
""" if paper_applies(sc) else f"""## The paper

The paper's table (Sec. IV-C) is for T = {PAPER_SETTING['horizon']}, tau = {PAPER_SETTING['tau']:g} s, N = \
{PAPER_SETTING['n']}, M = {PAPER_SETTING['m']}; this scenario differs, so it is not set beside it (docs/paper.md).
""")
    first_run = int(runs["run"].min()) if len(runs) else 0
    return f"""# rhao-bench comparison

Scenario: {scenario_summary(sc)}; {n_runs} runs, {_replicas(runs)} each.

## The answer

{answer_markdown(shown, runs)}
{''.join(chr(10) + '- ' + n for n in notes)}

Reproduce with:

```
{command}
```

Wall time: {wall:.1f} s.  Package versions: {', '.join(f'{k} {v}' for k, v in versions.items())}.

## Summary

{frame}{gaps_over}{dilution}

Each closed-loop method flies {_replicas(runs)} per run, its estimator started a relative 1e-12 apart (replica 0
unperturbed); the reference and the bound are the run's.  Where a method's closed loop is chaotic, the replicas
differ as two CPUs' last bits would make them differ (replica spread; replicas.png), so every mean and rate
below is over trajectories, with a 95 % interval that resamples runs and, nested, their replicas (rates: exact
Clopper-Pearson intervals over trajectories).  {intervals}

{summary_markdown(shown, timing, has_bound)}

{bracket}
{candidates}
## Feasibility, faults and solver statuses

A plan is feasible when every residual of C1-C8 and of Ha, Hb (each tier at the fixed altitude H) is at most
1e-6 (`ocp.evaluate`).  Each run with an infeasible trajectory is listed under every constraint it breaks; "run
dry" is the first (slot, MUAV) with a negative charge, per trajectory (run r/k is replica k of run r).

{feasibility_markdown(runs, tables_["constraints"], order)}

{paper}
## Figures

![rho per slot against the reference](rho.png)

![position bound per slot against the reference](pos_bound.png)

![lowest MUAV battery](battery.png)

![{"the bracket of each trajectory's gap" if has_bound else "each trajectory's gap to the reference"}](gap.png)

![spread across replicas](replicas.png)

![paths in run {first_run}](paths.png)

## Files

`scenario.toml` (every field, the derived F, Q, J0 in state order [x, y, z, vx, vy, vz], the experiment),
`target.csv`, `muavs.csv`, `cuavs.csv`, `per_slot.csv`, `runs.csv`, `constraints.csv`, `summary.csv`, `timing.csv`
(wall times, kept apart so that the other CSVs are byte-reproducible); `datapackage.json` gives every column's
type, unit and meaning (SI units; gaps as fractions).
"""


def terminal_summary(summary: pd.DataFrame, timing: pd.DataFrame, runs: pd.DataFrame | None = None) -> str:
    """The summary table as the command prints it; with `runs`, one line more per method that has error rows:
    how many of its trajectories failed and the first one's status.  With `runs` the reference is one row
    (`shown_summary`), not one per candidate."""
    wall = timing.groupby("method")["wall_time"].mean()
    if runs is not None and "reference" in runs:
        summary = shown_summary(summary, runs)
    head = f"{'method':16s} {'mean rho':>10s} {'gap %':>10s} {'to bound %':>10s} {'pos [m]':>8s} " \
           f"{'min B [kJ]':>10s} {'feasible':>9s} {'dry':>7s} {'spread %':>9s} {'s/traj':>7s}"
    lines = [head, "-" * len(head)]
    for _, r in summary.iterrows():
        lines.append(f"{r['method']:16s} {_fmt(r['mean_rho']):>10s} {_fmt(100 * r['gap']):>10s} "
                     f"{_fmt(100 * r['gap_to_bound']):>10s} "
                     f"{_fmt(r['mean_pos_bound']):>8s} {_fmt(r['min_muav_battery'] / 1e3, '.2f'):>10s} "
                     f"{str(r['feasible_trajectories']) + '/' + str(r['trajectories']):>9s} "
                     f"{str(r['dry_trajectories']) + '/' + str(r['trajectories']):>7s} "
                     f"{_fmt(100 * r['replica_spread'], '.2g'):>9s} {_fmt(wall.get(r['method'], np.nan)):>7s}")
    lines.append("gaps over feasible trajectories only; spread: median over runs of the replicas' (max - min) / mean")
    if runs is not None:
        failed = runs[runs["status"].astype(str).str.startswith("error")]
        for method, g in failed.groupby("method", sort=False):
            first = g.iloc[0]
            lines.append(f"{method}: {len(g)} of {int((runs['method'] == method).sum())} trajectories failed "
                         f"(run {first['run']}, replica {first['replica']}: {first['status']})")
    return "\n".join(lines)
