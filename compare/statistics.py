"""The intervals of a comparison: means over realisations with their replicas nested, rates with exact intervals.

A comparison has two sources of variation.  The realisations (runs) are independent draws of the target path
and the noise.  The replicas of one run differ only in a perturbation of the initial estimate far below
anything physical (`ocp.realisation.REPLICA_PERTURBATION`): they measure how much of a chaotic method's
trajectory is chance, the part another CPU would draw differently.  A mean's interval resamples both, runs
with replacement and, within each drawn run, its replicas with replacement (a two-stage bootstrap, which
slightly overstates the variance, so errs on the wide side), so that it covers what another machine would
report for the same runs.  A rate (feasible, ran dry) counts trajectories and gets the exact Clopper-Pearson
interval of a binomial proportion; the replicas of one run are not independent draws, so that interval is
narrower than one over realisations alone would be when replicas agree (docs/outputs.md).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

LEVEL = 0.95
# below this many runs an interval over runs says little (two runs give "0 [0, 0]" as readily as anything): the
# report and the terminal show the mean alone; summary.csv keeps every interval it can compute (from two runs)
MIN_INTERVAL_RUNS = 5
BOOTSTRAP_RESAMPLES = 4999
BOOTSTRAP_SEED = 20261216        # fixed: the intervals, like every other CSV value, are byte-reproducible


def _by_run(values: np.ndarray, runs: np.ndarray) -> np.ndarray:
    """`values` as a (runs, replicas) matrix, NaN-padded where a run has fewer trajectories than the most."""
    keys, index = np.unique(runs, return_inverse=True)
    counts = np.bincount(index, minlength=len(keys))
    out = np.full((len(keys), counts.max(initial=0)), np.nan)
    slot = np.zeros(len(keys), dtype=int)
    for i, v in zip(index, values, strict=True):
        out[i, slot[i]] = v
        slot[i] += 1
    return out


def mean_ci(values, runs=None, level: float = LEVEL) -> tuple[float, float, float]:
    """Mean of the finite `values` (one per trajectory; NaN for one left out, e.g. an infeasible plan's gap) and
    its two-stage percentile bootstrap interval: runs resampled with replacement, then each drawn run's
    trajectories (with one trajectory per run, the ordinary percentile bootstrap over runs).

    `runs` gives each value's realisation (default: each value its own).  The point estimate pools every finite
    value (a mean over the trajectories kept); so does each resample.  NaN bounds with fewer than two runs that
    have a finite value, a point interval when every finite value is the same.  The interval is widened to hold
    the mean, and lies inside [min, max] of the values.
    """
    v = np.asarray(values, dtype=float)
    r = np.arange(len(v)) if runs is None else np.asarray(runs)
    finite = np.isfinite(v)
    if not finite.any():
        return np.nan, np.nan, np.nan
    m = float(v[finite].mean())
    if len(np.unique(r[finite])) < 2:
        return m, np.nan, np.nan
    if np.all(v[finite] == v[finite][0]):
        return m, m, m
    table = _by_run(v, r)                         # NaN: left out, or padding beyond a run's own trajectories
    width = np.unique(r, return_counts=True)[1]   # a run's trajectories (kept or not): its replicas to draw from
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    n_runs = table.shape[0]
    pick = rng.integers(0, n_runs, size=(BOOTSTRAP_RESAMPLES, n_runs))
    inner = np.floor(rng.random((BOOTSTRAP_RESAMPLES, n_runs, table.shape[1])) * width[pick][..., None]).astype(int)
    drawn = table[pick[..., None], inner]
    kept = np.isfinite(drawn)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(kept, drawn, 0.0).sum(axis=(1, 2)) / kept.sum(axis=(1, 2))
    means = means[np.isfinite(means)]
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return m, float(min(lo, m)), float(max(hi, m))


def rate_ci(successes: int, trials: int, level: float = LEVEL) -> tuple[float, float, float]:
    """The rate successes / trials and its exact (Clopper-Pearson) interval; NaN for no trials."""
    if trials == 0:
        return np.nan, np.nan, np.nan
    ci = stats.binomtest(int(successes), int(trials)).proportion_ci(confidence_level=level, method="exact")
    return successes / trials, float(ci.low), float(ci.high)


def replica_spread(values, runs) -> np.ndarray:
    """Per run (in sorted order), (max - min) / |mean| of the finite `values` of its replicas: 0 for a method
    whose trajectories do not depend on the last bit, NaN for a run with fewer than two finite values."""
    table = _by_run(np.asarray(values, dtype=float), np.asarray(runs))
    finite = np.isfinite(table)
    with np.errstate(invalid="ignore", divide="ignore"):
        hi = np.where(finite, table, -np.inf).max(axis=1)
        lo = np.where(finite, table, np.inf).min(axis=1)
        mean = np.where(finite, table, 0.0).sum(axis=1) / finite.sum(axis=1)
        spread = (hi - lo) / np.abs(mean)
    spread[finite.sum(axis=1) < 2] = np.nan
    spread[(finite.sum(axis=1) >= 2) & (hi == lo)] = 0.0
    return spread
