"""`report.md` and the terminal summary of a comparison."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ocp import Scenario

from .tables import scenario_summary

# Paper, Sec. IV-C: mean rho (m^2) and mean position bound (m) over 10 runs
PAPER = {"rhao": (74.5, 4.5), "b1-static": (400.6, 15.4), "b2-fixed-delta": (1246.8, 22.3),
         "b3-greedy": (644.8, np.nan), "b4-random": (1204.6, np.nan)}


def _fmt(x, spec=".3g"):
    return "" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def _ci(row, col, scale=1.0, spec=".3g"):
    m, lo, hi = row[col], row[f"{col}_ci_low"], row[f"{col}_ci_high"]
    if not np.isfinite(m):
        return ""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return _fmt(scale * m, spec)
    return f"{_fmt(scale * m, spec)} [{_fmt(scale * lo, spec)}, {_fmt(scale * hi, spec)}]"


def summary_markdown(summary: pd.DataFrame, timing: pd.DataFrame) -> str:
    wall = timing.groupby("method")["wall_time"].mean()
    lines = ["| method | mean rho [m^2] (95 % CI) | gap to reference [%] (95 % CI) | position bound [m] | "
             "ratio to RHAO | lowest MUAV battery [kJ] | feasible runs | wall time / run [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for _, r in summary.iterrows():
        lines.append(f"| {r['method']} | {_ci(r, 'mean_rho')} | {_ci(r, 'gap', 100, '.3g')} | "
                     f"{_ci(r, 'mean_pos_bound')} | {_fmt(r['ratio_to_rhao'])} | "
                     f"{_fmt(r['min_muav_battery'] / 1e3, '.2f')} | {r['feasible_runs']}/{r['runs']} | "
                     f"{_fmt(wall.get(r['method'], np.nan), '.3g')} |")
    return "\n".join(lines)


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


def report_markdown(sc: Scenario, summary: pd.DataFrame, runs: pd.DataFrame, timing: pd.DataFrame,
                    command: str, wall: float, versions: dict[str, str]) -> str:
    flagged = runs[runs["beats_reference"]]
    no_ref = sorted(set(runs.loc[runs["reference"] == "", "run"]))
    infeasible = runs[~runs["feasible"]]
    notes = []
    if len(flagged):
        notes.append("**Reference beaten:** " + ", ".join(f"{r.method} on run {r.run} (gap {100 * r.gap:.3g} %)"
                                                          for r in flagged.itertuples())
                     + ". The whole-horizon solve did not find the best plan on these runs; the gap is negative.")
    if no_ref:
        notes.append(f"**No feasible reference** on runs {no_ref}: their gaps are empty.")
    if len(infeasible):
        notes.append("**Constraint violations** (constraint:slots): " + "; ".join(
            f"{r.method} run {r.run}: {r.violations}" + (f" ({r.first_depletion} ran dry)" if r.first_depletion else "")
            for r in infeasible.itertuples()))
    return f"""# rhao-bench comparison

Scenario: {scenario_summary(sc)}; {runs['run'].nunique()} runs.  Reproduce with:

```
{command}
```

Wall time: {wall:.1f} s.  Package versions: {', '.join(f'{k} {v}' for k, v in versions.items())}.

## Summary

The reference of a run is the lowest evaluated mean rho among its feasible whole-horizon (OCP) plans;
gap = mean_rho / reference - 1.  Every plan is scored by the same evaluator against the realised target path.

{summary_markdown(summary, timing)}

{chr(10).join('- ' + n for n in notes)}

## Beside the paper (Sec. IV-C)

{paper_markdown(summary)}

## Figures

![rho per slot](rho.png)

![position bound](pos_bound.png)

![lowest MUAV battery](battery.png)

![gap per method](gap.png)

![paths in run 0](paths.png)

## Files

`scenario.toml` (every field, the derived F, Q, J0 in state order [x, y, z, vx, vy, vz], the experiment),
`trajectories.csv`, `per_slot.csv`, `runs.csv`, `summary.csv`, `timing.csv` (wall times, kept apart so that the
other CSVs are byte-reproducible).
"""


def terminal_summary(summary: pd.DataFrame, timing: pd.DataFrame) -> str:
    wall = timing.groupby("method")["wall_time"].mean()
    head = f"{'method':16s} {'mean rho':>10s} {'gap %':>10s} {'pos [m]':>8s} {'min B [kJ]':>10s} " \
           f"{'feasible':>8s} {'s/run':>7s}"
    lines = [head, "-" * len(head)]
    for _, r in summary.iterrows():
        lines.append(f"{r['method']:16s} {_fmt(r['mean_rho']):>10s} {_fmt(100 * r['gap']):>10s} "
                     f"{_fmt(r['mean_pos_bound']):>8s} {_fmt(r['min_muav_battery'] / 1e3, '.2f'):>10s} "
                     f"{str(r['feasible_runs']) + '/' + str(r['runs']):>8s} {_fmt(wall.get(r['method'], np.nan)):>7s}")
    return "\n".join(lines)
