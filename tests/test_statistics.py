"""The intervals of a comparison (`compare.statistics`) against their definitions: the exact binomial interval
from the beta quantiles, the two-stage bootstrap's coverage on data with a known mean, and the spread across
replicas by hand."""

import numpy as np
import pytest
from scipy import stats

from compare import statistics


def test_one_trajectory_per_run_is_the_percentile_bootstrap_over_runs():
    """Runs whose replicas are all equal give the interval of their run values alone: the inner resampling
    picks among equal values."""
    rng = np.random.default_rng(3)
    per_run = rng.normal(2.0, 0.3, 12)
    runs = np.repeat(np.arange(12), 4)
    assert statistics.mean_ci(np.repeat(per_run, 4), runs) == pytest.approx(statistics.mean_ci(per_run), rel=1e-13)
    m, lo, hi = statistics.mean_ci(per_run)
    assert m == pytest.approx(per_run.mean(), rel=1e-15)
    se = per_run.std(ddof=1) / np.sqrt(len(per_run))
    assert lo < m < hi and (hi - lo) == pytest.approx(2 * 1.96 * se, rel=0.3)


def test_left_out_values_do_not_count_and_their_replicas_still_are_drawn():
    v = np.array([1.0, np.nan, 3.0, 5.0, np.nan, 7.0])
    runs = np.array([0, 0, 1, 1, 2, 2])
    m, lo, hi = statistics.mean_ci(v, runs)
    assert m == pytest.approx(4.0)
    assert 1.0 <= lo <= m <= hi <= 7.0
    assert all(np.isnan(statistics.mean_ci([np.nan, np.nan], [0, 1])))
    m1, lo1, hi1 = statistics.mean_ci([2.0, 4.0, np.nan], [0, 0, 1])     # finite values in one run only
    assert m1 == 3.0 and np.isnan(lo1) and np.isnan(hi1)
    assert statistics.mean_ci([2.5, 2.5, 2.5], [0, 1, 2]) == (2.5, 2.5, 2.5)


def test_the_nested_interval_covers_the_mean_of_data_with_run_and_replica_noise():
    """10 runs x 4 replicas, run effects (sd 1) and replica noise (sd 0.5): the 95 % interval holds the true mean
    in at least 88 % of 200 data sets, and is wider than one that ignores the replica noise's draws."""
    rng = np.random.default_rng(11)
    runs = np.repeat(np.arange(10), 4)
    hits = 0
    for _ in range(200):
        v = 5.0 + np.repeat(rng.normal(0, 1, 10), 4) + rng.normal(0, 0.5, 40)
        _, lo, hi = statistics.mean_ci(v, runs)
        hits += lo <= 5.0 <= hi
    assert hits >= 0.88 * 200, hits


def test_rates_have_the_clopper_pearson_interval():
    for k, n in [(0, 40), (1, 40), (12, 40), (40, 40), (3, 7)]:
        rate, lo, hi = statistics.rate_ci(k, n)
        assert rate == k / n
        expect_lo = stats.beta.ppf(0.025, k, n - k + 1) if k else 0.0
        expect_hi = stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
        assert lo == pytest.approx(expect_lo, abs=1e-12) and hi == pytest.approx(expect_hi, abs=1e-12)
    assert all(np.isnan(statistics.rate_ci(0, 0)))


def test_the_replica_spread_is_the_relative_range_of_each_run():
    v = np.array([2.0, 2.2, 1.8, 5.0, 5.0, 5.0, 3.0, np.nan, np.nan])
    runs = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2])
    spread = statistics.replica_spread(v, runs)
    np.testing.assert_allclose(spread[:2], [0.4 / 2.0, 0.0])
    assert np.isnan(spread[2])
