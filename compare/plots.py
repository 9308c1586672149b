"""Figures of a comparison, drawn from the CSV tables only (never from solver internals)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ocp import Scenario  # noqa: E402

from .tables import mean_ci  # noqa: E402

STYLE = {"rhao": ("C0", "-"), "rhao-mm": ("C5", "-"), "b1-static": ("C1", "--"), "b2-fixed-delta": ("C2", "--"),
         "b3-greedy": ("C3", "--"), "b4-random": ("C4", ":"), "ocp-relaxed": ("k", "-"),
         "ocp-fixed": ("0.35", "-"), "ocp-rounded": ("0.6", "-.")}


def _style(method: str):
    return STYLE.get(method, (None, "-"))


def _per_slot_band(per_slot: pd.DataFrame, column: str, path: Path, ylabel: str, title: str, log: bool,
                   order: list[str], hline: tuple[float, str] | None = None) -> None:
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for method in order:
        g = per_slot[(per_slot["method"] == method) & (per_slot["slot"] >= 1)]
        if g.empty:
            continue
        stats = g.groupby("slot")[column].apply(lambda s: pd.Series(mean_ci(s), index=["m", "lo", "hi"])).unstack()
        colour, ls = _style(method)
        ax.plot(stats.index, stats["m"], color=colour, ls=ls, label=method)
        ax.fill_between(stats.index, stats["lo"], stats["hi"], color=colour, alpha=0.15, lw=0)
    if hline:
        ax.axhline(hline[0], color="r", ls="--", lw=1, label=hline[1])
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("slot t")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def rho_figure(per_slot, path, order):
    _per_slot_band(per_slot, "rho", path, r"$\rho_t = \mathrm{tr}(J[t]^{-1})$  [m$^2$ + (m/s)$^2$]",
                   "Sensing quality per slot (mean over runs, 95 % CI band)", True, order)


def pos_bound_figure(per_slot, path, order):
    _per_slot_band(per_slot, "pos_bound", path, "PCRB position bound [m]",
                   "Tracking accuracy per slot (mean over runs, 95 % CI band)", True, order)


def battery_figure(per_slot, path, order, sc: Scenario):
    df = per_slot.assign(min_muav_battery_kj=per_slot["min_muav_battery"] / 1e3)
    _per_slot_band(df, "min_muav_battery_kj", path, "lowest MUAV battery [kJ]",
                   "Energy sustainability (mean over runs, 95 % CI band)", False, order,
                   hline=(sc.energy.b_trig / 1e3, r"$B^{trig}$"))


def gap_figure(runs: pd.DataFrame, path: Path, order: list[str]) -> None:
    """``gap.png``: per method and run, the bracket of the true gap to the optimum of (P): from the gap to the
    reference (dot; the optimum is at most the reference) up to the gap to the certified lower bound
    (triangle; the optimum is at least the bound).  Without a bound only the dots are drawn."""
    has = lambda m, c: c in runs and np.isfinite(runs.loc[runs["method"] == m, c]).any()  # noqa: E731
    methods = [m for m in order if m in set(runs["method"]) and (has(m, "gap") or has(m, "gap_to_bound"))]
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    rng = np.random.default_rng(0)
    for i, m in enumerate(methods, start=1):
        g = runs[runs["method"] == m]
        x = i + rng.uniform(-0.15, 0.15, len(g))
        lo = 100 * g["gap"].to_numpy(float)
        hi = 100 * g["gap_to_bound"].to_numpy(float) if "gap_to_bound" in g else np.full(len(g), np.nan)
        colour = _style(m)[0] or f"C{i % 10}"
        ax.vlines(x, lo, hi, color=colour, lw=1.2, alpha=0.7)
        ax.scatter(x, lo, s=14, color=colour, zorder=3, label="gap to the reference" if i == 1 else None)
        ax.scatter(x, hi, s=22, marker="v", facecolors="none", edgecolors=colour, zorder=3,
                   label="gap to the certified bound" if i == 1 else None)
    if methods:
        ax.set_xticks(range(1, len(methods) + 1), methods)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.legend(loc="upper left", fontsize=8)
        lowest = np.nanmin(100 * runs.loc[runs["method"].isin(methods), "gap"].to_numpy(float), initial=0.0)
        ax.set_ylim(bottom=min(-0.5, 2 * lowest))               # symlog's own limit reaches far below 0
    ax.axhline(0, color="0.5", lw=1)
    ax.set_ylabel("gap to the optimum of (P) [%]")
    ax.set_title("True gap per run lies on the bar: [gap to reference, gap to lower bound]")
    ax.tick_params(axis="x", labelrotation=20)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def window_figure(runs: pd.DataFrame, path: Path, windows: dict[str, int]) -> None:
    """``gap_vs_window.png``: each mpc-W's gap (mean, 95 % CI) against W, with RHAO, rhao-mm and the
    reference (gap 0) as horizontal lines.  Without a reference (``--ocp none``) the mean rho is drawn
    instead, and there is no reference line."""
    gaps = np.isfinite(runs["gap"]).any() if "gap" in runs else False
    column, unit = ("gap", 100.0) if gaps else ("mean_rho", 1.0)
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    pts = sorted((w, mean_ci(runs.loc[runs["method"] == m, column].dropna() * unit)) for m, w in windows.items())
    if pts:
        w = np.array([p[0] for p in pts], dtype=float)
        m, lo, hi = (np.array([p[1][k] for p in pts]) for k in range(3))
        ax.errorbar(w, m, yerr=[m - lo, hi - m], fmt="o-", color="C6", capsize=3, label="mpc-W")
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(w, [str(int(x)) for x in w])
    for method in ("rhao", "rhao-mm"):
        g = runs.loc[runs["method"] == method, column].dropna() * unit
        if len(g):
            colour, _ = _style(method)
            mean, lo, hi = mean_ci(g)
            ax.axhline(mean, color=colour, ls="--", label=method)
            ax.axhspan(lo, hi, color=colour, alpha=0.1, lw=0)
    if gaps:
        ax.axhline(0.0, color="k", lw=1, label="reference (whole-horizon OCP)")
    ax.set_xlabel("window W [slots]")
    ax.set_ylabel("gap to the whole-horizon reference [%]" if gaps else r"mean $\rho$ [m$^2$]")
    ax.set_title("mpc-W: gap against the window W (mean over runs, 95 % CI)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def paths_figure(traj: pd.DataFrame, path: Path, sc: Scenario, run: int, methods: list[str]) -> None:
    """Horizontal paths in one run: target, MUAVs and CUAVs, charging events, the base station."""
    methods = [m for m in methods if m in set(traj["method"])]
    cols = min(3, max(1, len(methods)))
    rows = int(np.ceil(len(methods) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 4.6 * rows), squeeze=False)
    for ax, method in zip(axes.flat, methods, strict=False):
        g = traj[(traj["method"] == method) & (traj["run"] == run)]
        tgt = g[g["kind"] == "target"]
        ax.plot(tgt["x"], tgt["y"], "r-", lw=2, label="target")
        for kind, colour in (("muav", "C0"), ("cuav", "C2")):
            for i, a in g[g["kind"] == kind].groupby("index"):
                ax.plot(a["x"], a["y"], color=colour, lw=1, label=kind.upper() if i == 0 else None)
                ax.plot(a["x"].iloc[0], a["y"].iloc[0], "o", color=colour, ms=4)
        charging = g[(g["kind"] == "muav") & (g["wpt_power"] > 0)]
        ax.plot(charging["x"], charging["y"], "y*", ms=9, mec="k", mew=0.5, label="charging", ls="none")
        bs = sc.radio.bs_position
        ax.plot(bs[0], bs[1], "ks", ms=8, label="BS")
        ax.set_title(f"{method}, run {run}")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    for ax in list(axes.flat)[len(methods):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_gap_figure(summary: pd.DataFrame, field: str, others: list[str], path: Path, order: list[str]) -> None:
    """The gap (mean, 95 % CI band) against one swept field's value, one line per method of `order`.

    Drawn from `sweep_summary.csv`.  With other fields swept too, one panel per combination of their
    values.  Without any OCP reference (``--ocp none``) there is no gap: the excess over the best method
    of each run, mean_rho / min_method mean_rho - 1, is drawn instead and the axis says so.
    """
    use_gap = np.isfinite(summary["gap"].to_numpy(float)).any()
    col, shift = ("gap", 0.0) if use_gap else ("ratio_to_best", 1.0)
    floor = -100.0 if use_gap else 0.0            # mean_rho > 0; no method beats the best of its run
    ylabel = ("gap to the whole-horizon reference [%]" if use_gap
              else "excess over the run's best method [%]\n(no OCP reference: mean_rho / best - 1)")
    panels = list(summary.groupby(others, sort=False)) if others else [((), summary)]
    cols = min(3, len(panels))
    rows = int(np.ceil(len(panels) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 4.5 * rows), squeeze=False)
    for ax, (key, g) in zip(axes.flat, panels, strict=False):
        values = list(dict.fromkeys(g[field]))
        numeric = all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
                      for v in values)
        pos = {v: (float(v) if numeric else i) for i, v in enumerate(values)}
        for method in order:
            s = g[(g["method"] == method) & np.isfinite(g[col].to_numpy(float))]
            if s.empty:
                continue
            x = s[field].map(pos).to_numpy(float)
            colour, ls = _style(method)
            ax.plot(x, 100 * (s[col] - shift), color=colour, ls=ls, marker="o", ms=4, label=method)
            ax.fill_between(x, np.maximum(100 * (s[f"{col}_ci_low"] - shift), floor),
                            100 * (s[f"{col}_ci_high"] - shift),
                            color=colour, alpha=0.15, lw=0)
        if not numeric:
            ax.set_xticks(list(pos.values()), [str(v) for v in values])
        elif all(float(v).is_integer() for v in values):
            ax.set_xticks([float(v) for v in values])
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=max(ax.get_ylim()[0], floor - 0.5 if floor == 0 else 1.2 * floor))
        ax.axhline(0, color="0.5", lw=1)
        ax.set_xlabel(field)
        ax.set_ylabel(ylabel)
        key = key if isinstance(key, tuple) else (key,)
        where = ", ".join(f"{o} = {v}" for o, v in zip(others, key, strict=True))
        missing = [v for v in values if not np.isfinite(g.loc[g[field] == v, col].to_numpy(float)).any()]
        if use_gap and missing:
            where += ("; " if where else "") + f"no feasible reference at {field} = {', '.join(map(str, missing))}"
        ax.set_title(f"{'Gap' if use_gap else 'Excess'} vs {field} (mean, 95 % CI)" + (f"\n{where}" if where else ""),
                     fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
