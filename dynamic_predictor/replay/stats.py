# SPDX-License-Identifier: Apache-2.0
"""Streaming statistics with memory independent of the number of samples.

:class:`ErrorStats` accumulates, per column (joint), the count, sum, sum of squares and max of
errors, and a fixed log-spaced histogram of ``|error|`` for the median and other quantiles.

Histogram resolution: ``BINS_PER_DECADE = 50`` bins per decade from ``1e-16`` to ``1e4``
(values below go into an underflow bin counted as 0, above into an overflow bin reported as
``inf``). A quantile is reported as the geometric centre of its bin, so its relative error is
at most ``10**(1/100) - 1 = 2.3 %`` (half a bin).
"""

import math

import numpy as np

__all__ = ['ErrorStats', 'LogHistogram', 'ScalarStats', 'BINS_PER_DECADE', 'HIST_MIN', 'HIST_MAX',
           'QUANTILE_RESOLUTION']

BINS_PER_DECADE = 50
HIST_MIN = 1e-16
HIST_MAX = 1e4
_DECADES = int(round(math.log10(HIST_MAX / HIST_MIN)))
_NBINS = _DECADES * BINS_PER_DECADE
_LOG_MIN = math.log10(HIST_MIN)
#: relative half-width of a histogram bin: the resolution of reported quantiles
QUANTILE_RESOLUTION = 10 ** (0.5 / BINS_PER_DECADE) - 1.0


def _bin_index(a):
    """Histogram bin of non-negative values: 0 underflow, 1.._NBINS, _NBINS+1 overflow."""
    with np.errstate(divide='ignore'):
        lg = np.log10(np.maximum(a, 1e-300))
    idx = np.floor((lg - _LOG_MIN) * BINS_PER_DECADE).astype(np.int64) + 1
    return np.clip(idx, 0, _NBINS + 1)


def _bin_value(idx):
    """Return the value of a bin (geometric centre; 0 underflow, inf overflow)."""
    if idx <= 0:
        return 0.0
    if idx > _NBINS:
        return math.inf
    return 10 ** (_LOG_MIN + (idx - 0.5) / BINS_PER_DECADE)


class LogHistogram:
    """Histograms of ``|x|`` for ``ncols`` columns on the fixed log-spaced bins."""

    def __init__(self, ncols):
        self.counts = np.zeros((ncols, _NBINS + 2), dtype=np.int64)
        self._rows = np.arange(ncols)

    def add(self, a):
        """Add one row of non-negative values (length ncols)."""
        self.counts[self._rows, _bin_index(a)] += 1

    def add_many(self, a):
        """Add a 2-D block of rows (m, ncols)."""
        a = np.atleast_2d(a)
        idx = _bin_index(a)
        for c in range(a.shape[1]):
            self.counts[c] += np.bincount(idx[:, c], minlength=_NBINS + 2)

    def quantile(self, p):
        """Return the ``p``-quantile (0..1) per column (NaN for an empty column)."""
        out = np.full(self.counts.shape[0], math.nan)
        for c, row in enumerate(self.counts):
            n = int(row.sum())
            if n == 0:
                continue
            k = int(np.searchsorted(np.cumsum(row), max(1, math.ceil(p * n))))
            out[c] = _bin_value(k)
        return out


class ErrorStats:
    """Streaming error statistics for ``ncols`` columns (e.g. joints).

    :meth:`add` takes one error row (signed); :meth:`summary` returns per column ``count``,
    ``rmse``, ``mean_abs``, ``bias`` (signed mean), ``median_abs`` (histogram, see module
    docstring), ``p95_abs`` and ``max_abs``.
    """

    def __init__(self, ncols):
        self.ncols = ncols
        self.count = 0
        self.sum = np.zeros(ncols)
        self.sum_abs = np.zeros(ncols)
        self.sum_sq = np.zeros(ncols)
        self.max_abs = np.zeros(ncols)
        self.hist = LogHistogram(ncols)

    def add(self, err):
        """Accumulate one row of signed errors."""
        err = np.asarray(err, dtype=float)
        a = np.abs(err)
        self.count += 1
        self.sum += err
        self.sum_abs += a
        self.sum_sq += err * err
        np.maximum(self.max_abs, a, out=self.max_abs)
        self.hist.add(a)

    def summary(self):
        """Return a dict of per-column lists (JSON-ready) plus ``count``."""
        n = self.count
        if n == 0:
            nan = [math.nan] * self.ncols
            return {'count': 0, 'rmse': nan, 'mean_abs': nan, 'bias': nan, 'median_abs': nan,
                    'p95_abs': nan, 'max_abs': nan}
        return {
            'count': n,
            'rmse': np.sqrt(self.sum_sq / n).tolist(),
            'mean_abs': (self.sum_abs / n).tolist(),
            'bias': (self.sum / n).tolist(),
            'median_abs': self.hist.quantile(0.5).tolist(),
            'p95_abs': self.hist.quantile(0.95).tolist(),
            'max_abs': self.max_abs.tolist(),
        }


class ScalarStats:
    """Streaming statistics of one positive scalar (e.g. solve time): mean, quantiles, max."""

    def __init__(self):
        self.count = 0
        self.total = 0.0
        self.max = 0.0
        self.hist = LogHistogram(1)

    def add(self, x):
        """Accumulate one value."""
        x = float(x)
        self.count += 1
        self.total += x
        self.max = max(self.max, x)
        self.hist.add(np.array([abs(x)]))

    def summary(self):
        """Return ``count, mean, median, p90, p99, max, total`` (JSON-ready)."""
        if self.count == 0:
            return {'count': 0}
        return {'count': self.count, 'mean': self.total / self.count,
                'median': float(self.hist.quantile(0.5)[0]),
                'p90': float(self.hist.quantile(0.9)[0]),
                'p99': float(self.hist.quantile(0.99)[0]),
                'max': self.max, 'total': self.total}
