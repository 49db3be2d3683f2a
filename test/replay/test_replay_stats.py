# SPDX-License-Identifier: Apache-2.0
"""Streaming statistics of the replay against numpy on the full data."""

import numpy as np

import pytest

from dynamic_predictor.replay.stats import (HIST_MAX, HIST_MIN, QUANTILE_RESOLUTION,
                                            CalibrationStats, ErrorStats, ScalarStats)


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


def test_blocks_and_queued_rows_equal_row_by_row():
    rng = np.random.default_rng(3)
    n = 3 * 256 + 17  # several full queue blocks and a partial one
    err = rng.standard_normal((n, 4)) * 10.0 ** rng.uniform(-12, 0, (n, 4))
    groups = rng.integers(0, 3, n)
    ref, block, queued = ErrorStats(4, nrows=3), ErrorStats(4, nrows=3), ErrorStats(4, nrows=3)
    for g, row in zip(groups, err):
        ref.add_rows(np.array([g]), row[None])
        queued.push(row, g)
    block.add_block(groups[:100], err[:100])  # repeated groups in one block
    block.add_block(groups[100:], err[100:])
    for st in (block, queued):
        assert st.counts.tolist() == ref.counts.tolist() == np.bincount(groups).tolist()
        np.testing.assert_array_equal(st.hist.counts, ref.hist.counts)  # same bins exactly
        for g in range(3):
            s, r = st.summary(g), ref.summary(g)
            assert s['max_abs'] == r['max_abs']
            assert s['median_abs'] == r['median_abs'] and s['p95_abs'] == r['p95_abs']
            # only the summation order differs (block sums, then added)
            for key in ('rmse', 'mean_abs'):
                np.testing.assert_allclose(s[key], r[key], rtol=1e-12)
            scale = np.abs(err[groups == g]).sum(axis=0) / (groups == g).sum()
            np.testing.assert_allclose(s['bias'], r['bias'], rtol=0, atol=1e-14 * scale.max())


def test_non_finite_errors_go_into_the_overflow_bin():
    st = ErrorStats(2)
    st.push(np.array([np.nan, np.inf]))
    st.push(np.array([1e-3, 1e-3]))
    s = st.summary()
    assert s['count'] == 2
    assert s['p95_abs'] == [np.inf, np.inf]  # overflow bin, not a wrapped-around index
    assert st.hist.counts[:, -1].tolist() == [1, 1] and st.hist.counts.sum() == 4


def test_scalar_stats_queue_equals_add():
    x = np.random.default_rng(4).uniform(1e-5, 1e-3, 600)
    a, b = ScalarStats(), ScalarStats()
    for v in x:
        a.add(v)
        b.push(v)
    assert a.summary() == b.summary()  # same order of the float sum, same bins


def test_calibration_floor_queue_and_quantiles():
    rng = np.random.default_rng(5)
    n = 2 * 256 + 31  # full queue blocks and a partial one
    actual = 10.0 ** rng.uniform(-14, -8, n)
    estimated = actual / rng.uniform(0.2, 2.0, n)
    estimated[::50] = np.nan  # no usable estimate
    rows = rng.integers(0, 2, n)
    floor = 1e-12
    added, pushed = CalibrationStats(2, floor), CalibrationStats(2, floor)
    added.add(rows, actual, estimated)
    for r, a, e in zip(rows, actual, estimated):
        pushed.push(r, a, e)
    for g in range(2):
        s, t = added.summary(g), pushed.summary(g)
        assert s == t
        mine = rows == g
        usable = mine & np.isfinite(estimated)
        judged = usable & (actual > floor)
        assert s['no_estimate'] == (mine & ~usable).sum()
        assert s['below_floor'] == (usable & ~judged).sum() > 0
        assert s['count'] == judged.sum() > 0 and s['floor'] == floor
        ratio = actual[judged] / estimated[judged]
        assert s['ratio_max'] == ratio.max()
        assert s['fraction_underestimated'] == (ratio > 1).mean()
        # quantiles: the histogram's bin centres (half a bin), never above the exact max
        assert s['ratio_median'] == pytest.approx(np.quantile(ratio, 0.5),
                                                  rel=2 * QUANTILE_RESOLUTION)
        assert s['ratio_p95'] <= s['ratio_max']
        # the figure's joint histogram holds every comparison with an estimate
        assert added.cells(g)[2].sum() == usable.sum()
    state = added.to_state()
    again = CalibrationStats.from_state(state)
    assert again.floor == floor and again.summary(1) == added.summary(1)
    with pytest.raises(ValueError, match='floor'):
        again.merge(CalibrationStats(2, 0.0))
    assert again.merge(pushed).summary(0)['below_floor'] == 2 * added.summary(0)['below_floor']
