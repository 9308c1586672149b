"""What a reader of the figures sees, read back from the `Figure`: titles, axis labels and their units, legend
entries and their order, each method's colour and marker in every figure, log or linear axes, the limits the
code sets, the number of panels, and the files written with their pixel sizes (docs/outputs.md, "Figures").
The tables are synthetic and small; every expected text and number is written out or recomputed here."""

from __future__ import annotations

import struct

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import to_hex, to_rgba
from matplotlib.patches import Rectangle

from compare import plots, statistics, tables
from ocp import Scenario

T = 4
RUNS = 2
# rho of a method = K * a common per-slot base: its gap to the reference (ocp-fixed, K = 1) is K - 1
K = {"rhao": 1.10, "rhao-mm": 1.01, "b1-static": 5.0, "mine": 1.3, "theirs": 1.005, "ocp-fixed": 1.0}
ORDER = list(K)
# matplotlib's Dark2 palette, written out: the colours of the methods without a style of their own
DARK2 = ["#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666"]
# each method's colour and line style in every figure drawn in ORDER: the built-in ones, then Dark2's in turn for
# the methods without a style of their own, in ORDER's order
STYLE = {"rhao": ("C0", "-"), "rhao-mm": ("C5", "-"), "b1-static": ("C1", "--"), "mine": (DARK2[0], "-"),
         "theirs": (DARK2[1], "-"), "ocp-fixed": ("0.35", "-")}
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


def test_a_method_keeps_its_colour_and_line_style_and_user_methods_get_colours_of_their_own():
    builtin = {c for c, _ in plots.STYLE.values()}
    assert plots._style("rhao") == ("C0", "-") and plots._style("b4-random", ["x", "b4-random"]) == ("C4", ":")
    assert plots._style("ocp-rounded", ORDER) == ("0.6", "-.")
    assert [plots._style(m, ORDER) for m in ORDER] == [STYLE[m] for m in ORDER]
    names = ["rhao", "u0", "b1-static", "u1", "u2", "u1", "u3"]
    user = [plots._style(f"u{i}", names) for i in range(4)]
    assert [c for c, _ in user] == DARK2[:4] and all(ls == "-" for _, ls in user)
    assert not builtin & {c for c, _ in user}
    assert plots._style("u8", [f"u{i}" for i in range(9)])[0] == DARK2[0]     # a ninth one cycles
    assert plots._style("u0") == (DARK2[0], "-")


def test_the_default_methods_and_the_references_each_have_a_colour_of_their_own():
    """Every method of a default comparison (compare's --methods default and the three OCP modes) has its own
    entry in STYLE, and no two share a colour."""
    from compare.settings import BASELINES

    default = list(BASELINES) + ["ocp-relaxed", "ocp-fixed", "ocp-rounded"]
    assert len(default) == 11 and set(default) <= set(plots.STYLE)
    colours = [to_hex(plots.STYLE[m][0]) for m in default]
    assert len(set(colours)) == len(colours)
    assert not set(colours) & set(DARK2)


def test_a_method_has_the_same_colour_in_every_figure():
    """The user methods "mine" (intermediate) and "theirs" (near-optimal) sit in different panels of rho.png
    and gap.png; each keeps its colour in every figure, and the two differ."""
    per_slot, runs = _tables()
    seen = {m: set() for m in ORDER}
    for fig in (plots.rho_figure(per_slot, runs, ORDER), plots.pos_bound_figure(per_slot, runs, ORDER)):
        for m in ORDER:
            seen[m].add(_rgba(_line(fig, m)[1].get_color()))
    gap = plots.gap_figure(runs, ORDER)
    battery = plots.battery_figure(per_slot, Scenario(), ORDER)
    for m in ORDER:
        seen[m].add(_rgba(_line(gap, f"{m}:gap")[1].get_color()))
        seen[m] |= {_rgba(_line(battery, f"{m}:run{r}")[1].get_color()) for r in range(RUNS)}
    summary, _ = _sweep()
    summary = pd.concat([summary, summary[summary["method"] == "rhao"].assign(method="theirs", gap=0.03),
                         summary[summary["method"] == "rhao"].assign(method="mine", gap=0.3)])
    sweep = plots.sweep_gap_figure(summary, "field", [], ORDER)
    for m in ("rhao", "rhao-mm", "b1-static", "mine", "theirs"):
        seen[m].add(_rgba(_line(sweep, m)[1].get_color()))
    assert seen == {m: {_rgba(STYLE[m][0])} for m in ORDER}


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


@pytest.mark.parametrize("column, unit, what, gap", [("rho", "m$^2$", r"Sensing quality $\rho_t$", "gap"),
                                                     ("pos_bound", "m", "PCRB position bound", "pos_gap")])
def test_excess_figures_panels_titles_units_legends_and_bands(column, unit, what, gap):
    per_slot, runs = _tables()
    draw = plots.rho_figure if column == "rho" else plots.pos_bound_figure
    fig = draw(per_slot, runs, ORDER)
    axes = fig.axes
    assert len(axes) == 3
    assert [ax.get_title("left") for ax in axes] == TITLES
    assert [ax.get_yscale() for ax in axes] == ["linear", "linear", "log"]
    assert all(ax.get_ylabel() == f"excess [{unit}]" for ax in axes)
    assert axes[-1].get_xlabel() == "slot t"
    assert all(ax.get_shared_x_axes().joined(axes[0], ax) for ax in axes)
    # the zero line (as good as the reference) on the linear panels, black; none on the log panel
    assert [[y for y, c in _hlines(ax)] for ax in axes] == [[0.0], [0.0], []]
    assert _hlines(axes[0])[0][1] == _rgba("k")
    assert fig.get_suptitle() == (f"{what} per slot minus that of the run's reference (its best feasible "
                                  f"whole-horizon plan)\nline: mean over {RUNS} runs, band: range over the "
                                  "runs; 0: as good as the reference")
    for ax, methods in zip(axes, (NEAR, MID, FAR), strict=True):
        labels = []
        for m in methods:
            ex = _excess(per_slot, m, column)
            mean_gap = runs.loc[runs["method"] == m, gap].mean()
            label = f"{m}: mean excess {plots._num(ex[:, 0].mean())} {unit}, gap {plots._pct(mean_gap)}"
            labels.append(label + (f" (the reference on {RUNS}/{RUNS} runs)" if m == "ocp-fixed" else ""))
        assert _legend(ax) == labels
    for m in ORDER:
        ax, line = _line(fig, m)
        colour, ls = STYLE[m]
        assert _rgba(line.get_color()) == _rgba(colour) and line.get_linestyle() == ls
        ex = _excess(per_slot, m, column)
        log = m in FAR
        np.testing.assert_allclose(line.get_ydata(), ex[:, 0], rtol=1e-12, atol=1e-15)
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)
                 and tuple(c.get_facecolor()[0][:3]) == _rgba(colour)[:3]]
        assert len(bands) == 1
        band = bands[0]
        assert 0 < band.get_alpha() < 1                             # see-through: overlapping bands stay legible
        v = band.get_paths()[0].vertices
        for t in range(1, T + 1):
            at = v[v[:, 0] == t, 1]
            lo, hi = ex[t - 1, 1], ex[t - 1, 2]
            assert min(at) == pytest.approx(lo, rel=1e-12, abs=1e-15) and max(at) == pytest.approx(hi, rel=1e-12)
            assert (lo > 0) or not log
        assert line.get_zorder() > band.get_zorder()


def test_on_the_log_panel_only_positive_excesses_are_drawn():
    per_slot, runs = _tables()
    far = per_slot["method"] == "b1-static"
    # b1-static equal to the reference in slot 2 of every run: no point there on the log axis
    for r in range(RUNS):
        sel = far & (per_slot["run"] == r) & (per_slot["slot"] == 2)
        ref = (per_slot["method"] == "ocp-fixed") & (per_slot["run"] == r) & (per_slot["slot"] == 2)
        per_slot.loc[sel, "rho"] = float(per_slot.loc[ref, "rho"].iloc[0])
    fig = plots.rho_figure(per_slot, runs, ORDER)
    _, line = _line(fig, "b1-static")
    y = np.asarray(line.get_ydata(), float)
    assert np.isnan(y[1]) and np.all(y[[0, 2, 3]] > 0)
    band = [c for c in fig.axes[2].collections if isinstance(c, PolyCollection)][0]
    v = band.get_paths()[0].vertices
    assert np.all(v[np.isfinite(v[:, 1]), 1] > 0)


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


def test_the_order_given_orders_the_panels_legends_and_a_method_outside_it_is_left_out():
    per_slot, runs = _tables()
    order = ["theirs", "ocp-fixed", "rhao-mm", "rhao", "b1-static"]             # no "mine"
    fig = plots.rho_figure(per_slot, runs, order)
    assert [t.split(":")[0] for t in _legend(fig.axes[0])] == ["theirs", "ocp-fixed", "rhao-mm"]
    assert [t.split(":")[0] for t in _legend(fig.axes[1])] == ["rhao"]
    assert not _lines(fig, "mine")
    default = plots.rho_figure(per_slot, runs)                                   # table order
    assert [t.split(":")[0] for t in _legend(default.axes[0])] == NEAR


# ---------------------------------------------------------------------------------------------
# gap.png
# ---------------------------------------------------------------------------------------------

def test_gap_figure_panels_ticks_markers_scales_and_legend():
    per_slot, runs = _tables()
    fig = plots.gap_figure(runs, ORDER)
    axes = fig.axes
    assert len(axes) == 3
    assert [ax.get_title() for ax in axes] == TITLES
    assert [ax.get_yscale() for ax in axes] == ["linear", "linear", "log"]
    assert axes[0].get_ylabel() == "gap to the optimum of (P) [%]"
    assert [[y for y, _ in _hlines(ax)] for ax in axes] == [[0.0], [0.0], []]
    for ax, methods in zip(axes, (NEAR, MID, FAR), strict=True):
        assert ax.get_xlim() == pytest.approx((-0.6, len(methods) - 0.4))
        assert list(ax.get_xticks()) == list(range(len(methods)))
        ticks = [t.get_text() for t in ax.get_xticklabels()]
        for i, m in enumerate(methods):
            g = runs[runs["method"] == m]
            lo, hi = 100 * g["gap"].mean(), 100 * g["gap_to_bound"].mean()
            assert ticks[i] == f"{m}\n[{plots._num(lo)}, {plots._num(hi)} %]"
            colour = STYLE[m][0]
            _, dots = _line(fig, f"{m}:gap")
            _, tris = _line(fig, f"{m}:gap_to_bound")
            assert dots.get_marker() == "o" and tris.get_marker() == "v" and tris.get_markerfacecolor() == "none"
            assert _rgba(dots.get_color()) == _rgba(colour) == _rgba(tris.get_markeredgecolor())
            assert dots.get_linestyle() == "None" and tris.get_linestyle() == "None"
            x = np.asarray(dots.get_xdata(), float)
            assert np.all(np.abs(x - i) <= 0.18)                     # each run's dot sits over its tick
            np.testing.assert_allclose(tris.get_xdata(), x)
            bars, = [c for c in ax.collections if isinstance(c, LineCollection) and c.get_gid() == f"{m}:bracket"]
            assert tuple(bars.get_color()[0][:3]) == _rgba(colour)[:3]
            assert dots.get_zorder() > bars.get_zorder()
    legend = _legend(fig.legends[0])
    assert legend == ["gap to the reference (the true gap is at least this)",
                      "gap to the certified lower bound (the true gap is at most this)"]
    handles = fig.legends[0].legend_handles
    assert [h.get_marker() for h in handles] == ["o", "v"] and handles[1].get_markerfacecolor() == "none"
    # the panels' widths follow their method counts
    widths = [ax.get_position().width for ax in axes]
    assert widths[0] > widths[1] > widths[2]


def test_gap_figure_without_a_bound_draws_the_dots_only():
    _, runs = _tables(bound=False)
    fig = plots.gap_figure(runs, ORDER)
    assert _legend(fig.legends[0]) == ["gap to the reference (the true gap is at least this)"]
    assert not _lines(fig, "rhao:gap_to_bound")
    ticks = [t.get_text() for ax in fig.axes for t in ax.get_xticklabels()]
    g = runs[runs["method"] == "rhao"]
    assert f"rhao\n{plots._pct(g['gap'].mean())}" in ticks
    _, dots = _line(fig, "rhao:gap")
    np.testing.assert_allclose(dots.get_ydata(), 100 * g["gap"].to_numpy(float), rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# battery.png
# ---------------------------------------------------------------------------------------------

def test_battery_figure_grid_titles_labels_limits_and_shading():
    sc = Scenario()
    per_slot, _ = _tables()
    methods = ["rhao", "rhao-mm", "b1-static", "mine"]
    fig = plots.battery_figure(per_slot, sc, methods)
    axes = fig.axes
    assert len(axes) == 6                                        # 2 rows of 3; the last two switched off
    assert [ax.axison for ax in axes] == [True] * 4 + [False] * 2
    b_trig = sc.energy.b_trig / 1e3
    lows = per_slot["min_muav_battery"] / 1e3
    lo, hi = min(lows.min(), 0.0), max(lows.max(), b_trig)
    span = hi - lo
    for ax, m in zip(axes, methods, strict=False):
        below = 1 if m == "rhao" else 0
        assert ax.get_title() == f"{m}: {below}/{RUNS} runs below 0"
        assert _rgba(ax.title.get_color()) == _rgba("r" if below else "k")
        assert ax.get_ylim() == pytest.approx((lo - 0.05 * span, hi + 0.05 * span))
        colour = STYLE[m][0]
        for r in range(RUNS):
            _, ln = _line(fig, f"{m}:run{r}")
            assert _rgba(ln.get_color())[:3] == _rgba(colour)[:3]
            want = per_slot[(per_slot["method"] == m) & (per_slot["run"] == r)]
            np.testing.assert_allclose(ln.get_xdata(), want["slot"])
            np.testing.assert_allclose(ln.get_ydata(), want["min_muav_battery"] / 1e3)
        gids = {ln.get_gid(): ln for ln in ax.get_lines()}
        assert _rgba(gids[plots.ZERO_GID].get_color()) == _rgba("r") and gids[plots.ZERO_GID].get_linestyle() == "-"
        assert gids[plots.B_TRIG_GID].get_linestyle() == "--"
        shade, = [p for p in ax.patches if isinstance(p, Rectangle)]
        y0, y1 = shade.get_y(), shade.get_y() + shade.get_height()
        assert y1 == 0.0 and y0 < lo - span                          # everything below 0 is shaded
        assert _rgba(shade.get_facecolor())[:3] == _rgba("r")[:3] and shade.get_alpha() < 0.5
    assert [ax.get_xlabel() for ax in axes[3:]] == ["slot t"] * 3
    assert fig.get_supylabel() == "lowest battery over the MUAVs [kJ]"
    assert fig.get_suptitle() == "Energy: the lowest MUAV battery per slot"
    assert _legend(fig.legends[0]) == [f"$B^{{trig}}$ = {b_trig:g} kJ (charging trigger)",
                                       "0 kJ: C2 bound (shaded: violated)", "one line per run"]
    handles = fig.legends[0].legend_handles
    assert handles[0].get_linestyle() == "--" and _rgba(handles[1].get_color()) == _rgba("r")
    assert f"{b_trig:g}" == "6" and all(ax.get_shared_y_axes().joined(axes[0], ax) for ax in axes[:4])


@pytest.mark.parametrize("n, shape", [(1, (1, 1)), (2, (1, 2)), (3, (1, 3)), (5, (2, 3)), (7, (3, 3))])
def test_battery_panels_are_three_to_a_row(n, shape):
    rows = [{"method": f"m{k}", "run": 0, "slot": t, "min_muav_battery": 5000.0} for k in range(n) for t in range(3)]
    fig = plots.battery_figure(pd.DataFrame(rows), Scenario())
    grid = fig.axes[0].get_subplotspec().get_gridspec()
    assert (grid.nrows, grid.ncols) == shape and len(fig.axes) == shape[0] * shape[1]
    assert sum(ax.axison for ax in fig.axes) == n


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


def test_paths_figure_limits_labels_legend_and_markers():
    sc = Scenario()
    traj = _trajectories()
    fig = plots.paths_figure(traj, sc, order=["rhao", "b1-static"])
    assert fig.get_suptitle() == "Horizontal paths in run 3"              # the lowest run by default
    axes = fig.axes
    assert len(axes) == 2 and [ax.get_title() for ax in axes] == ["rhao", "b1-static"]
    shown = traj[traj["run"] == 3]
    bs = sc.radio.bs_position
    xs, ys = np.append(shown["x"], bs[0]), np.append(shown["y"], bs[1])
    pad = 0.04 * max(xs.max() - xs.min(), ys.max() - ys.min(), 1.0)
    for ax in axes:
        assert ax.get_xlim() == pytest.approx((xs.min() - pad, xs.max() + pad))
        assert ax.get_ylim() == pytest.approx((ys.min() - pad, ys.max() + pad))
        assert ax.get_aspect() == 1.0                                  # 1 m is 1 m on both axes
        assert ax.get_xlabel() == "x [m]"
    assert axes[0].get_ylabel() == "y [m]"
    rhao = axes[0]
    lines = {ln.get_gid(): ln for ln in rhao.get_lines() if ln.get_gid()}
    assert _rgba(lines["target"].get_color())[:3] == _rgba("r")[:3]
    np.testing.assert_allclose(lines["target"].get_xdata(), 100.0 + 10 * np.arange(T + 1))
    assert [_rgba(lines[f"muav{i}"].get_color()) for i in range(2)] == [_rgba("tab:blue"), _rgba("tab:orange")]
    assert lines["cuav0"].get_linestyle() == "--" and _rgba(lines["cuav0"].get_color()) == _rgba("0.35")
    np.testing.assert_allclose(lines["muav1"].get_ydata(), 30.0 + 3)
    band = lines["muav0:charging"]
    assert _rgba(band.get_color())[:3] == _rgba("gold")[:3] and band.get_linewidth() > lines["muav0"].get_linewidth()
    assert list(np.flatnonzero(np.isfinite(np.asarray(band.get_xdata(), float)))) == [2]
    # the isolated charging slot is a dot of the band's colour; the starts and the base station are marked
    marks = [(ln.get_marker(), tuple(np.atleast_1d(ln.get_xdata()).astype(float)),
              tuple(np.atleast_1d(ln.get_ydata()).astype(float)), _rgba(ln.get_color())[:3])
             for ln in rhao.get_lines() if ln.get_marker() not in ("None", None, "")]
    assert ("o", (40.0,), (3.0,), _rgba("gold")[:3]) in marks
    assert ("o", (0.0,), (3.0,), _rgba("tab:blue")[:3]) in marks
    assert ("o", (1.0,), (33.0,), _rgba("tab:orange")[:3]) in marks
    assert ("o", (100.0,), (53.0,), _rgba("r")[:3]) in marks
    assert ("s", (-50.0,), (0.0,), _rgba("0.35")[:3]) in marks
    assert ("s", (float(bs[0]),), (float(bs[1]),), _rgba("k")[:3]) in marks
    assert _legend(fig.legends[0]) == ["target", "MUAV 0", "MUAV 1", "CUAV 0", "MUAV receiving WPT", "start",
                                       "base station"]
    assert fig.legends[0]._ncols == 5
    again = plots.paths_figure(traj, sc, run=5)
    assert again.get_suptitle() == "Horizontal paths in run 5"
    np.testing.assert_allclose(_lines(again, "muav1")[0][1].get_ydata(), 30.0 + 5)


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


def test_window_figure_labels_intervals_scales_and_legend():
    runs = _window_runs()
    windows = {"mpc-1": 1, "mpc-4": 4, "mpc-2": 2}
    fig = plots.window_figure(runs, windows)
    ax, = fig.axes
    assert ax.get_xlabel() == "window W [slots]" and ax.get_ylabel() == "gap to the whole-horizon reference [%]"
    assert ax.get_title() == "mpc-W: gap against the window W (mean over runs, 95 % CI)"
    assert ax.get_xscale() == "log"
    assert list(ax.get_xticks()) == [1, 2, 4] and [t.get_text() for t in ax.get_xticklabels()] == ["1", "2", "4"]
    assert _legend(ax) == ["rhao", "rhao-mm", "reference (whole-horizon OCP)", "mpc-W"]
    _, line = _line(fig, "mpc-W")
    assert line.get_marker() == "o" and line.get_linestyle() == "-"
    cis = [statistics.mean_ci(100 * runs.loc[runs["method"] == f"mpc-{w}", "gap"]) for w in (1, 2, 4)]
    np.testing.assert_allclose(line.get_ydata(), [c[0] for c in cis], rtol=1e-12)
    bars, = [c for c in ax.collections if isinstance(c, LineCollection)]
    segs = bars.get_segments()
    np.testing.assert_allclose([s[0, 1] for s in segs], [c[1] for c in cis], rtol=1e-12)
    np.testing.assert_allclose([s[1, 1] for s in segs], [c[2] for c in cis], rtol=1e-12)
    for m in ("rhao", "rhao-mm"):
        mean, lo, hi = statistics.mean_ci(100 * runs.loc[runs["method"] == m, "gap"])
        _, ln = _line(fig, m)
        assert ln.get_linestyle() == "--" and _rgba(ln.get_color()) == _rgba(STYLE[m][0])
        np.testing.assert_allclose(ln.get_ydata(), mean, rtol=1e-12)
        span, = [p for p in ax.patches if _rgba(p.get_facecolor())[:3] == _rgba(STYLE[m][0])[:3]]
        assert (span.get_y(), span.get_y() + span.get_height()) == pytest.approx((lo, hi), rel=1e-12)
        assert span.get_alpha() < 0.5
    _, ref = _line(fig, "reference")
    assert _rgba(ref.get_color()) == _rgba("k") and np.allclose(ref.get_ydata(), 0.0)


def test_window_figure_without_a_reference_draws_mean_rho_and_no_reference_line():
    runs = _window_runs(gaps=False)
    fig = plots.window_figure(runs, {"mpc-1": 1, "mpc-4": 4, "mpc-2": 2})
    ax, = fig.axes
    assert ax.get_ylabel() == r"mean $\rho$ [m$^2$]"
    assert not _lines(fig, "reference") and "reference (whole-horizon OCP)" not in _legend(ax)
    _, line = _line(fig, "mpc-W")
    means = [runs.loc[runs["method"] == f"mpc-{w}", "mean_rho"].mean() for w in (1, 2, 4)]
    np.testing.assert_allclose(line.get_ydata(), means, rtol=1e-12)
    _, ln = _line(fig, "rhao")
    np.testing.assert_allclose(ln.get_ydata(), runs.loc[runs["method"] == "rhao", "mean_rho"].mean(), rtol=1e-12)
    empty = plots.window_figure(runs[runs["method"] == "rhao"], {})
    assert empty.axes[0].get_xscale() == "linear" and not _lines(empty, "mpc-W")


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


def test_sweep_figure_rows_columns_titles_labels_and_ticks():
    summary, g = _sweep(other=["a", "b"])
    order = list(g)
    fig = plots.sweep_gap_figure(summary, "field", ["other"], order)
    axes = np.array(fig.axes).reshape(2, 2)
    assert [[ax.get_title() for ax in row] for row in axes] == [["other = a", "other = b"],
                                                                ["other = a; far: median gap > 100 %",
                                                                 "other = b; far: median gap > 100 %"]]
    assert all(ax.get_ylabel() == "gap to the optimum of (P) [%]" for ax in fig.axes)
    assert [ax.get_xlabel() for ax in axes[1]] == ["field", "field"]
    assert all(list(ax.get_xticks()) == [2.0, 3.0, 4.0] for ax in fig.axes)
    assert all(ax.get_yscale() == "log" for ax in fig.axes)
    assert fig.get_suptitle() == ("Gap vs field: mean over runs (dots), 95 % CI (band)\ndots: gap to the reference; "
                                  "triangles: gap to the certified bound (the true gap lies between)")
    assert _legend(axes[0, 0]) == ["rhao", "rhao-mm"] and _legend(axes[1, 1]) == ["b1-static"]
    assert axes[0, 0].get_legend()._ncols == 2
    for c, o in enumerate(("a", "b")):
        scale = 1 if o == "a" else 2
        for r, methods in enumerate((["rhao", "rhao-mm"], ["b1-static"])):
            ax = axes[r, c]
            for m in methods:
                line, = [ln for ln in ax.get_lines() if ln.get_gid() == m]
                tri, = [ln for ln in ax.get_lines() if ln.get_gid() == f"{m}:gap_to_bound"]
                colour, ls = STYLE[m]
                assert _rgba(line.get_color()) == _rgba(colour) == _rgba(tri.get_color())
                assert line.get_linestyle() == ls and line.get_marker() == "o"
                assert tri.get_marker() == "v" and tri.get_markerfacecolor() == "none"
                assert tri.get_linewidth() < line.get_linewidth()
                np.testing.assert_allclose(line.get_xdata(), [2, 3, 4])
                np.testing.assert_allclose(line.get_ydata(), [100 * scale * v for v in g[m]], rtol=1e-12)
                np.testing.assert_allclose(tri.get_ydata(), [100 * (1.1 * scale * v + 0.01) for v in g[m]],
                                           rtol=1e-12)
                band, = [b for b in ax.collections if isinstance(b, PolyCollection)
                         and tuple(b.get_facecolor()[0][:3]) == _rgba(colour)[:3]]
                v = band.get_paths()[0].vertices
                for x, gv in zip((2, 3, 4), g[m], strict=True):
                    at = v[v[:, 0] == x, 1]
                    assert min(at) == pytest.approx(50 * scale * gv) and max(at) == pytest.approx(150 * scale * gv)


def test_sweep_figure_text_values_a_missing_reference_and_a_zero():
    summary, g = _sweep(bound=False, values=("low", "high", "mid"))
    summary.loc[(summary["field"] == "mid"), "gap"] = np.nan
    summary.loc[(summary["field"] == "low") & (summary["method"] == "rhao-mm"), ["gap", "gap_ci_low"]] = 0.0
    fig = plots.sweep_gap_figure(summary, "field", [], list(g))
    top, far = fig.axes
    assert top.get_title() == "no feasible reference at field = mid"
    assert far.get_title() == "no feasible reference at field = mid; far: median gap > 100 %"
    assert list(top.get_xticks()) == [0, 1, 2] and [t.get_text() for t in far.get_xticklabels()] == ["low", "high",
                                                                                                  "mid"]
    assert top.get_yscale() == "linear" and [y for y, _ in _hlines(top)] == [0.0]     # a zero: linear with 0 drawn
    assert far.get_yscale() == "log" and not _hlines(far)
    _, line = _line(fig, "rhao")
    np.testing.assert_allclose(line.get_xdata(), [0, 1])
    assert not _lines(fig, "rhao:gap_to_bound")
    assert fig.get_suptitle() == "Gap vs field: mean over runs (dots), 95 % CI (band)\ndots: gap to the reference"
    band, = [b for b in top.collections if isinstance(b, PolyCollection)
             and tuple(b.get_facecolor()[0][:3]) == _rgba(STYLE["rhao-mm"][0])[:3]]
    v = np.concatenate([path.vertices for path in band.get_paths()])
    assert 1.0 in v[:, 0] and 0.0 not in v[:, 0]              # no band where its lower end is not positive


def test_sweep_figure_without_a_reference_draws_the_excess_over_the_best_method():
    summary, g = _sweep(gap=False)
    fig = plots.sweep_gap_figure(summary, "field", [], list(g))
    assert fig.axes[0].get_ylabel() == ("excess over the run's best method [%]\n"
                                        "(no OCP reference: mean_rho / best - 1)")
    assert fig.get_suptitle() == "Excess vs field: mean over runs (dots), 95 % CI (band)"
    _, line = _line(fig, "rhao")
    np.testing.assert_allclose(line.get_ydata(), [100 * v for v in g["rhao"]], rtol=1e-12)
    assert not _lines(fig, "rhao:gap_to_bound")
    assert fig.axes[0].get_title() == "" and fig.axes[1].get_title() == "far: median gap > 100 %"


def test_sweep_figure_keeps_every_method_in_one_row_when_none_is_far():
    summary, g = _sweep()
    summary = summary[summary["method"] != "b1-static"]
    fig = plots.sweep_gap_figure(summary, "field", [], ["rhao", "rhao-mm"])
    assert len(fig.axes) == 1 and fig.axes[0].get_title() == ""
    float_x = summary.assign(field=summary["field"] * 0.5)
    fig = plots.sweep_gap_figure(float_x, "field", [], ["rhao", "rhao-mm"])
    _, line = _line(fig, "rhao")
    np.testing.assert_allclose(line.get_xdata(), [1.0, 1.5, 2.0])


# ---------------------------------------------------------------------------------------------
# The set and the files
# ---------------------------------------------------------------------------------------------

def test_the_figure_set_its_file_names_and_pixel_sizes(tmp_path):
    order = ["rhao-mm", "ocp-fixed"]
    per_slot, runs = _tables(order)
    runs = runs.assign(run=runs["run"] + 3)
    per_slot = per_slot.assign(run=per_slot["run"] + 3)
    traj = _trajectories(order, runs=(4, 3))
    windows = {"mpc-1": 1}
    figs = plots.figures(per_slot, runs, traj, Scenario(), order, windows=windows)
    assert list(figs) == ["rho.png", "pos_bound.png", "battery.png", "gap.png", "replicas.png", "paths.png",
                          "gap_vs_window.png"]
    assert figs["paths.png"].get_suptitle() == "Horizontal paths in run 3"
    written = plots.write_figures(tmp_path, per_slot, runs, traj, Scenario(), order, windows=windows)
    assert [p.name for p in written] == list(figs) and all(p.parent == tmp_path for p in written)
    for p in written:
        dpi = 110 if p.name == "paths.png" else 120
        w, h = figs[p.name].get_size_inches()
        assert _png_size(p) == (round(w * dpi), round(h * dpi)), p.name
    out = plots.save(figs["gap.png"], tmp_path / "g.png", dpi=50)
    size = tuple(round(50 * s) for s in figs["gap.png"].get_size_inches())
    assert out == tmp_path / "g.png" and _png_size(out) == size


# ---------------------------------------------------------------------------------------------
# Legibility: reference lines in grey, bands see-through without an outline, the legends off the data
# ---------------------------------------------------------------------------------------------

def _grey(colour) -> bool:
    r, g, b, _ = _rgba(colour)
    return r == g == b


def _bands(ax):
    return [c for c in ax.collections if isinstance(c, PolyCollection)]


def test_reference_lines_and_legend_markers_are_grey_and_bands_have_no_outline():
    per_slot, runs = _tables()
    rho = plots.rho_figure(per_slot, runs, ORDER)
    gap = plots.gap_figure(runs, ORDER)
    for fig in (rho, gap):
        zero = [c for ax in fig.axes for _, c in _hlines(ax)]
        assert len(zero) == 2 and all(_grey(c) for c in zero)        # never a method's colour
    assert all(_grey(h.get_markeredgecolor()) for h in gap.legends[0].legend_handles)   # markers only: no line
    for ax in rho.axes:
        assert all(list(b.get_linewidth()) == [0] for b in _bands(ax)) and len(_bands(ax)) == len(ax.get_lines()) - (
            ax.get_yscale() == "linear")
    battery = plots.battery_figure(per_slot, Scenario(), ORDER)
    window = plots.window_figure(_window_runs(), {"mpc-1": 1, "mpc-2": 2})
    for ax in (battery.axes[0], window.axes[0]):
        assert ax.patches and all(p.get_linewidth() == 0 and p.get_alpha() < 0.5 for p in ax.patches)
    summary, g = _sweep()
    sweep = plots.sweep_gap_figure(summary, "field", [], list(g))
    bands = [b for ax in sweep.axes for b in _bands(ax)]
    assert len(bands) == 3 and all(0 < b.get_alpha() < 0.5 and list(b.get_linewidth()) == [0] for b in bands)


def test_log_panels_have_a_minor_grid_and_the_legends_sit_where_the_data_is_not():
    per_slot, runs = _tables()
    fig = plots.rho_figure(per_slot, runs, ORDER)
    for ax in fig.axes:
        log = ax.get_yscale() == "log"
        assert all(t.gridline.get_visible() for t in ax.yaxis.get_major_ticks())
        assert all(t.gridline.get_visible() == log for t in ax.yaxis.get_minor_ticks())
        # the far panel's lines run across its whole height: its legend goes to the upper left, the others' to
        # matplotlib's best place
        assert ax.get_legend()._loc == (2 if log else 0)
    paths = plots.paths_figure(_trajectories(("rhao", "b1-static", "mine", "theirs")), Scenario())
    for fig in (plots.battery_figure(per_slot, Scenario(), ORDER), paths):
        fig.draw_without_rendering()
        legend = fig.legends[0].get_window_extent()
        below = min(ax.get_tightbbox().y0 for ax in fig.axes if ax.axison)
        assert legend.y1 <= below                                    # under every panel, its labels included


def test_the_no_reference_message_is_centred():
    per_slot, runs = _tables()
    none = runs.assign(mean_rho=np.nan, reference="")
    for fig in (plots.rho_figure(per_slot, none, ORDER), plots.gap_figure(none, ORDER)):
        text = fig.axes[0].texts[0]
        assert text.get_position() == (0.5, 0.5) and text.get_ha() == "center" and text.get_va() == "center"
        assert text.get_transform() == fig.axes[0].transAxes or text.get_transform() == fig.axes[0].transData
        assert fig.axes[0].get_xlim() == (0.0, 1.0) and fig.axes[0].get_ylim() == (0.0, 1.0)


def test_battery_colours_follow_the_order_given_not_the_tables():
    per_slot, _ = _tables()
    table_first = per_slot.assign(method=per_slot["method"].map({"mine": "theirs", "theirs": "mine"}).fillna(
        per_slot["method"]))
    fig = plots.battery_figure(table_first, Scenario(), ORDER)           # "theirs" now comes first in the table
    for m in ("mine", "theirs"):
        assert _rgba(_line(fig, f"{m}:run0")[1].get_color()) == _rgba(STYLE[m][0])


def test_the_paths_window_and_figure_size_keep_one_metre_one_metre_with_the_base_station_in_view():
    sc = Scenario().replace(**{"radio.bs_position": (400.0, -120.0, 0.0)})
    traj = _trajectories(("rhao",))
    fig = plots.paths_figure(traj, sc)
    ax, = fig.axes
    marks = [(ln.get_marker(), tuple(np.atleast_1d(ln.get_xdata()).astype(float)),
              tuple(np.atleast_1d(ln.get_ydata()).astype(float))) for ln in ax.get_lines()]
    assert ("s", (400.0,), (-120.0,)) in marks
    shown = traj[traj["run"] == 3]
    xs, ys = np.append(shown["x"], 400.0), np.append(shown["y"], -120.0)
    pad = 0.04 * max(xs.max() - xs.min(), ys.max() - ys.min())
    assert ax.get_xlim() == pytest.approx((xs.min() - pad, xs.max() + pad))
    assert ax.get_ylim() == pytest.approx((ys.min() - pad, ys.max() + pad))
    ratio = (ys.max() - ys.min() + 2 * pad) / (xs.max() - xs.min() + 2 * pad)
    assert 0.3 < ratio < 3.0
    # one panel 3.9 in wide, as high as its window's aspect asks (1 m = 1 m fills it), plus the margins
    assert tuple(fig.get_size_inches()) == pytest.approx((3.9 + 0.6, 3.9 * ratio + 0.45 + 1.1))
    tall = traj.assign(y=traj["y"] * 100)
    assert fig.get_size_inches()[1] < plots.paths_figure(tall, sc).get_size_inches()[1] == pytest.approx(
        3.9 * 3.0 + 0.45 + 1.1)                                          # the aspect is capped at 3


def test_sweep_columns_keep_the_grid_order_and_name_a_missing_reference_after_the_other_fields():
    summary, g = _sweep(other=["b", "a"])
    summary.loc[(summary["field"] == 3) & (summary["other"] == "a"), "gap"] = np.nan
    fig = plots.sweep_gap_figure(summary, "field", ["other"], list(g))
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["other = b", "other = a; no feasible reference at field = 3",
                      "other = b; far: median gap > 100 %",
                      "other = a; no feasible reference at field = 3; far: median gap > 100 %"]


def test_sweep_rows_at_the_far_boundary_and_with_only_far_methods():
    summary, g = _sweep()
    at = summary[summary["method"] == "rhao"].assign(method="edge", gap=1.0, gap_ci_low=0.5, gap_ci_high=1.5)
    fig = plots.sweep_gap_figure(pd.concat([summary, at]), "field", [], [*g, "edge"])
    top, far = fig.axes
    assert _legend(top) == ["rhao", "rhao-mm", "edge"] and _legend(far) == ["b1-static"]   # median 100 %: not far
    only_far = plots.sweep_gap_figure(summary[summary["method"] == "b1-static"], "field", [], ["b1-static"])
    ax, = only_far.axes
    assert ax.get_title() == "" and _legend(ax) == ["b1-static"]   # one row: nothing to set it apart from


def test_window_figure_without_a_gap_column_draws_mean_rho():
    runs = _window_runs().drop(columns="gap")
    fig = plots.window_figure(runs, {"mpc-1": 1, "mpc-2": 2})
    assert fig.axes[0].get_ylabel() == r"mean $\rho$ [m$^2$]" and not _lines(fig, "reference")
    _, line = _line(fig, "mpc-W")
    np.testing.assert_allclose(line.get_ydata(), [runs.loc[runs["method"] == f"mpc-{w}", "mean_rho"].mean()
                                                  for w in (1, 2)], rtol=1e-12)
