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
    """Histogram bin of non-negative values: 0 underflow, 1.._NBINS, _NBINS+1 overflow.

    NaN and inf go into the overflow bin (fmin: NaN gives the other operand).
    """
    lg = np.log10(np.maximum(a, 1e-300))
    idx = np.fmin((lg - _LOG_MIN) * BINS_PER_DECADE, float(_NBINS)).astype(np.int64)
    idx += 1
    idx[lg < _LOG_MIN] = 0  # astype truncates towards 0: below HIST_MIN is underflow
    return idx


def _bin_value(idx):
    """Return the value of a bin (geometric centre; 0 underflow, inf overflow)."""
    if idx <= 0:
        return 0.0
    if idx > _NBINS:
        return math.inf
    return 10 ** (_LOG_MIN + (idx - 0.5) / BINS_PER_DECADE)


class LogHistogram:
    """Histograms of ``|x|`` for ``ncols`` columns on the fixed log-spaced bins."""

    NBINS = _NBINS + 2

    def __init__(self, ncols):
        self.counts = np.zeros((ncols, self.NBINS), dtype=np.int64)
        self._flat = self.counts.reshape(-1)
        self._base = np.arange(ncols) * self.NBINS

    def add(self, a):
        """Add one row of non-negative values (length ncols)."""
        self._flat[self._base + _bin_index(a)] += 1

    def add_many(self, a):
        """Add a 2-D block of rows (m, ncols)."""
        idx = (_bin_index(np.atleast_2d(a)) + self._base).reshape(-1)
        self._flat += np.bincount(idx, minlength=self._flat.size)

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


#: rows (values) queued by ``push`` before they are added as one block
BLOCK = 256


class ErrorStats:
    """Streaming error statistics for ``ncols`` columns (e.g. joints) in ``nrows`` groups.

    A group is e.g. one horizon checkpoint. :meth:`add` takes one signed error row of a
    group, :meth:`add_rows` one row for each of several groups at once, :meth:`add_block`
    rows of any groups; :meth:`push` queues one row in a fixed block of ``BLOCK`` rows that is
    added (vectorised) when full or when the statistics are read (``counts``, ``count``,
    :meth:`summary`, :meth:`flush`) -- memory stays fixed. :meth:`summary` returns per column
    ``count``, ``rmse``, ``mean_abs``, ``bias`` (signed mean), ``median_abs`` and ``p95_abs``
    (histogram, see the module docstring) and ``max_abs``.
    """

    def __init__(self, ncols, nrows=1):
        self.ncols, self.nrows = ncols, nrows
        self._counts = np.zeros(nrows, dtype=np.int64)
        self.sum = np.zeros((nrows, ncols))
        self.sum_abs = np.zeros((nrows, ncols))
        self.sum_sq = np.zeros((nrows, ncols))
        self.max_abs = np.zeros((nrows, ncols))
        self.hist = LogHistogram(nrows * ncols)
        self._queue = np.empty((BLOCK, ncols))
        self._queue_rows = np.zeros(BLOCK, dtype=np.intp)
        self._queued = 0

    @property
    def counts(self):
        """Rows accumulated per group (queued rows included)."""
        self.flush()
        return self._counts

    @property
    def count(self):
        """Rows accumulated in group 0."""
        return int(self.counts[0])

    def push(self, err, row=0):
        """Queue one row of signed errors (ncols) for group ``row``."""
        n = self._queued
        self._queue[n] = err
        self._queue_rows[n] = row
        self._queued = n + 1
        if n + 1 == BLOCK:
            self.flush()

    def flush(self):
        """Add the queued rows."""
        n = self._queued
        if n:
            self._queued = 0
            self.add_block(self._queue_rows[:n], self._queue[:n])

    def add_block(self, rows, err):
        """Accumulate ``err[i]`` (signed, ncols) into group ``rows[i]`` (groups may repeat)."""
        rows = np.asarray(rows, dtype=np.intp)
        err = np.asarray(err, dtype=float).reshape(rows.size, self.ncols)
        a = np.abs(err)
        groups = np.unique(rows)
        for g in groups:
            if groups.size == 1:
                e, ag = err, a
            else:
                sel = rows == g
                e, ag = err[sel], a[sel]
            self._counts[g] += e.shape[0]
            self.sum[g] += e.sum(axis=0)
            self.sum_abs[g] += ag.sum(axis=0)
            self.sum_sq[g] += (e * e).sum(axis=0)
            np.maximum(self.max_abs[g], ag.max(axis=0), out=self.max_abs[g])
        h = self.hist
        idx = (rows[:, None] * self.ncols + np.arange(self.ncols)) * h.NBINS + _bin_index(a)
        h._flat += np.bincount(idx.reshape(-1), minlength=h._flat.size)

    def add(self, err, row=0):
        """Accumulate one row of signed errors into group ``row``."""
        self.add_rows(np.asarray([row]), np.asarray(err, dtype=float)[None])

    def add_rows(self, rows, err):
        """Accumulate ``err[i]`` (signed, ncols) into group ``rows[i]`` (distinct groups)."""
        err = np.asarray(err, dtype=float)
        a = np.abs(err)
        self._counts[rows] += 1
        self.sum[rows] += err
        self.sum_abs[rows] += a
        self.sum_sq[rows] += err * err
        self.max_abs[rows] = np.maximum(self.max_abs[rows], a)
        cols = (np.asarray(rows)[:, None] * self.ncols + np.arange(self.ncols)).reshape(-1)
        self.hist._flat[self.hist._base[cols] + _bin_index(a.reshape(-1))] += 1

    def summary(self, row=0):
        """Return a dict of per-column lists (JSON-ready) plus ``count`` for group ``row``."""
        self.flush()
        n = int(self._counts[row])
        if n == 0:
            nan = [math.nan] * self.ncols
            return {'count': 0, 'rmse': nan, 'mean_abs': nan, 'bias': nan, 'median_abs': nan,
                    'p95_abs': nan, 'max_abs': nan}
        sl = slice(row * self.ncols, (row + 1) * self.ncols)
        med = self.hist.quantile(0.5)[sl]
        p95 = self.hist.quantile(0.95)[sl]
        return {
            'count': n,
            'rmse': np.sqrt(self.sum_sq[row] / n).tolist(),
            'mean_abs': (self.sum_abs[row] / n).tolist(),
            'bias': (self.sum[row] / n).tolist(),
            'median_abs': med.tolist(),
            'p95_abs': p95.tolist(),
            'max_abs': self.max_abs[row].tolist(),
        }


class ScalarStats:
    """Streaming statistics of one positive scalar (e.g. solve time): mean, quantiles, max."""

    def __init__(self):
        self._count = 0
        self.total = 0.0
        self.max = 0.0
        self.hist = LogHistogram(1)
        self._queue = []

    @property
    def count(self):
        """Values accumulated (queued ones included)."""
        self.flush()
        return self._count

    def add(self, x):
        """Accumulate one value."""
        x = float(x)
        self._count += 1
        self.total += x
        self.max = max(self.max, x)
        self.hist.add(np.array([abs(x)]))

    def push(self, x):
        """Queue one value; queued values are added as one block of ``BLOCK`` values."""
        q = self._queue
        q.append(x)
        if len(q) == BLOCK:
            self.flush()

    def flush(self):
        """Add the queued values (summed in queue order, as :meth:`add` would)."""
        q = self._queue
        if q:
            self._queue = []
            x = np.array(q, dtype=float)
            self._count += x.size
            for v in q:
                self.total += v
            self.max = max(self.max, float(x.max()))
            self.hist.add_many(np.abs(x)[:, None])

    def summary(self):
        """Return ``count, mean, median, p90, p99, max, total`` (JSON-ready)."""
        self.flush()
        if self.count == 0:
            return {'count': 0}
        return {'count': self.count, 'mean': self.total / self.count,
                'median': float(self.hist.quantile(0.5)[0]),
                'p90': float(self.hist.quantile(0.9)[0]),
                'p99': float(self.hist.quantile(0.99)[0]),
                'max': self.max, 'total': self.total}
