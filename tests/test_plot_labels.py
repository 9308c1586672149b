"""What a reader of the figures sees, read back from the `Figure`: titles, axis labels and their units, legend
entries and their order, each method's colour and marker in every figure, log or linear axes, the limits the
code sets, the number of panels, and the files written with their pixel sizes (docs/outputs.md, "Figures").
The tables are synthetic and small; every expected text and number is written out or recomputed here."""

from __future__ import annotations

import struct

import numpy as np
import pandas as pd
from matplotlib.colors import to_rgba

from compare import plots, tables
from ocp import Scenario

T = 4
RUNS = 2
# rho of a method = K * a common per-slot base: its gap to the reference (ocp-fixed, K = 1) is K - 1
K = {"rhao": 1.10, "rhao-mm": 1.01, "b1-static": 5.0, "mine": 1.3, "theirs": 1.005, "ocp-fixed": 1.0}
ORDER = list(K)
NEAR = ["rhao-mm", "theirs", "ocp-fixed"]
MID = ["rhao", "mine"]
FAR = ["b1-static"]


def _base(run: int, t: int) -> float:
    return 20.0 if t == 0 else 1.0 + 0.25 * t + 0.5 * run


def _tables(methods=ORDER, bound=True):
    per_slot, rows = [], []
    for m in methods:
        for r in range(RUNS):
            rho = [K[m] * _base(r, t) * (1 + 0.01 * r * t * (m == "rhao")) if t else _base(r, 0)
                   for t in range(T + 1)]
            pos = [np.sqrt(v) for v in rho]
            batt = [9000.0 - t * (3000.0 if (m, r) == ("rhao", 1) else 500.0) for t in range(T + 1)]
            for t in range(T + 1):
                per_slot.append({"method": m, "run": r, "slot": t, "rho": rho[t], "pos_bound": pos[t],
                                 "min_muav_battery": batt[t]})
            rows.append({"method": m, "run": r, "mean_rho": float(np.mean(rho[1:])),
                         "mean_pos_bound": float(np.mean(pos[1:])), "min_muav_battery": min(batt),
                         "feasible": True, "iterations": 1,
                         "lower_bound": 0.9 * np.mean([_base(r, t) for t in range(1, T + 1)]) if bound else np.nan})
    return pd.DataFrame(per_slot), tables.add_gaps(pd.DataFrame(rows))


def _lines(fig, gid):
    return [(ax, ln) for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == gid]


def _line(fig, gid):
    (ax, ln), = _lines(fig, gid)
    return ax, ln


def _rgba(c):
    return to_rgba(c)


def _hlines(ax):
    """The horizontal lines drawn across an axis (axhline): (y, colour)."""
    return [(ln.get_ydata()[0], _rgba(ln.get_color())) for ln in ax.get_lines()
            if list(ln.get_xdata()) == [0, 1] and ln.get_ydata()[0] == ln.get_ydata()[1]]


def _legend(holder):
    leg = holder.get_legend() if hasattr(holder, "get_legend") else holder
    return [t.get_text() for t in leg.get_texts()]


def _png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


# ---------------------------------------------------------------------------------------------
# Numbers in labels, and styles
# ---------------------------------------------------------------------------------------------

def test_numbers_have_three_significant_digits_and_no_exponent_from_a_thousandth_up():
    cases = {0.0: "0", 1.0: "1", 0.123456: "0.123", 12.3456: "12.3", 999.0: "999", 999.7: "1,000",
             1000.0: "1,000", 12345.6: "12,346", -2345.0: "-2,345", 0.001: "0.001", 0.00123: "0.00123",
             0.000123: "0.00012", -0.5: "-0.5", float("nan"): "n/a", float("inf"): "n/a"}
    for x, text in cases.items():
        assert plots._num(x) == text, x
    assert plots._pct(0.137) == "13.7 %" and plots._pct(0.0) == "0 %" and plots._pct(39.9) == "3,990 %"
    assert plots._pct(float("nan")) == "n/a"




# ---------------------------------------------------------------------------------------------
# rho.png and pos_bound.png
# ---------------------------------------------------------------------------------------------

TITLES = ["near-optimal: mean gap in rho <= 2 %", "mean gap in rho 2-100 %", "far: mean gap in rho > 100 % (log axis)"]


def _excess(per_slot, m, column):
    """Per slot 1..T: mean, min and max over runs of the method's value minus ocp-fixed's (the reference)."""
    out = []
    for t in range(1, T + 1):
        d = []
        for r in range(RUNS):
            sel = (per_slot["run"] == r) & (per_slot["slot"] == t)
            d.append(float(per_slot.loc[sel & (per_slot["method"] == m), column].iloc[0])
                     - float(per_slot.loc[sel & (per_slot["method"] == "ocp-fixed"), column].iloc[0]))
        out.append((np.mean(d), min(d), max(d)))
    return np.array(out)






def test_when_every_method_raised_and_there_is_no_reference_the_figures_say_so():
    """`--ocp none` and every run of every method an error row: no scores, nothing to measure against."""
    runs = tables.add_gaps(pd.DataFrame([tables.error_row(m, r, "error: boom") for m in ("rhao", "mine")
                                         for r in range(RUNS)]))
    ref, is_ocp = plots.references(runs)
    assert ref.empty and not is_ocp
    assert plots.tiers(runs) == []
    per_slot = pd.DataFrame(columns=tables.PER_SLOT_COLUMNS)
    traj = pd.DataFrame(columns=tables.TRAJECTORY_COLUMNS)
    figs = plots.figures(per_slot, runs, traj, Scenario(), ["rhao", "mine"])
    for name, text in (("rho.png", "no run has a reference to measure against"),
                       ("pos_bound.png", "no run has a reference to measure against"),
                       ("gap.png", "no OCP reference (--ocp none): no gaps to draw")):
        ax, = figs[name].axes
        assert not ax.axison and ax.texts[0].get_text() == text, name




# ---------------------------------------------------------------------------------------------
# gap.png
# ---------------------------------------------------------------------------------------------





# ---------------------------------------------------------------------------------------------
# battery.png
# ---------------------------------------------------------------------------------------------





# ---------------------------------------------------------------------------------------------
# paths.png
# ---------------------------------------------------------------------------------------------

def _trajectories(methods=("rhao", "b1-static"), runs=(3, 5)):
    rows = []
    for m in methods:
        for run in runs:
            for t in range(T + 1):
                rows.append({"method": m, "run": run, "slot": t, "kind": "target", "index": 0,
                             "x": 100.0 + 10 * t, "y": 50.0 + run, "wpt_power": np.nan})
                for i in range(2):
                    rows.append({"method": m, "run": run, "slot": t, "kind": "muav", "index": i,
                                 "x": 20.0 * t + i, "y": 30.0 * i + run,
                                 "wpt_power": 100.0 if (i == 0 and t == 2) else 0.0})
                rows.append({"method": m, "run": run, "slot": t, "kind": "cuav", "index": 0, "x": -50.0,
                             "y": 10.0 * t, "wpt_power": 0.0})
    return pd.DataFrame(rows)




# ---------------------------------------------------------------------------------------------
# gap_vs_window.png
# ---------------------------------------------------------------------------------------------

def _window_runs(gaps=True):
    rows = []
    for r in range(3):
        for w in (1, 4, 2):
            rows.append({"method": f"mpc-{w}", "run": r, "gap": 0.1 / w + 0.01 * r, "mean_rho": 2.0 + 1.0 / w + r})
        rows.append({"method": "rhao", "run": r, "gap": 0.2 + 0.02 * r, "mean_rho": 3.5 + r})
        rows.append({"method": "rhao-mm", "run": r, "gap": 0.05 + 0.01 * r * r, "mean_rho": 2.1 + r})
    df = pd.DataFrame(rows)
    return df if gaps else df.assign(gap=np.nan)






# ---------------------------------------------------------------------------------------------
# gap_vs_<field>.png
# ---------------------------------------------------------------------------------------------

def _sweep(gap=True, bound=True, other=None, values=(2, 3, 4)):
    g = {"rhao": (0.07, 0.13, 0.10), "rhao-mm": (0.02, 0.0015, 0.0008), "b1-static": (5.0, 40.0, 25.0)}
    rows = []
    for o in (other or [None]):
        for p, v in enumerate(values):
            for m, gm in g.items():
                x = gm[p] * (1 if o in (None, "a") else 2)
                row = {"field": v, "method": m, "gap": x if gap else np.nan, "gap_ci_low": 0.5 * x,
                       "gap_ci_high": 1.5 * x, "gap_to_bound": 1.1 * x + 0.01 if bound else np.nan,
                       "ratio_to_best": 1 + x, "ratio_to_best_ci_low": 1 + 0.5 * x,
                       "ratio_to_best_ci_high": 1 + 1.5 * x}
                if o is not None:
                    row["other"] = o
                rows.append(row)
    return pd.DataFrame(rows), g










# ---------------------------------------------------------------------------------------------
# The set and the files
# ---------------------------------------------------------------------------------------------

