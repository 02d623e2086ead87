"""The statistics the benchmarks print: the upload benchmark's confidence interval for a median."""

from __future__ import annotations

import numpy as np
from scipy import stats

from bench.bench_upload import median_ci


def test_median_ci_is_the_sign_test_interval():
    for n in (6, 11, 31, 61, 101):
        low, high = median_ci([float(k) for k in range(1, n + 1)])
        # ranks j and n + 1 - j with j the largest for which P(B <= j - 1) <= 2.5 %
        j = int(low)
        assert high == n + 1 - j
        assert stats.binom.cdf(j - 1, n, 0.5) <= 0.025 < stats.binom.cdf(j, n, 0.5)
    assert median_ci([3.0, 1.0, 2.0]) == (1.0, 3.0)  # too few for 95 %: the whole range


def test_median_ci_covers_the_median_at_least_95_percent_of_the_time():
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(2000):
        low, high = median_ci(list(rng.lognormal(0.0, 0.3, size=31)))
        hits += low <= 1.0 <= high  # the lognormal's median is exp(0) = 1
    assert 0.95 <= hits / 2000 <= 0.99
