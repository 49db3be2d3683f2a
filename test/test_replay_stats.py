# SPDX-License-Identifier: Apache-2.0
"""Streaming statistics of the replay against numpy on the full data."""

import numpy as np

from dynamic_predictor.replay.stats import (HIST_MAX, HIST_MIN, QUANTILE_RESOLUTION,
                                            ErrorStats, ScalarStats)


def test_error_stats_match_numpy():
    rng = np.random.default_rng(0)
    # errors spanning 12 decades, signed, 3 columns with different scales
    err = rng.standard_normal((5000, 3)) * 10.0 ** rng.uniform(-14, -2, (5000, 3))
    err[:, 1] *= 1e3
    st = ErrorStats(3)
    for row in err:
        st.add(row)
    s = st.summary()
    a = np.abs(err)
    assert s['count'] == 5000
    # sums in a different order than numpy's pairwise summation: relative 1e-12
    np.testing.assert_allclose(s['rmse'], np.sqrt(np.mean(err ** 2, axis=0)), rtol=1e-12)
    np.testing.assert_allclose(s['mean_abs'], a.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(s['bias'], err.mean(axis=0), rtol=1e-9, atol=1e-18)
    assert s['max_abs'] == a.max(axis=0).tolist()  # max is exact
    for key, p in (('median_abs', 50), ('p95_abs', 95)):
        exact = np.percentile(a, p, axis=0, method='inverted_cdf')
        # the histogram's stated resolution: half a bin, relative
        np.testing.assert_allclose(s[key], exact, rtol=1.001 * QUANTILE_RESOLUTION)


def test_grouped_rows_and_range_edges():
    st = ErrorStats(2, nrows=3)
    st.add_rows(np.array([0, 2]), np.array([[1e-3, -2e-3], [5.0, 0.0]]))
    st.add_rows(np.array([2]), np.array([[1e-20, 1e9]]))
    assert st.counts.tolist() == [1, 0, 2]
    s0, s1, s2 = st.summary(0), st.summary(1), st.summary(2)
    assert s0['max_abs'] == [1e-3, 2e-3] and s1['count'] == 0
    assert np.isnan(s1['rmse']).all()
    assert s2['max_abs'] == [5.0, 1e9]
    # 0 and 1e-20 fall below HIST_MIN (reported 0); 1e9 above HIST_MAX (reported inf)
    assert HIST_MIN > 1e-20 and HIST_MAX < 1e9
    assert st.summary(2)['p95_abs'][1] == np.inf
    assert st.summary(2)['median_abs'][1] == 0.0  # lower median of {0, 1e9}


def test_scalar_stats():
    st = ScalarStats()
    x = np.linspace(1e-4, 1e-2, 1001)
    for v in x:
        st.add(v)
    s = st.summary()
    assert s['count'] == 1001 and s['max'] == x.max()
    assert abs(s['mean'] - x.mean()) < 1e-15  # plain float sum of 1001 values
    assert abs(s['median'] / np.median(x) - 1) <= 1.001 * QUANTILE_RESOLUTION
