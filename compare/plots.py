"""Figures of a comparison, drawn from the CSV tables only (never from solver internals).

Every ``*_figure`` function takes the tables (``per_slot``, ``runs``, ``trajectories`` as in the output
folder's CSVs, read by column name) and returns a `matplotlib.figure.Figure`; none writes a file, and none
touches pyplot's global state or the backend.  `figures` builds the comparison's set and `write_figures`
saves it.  The figures are described in docs/outputs.md, section "Figures".

The reference is drawn as the reference, not as its candidates: `figures` replaces the candidates' rows by each
run's chosen one, named ``reference`` (`reference_view`).  rho.png and gap.png group the methods into panels by
their mean gap to the run's reference (`tiers`), so that methods a thousand times apart never share a linear
axis: near-optimal (gap at most `NEAR_GAP`), intermediate, and far (gap above `FAR_GAP`, drawn on a log axis).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ocp import Scenario

from .statistics import mean_ci
from .tables import REFERENCE, is_candidate

STYLE = {"rhao": ("C0", "-"), "rhao-ls": ("C5", "-"), "b1-static": ("C1", "--"), "b2-fixed-delta": ("C2", "--"),
         "b3-greedy": ("C3", "--"), "b4-random": ("C4", ":"), REFERENCE: ("k", "-"), "ocp-relaxed": ("k", "-"),
         "ocp-fixed": ("0.35", "-"), "ocp-rounded": ("0.6", "-."), "rhao-prox": ("C6", "-"),
         "b2-deflect": ("C8", "--")}
# the other methods' colours (user methods, mpc-W): matplotlib's Dark2, apart from the built-ins' tab10 colours
USER_COLOURS = tuple(to_hex(c) for c in matplotlib.colormaps["Dark2"].colors)

NEAR_GAP = 0.02     # mean gap to the reference at most 2 %: the near-optimal panel
FAR_GAP = 1.0       # mean gap above 100 % (more than twice the reference): the far panel, log axis

B_TRIG_GID = "b_trig"        # gids of the reference lines of battery.png (read back by the tests)
ZERO_GID = "c2_zero"


def _style(method: str, methods=()) -> tuple[str, str]:
    """`method`'s colour and line style: its own in `STYLE`; else, solid, the next of `USER_COLOURS` (cycled) in
    the order of the methods without one among `methods` (the comparison's order), so that a method has the
    same colour in every figure of a comparison."""
    if method in STYLE:
        return STYLE[method]
    user = [m for m in dict.fromkeys(methods) if m not in STYLE]
    i = user.index(method) if method in user else len(user)
    return USER_COLOURS[i % len(USER_COLOURS)], "-"


def _num(x: float) -> str:
    """Three significant digits, without an exponent from 1e-3 up."""
    if not np.isfinite(x):
        return "n/a"
    # from 999.5 up, three significant digits round to 1000, which `.3g` would print as 1e+03
    return f"{x:,.0f}" if abs(x) >= 999.5 else f"{x:.3g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2g}"


def _pct(x: float) -> str:
    return f"{_num(100 * x)} %" if np.isfinite(x) else "n/a"


def _methods(df: pd.DataFrame, order: list[str] | None) -> list[str]:
    present = list(dict.fromkeys(df["method"]))
    return present if order is None else [m for m in order if m in set(present)]


def _palette(df: pd.DataFrame, order: list[str] | None) -> list[str]:
    """The methods whose order gives the colours (`_style`): `order`, else the table's."""
    return list(order) if order is not None else list(dict.fromkeys(df["method"]))


# ---------------------------------------------------------------------------------------------
# The reference of each run and the panels
# ---------------------------------------------------------------------------------------------

def references(runs: pd.DataFrame) -> tuple[pd.Series, bool]:
    """The method each run is measured against: ``runs["reference"]`` (the best feasible OCP plan) where
    there is one; otherwise, when no run has a reference (``--ocp none``), the run's best method by mean rho.
    Returns (run -> method, True if these are OCP references).  Runs with neither are left out."""
    if "reference" in runs:
        ref = runs.groupby("run")["reference"].first().fillna("").astype(str)
        ref = ref[ref != ""]
        if len(ref):
            return ref, True
    finite = runs[np.isfinite(runs["mean_rho"].to_numpy(float))]
    if finite.empty:
        return pd.Series(dtype=str, index=pd.Index([], name="run"), name="method"), False
    return finite.loc[finite.groupby("run")["mean_rho"].idxmin()].set_index("run")["method"], False


def reference_view(frame: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """`frame` (runs, per_slot or trajectories rows) with the reference's candidates replaced by the reference:
    per run, the rows of the candidate ``runs["reference"]`` names, as method `REFERENCE`; the other candidates'
    rows dropped.  In a runs frame the ``reference`` column then names `REFERENCE` too.  Without any reference
    (``--ocp none``, or no feasible candidate) the candidates are simply dropped."""
    chosen_of = runs.groupby("run")["reference"].first().fillna("") if "reference" in runs else pd.Series(dtype=str)
    cand = frame["method"].map(is_candidate).astype(bool)
    chosen = cand & (frame["method"] == frame["run"].map(chosen_of))
    out = frame[~cand | chosen].copy()
    out.loc[chosen[~cand | chosen], "method"] = REFERENCE
    if "reference" in out:
        out["reference"] = np.where(out["reference"].fillna("") != "", REFERENCE, "")
    return out.reset_index(drop=True)


def _drawn_order(order: list[str] | None) -> list[str] | None:
    return None if order is None else [m for m in order if not is_candidate(m)] + [REFERENCE]


def _gaps(runs: pd.DataFrame) -> pd.Series:
    """Per row of runs: mean_rho over its run's reference (or, without one, its best trajectory) - 1."""
    ref, is_ocp = references(runs)
    if is_ocp and "gap" in runs:
        return runs["gap"].astype(float)
    rho = runs["mean_rho"].astype(float)
    best = rho.where(np.isfinite(rho)).groupby(runs["run"]).transform("min")
    return rho / best.where(runs["run"].isin(ref.index)) - 1


def tiers(runs: pd.DataFrame, order: list[str] | None = None) -> list[tuple[str, list[str]]]:
    """The panels of the per-slot and gap figures: (name, methods) for the near-optimal (mean gap <=
    `NEAR_GAP`), intermediate and far (> `FAR_GAP`) methods, empty panels dropped.  A method without a
    finite gap on any run is left out."""
    gap = _gaps(runs).groupby(runs["method"]).mean()
    groups = {"near": [], "mid": [], "far": []}
    for m in _methods(runs, order):
        g = gap.get(m, np.nan)
        if np.isfinite(g):
            groups["near" if g <= NEAR_GAP else "far" if g > FAR_GAP else "mid"].append(m)
    return [(k, v) for k, v in groups.items() if v]


_TIER_TITLE = {"near": f"near-optimal: mean gap in rho <= {100 * NEAR_GAP:g} %",
               "mid": f"mean gap in rho {100 * NEAR_GAP:g}-{100 * FAR_GAP:g} %",
               "far": f"far: mean gap in rho > {100 * FAR_GAP:g} % (log axis)"}


def slot_excess(per_slot: pd.DataFrame, runs: pd.DataFrame, column: str) -> pd.DataFrame:
    """Per (method, run, slot >= 1): ``excess`` = the method's `column` minus the same run's reference
    method's at that slot (slot 0, the prior, is the same for every method)."""
    ref, _ = references(runs)
    ps = per_slot.loc[per_slot["slot"] >= 1, ["method", "run", "slot", column]]
    base = ps[ps["method"] == ps["run"].map(ref)][["run", "slot", column]].rename(columns={column: "_ref"})
    out = ps.merge(base, on=["run", "slot"], how="inner")
    out["excess"] = out[column] - out["_ref"]
    return out.drop(columns="_ref")


# ---------------------------------------------------------------------------------------------
# rho.png, pos_bound.png
# ---------------------------------------------------------------------------------------------

def rho_figure(per_slot: pd.DataFrame, runs: pd.DataFrame, order: list[str] | None = None) -> Figure:
    """``rho.png``: how far each method's sensing is from the reference's, slot by slot.  Per slot, rho_t of each
    method minus rho_t of the same run's reference plan, m^2 (plus (m/s)^2): its mean over slots is the method's
    ``excess`` in runs.csv.  Line: the median over runs; band: the interquartile range.  One panel per `tiers`
    group; the reference is the line at 0, drawn in every linear panel."""
    column, unit, gap_column = "rho", r"m$^2$", "gap"
    ref, is_ocp = references(runs)
    ex = slot_excess(per_slot, runs, column)
    ex = ex[ex["method"] != ex["run"].map(ref)] if len(ref) else ex
    panels = [(t, [m for m in ms if m in set(ex["method"])]) for t, ms in tiers(runs, order)]
    panels = [(t, ms) for t, ms in panels if ms]
    fig = Figure(figsize=(8.0, 2.9 * max(1, len(panels)) + 0.6))
    if not panels or ex.empty:
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no run has a reference to measure against", ha="center", va="center")
        ax.set_axis_off()
        return fig
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    gap = runs[gap_column] if gap_column in runs and is_ocp else pd.Series(np.nan, index=runs.index)
    n_runs = ex["run"].nunique()
    palette = _palette(runs, order)
    for ax, (tier, methods) in zip(axes, panels, strict=True):
        log = tier == "far"
        for m in methods:
            g = ex[ex["method"] == m]
            if g.empty:
                continue
            by = g.groupby("slot")["excess"]
            mid, lo, hi = by.median(), by.quantile(0.25), by.quantile(0.75)
            colour, ls = _style(m, palette)
            mean_gap = float(gap[(runs["method"] == m) & runs["feasible"].astype(bool)].mean())
            label = f"{m}: mean excess {_num(g['excess'].mean())} {unit}"
            if np.isfinite(mean_gap):
                label += f", gap {_pct(mean_gap)}"
            rows = runs[runs["method"] == m]
            if bad := int((~rows["feasible"].astype(bool)).sum()):
                label += f"; infeasible {bad}/{len(rows)}"
            y, lo_, hi_ = mid.to_numpy(float), lo.to_numpy(float), hi.to_numpy(float)
            if log:
                y, lo_ = np.where(y > 0, y, np.nan), np.where(lo_ > 0, lo_, np.nan)
            ax.plot(mid.index.to_numpy(), y, color=colour, ls=ls, lw=1.6, label=label, gid=m)
            ax.fill_between(mid.index.to_numpy(), lo_, hi_, color=colour, alpha=0.15, lw=0)
        if log:
            ax.set_yscale("log")
        else:
            reference = "the reference" if is_ocp else "the run's best method"
            ax.axhline(0.0, color="k", lw=1.4, ls=(0, (6, 3)), zorder=4, label=f"0: {reference}", gid="zero")
        ax.set_title(_TIER_TITLE[tier], fontsize=9, loc="left")
        ax.set_ylabel(rf"$\rho_t$ minus the reference's [{unit}]")
        ax.grid(True, which="major" if not log else "both", alpha=0.3)
        ax.legend(fontsize=7.5, loc="upper left" if log else "best")
    axes[-1].set_xlabel("slot t")
    against = ("the run's reference (its best feasible plan found)" if is_ocp
               else "the run's best method (no OCP reference)")
    fig.suptitle(rf"How far each method's sensing is from the reference's, slot by slot: $\rho_t$ minus that of"
                 f"\n{against}; line: median over {n_runs} runs, band: interquartile range", fontsize=9.5)
    fig.tight_layout()
    return fig


def pos_bound_figure(per_slot: pd.DataFrame, runs: pd.DataFrame, order: list[str] | None = None) -> Figure:
    """``pos_bound.png``: how well each method localises the target, in metres.  Per slot, the PCRB position
    bound (sqrt of the position block's trace of J^-1) of every method and of the reference, on one log axis:
    line the median over runs, band the interquartile range; labels give each method's mean over slots and runs
    (``mean_pos_bound``).  Unlike rho.png it draws the bound itself, not a difference."""
    ps = per_slot[per_slot["slot"] >= 1]
    methods = _methods(ps, order)
    palette = _palette(per_slot, order)
    fig = Figure(figsize=(8.0, 5.6), layout="constrained")
    ax = fig.add_subplot()
    if ps.empty:
        ax.text(0.5, 0.5, "no plan to draw", ha="center", va="center")
        ax.set_axis_off()
        return fig
    for m in methods:
        g = ps[ps["method"] == m]
        by = g.groupby("slot")["pos_bound"]
        mid = by.median()
        colour, ls = _style(m, palette)
        lw = 2.2 if m == REFERENCE else 1.4
        ax.plot(mid.index.to_numpy(), mid.to_numpy(float), color=colour, ls=ls, lw=lw, gid=m,
                label=f"{m}: mean {_num(float(g['pos_bound'].mean()))} m", zorder=4 if m == REFERENCE else 3)
        ax.fill_between(mid.index.to_numpy(), by.quantile(0.25).to_numpy(float), by.quantile(0.75).to_numpy(float),
                        color=colour, alpha=0.12, lw=0)
    if (ps["pos_bound"].to_numpy(float) > 0).all():
        ax.set_yscale("log")
    ax.set_xlabel("slot t")
    ax.set_ylabel("PCRB position bound [m]")
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(loc="outside lower center", fontsize=7.5, ncol=3, frameon=False)
    ax.set_title(f"How well each method localises the target: the PCRB position bound per slot\n"
                 f"line: median over {ps['run'].nunique()} runs, band: interquartile range (replica 0)",
                 fontsize=10)
    return fig


# ---------------------------------------------------------------------------------------------
# gap.png
# ---------------------------------------------------------------------------------------------

def gap_figure(runs: pd.DataFrame, order: list[str] | None = None) -> Figure:
    """``gap.png``: per method and trajectory (run, replica), the bracket of the true gap to the optimum of (P):
    from the gap to the reference (dot; the optimum is at most the reference) up to the gap to the certified
    lower bound (triangle; the optimum is at least the bound), in %.  A gap to the optimum exists only for a
    feasible plan: an infeasible trajectory is a hollow grey circle at its mean rho over the reference, without
    a bracket, and left out of the mean bracket of the tick label, which counts it.  One panel per `tiers`
    group, each with its own axis.  Without a bound only the dots are drawn."""
    ref, is_ocp = references(runs)
    panels = tiers(runs, order) if is_ocp else []
    fig = Figure(figsize=(max(6.0, 1.25 * sum(len(m) for _, m in panels) + 2.5), 4.8))
    if not panels:
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no OCP reference (--ocp none): no gaps to draw", ha="center", va="center")
        ax.set_axis_off()
        return fig
    has_bound = "gap_to_bound" in runs and np.isfinite(runs["gap_to_bound"].to_numpy(float)).any()
    axes = fig.subplots(1, len(panels), squeeze=False, width_ratios=[len(m) + 0.6 for _, m in panels])[0]
    rng = np.random.default_rng(0)
    palette = _palette(runs, order)
    for ax, (tier, methods) in zip(axes, panels, strict=True):
        ticks = []
        for i, m in enumerate(methods):
            g = runs[runs["method"] == m]
            ok = g["feasible"].astype(bool).to_numpy()
            lo = 100 * g["gap"].to_numpy(float)
            hi = 100 * g["gap_to_bound"].to_numpy(float) if has_bound else np.full(len(g), np.nan)
            lo, hi = _finite(lo), _finite(hi)
            x = i + rng.uniform(-0.18, 0.18, len(g))
            colour = _style(m, palette)[0]
            ax.vlines(x[ok], lo[ok], hi[ok], color=colour, lw=1.3, alpha=0.75, gid=f"{m}:bracket")
            ax.plot(x[ok], lo[ok], "o", ms=4, color=colour, ls="none", gid=f"{m}:gap", zorder=3)
            if has_bound:
                ax.plot(x[ok], hi[ok], "v", ms=5, mfc="none", mec=colour, ls="none", gid=f"{m}:gap_to_bound",
                        zorder=3)
            if (~ok).any():
                ax.plot(x[~ok], lo[~ok], "o", ms=4, mfc="none", mec="0.55", ls="none", gid=f"{m}:infeasible",
                        zorder=2)
            bracket = _pct(np.nanmean(lo[ok]) / 100) if ok.any() else "no feasible plan"
            if has_bound and ok.any():
                bracket = f"[{_num(np.nanmean(lo[ok]))}, {_pct(np.nanmean(hi[ok]) / 100)}]"
            ticks.append(f"{m}\n{bracket}" + (f"\n{int((~ok).sum())}/{len(ok)} infeasible" if (~ok).any() else ""))
        ax.set_xticks(range(len(methods)), ticks, fontsize=8)
        ax.set_xlim(-0.6, len(methods) - 0.4)
        if tier == "far":
            ax.set_yscale("log")
        else:
            ax.axhline(0.0, color="0.4", lw=0.8)
        ax.set_title(_TIER_TITLE[tier], fontsize=9)
        ax.grid(True, axis="y", which="both" if tier == "far" else "major", alpha=0.3)
    axes[0].set_ylabel("gap to the optimum of (P) [%]")
    handles = [Line2D([], [], marker="o", color="0.3", ls="none",
                      label="gap to the reference (the true gap is at least this)")]
    if has_bound:
        handles.append(Line2D([], [], marker="v", mfc="none", mec="0.3", ls="none",
                              label="gap to the certified lower bound (the true gap is at most this)"))
    if not runs["feasible"].astype(bool).all():
        handles.append(Line2D([], [], marker="o", mfc="none", mec="0.55", ls="none",
                              label="infeasible plan: mean rho / reference - 1, no gap to the optimum"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle("Each feasible trajectory's true gap lies on its bar: [gap to reference, gap to bound]; "
                 "tick labels: mean over feasible trajectories", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


def _finite(values: np.ndarray, limit: float = 1e12) -> np.ndarray:
    """`values` with non-finite entries as NaN (not drawn) and the rest clipped to +-`limit` (a plan with a
    huge score must not make an axis unrepresentable)."""
    v = np.asarray(values, dtype=float)
    return np.where(np.isfinite(v), np.clip(v, -limit, limit), np.nan)


def _drawable(frame: pd.DataFrame) -> pd.DataFrame:
    """`frame` with every float column through `_finite` (the plans are checked before they are scored, so this is
    the figures' own guard, e.g. for an infinite score)."""
    floats = [c for c in frame.columns if pd.api.types.is_float_dtype(frame[c])]
    return frame.assign(**{c: _finite(frame[c].to_numpy(float)) for c in floats}) if floats else frame


# ---------------------------------------------------------------------------------------------
# replicas.png
# ---------------------------------------------------------------------------------------------

SPREAD_FLOOR = 1e-17      # a spread of exactly 0 is drawn here on the log axis (below one ulp of a relative change)


def replica_figure(runs: pd.DataFrame, order: list[str] | None = None) -> Figure:
    """``replicas.png``: how much of each closed-loop method's trajectory is chance.  Per method and run, the
    spread (max - min) / mean of mean rho across the run's replicas, whose estimators start a relative 1e-12
    apart, on a log axis: a method at about 1e-12 or below forgets the perturbation, one far above it is chaotic
    (another CPU's last bits draw another trajectory).  Tick labels: the median spread and the runs whose
    replicas disagree on feasibility."""
    from ocp.realisation import REPLICA_PERTURBATION

    from .statistics import replica_spread

    closed = [m for m in _methods(runs, order) if not is_candidate(m)]
    fig = Figure(figsize=(max(6.0, 0.95 * len(closed) + 2.0), 4.4))
    ax = fig.add_subplot()
    replicas = int(runs.groupby(["method", "run"]).size().max()) if len(runs) else 0
    if replicas < 2 or not closed:
        ax.text(0.5, 0.5, "one replica per run (--replicas 1): no spread to draw", ha="center", va="center")
        ax.set_axis_off()
        return fig
    palette = _palette(runs, order)
    ticks = []
    for i, m in enumerate(closed):
        g = runs[runs["method"] == m]
        spread = replica_spread(g["mean_rho"].to_numpy(float), g["run"].to_numpy())
        shown = np.where(spread > 0, spread, SPREAD_FLOOR)
        x = i + np.linspace(-0.2, 0.2, len(shown)) if len(shown) > 1 else np.array([float(i)])
        ax.plot(x, shown, "o", ms=4, color=_style(m, palette)[0], ls="none", gid=f"{m}:spread")
        flips = int(g.groupby("run")["feasible"].agg(lambda f: f.astype(bool).nunique() > 1).sum())
        median = np.nanmedian(spread) if np.isfinite(spread).any() else np.nan
        ticks.append(f"{m}\n{_pct(median)}" + (f"\n{flips} flip" + "s" * (flips != 1) if flips else ""))
    ax.set_yscale("log")
    ax.axhline(REPLICA_PERTURBATION, color="0.4", lw=0.8, ls="--")
    ax.text(len(closed) - 0.45, REPLICA_PERTURBATION, " the perturbation", va="bottom", ha="right", fontsize=8,
            color="0.3")
    ax.axhline(SPREAD_FLOOR, color="0.75", lw=0.6)
    ax.set_xticks(range(len(closed)), ticks, fontsize=8)
    ax.set_xlim(-0.6, len(closed) - 0.4)
    ax.set_ylabel("spread of mean rho across replicas [relative]")
    ax.grid(True, axis="y", which="major", alpha=0.3)
    ax.set_title(f"How much of each trajectory is chance: {replicas} replicas per run, their estimators started a "
                 f"relative {REPLICA_PERTURBATION:g} apart\n(bottom line: no spread at all; tick labels: median "
                 "spread over runs, runs whose feasibility flips)", fontsize=9)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------------
# battery.png
# ---------------------------------------------------------------------------------------------

def battery_figure(per_slot: pd.DataFrame, sc: Scenario, order: list[str] | None = None) -> Figure:
    """``battery.png``: the lowest MUAV battery per slot, one panel per method (shared axes), one line per
    run; B_trig (dashed) and 0 (C2: no battery below empty; the region below is shaded) are drawn in
    every panel.  The panel titles count the runs that go below 0."""
    methods = _methods(per_slot, order)
    cols = min(3, max(1, len(methods)))
    rows = max(1, int(np.ceil(len(methods) / cols)))
    fig = Figure(figsize=(3.6 * cols + 0.4, 2.5 * rows + 1.0), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False)
    b_trig = sc.energy.b_trig / 1e3
    palette = _palette(per_slot, order)
    for ax, m in zip(axes.flat, methods, strict=False):
        g = per_slot[per_slot["method"] == m]
        colour, _ = _style(m, palette)
        below = 0
        for run, r in g.groupby("run"):
            kj = r["min_muav_battery"].to_numpy(float) / 1e3
            below += bool((kj < 0).any())
            ax.plot(r["slot"].to_numpy(), kj, color=colour, lw=0.9, alpha=0.75, gid=f"{m}:run{run}")
        ax.axhspan(-1e9, 0.0, color="r", alpha=0.07, lw=0)
        ax.axhline(0.0, color="r", lw=1.0, gid=ZERO_GID, label="0: C2 (battery never below empty)")
        ax.axhline(b_trig, color="0.25", ls="--", lw=1.0, gid=B_TRIG_GID,
                   label=f"$B^{{trig}}$ = {b_trig:g} kJ (charging trigger)")
        ax.set_title(f"{m}: {below}/{g['run'].nunique()} runs below 0", fontsize=9,
                     color="r" if below else "k")
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(methods):]:
        ax.set_axis_off()
    lows = per_slot["min_muav_battery"].to_numpy(float) / 1e3
    lows = lows[np.isfinite(lows)]
    if len(lows):
        span = max(float(lows.max()), b_trig) - min(float(lows.min()), 0.0)
        axes[0, 0].set_ylim(min(float(lows.min()), 0.0) - 0.05 * span, max(float(lows.max()), b_trig) + 0.05 * span)
    fig.supylabel("lowest battery over the MUAVs [kJ]", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("slot t")
    handles = [Line2D([], [], color="0.25", ls="--", label=f"$B^{{trig}}$ = {b_trig:g} kJ (charging trigger)"),
               Line2D([], [], color="r", label="0 kJ: C2 bound (shaded: violated)"),
               Line2D([], [], color="0.5", lw=0.9, label="one line per run")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle("Energy: the lowest MUAV battery per slot", fontsize=10)
    return fig


# ---------------------------------------------------------------------------------------------
# paths.png
# ---------------------------------------------------------------------------------------------

MUAV_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
                "tab:cyan")
CUAV_COLOURS = ("0.35", "0.6", "0.15", "0.75")


def paths_figure(trajectories: pd.DataFrame, sc: Scenario, run: int | None = None,
                 order: list[str] | None = None, infeasible=frozenset()) -> Figure:
    """``paths.png``: horizontal paths in one run (default: the lowest run number), one panel per method on
    shared axes, one legend: the target (red), each MUAV in its own colour, the CUAVs dashed grey, a start
    dot per UAV, the slots a MUAV receives WPT as a wide yellow band under its path, the base station.  The
    methods in `infeasible` (their plan of that run breaks a constraint) say so in red in their panel's title."""
    traj = trajectories
    run = int(traj["run"].min()) if run is None else run
    methods = _methods(traj, order)
    cols = min(3, max(1, len(methods)))
    rows = max(1, int(np.ceil(len(methods) / cols)))
    shown = traj[(traj["run"] == run) & traj["method"].isin(methods)]
    xs = np.append(shown["x"].to_numpy(float), sc.radio.bs_position[0])
    ys = np.append(shown["y"].to_numpy(float), sc.radio.bs_position[1])
    pad = 0.04 * max(np.nanmax(xs) - np.nanmin(xs), np.nanmax(ys) - np.nanmin(ys), 1.0)
    xlim, ylim = (np.nanmin(xs) - pad, np.nanmax(xs) + pad), (np.nanmin(ys) - pad, np.nanmax(ys) + pad)
    width = 3.9                                              # inches per panel; the height keeps 1 m = 1 m
    height = width * min(max((ylim[1] - ylim[0]) / (xlim[1] - xlim[0]), 0.3), 3.0)
    fig = Figure(figsize=(width * cols + 0.6, (height + 0.45) * rows + 1.1), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False)
    n_muav = n_cuav = 0
    for ax, m in zip(axes.flat, methods, strict=False):
        g = traj[(traj["method"] == m) & (traj["run"] == run)]
        tgt = g[g["kind"] == "target"].sort_values("slot")
        ax.plot(tgt["x"], tgt["y"], color="r", lw=2.2, alpha=0.8, zorder=2, gid="target")
        ax.plot(tgt["x"].iloc[:1], tgt["y"].iloc[:1], "o", color="r", ms=4, zorder=2)
        for i, a in g[g["kind"] == "cuav"].groupby("index"):
            a = a.sort_values("slot")
            c = CUAV_COLOURS[int(i) % len(CUAV_COLOURS)]
            ax.plot(a["x"], a["y"], color=c, ls="--", lw=1.0, zorder=3, gid=f"cuav{int(i)}")
            ax.plot(a["x"].iloc[0], a["y"].iloc[0], "s", color=c, ms=3.5, zorder=4)
            n_cuav = max(n_cuav, int(i) + 1)
        for i, a in g[g["kind"] == "muav"].groupby("index"):
            a = a.sort_values("slot")
            c = MUAV_COLOURS[int(i) % len(MUAV_COLOURS)]
            charging = a["wpt_power"].fillna(0).to_numpy(float) > 0
            if charging.any():
                ax.plot(np.where(charging, a["x"], np.nan), np.where(charging, a["y"], np.nan), color="gold",
                        lw=6, alpha=0.7, solid_capstyle="round", zorder=1, gid=f"muav{int(i)}:charging")
                # an isolated charging slot has no segment to draw: a dot of the same band
                ax.plot(a["x"][charging], a["y"][charging], "o", color="gold", ms=5, alpha=0.7, zorder=1)
            ax.plot(a["x"], a["y"], color=c, lw=1.1, zorder=3, gid=f"muav{int(i)}")
            ax.plot(a["x"].iloc[0], a["y"].iloc[0], "o", color=c, ms=4, zorder=4)
            n_muav = max(n_muav, int(i) + 1)
        bs = sc.radio.bs_position
        ax.plot(bs[0], bs[1], "ks", ms=6, zorder=4)
        bad = m in infeasible
        ax.set_title(f"{m}: infeasible" if bad else m, fontsize=9, color="r" if bad else "k")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(methods):]:
        ax.set_axis_off()
    axes[0, 0].set_xlim(*xlim)                              # shared: one window for every panel
    axes[0, 0].set_ylim(*ylim)
    for ax in axes[:, 0]:
        ax.set_ylabel("y [m]")
    for ax in axes[-1]:
        ax.set_xlabel("x [m]")
    handles = [Line2D([], [], color="r", lw=2.2, label="target")]
    handles += [Line2D([], [], color=MUAV_COLOURS[i % len(MUAV_COLOURS)], lw=1.1, label=f"MUAV {i}")
                for i in range(n_muav)]
    handles += [Line2D([], [], color=CUAV_COLOURS[i % len(CUAV_COLOURS)], ls="--", lw=1.0, label=f"CUAV {i}")
                for i in range(n_cuav)]
    handles += [Line2D([], [], color="gold", lw=6, alpha=0.7, label="MUAV receiving WPT"),
                Line2D([], [], marker="o", color="0.3", ls="none", ms=4, label="start"),
                Line2D([], [], marker="s", color="k", ls="none", ms=6, label="base station")]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), fontsize=8, frameon=False)
    fig.suptitle(f"Horizontal paths in run {run}", fontsize=10)
    return fig


# ---------------------------------------------------------------------------------------------
# gap_vs_window.png, gap_vs_<field>.png
# ---------------------------------------------------------------------------------------------

def window_figure(runs: pd.DataFrame, windows: dict[str, int]) -> Figure:
    """``gap_vs_window.png``: each mpc-W's gap (mean, 95 % CI) against W, with RHAO, rhao-ls and the
    reference (gap 0) as horizontal lines.  Without a reference (``--ocp none``) the mean rho is drawn
    instead, and there is no reference line."""
    gaps = np.isfinite(runs["gap"]).any() if "gap" in runs else False
    column, unit = ("gap", 100.0) if gaps else ("mean_rho", 1.0)
    fig = Figure(figsize=(7.0, 4.5))
    ax = fig.add_subplot()
    pts = sorted((w, mean_ci(runs.loc[runs["method"] == m, column].dropna() * unit)) for m, w in windows.items())
    if pts:
        w = np.array([p[0] for p in pts], dtype=float)
        m, lo, hi = (np.array([p[1][k] for p in pts]) for k in range(3))
        bars = ax.errorbar(w, m, yerr=[m - lo, hi - m], fmt="o-", color="C6", capsize=3, label="mpc-W")
        bars.lines[0].set_gid("mpc-W")
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(w, [str(int(x)) for x in w])
    for method in ("rhao", "rhao-ls"):
        g = runs.loc[runs["method"] == method, column].dropna() * unit
        if len(g):
            colour, _ = _style(method)
            mean, lo, hi = mean_ci(g)
            ax.axhline(mean, color=colour, ls="--", label=method, gid=method)
            ax.axhspan(lo, hi, color=colour, alpha=0.1, lw=0)
    if gaps:
        ax.axhline(0.0, color="k", lw=1, label="reference (whole-horizon OCP)", gid="reference")
    ax.set_xlabel("window W [slots]")
    ax.set_ylabel("gap to the whole-horizon reference [%]" if gaps else r"mean $\rho$ [m$^2$]")
    ax.set_title("mpc-W: gap against the window W (mean over runs, 95 % CI)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def sweep_gap_figure(summary: pd.DataFrame, field: str, others: list[str], order: list[str]) -> Figure:
    """The gap (mean over runs, 95 % CI band) against one swept field's value, one line per method of
    `order`, on a log axis; with a certified bound, the mean gap to the bound as a thin dashed line of the
    same colour (the true gap lies between the two).

    Drawn from `sweep_summary.csv`.  The far methods (a gap above `FAR_GAP` at every point where they have one)
    get their own row of panels, so a method near the others anywhere shares their axis; with other fields
    swept too, one column per combination of their values.  A band is drawn where the interval's lower end is
    positive.  Without any OCP reference (``--ocp none``) there is
    no gap: the excess over the best method of each run, mean_rho / min_method mean_rho - 1, is drawn
    instead and the axis says so; a panel holding a zero (a method best on every run) is linear.
    """
    use_gap = np.isfinite(summary["gap"].to_numpy(float)).any()
    col, shift = ("gap", 0.0) if use_gap else ("ratio_to_best", 1.0)
    bound = use_gap and "gap_to_bound" in summary and np.isfinite(summary["gap_to_bound"].to_numpy(float)).any()
    ylabel = ("gap to the optimum of (P) [%]" if use_gap
              else "excess over the run's best method [%]\n(no OCP reference: mean_rho / best - 1)")
    least = {m: float(np.nanmin(summary.loc[summary["method"] == m, col].to_numpy(float) - shift))
             if np.isfinite(summary.loc[summary["method"] == m, col].to_numpy(float)).any() else np.nan
             for m in order}
    rows_of = [r for r in ([m for m in order if least[m] <= FAR_GAP], [m for m in order if least[m] > FAR_GAP])
               if r]
    panels = list(summary.groupby(others, sort=False)) if others else [((), summary)]
    fig = Figure(figsize=(max(7.5, 6.0 * len(panels) + 0.5), 3.8 * len(rows_of) + 0.6), layout="constrained")
    axes = fig.subplots(len(rows_of), len(panels), squeeze=False, sharex="col")
    for c, (key, g) in enumerate(panels):
        values = list(dict.fromkeys(g[field]))
        numeric = all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
                      for v in values)
        pos = {v: (float(v) if numeric else i) for i, v in enumerate(values)}
        key = key if isinstance(key, tuple) else (key,)
        where = ", ".join(f"{o} = {v}" for o, v in zip(others, key, strict=True))
        missing = [v for v in values if not np.isfinite(g.loc[g[field] == v, col].to_numpy(float)).any()]
        if use_gap and missing:
            where += ("; " if where else "") + f"no feasible reference at {field} = {', '.join(map(str, missing))}"
        for r, methods in enumerate(rows_of):
            ax = axes[r, c]
            drawn = []
            for method in methods:
                s_ = g[(g["method"] == method) & np.isfinite(g[col].to_numpy(float))]
                if s_.empty:
                    continue
                x = s_[field].map(pos).to_numpy(float)
                y = 100 * (s_[col].to_numpy(float) - shift)
                colour, ls = _style(method, order)
                absent = [str(v) for v in values if v not in set(s_[field])]
                label = method + (f" (no feasible trajectory at {', '.join(absent)})" if absent and use_gap else "")
                ax.plot(x, y, color=colour, ls=ls, marker="o", ms=4, label=label, gid=method)
                lo = 100 * (s_[f"{col}_ci_low"].to_numpy(float) - shift)
                ax.fill_between(x, np.where(lo > 0, lo, np.nan), 100 * (s_[f"{col}_ci_high"].to_numpy(float) - shift),
                                color=colour, alpha=0.12, lw=0)
                drawn.append(y)
                if bound:
                    ax.plot(x, 100 * s_["gap_to_bound"].to_numpy(float), color=colour, ls="-", lw=0.8, alpha=0.6,
                            marker="v", ms=4, mfc="none", gid=f"{method}:gap_to_bound")
            if drawn and np.nanmin(np.concatenate(drawn)) > 0:
                ax.set_yscale("log")
            else:
                ax.axhline(0, color="0.5", lw=1)
            if not numeric:
                ax.set_xticks(list(pos.values()), [str(v) for v in values])
            elif all(float(v).is_integer() for v in values):
                ax.set_xticks([float(v) for v in values])
            ax.set_ylabel(ylabel, fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8, ncol=2)
            title = (f"far: gap > {100 * FAR_GAP:g} % wherever it has one" if methods is rows_of[-1]
                     and len(rows_of) > 1 and least[methods[0]] > FAR_GAP else "")
            ax.set_title("; ".join(t for t in (where, title) if t), fontsize=9)
        axes[-1, c].set_xlabel(field)
    head = f"{'Gap' if use_gap else 'Excess'} vs {field}: mean over runs (dots), 95 % CI (band)"
    if use_gap:
        head += "\ndots: gap to the reference" + ("; triangles: gap to the certified bound (the true gap lies "
                                                  "between)" if bound else "")
    fig.suptitle(head, fontsize=10)
    return fig


# ---------------------------------------------------------------------------------------------
# The set of a comparison, and saving
# ---------------------------------------------------------------------------------------------

DPI = {"paths.png": 110}


def figures(per_slot: pd.DataFrame, runs: pd.DataFrame, trajectories: pd.DataFrame, sc: Scenario,
            order: list[str] | None = None, windows: dict[str, int] | None = None) -> dict[str, Figure]:
    """The figures of one comparison by file name: rho.png, pos_bound.png, battery.png, gap.png, replicas.png,
    paths.png
    (run: the lowest run number) and, with `windows` (mpc-W method -> W), gap_vs_window.png.  Every number they
    draw is finite and at most 1e12 in size (`_drawable`): a table cell that is not is not drawn or is clipped."""
    per_slot, runs, trajectories = _drawable(per_slot), _drawable(runs), _drawable(trajectories)
    per_slot, trajectories = reference_view(per_slot, runs), reference_view(trajectories, runs)
    runs, order = reference_view(runs, runs), _drawn_order(order)
    first = int(runs["run"].min())
    zero = runs[(runs["run"] == first) & (runs["replica"] == 0)] if "replica" in runs else runs[runs["run"] == first]
    infeasible = set(zero.loc[~zero["feasible"].astype(bool), "method"])
    out = {"rho.png": rho_figure(per_slot, runs, order),
           "pos_bound.png": pos_bound_figure(per_slot, runs, order),
           "battery.png": battery_figure(per_slot, sc, order),
           "gap.png": gap_figure(runs, order),
           "replicas.png": replica_figure(runs, order),
           "paths.png": paths_figure(trajectories, sc, first, order, infeasible)}
    if windows:
        out["gap_vs_window.png"] = window_figure(runs, windows)
    return out


def save(fig: Figure, path: Path, dpi: int = 120) -> Path:
    """Write `fig` to `path` (format from the suffix) and return the path."""
    fig.savefig(path, dpi=dpi)
    return Path(path)


def write_figures(folder: Path, per_slot: pd.DataFrame, runs: pd.DataFrame, trajectories: pd.DataFrame,
                  sc: Scenario, order: list[str] | None = None,
                  windows: dict[str, int] | None = None) -> list[Path]:
    """Save `figures` into `folder`; returns the paths written."""
    return [save(fig, Path(folder) / name, DPI.get(name, 120))
            for name, fig in figures(per_slot, runs, trajectories, sc, order, windows).items()]

