"""The figures draw the right numbers: every check reads the plotted data back from the figure's artists and
compares it with values computed here, independently, from the tables (loops over runs and slots, not the
module's pandas code)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import LineCollection
from matplotlib.colors import to_hex
from matplotlib.figure import Figure

from compare import plots, tables
from ocp import Scenario

T = 6
RUNS = 3
# per method: a multiplier of the common per-slot rho (> 1: worse); the OCP candidates are near 1
SCALE = {"rhao": 1.15, "rhao-ls": 1.004, "b1-static": 30.0, "b3-greedy": 1.6,
         "ocp-relaxed": 1.0, "ocp-fixed": 1.0003, "ocp-rounded": 1.0}
ORDER = list(SCALE)


@pytest.fixture(scope="module")
def tabs():
    """Tables in the layout of the output CSVs (with an extra column the figures must ignore).  Run 0's
    reference is ocp-relaxed, run 1's ocp-rounded; on run 2 ocp-relaxed is best but infeasible, so the
    reference is ocp-rounded."""
    rng = np.random.default_rng(7)
    rows, per_slot = [], []
    for run in range(RUNS):
        base = 1.0 + rng.uniform(0, 0.5, T + 1)
        base[0] = 50.0                                         # slot 0: the prior, common to every method
        for m, k in SCALE.items():
            noise = 1 + rng.uniform(0, 0.02, T + 1) * (k > 1.01)
            tweak = {(0, "ocp-rounded"): 1.001, (1, "ocp-relaxed"): 1.001, (2, "ocp-relaxed"): 0.999,
                     (2, "ocp-rounded"): 1.0001}.get((run, m), 1.0)
            rho = base * k * noise * tweak
            rho[0] = base[0]
            pos = np.sqrt(rho) * 0.7
            batt = 12000 - np.arange(T + 1) * (1500 if m == "rhao" and run != 1 else 900) * (1 + 0.1 * run)
            for t in range(T + 1):
                per_slot.append({"method": m, "run": run, "slot": t, "rho": rho[t], "pos_bound": pos[t],
                                 "min_muav_battery": batt[t], "min_cuav_battery": 6e4, "extra": "x"})
            rows.append({"method": m, "run": run, "mean_rho": rho[1:].mean(), "mean_pos_bound": pos[1:].mean(),
                         "min_muav_battery": batt.min(), "iterations": 1, "extra": "x",
                         "feasible": not (run == 2 and m == "ocp-relaxed"), "lower_bound": 0.99 * base[1:].mean()})
    runs = tables.add_gaps(pd.DataFrame(rows))
    traj = []
    for m in ORDER:
        for t in range(T + 1):
            traj.append({"method": m, "run": 0, "slot": t, "kind": "target", "index": 0, "x": 10.0 * t, "y": 5.0 * t})
            for i in range(3):
                charging = m == "rhao" and i == 1 and t in (2, 3, 5)
                traj.append({"method": m, "run": 0, "slot": t, "kind": "muav", "index": i, "x": 10.0 * t + i,
                             "y": 50.0 * i - t, "wpt_power": 500.0 if charging else 0.0,
                             "wpt_from": 0.0 if charging else np.nan})
            for j in range(2):
                traj.append({"method": m, "run": 0, "slot": t, "kind": "cuav", "index": j, "x": -20.0 * j,
                             "y": 3.0 * t, "wpt_power": 0.0})
    return pd.DataFrame(per_slot), runs, pd.DataFrame(traj).assign(extra="x")


def _reference(per_slot: pd.DataFrame, runs: pd.DataFrame, run: int) -> str:
    """The best feasible OCP candidate of the run, found by a plain loop."""
    best, name = np.inf, None
    for m in ORDER:
        if not m.startswith("ocp-"):
            continue
        r = runs[(runs["method"] == m) & (runs["run"] == run)].iloc[0]
        if r["feasible"] and r["mean_rho"] < best:
            best, name = r["mean_rho"], m
    return name


def _value(per_slot, m, run, t, column):
    g = per_slot[(per_slot["method"] == m) & (per_slot["run"] == run) & (per_slot["slot"] == t)]
    assert len(g) == 1
    return float(g[column].iloc[0])


def _lines(fig: Figure, gid: str):
    return [(ax, ln) for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == gid]


CLOSED = [m for m in ORDER if not m.startswith("ocp-")]
DRAWN = CLOSED + ["reference"]                  # what the figures show: the methods, then the reference


def _figures(tabs, runs=None, order=ORDER):
    per_slot, runs0, traj = tabs
    return plots.figures(per_slot, runs0 if runs is None else runs, traj, Scenario(), order)


def _ref_value(per_slot, runs, run, t, column):
    return _value(per_slot, _reference(per_slot, runs, run), run, t, column)


def test_the_references_are_the_best_feasible_ocp_plan_of_each_run(tabs):
    per_slot, runs, _ = tabs
    assert [_reference(per_slot, runs, r) for r in range(RUNS)] == ["ocp-relaxed", "ocp-rounded", "ocp-rounded"]
    ref, is_ocp = plots.references(runs)
    assert is_ocp and list(ref) == ["ocp-relaxed", "ocp-rounded", "ocp-rounded"]
    # the figures show the reference once, as the reference: per run its chosen candidate's rows
    view = plots.reference_view(per_slot, runs)
    assert list(dict.fromkeys(view["method"])) == DRAWN
    for r in range(RUNS):
        got = view[(view["method"] == "reference") & (view["run"] == r)].sort_values("slot")["rho"]
        np.testing.assert_array_equal(got, [_ref_value(per_slot, runs, r, t, "rho") for t in range(T + 1)])


def test_rho_lines_are_the_median_excess_over_each_runs_reference_with_the_reference_at_zero(tabs):
    per_slot, runs, _ = tabs
    fig = _figures(tabs)["rho.png"]
    for m in CLOSED:
        (ax, line), = _lines(fig, m)
        assert list(line.get_xdata()) == list(range(1, T + 1))           # slot 0 (the prior) is not drawn
        expected = [np.median([_value(per_slot, m, r, t, "rho") - _ref_value(per_slot, runs, r, t, "rho")
                               for r in range(RUNS)]) for t in range(1, T + 1)]
        np.testing.assert_allclose(line.get_ydata(), expected, rtol=1e-12, atol=1e-15)
        # the label's mean excess is runs.csv's excess (mean rho is the mean over slots 1..T)
        label = line.get_label()
        assert f"mean excess {plots._num(runs.loc[runs['method'] == m, 'excess'].mean())} " in label
        assert "rho" in ax.get_ylabel() and "m$^2$" in ax.get_ylabel()
    assert not any(_lines(fig, m) for m in ORDER if m.startswith("ocp-"))   # no candidate is drawn as a method
    for ax in fig.axes:                    # the reference, the zero line, on top of the bands and in the legend
        if ax.get_yscale() == "linear":
            zero, = [ln for ln in ax.get_lines() if ln.get_gid() == "zero"]
            assert np.allclose(zero.get_ydata(), 0.0)
            assert zero.get_zorder() > max(c.get_zorder() for c in ax.collections)
            assert zero.get_label() in [t.get_text() for t in ax.get_legend().get_texts()]


def test_pos_bound_draws_each_methods_bound_in_metres_and_the_reference(tabs):
    """pos_bound.png answers "how well is the target localised": the bound itself per slot, in metres, one log
    axis for every method and the reference, not rho.png's panels of differences."""
    per_slot, runs, _ = tabs
    fig = _figures(tabs)["pos_bound.png"]
    ax, = fig.axes
    assert "[m]" in ax.get_ylabel() and "slot" in ax.get_xlabel() and ax.get_yscale() == "log"
    assert "gap" not in ax.get_title() and "rho" not in ax.get_title()
    for m in DRAWN:
        (_, line), = _lines(fig, m)
        value = (lambda r, t: _ref_value(per_slot, runs, r, t, "pos_bound")) if m == "reference" else (
            lambda r, t, m=m: _value(per_slot, m, r, t, "pos_bound"))
        expected = [np.median([value(r, t) for r in range(RUNS)]) for t in range(1, T + 1)]
        np.testing.assert_allclose(line.get_ydata(), expected, rtol=1e-12)


def test_panels_keep_far_methods_off_the_near_optimal_linear_axis(tabs):
    per_slot, runs, _ = tabs
    view = plots.reference_view(runs, runs)
    assert plots.tiers(view, DRAWN) == [("near", ["rhao-ls", "reference"]), ("mid", ["rhao", "b3-greedy"]),
                                        ("far", ["b1-static"])]
    fig = _figures(tabs)["rho.png"]
    axis = {m: _lines(fig, m)[0][0] for m in CLOSED}
    assert axis["rhao-ls"].get_yscale() == "linear"
    assert axis["rhao"] is axis["b3-greedy"] is not axis["rhao-ls"] and axis["rhao"].get_yscale() == "linear"
    assert axis["b1-static"].get_yscale() == "log" and axis["b1-static"] not in (axis["rhao"], axis["rhao-ls"])
    # the near-optimal axis is scaled to its own methods: rhao-ls's excess fills a visible part of it
    lo, hi = axis["rhao-ls"].get_ylim()
    assert max(_lines(fig, "rhao-ls")[0][1].get_ydata()) > 0.3 * (hi - lo)
    # each panel's title is about the gap in rho, the quantity on its axis
    assert all("rho" in ax.get_title(loc="left") and "rho" in ax.get_ylabel() for ax in fig.axes)


def test_gap_brackets_run_from_the_gap_to_reference_to_the_gap_to_bound(tabs):
    per_slot, runs, _ = tabs
    runs = runs.copy()
    runs.loc[(runs["method"] == "rhao") & (runs["run"] == 1), "feasible"] = False      # marked, not bracketed
    fig = _figures(tabs, runs)["gap.png"]
    refs = [_reference(per_slot, runs, r) for r in range(RUNS)]
    ref = [float(runs.loc[(runs["method"] == refs[r]) & (runs["run"] == r), "mean_rho"].iloc[0]) for r in range(RUNS)]
    for m in DRAWN:
        g = runs[runs["method"] == (m if m != "reference" else None)].sort_values("run")
        rho = ref if m == "reference" else [float(g.loc[g["run"] == r, "mean_rho"].iloc[0]) for r in range(RUNS)]
        bound = runs.groupby("run")["lower_bound"].first().to_numpy(float)
        gap = 100 * (np.array(rho) / ref - 1)
        to_bound = 100 * (np.array(rho) / bound - 1)
        ok = np.ones(RUNS, bool) if m == "reference" else g["feasible"].astype(bool).to_numpy()
        if (~ok).any():                                          # an infeasible plan has no gap to the optimum
            (_, hollow), = _lines(fig, f"{m}:infeasible")
            np.testing.assert_allclose(hollow.get_ydata(), gap[~ok], rtol=1e-12, atol=1e-12)
            assert hollow.get_markerfacecolor() == "none"
        gap, to_bound = gap[ok], to_bound[ok]
        (_, dots), = _lines(fig, f"{m}:gap")
        (_, tris), = _lines(fig, f"{m}:gap_to_bound")
        np.testing.assert_allclose(dots.get_ydata(), gap, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(tris.get_ydata(), to_bound, rtol=1e-12)
        bars = [c for ax in fig.axes for c in ax.collections
                if isinstance(c, LineCollection) and c.get_gid() == f"{m}:bracket"]
        assert len(bars) == 1
        segments = bars[0].get_segments()
        np.testing.assert_allclose([s[0, 1] for s in segments], gap, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([s[1, 1] for s in segments], to_bound, rtol=1e-12)
        np.testing.assert_allclose([s[0, 0] for s in segments], dots.get_xdata())   # one bar per dot
    assert not any(_lines(fig, f"{m}:gap") for m in ORDER if m.startswith("ocp-"))
    assert all("[%]" in ax.get_ylabel() for ax in fig.axes[:1])
    tick_text = [t.get_text() for ax in fig.axes for t in ax.get_xticklabels()]
    assert any(t.startswith("rhao\n") and "1/3 infeasible" in t for t in tick_text)


def test_battery_panels_draw_every_run_and_the_b_trig_and_zero_lines():
    sc = Scenario()
    drain = {("a", 1): 2500.0}                                     # J per slot; one run of "a" runs dry
    rows = [{"method": m, "run": r, "slot": t, "min_muav_battery": 12000.0 - t * drain.get((m, r), 900.0),
             "rho": 1.0, "extra": 0} for m in ("a", "b") for r in range(2) for t in range(7)]
    per_slot = pd.DataFrame(rows)
    fig = plots.battery_figure(per_slot, sc, ["a", "b"])
    panels = [ax for ax in fig.axes if ax.get_lines()]
    assert len(panels) == 2
    for ax, m in zip(panels, ("a", "b"), strict=True):
        gids = {ln.get_gid(): ln for ln in ax.get_lines()}
        assert np.allclose(gids[plots.B_TRIG_GID].get_ydata(), sc.energy.b_trig / 1e3)
        assert np.allclose(gids[plots.ZERO_GID].get_ydata(), 0.0)
        assert gids[plots.B_TRIG_GID].get_linestyle() != gids["a:run0" if m == "a" else "b:run0"].get_linestyle()
        for r in range(2):
            want = [12.0 - t * (2.5 if (m, r) == ("a", 1) else 0.9) for t in range(7)]
            np.testing.assert_allclose(gids[f"{m}:run{r}"].get_ydata(), want)
    assert panels[0].get_title().startswith("a: 1/2 runs below 0")
    assert panels[1].get_title().startswith("b: 0/2 runs below 0")
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("B^{trig}" in t and "6 kJ" in t for t in legend) and any("C2" in t for t in legend)
    lo, hi = panels[0].get_ylim()
    assert lo < -3.0 and hi >= 12.0                                # the lowest run and the start are in view


def test_paths_share_axes_one_legend_distinct_muavs_and_charging_under_the_path(tabs):
    _, runs, traj = tabs
    runs = runs.copy()
    runs.loc[(runs["method"] == "b1-static") & (runs["run"] == 0), "feasible"] = False
    fig = _figures(tabs, runs)["paths.png"]
    panels = [ax for ax in fig.axes if ax.get_lines()]
    assert [ax.get_title().split(":")[0] for ax in panels] == DRAWN
    assert [ax.get_title() for ax in panels if "infeasible" in ax.get_title()] == ["b1-static: infeasible"]
    assert fig.get_suptitle().endswith("run 0")
    assert all(ax.get_aspect() == 1.0 for ax in panels)                  # 1 m is 1 m on both axes
    assert all(ax.get_shared_x_axes().joined(panels[0], ax) and ax.get_shared_y_axes().joined(panels[0], ax)
               for ax in panels)
    assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"MUAV 0", "MUAV 1", "MUAV 2", "CUAV 0", "CUAV 1", "target"} <= set(legend)
    rhao = panels[DRAWN.index("rhao")]
    lines = {ln.get_gid(): ln for ln in rhao.get_lines() if ln.get_gid()}
    assert len({lines[f"muav{i}"].get_color() for i in range(3)}) == 3
    for i in range(3):
        want = traj[(traj["method"] == "rhao") & (traj["kind"] == "muav") & (traj["index"] == i)]
        np.testing.assert_allclose(lines[f"muav{i}"].get_xdata(), want["x"])
        np.testing.assert_allclose(lines[f"muav{i}"].get_ydata(), want["y"])
    band = lines["muav1:charging"]
    assert band.get_zorder() < lines["muav1"].get_zorder()          # the band never covers a path
    slots = np.flatnonzero(np.isfinite(np.asarray(band.get_xdata(), float)))
    assert list(slots) == [2, 3, 5]
    assert "muav0:charging" not in lines
    # every method's paths lie inside the one shared window, and so does the base station
    x0, x1 = panels[0].get_xlim()
    y0, y1 = panels[0].get_ylim()
    assert x0 <= traj["x"].min() and x1 >= traj["x"].max() and y0 <= min(traj["y"].min(), 0) and y1 >= traj["y"].max()


def test_without_an_ocp_reference_the_excess_is_over_each_runs_best_method(tabs):
    per_slot, runs, _ = tabs
    methods = [m for m in ORDER if not m.startswith("ocp-")]
    ps = per_slot[per_slot["method"].isin(methods)]
    rn = tables.add_gaps(runs[runs["method"].isin(methods)].drop(columns=["reference", "gap"]))
    assert (rn["reference"] == "").all()
    ref, is_ocp = plots.references(rn)
    assert not is_ocp
    fig = plots.rho_figure(ps, rn, methods)
    for m in methods:
        best = [min(methods, key=lambda k: float(rn.loc[(rn["method"] == k) & (rn["run"] == r), "mean_rho"].iloc[0]))
                for r in range(RUNS)]
        assert best == [ref[r] for r in range(RUNS)]
        expected = [np.median([_value(ps, m, r, t, "rho") - _value(ps, best[r], r, t, "rho") for r in range(RUNS)])
                    for t in range(1, T + 1)]
        lines = _lines(fig, m)
        if all(b == m for b in best):                               # the best on every run: it is the zero line
            assert not lines
            continue
        np.testing.assert_allclose(lines[0][1].get_ydata(), expected, rtol=1e-12, atol=1e-15)
    assert "best method" in fig.get_suptitle()
    gap = plots.gap_figure(rn, methods)                             # no reference: no bars, a plain statement
    assert not [c for ax in gap.axes for c in ax.collections] and "no OCP reference" in gap.axes[0].texts[0].get_text()


def test_figures_are_returned_unwritten_and_write_figures_saves_them(tabs, tmp_path):
    per_slot, runs, traj = tabs
    figs = plots.figures(per_slot, runs, traj, Scenario(), ORDER)
    assert set(figs) == {"rho.png", "pos_bound.png", "battery.png", "gap.png", "replicas.png", "paths.png"}
    assert all(isinstance(f, Figure) for f in figs.values()) and not list(tmp_path.iterdir())
    written = plots.write_figures(tmp_path, per_slot, runs, traj, Scenario(), ORDER, windows={})
    assert sorted(p.name for p in written) == sorted(figs)
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in written)


def test_importing_and_drawing_touch_neither_pyplot_nor_the_backend():
    code = ("import sys, matplotlib; before = matplotlib.rcParams._get_backend_or_none()\n"
            "import compare.plots, compare.cli, compare.sweep\n"
            "from ocp import Scenario; import pandas as pd\n"
            "compare.plots.battery_figure(pd.DataFrame({'method': ['a'], 'run': [0], 'slot': [0],"
            " 'min_muav_battery': [1.0]}), Scenario())\n"
            "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n"
            "assert matplotlib.rcParams._get_backend_or_none() == before, 'backend set'\n")
    env = {k: v for k, v in __import__("os").environ.items() if k != "MPLBACKEND"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr


def test_window_figure_draws_each_windows_mean_gap_and_the_closed_loop_lines(tabs):
    _, runs, _ = tabs
    rows = [{"method": f"mpc-{w}", "run": r, "gap": 0.01 * w + 0.001 * r, "mean_rho": 1.0}
            for w in (1, 5, 2) for r in range(RUNS)]
    rn = pd.concat([runs, pd.DataFrame(rows)], ignore_index=True)
    fig = plots.window_figure(rn, {"mpc-1": 1, "mpc-5": 5, "mpc-2": 2})
    (_, line), = _lines(fig, "mpc-W")
    assert list(line.get_xdata()) == [1, 2, 5]
    np.testing.assert_allclose(line.get_ydata(), [100 * (0.01 * w + 0.001) for w in (1, 2, 5)], rtol=1e-12)
    for m in ("rhao", "rhao-ls"):
        (_, ln), = _lines(fig, m)
        np.testing.assert_allclose(ln.get_ydata(), 100 * runs.loc[runs["method"] == m, "gap"].mean(), rtol=1e-12)
    (_, ref), = _lines(fig, "reference")
    assert np.allclose(ref.get_ydata(), 0.0)


def test_sweep_figure_draws_the_mean_gap_and_gap_to_bound_per_point_far_methods_apart():
    points = (2, 3, 4)
    gap = {"rhao": (7.0, 0.13, 0.10), "rhao-ls": (5.0, 0.0015, 0.0008), "b1-static": (500.0, 40.0, 25.0)}
    rows = []
    for p, n in enumerate(points):
        for m, g in gap.items():
            rows.append({"point": p, "fleet.n_muav": n, "method": m, "gap": g[p], "gap_ci_low": 0.5 * g[p],
                         "gap_ci_high": 1.5 * g[p], "gap_to_bound": 1.1 * g[p] + 0.01, "extra": 1})
    summary = pd.DataFrame(rows)
    fig = plots.sweep_gap_figure(summary, "fleet.n_muav", [], list(gap))
    axis = {}
    for m, g in gap.items():
        (ax, line), = _lines(fig, m)
        axis[m] = ax
        assert list(line.get_xdata()) == list(points)
        np.testing.assert_allclose(line.get_ydata(), [100 * v for v in g], rtol=1e-12)
        (_, tri), = _lines(fig, f"{m}:gap_to_bound")
        np.testing.assert_allclose(tri.get_ydata(), [100 * (1.1 * v + 0.01) for v in g], rtol=1e-12)
    assert axis["rhao"] is axis["rhao-ls"] is not axis["b1-static"]
    assert axis["rhao-ls"].get_yscale() == "log" and axis["b1-static"].get_yscale() == "log"


def test_far_is_a_gap_above_far_gap_wherever_the_method_has_one():
    """A method far at one point but near the others at another (rhao at N = 2 against N = 3 in the committed
    sweep, with no feasible trajectory beyond) shares the others' axis; only a method far at every point it
    has a gap is drawn apart."""
    gap = {"rhao-ls": (5.0, 0.0015, 0.0008), "rhao": (5.0, 0.12, np.nan), "b1-static": (500.0, 40.0, 25.0),
           "b4-random": (180.0, np.nan, np.nan)}
    rows = [{"point": p, "n": n, "method": m, "gap": g[p], "gap_ci_low": 0.5 * g[p], "gap_ci_high": 1.5 * g[p],
             "gap_to_bound": np.nan} for p, n in enumerate((2, 3, 4)) for m, g in gap.items()]
    fig = plots.sweep_gap_figure(pd.DataFrame(rows), "n", [], list(gap))
    axis = {m: _lines(fig, m)[0][0] for m in gap}
    assert axis["rhao"] is axis["rhao-ls"] is not axis["b1-static"] is axis["b4-random"]
    (_, rhao), = _lines(fig, "rhao")
    assert list(rhao.get_xdata()) == [2, 3] and "4" in rhao.get_label()       # the missing point is named


def test_a_method_has_the_same_colour_in_every_figure(tabs):
    figs = _figures(tabs)
    for m in CLOSED:
        colours = {to_hex(_lines(figs[name], m)[0][1].get_color()) for name in ("rho.png", "pos_bound.png")}
        colours.add(to_hex(_lines(figs["gap.png"], f"{m}:gap")[0][1].get_color()))
        colours |= {to_hex(ln.get_color()) for _, ln in _lines(figs["battery.png"], f"{m}:run0")}
        assert colours == {to_hex(plots._style(m, DRAWN)[0])}, m
    assert len({to_hex(plots._style(m, DRAWN)[0]) for m in DRAWN}) == len(DRAWN)


def test_every_axis_names_its_quantity_and_unit(tabs):
    figs = _figures(tabs)
    assert all("m$^2$" in ax.get_ylabel() for ax in figs["rho.png"].axes)
    assert "[m]" in figs["pos_bound.png"].axes[0].get_ylabel()
    assert "[%]" in figs["gap.png"].axes[0].get_ylabel()
    assert "[kJ]" in figs["battery.png"].get_supylabel()
    panels = [ax for ax in figs["paths.png"].axes if ax.get_lines()]
    assert "[m]" in panels[0].get_ylabel() and "[m]" in panels[-1].get_xlabel()
    for name in ("rho.png", "pos_bound.png"):
        assert figs[name].axes[-1].get_xlabel() == "slot t"


def test_when_every_method_raised_and_there_is_no_reference_the_figures_say_so():
    """`--ocp none` and every run of every method an error row: no scores, nothing to measure against; the
    figures that need a reference say so on an empty canvas instead of drawing an empty axis."""
    runs = tables.add_gaps(pd.DataFrame([tables.error_row(m, r, "error: boom") for m in ("rhao", "mine")
                                         for r in range(RUNS)]))
    per_slot = pd.DataFrame(columns=tables.PER_SLOT_COLUMNS)
    traj = pd.DataFrame(columns=tables.TRAJECTORY_COLUMNS)
    figs = plots.figures(per_slot, runs, traj, Scenario(), ["rhao", "mine"])
    for name in ("rho.png", "pos_bound.png", "gap.png"):
        ax, = figs[name].axes
        assert not ax.axison and ax.texts and not ax.get_lines(), name


def test_the_order_given_orders_the_legends_and_a_method_outside_it_is_left_out(tabs):
    per_slot, runs, traj = tabs
    order = ["b3-greedy", "rhao", "b1-static", "ocp-fixed"]                    # no rhao-ls
    fig = plots.figures(per_slot, runs, traj, Scenario(), order)["rho.png"]
    labels = [t.get_text().split(":")[0] for ax in fig.axes for t in ax.get_legend().get_texts()]
    assert [m for m in labels if m != "0"] == ["b3-greedy", "rhao", "b1-static"]
    assert not _lines(fig, "rhao-ls")


def test_window_and_sweep_figures_without_a_reference_draw_what_there_is():
    """Without a reference (``--ocp none``): gap_vs_window draws mean rho and no reference line; the sweep
    draws each method's excess over the run's best method, mean_rho / best - 1."""
    rows = [{"method": f"mpc-{w}", "run": r, "mean_rho": 1.0 + 0.1 * w + 0.01 * r, "gap": np.nan}
            for w in (1, 4) for r in range(3)] + [{"method": "rhao", "run": r, "mean_rho": 2.0, "gap": np.nan}
                                                  for r in range(3)]
    fig = plots.window_figure(pd.DataFrame(rows), {"mpc-1": 1, "mpc-4": 4})
    (ax, line), = _lines(fig, "mpc-W")
    np.testing.assert_allclose(line.get_ydata(), [1.11, 1.41], rtol=1e-12)
    assert "m$^2$" in ax.get_ylabel() and not _lines(fig, "reference")
    summary = pd.DataFrame([{"n": n, "method": m, "gap": np.nan, "ratio_to_best": 1 + x,
                             "ratio_to_best_ci_low": 1 + x / 2, "ratio_to_best_ci_high": 1 + 2 * x}
                            for n in (2, 3) for m, x in (("rhao", 0.1 * n), ("b1-static", 3.0 * n))])
    fig = plots.sweep_gap_figure(summary, "n", [], ["rhao", "b1-static"])
    (ax, line), = _lines(fig, "rhao")
    np.testing.assert_allclose(line.get_ydata(), [20.0, 30.0], rtol=1e-12)
    assert "best method" in ax.get_ylabel() and not _lines(fig, "rhao:gap_to_bound")
