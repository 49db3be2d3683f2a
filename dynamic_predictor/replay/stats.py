# SPDX-License-Identifier: Apache-2.0
"""Streaming statistics with memory independent of the number of samples, mergeable exactly.

:class:`ErrorStats` accumulates, per column (joint), the count, sum, sum of squares and max of
errors, and a fixed log-spaced histogram of ``|error|`` for the median and other quantiles.
:class:`ScalarStats` does the same for one positive scalar (e.g. solve time),
:class:`LeadStats` the leads compared in each lead bin, :class:`CalibrationStats` the ratio of
the actual to the estimated error of predictions.

Histogram resolution: ``BINS_PER_DECADE = 50`` bins per decade from ``1e-16`` to ``1e4``
(values below go into an underflow bin counted as 0, above into an overflow bin reported as
``inf``). A quantile is reported as the geometric centre of its bin, so its relative error is
at most ``10**(1/100) - 1 = 2.3 %`` (half a bin).

Merging: every accumulator has ``merge(other)`` (same shape) -- counts, sums and histograms
add, maxima take the max -- so the statistics of several bags merged give the summary one
replay over all of them would give (sums to rounding: they are added in another order;
counts, maxima and quantiles exactly). ``to_state()`` / ``from_state()`` give a JSON-ready
form (histograms sparse) that merges the same way, e.g. across processes.
"""

import math

import numpy as np

__all__ = ['CalibrationStats', 'ErrorStats', 'LeadStats', 'LogHistogram', 'ReplayStatistics',
           'ScalarStats', 'lead_bin_edges', 'merge_counts',
           'BINS_PER_DECADE', 'HIST_MIN', 'HIST_MAX', 'QUANTILE_RESOLUTION', 'RATIO_MIN',
           'RATIO_MAX']

BINS_PER_DECADE = 50
HIST_MIN = 1e-16
HIST_MAX = 1e4
#: relative half-width of a histogram bin: the resolution of reported quantiles
QUANTILE_RESOLUTION = 10 ** (0.5 / BINS_PER_DECADE) - 1.0
#: range of the actual/estimated error ratio histogram (outside: under/overflow bins)
RATIO_MIN, RATIO_MAX = 1e-12, 1e12
#: bins per decade of the joint (estimated, actual) histogram behind the calibration figure
JOINT_BINS_PER_DECADE = 5


class _Bins:
    """Log-spaced bins from ``lo`` to ``hi``: 0 underflow, 1..n, n+1 overflow."""

    def __init__(self, lo, hi, per_decade):
        self.lo, self.hi, self.per_decade = lo, hi, per_decade
        self.log_lo = math.log10(lo)
        self.n = int(round(math.log10(hi / lo))) * per_decade

    def index(self, a):
        """Bins of non-negative values (NaN and inf: overflow; fmin gives the other operand)."""
        lg = np.log10(np.maximum(a, 1e-300))
        idx = np.fmin((lg - self.log_lo) * self.per_decade, float(self.n)).astype(np.int64)
        idx += 1
        idx[lg < self.log_lo] = 0  # astype truncates towards 0: below lo is underflow
        return idx

    def value(self, idx):
        """Return the value of a bin (geometric centre; 0 underflow, inf overflow)."""
        if idx <= 0:
            return 0.0
        if idx > self.n:
            return math.inf
        return 10 ** (self.log_lo + (idx - 0.5) / self.per_decade)

    def edges(self):
        """Return the n + 1 bin edges from lo to hi."""
        return 10 ** (self.log_lo + np.arange(self.n + 1) / self.per_decade)


_ERR_BINS = _Bins(HIST_MIN, HIST_MAX, BINS_PER_DECADE)
_NBINS = _ERR_BINS.n


def _bin_index(a):
    return _ERR_BINS.index(a)


def _bin_value(idx):
    return _ERR_BINS.value(idx)


def _sparse(counts):
    """JSON-ready sparse form of an integer array: ``[shape, flat indices, values]``."""
    flat = counts.reshape(-1)
    nz = np.flatnonzero(flat)
    return [list(counts.shape), nz.tolist(), flat[nz].tolist()]


def _dense(state, dtype=np.int64):
    shape, idx, vals = state
    out = np.zeros(int(np.prod(shape)), dtype=dtype)
    out[np.asarray(idx, dtype=np.int64)] = vals
    return out.reshape(shape)


def _floats(x):
    """Return a float array as a JSON-ready list (inf as strings: JSON has no inf)."""
    return [v if math.isfinite(v) else repr(v) for v in np.asarray(x, float).reshape(-1)]


def _unfloats(x, shape):
    return np.array([float(v) for v in x], dtype=float).reshape(shape)


def _at_most(quantile, top):
    """Return a histogram quantile (its bin's centre), at most the exact max ``top``.

    A quantile in the overflow bin stays inf (above the histogram's range: not resolved).
    """
    return np.where(np.isinf(quantile), quantile, np.minimum(quantile, top))


def _check_same(a, b, *names):
    for n in names:
        if getattr(a, n) != getattr(b, n):
            raise ValueError(f'cannot merge statistics of different {n}: '
                             f'{getattr(a, n)} vs {getattr(b, n)}')


class LogHistogram:
    """Histograms of ``|x|`` for ``ncols`` columns on fixed log-spaced bins."""

    NBINS = _NBINS + 2

    def __init__(self, ncols, bins=_ERR_BINS):
        self.bins = bins
        self.nbins = bins.n + 2
        self.counts = np.zeros((ncols, self.nbins), dtype=np.int64)
        self._flat = self.counts.reshape(-1)
        self._base = np.arange(ncols) * self.nbins

    def add(self, a):
        """Add one row of non-negative values (length ncols)."""
        self._flat[self._base + self.bins.index(a)] += 1

    def add_many(self, a):
        """Add a 2-D block of rows (m, ncols)."""
        idx = (self.bins.index(np.atleast_2d(a)) + self._base).reshape(-1)
        self._flat += np.bincount(idx, minlength=self._flat.size)

    def add_at(self, cols, a):
        """Add value ``a[i]`` into column ``cols[i]`` (columns may repeat)."""
        idx = np.asarray(cols, dtype=np.int64) * self.nbins + self.bins.index(np.asarray(a))
        self._flat += np.bincount(idx, minlength=self._flat.size)

    def quantile(self, p):
        """Return the ``p``-quantile (0..1) per column (NaN for an empty column)."""
        out = np.full(self.counts.shape[0], math.nan)
        for c, row in enumerate(self.counts):
            n = int(row.sum())
            if n == 0:
                continue
            k = int(np.searchsorted(np.cumsum(row), max(1, math.ceil(p * n))))
            out[c] = self.bins.value(k)
        return out

    def merge(self, other):
        """Add the statistics of ``other`` (same shape); return self."""
        if other.counts.shape != self.counts.shape:
            raise ValueError('cannot merge histograms of different shapes')
        self._flat += other._flat


#: rows (values) queued by ``push`` before they are added as one block
BLOCK = 256


class ErrorStats:
    """Streaming error statistics for ``ncols`` columns (e.g. joints) in ``nrows`` groups.

    A group is e.g. one lead bin. :meth:`add` takes one signed error row of a group,
    :meth:`add_rows` one row for each of several groups at once, :meth:`add_block` rows of
    any groups; :meth:`push` queues one row in a fixed block of ``BLOCK`` rows that is added
    (vectorised) when full or when the statistics are read (``counts``, ``count``,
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
        idx = (rows[:, None] * self.ncols + np.arange(self.ncols)) * h.nbins + _bin_index(a)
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

    def merge(self, other):
        """Add the statistics of ``other`` (same columns and groups)."""
        _check_same(self, other, 'ncols', 'nrows')
        self.flush()
        other.flush()
        self._counts += other._counts
        self.sum += other.sum
        self.sum_abs += other.sum_abs
        self.sum_sq += other.sum_sq
        np.maximum(self.max_abs, other.max_abs, out=self.max_abs)
        self.hist.merge(other.hist)
        return self

    def to_state(self):
        """Return a JSON-ready state (:meth:`from_state` rebuilds it; merges the same)."""
        self.flush()
        return {'ncols': self.ncols, 'nrows': self.nrows, 'counts': self._counts.tolist(),
                'sum': _floats(self.sum), 'sum_abs': _floats(self.sum_abs),
                'sum_sq': _floats(self.sum_sq), 'max_abs': _floats(self.max_abs),
                'hist': _sparse(self.hist.counts)}

    @classmethod
    def from_state(cls, state):
        """Rebuild from :meth:`to_state`'s output."""
        out = cls(state['ncols'], state['nrows'])
        shape = (out.nrows, out.ncols)
        out._counts[:] = state['counts']
        for key in ('sum', 'sum_abs', 'sum_sq', 'max_abs'):
            getattr(out, key)[:] = _unfloats(state[key], shape)
        out.hist.counts[:] = _dense(state['hist'])
        return out

    def summary(self, row=0):
        """Return a dict of per-column lists (JSON-ready) plus ``count`` for group ``row``."""
        self.flush()
        n = int(self._counts[row])
        if n == 0:
            nan = [math.nan] * self.ncols
            return {'count': 0, 'rmse': nan, 'mean_abs': nan, 'bias': nan, 'median_abs': nan,
                    'p95_abs': nan, 'max_abs': nan}
        sl = slice(row * self.ncols, (row + 1) * self.ncols)
        top = self.max_abs[row]
        med = _at_most(self.hist.quantile(0.5)[sl], top)
        p95 = _at_most(self.hist.quantile(0.95)[sl], top)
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

    def merge(self, other):
        """Add the values of ``other``."""
        self.flush()
        other.flush()
        self._count += other._count
        self.total += other.total
        self.max = max(self.max, other.max)
        self.hist.merge(other.hist)
        return self

    def to_state(self):
        """Return a JSON-ready state (:meth:`from_state` rebuilds it)."""
        self.flush()
        return {'count': self._count, 'total': self.total, 'max': self.max,
                'hist': _sparse(self.hist.counts)}

    @classmethod
    def from_state(cls, state):
        """Rebuild from :meth:`to_state`'s output."""
        out = cls()
        out._count, out.total, out.max = int(state['count']), state['total'], state['max']
        out.hist.counts[:] = _dense(state['hist'])
        return out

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


class LeadStats:
    """The leads compared in each of ``nrows`` lead bins: count, sum, min and max."""

    def __init__(self, nrows):
        self.nrows = nrows
        self.count = np.zeros(nrows, dtype=np.int64)
        self.sum = np.zeros(nrows)
        self.min = np.full(nrows, math.inf)
        self.max = np.full(nrows, -math.inf)

    def add(self, rows, leads):
        """Add ``leads[i]`` to bin ``rows[i]`` (bins may repeat)."""
        rows = np.asarray(rows, dtype=np.intp)
        leads = np.asarray(leads, dtype=float)
        np.add.at(self.count, rows, 1)
        np.add.at(self.sum, rows, leads)
        np.minimum.at(self.min, rows, leads)
        np.maximum.at(self.max, rows, leads)

    def add_one(self, row, lead):
        """Add one lead to bin ``row``."""
        self.count[row] += 1
        self.sum[row] += lead
        if lead < self.min[row]:
            self.min[row] = lead
        if lead > self.max[row]:
            self.max[row] = lead

    def merge(self, other):
        """Add the statistics of ``other`` (same shape); return self."""
        _check_same(self, other, 'nrows')
        self.count += other.count
        self.sum += other.sum
        np.minimum(self.min, other.min, out=self.min)
        np.maximum(self.max, other.max, out=self.max)
        return self

    def to_state(self):
        """Return a JSON-ready state (:meth:`from_state` rebuilds it)."""
        return {'nrows': self.nrows, 'count': self.count.tolist(), 'sum': _floats(self.sum),
                'min': _floats(self.min), 'max': _floats(self.max)}

    @classmethod
    def from_state(cls, state):
        """Rebuild from :meth:`to_state`'s output."""
        out = cls(state['nrows'])
        out.count[:] = state['count']
        for key in ('sum', 'min', 'max'):
            getattr(out, key)[:] = _unfloats(state[key], (out.nrows,))
        return out

    def summary(self, row):
        """Return the summary of group ``row``."""
        n = int(self.count[row])
        if n == 0:
            return {'count': 0, 'mean': math.nan, 'min': math.nan, 'max': math.nan}
        return {'count': n, 'mean': float(self.sum[row] / n), 'min': float(self.min[row]),
                'max': float(self.max[row])}


_RATIO_BINS = _Bins(RATIO_MIN, RATIO_MAX, BINS_PER_DECADE)
_JOINT_BINS = _Bins(HIST_MIN, HIST_MAX, JOINT_BINS_PER_DECADE)


class CalibrationStats:
    """How well predictions' error estimates bound their actual errors, per group (lead bin).

    :meth:`add` takes, for each comparison of a prediction with the recording, the actual
    error (a scalar: the max-norm over coordinates, the norm the estimate bounds) and the
    estimated one (:meth:`push`: one comparison, queued and added in blocks). A comparison
    *judges* the estimate when its estimate is usable (finite, > 0) and its actual error
    exceeds ``floor``: below the floor the recording cannot resolve the error (rounding of
    the prediction and of the recording, or the recording's own accuracy), and the ratio
    would measure the recording, not the estimate. Kept per group: the number of judged
    comparisons (``count``), of those below the floor (``below_floor``) and without a usable
    estimate (``no_estimate``), the number of judged ones whose actual error exceeded the
    estimate (``underestimated``), a histogram of their ``actual / estimated``
    (``RATIO_MIN``..``RATIO_MAX``, resolution as the error histograms) with its exact max,
    and a coarse joint histogram of ``(estimated, actual)`` of every comparison with a usable
    estimate (``JOINT_BINS_PER_DECADE`` bins per decade) for the calibration figure. All of
    it adds up exactly under :meth:`merge` (of statistics with the same floor).
    """

    def __init__(self, nrows, floor=0.0):
        self.nrows = nrows
        self.floor = float(floor)
        if not (self.floor >= 0.0 and math.isfinite(self.floor)):
            raise ValueError(f'calibration floor must be finite and >= 0, got {floor!r}')
        self.count = np.zeros(nrows, dtype=np.int64)
        self.no_estimate = np.zeros(nrows, dtype=np.int64)
        self.below_floor = np.zeros(nrows, dtype=np.int64)
        self.underestimated = np.zeros(nrows, dtype=np.int64)
        self.max_ratio = np.zeros(nrows)
        self.ratio = LogHistogram(nrows, _RATIO_BINS)
        nb = _JOINT_BINS.n + 2
        self.joint = np.zeros((nrows, nb, nb), dtype=np.int64)  # [row, estimated, actual]
        self._queue = np.empty((3, BLOCK))  # rows, actual, estimated of pushed comparisons
        self._queued = 0

    def push(self, row, actual, estimated):
        """Queue one comparison of group ``row`` (added with the next block)."""
        n = self._queued
        q = self._queue
        q[0, n], q[1, n], q[2, n] = row, actual, estimated
        self._queued = n + 1
        if n + 1 == BLOCK:
            self.flush()

    def flush(self):
        """Add the queued comparisons."""
        n = self._queued
        if n:
            self._queued = 0
            q = self._queue[:, :n].copy()
            self.add(q[0].astype(np.intp), q[1], q[2])

    def add(self, rows, actual, estimated):
        """Add comparisons: ``actual[i]`` vs ``estimated[i]`` into group ``rows[i]``."""
        rows = np.atleast_1d(np.asarray(rows, dtype=np.intp))
        actual = np.broadcast_to(np.asarray(actual, dtype=float), rows.shape)
        estimated = np.broadcast_to(np.asarray(estimated, dtype=float), rows.shape)
        ok = np.isfinite(estimated) & (estimated > 0) & np.isfinite(actual)
        if not ok.all():
            np.add.at(self.no_estimate, rows[~ok], 1)
            rows, actual, estimated = rows[ok], actual[ok], estimated[ok]
        if not rows.size:
            return
        nb = _JOINT_BINS.n + 2
        flat = (rows * nb + _JOINT_BINS.index(estimated)) * nb + _JOINT_BINS.index(actual)
        np.add.at(self.joint.reshape(-1), flat, 1)
        judged = actual > self.floor
        if not judged.all():
            np.add.at(self.below_floor, rows[~judged], 1)
            rows, actual, estimated = rows[judged], actual[judged], estimated[judged]
            if not rows.size:
                return
        ratio = actual / estimated
        np.add.at(self.count, rows, 1)
        np.add.at(self.underestimated, rows, (actual > estimated).astype(np.int64))
        np.maximum.at(self.max_ratio, rows, ratio)
        self.ratio.add_at(rows, ratio)

    def merge(self, other):
        """Add the statistics of ``other`` (same shape and floor); return self."""
        _check_same(self, other, 'nrows', 'floor')
        self.flush()
        other.flush()
        for key in ('count', 'no_estimate', 'below_floor', 'underestimated', 'joint'):
            getattr(self, key)[...] += getattr(other, key)
        np.maximum(self.max_ratio, other.max_ratio, out=self.max_ratio)
        self.ratio.merge(other.ratio)
        return self

    def to_state(self):
        """Return a JSON-ready state (:meth:`from_state` rebuilds it)."""
        self.flush()
        return {'nrows': self.nrows, 'floor': self.floor, 'count': self.count.tolist(),
                'no_estimate': self.no_estimate.tolist(),
                'below_floor': self.below_floor.tolist(),
                'underestimated': self.underestimated.tolist(),
                'max_ratio': _floats(self.max_ratio), 'ratio': _sparse(self.ratio.counts),
                'joint': _sparse(self.joint)}

    @classmethod
    def from_state(cls, state):
        """Rebuild from :meth:`to_state`'s output."""
        out = cls(state['nrows'], state.get('floor', 0.0))
        for key in ('count', 'no_estimate', 'underestimated'):
            getattr(out, key)[:] = state[key]
        out.below_floor[:] = state.get('below_floor', 0)
        out.max_ratio[:] = _unfloats(state['max_ratio'], (out.nrows,))
        out.ratio.counts[:] = _dense(state['ratio'])
        out.joint[:] = _dense(state['joint'])
        return out

    def summary(self, row):
        """Return the calibration summary of group ``row``.

        ``count`` (judged comparisons), ``below_floor``, ``no_estimate``, ``floor``, ratio
        ``median`` / ``p95`` / ``max`` (actual over estimated; a quantile is its histogram
        bin's centre, at most the max) and ``fraction_underestimated`` (actual > estimated)
        of the judged comparisons.
        """
        self.flush()
        n = int(self.count[row])
        out = {'count': n, 'below_floor': int(self.below_floor[row]),
               'no_estimate': int(self.no_estimate[row]), 'floor': self.floor}
        if n == 0:
            out.update(ratio_median=math.nan, ratio_p95=math.nan, ratio_max=math.nan,
                       fraction_underestimated=math.nan)
            return out
        top = self.max_ratio[row]
        out.update(ratio_median=float(_at_most(self.ratio.quantile(0.5)[row], top)),
                   ratio_p95=float(_at_most(self.ratio.quantile(0.95)[row], top)),
                   ratio_max=float(top),
                   fraction_underestimated=float(self.underestimated[row] / n))
        return out

    def with_estimate(self):
        """Comparisons with a usable estimate, judged or below the floor (all groups)."""
        self.flush()
        return int(self.count.sum() + self.below_floor.sum())

    def cells(self, row):
        """Occupied cells of the joint histogram: ``(estimated, actual, count)`` arrays.

        Cell values are the geometric bin centres (0 for underflow, inf for overflow).
        """
        self.flush()
        e_idx, a_idx = np.nonzero(self.joint[row])
        value = np.vectorize(_JOINT_BINS.value, otypes=[float])
        if not e_idx.size:
            return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)
        return value(e_idx), value(a_idx), self.joint[row][e_idx, a_idx]


def lead_bin_edges(checkpoints, horizon):
    """Edges of the lead bins centred (in log) on the ``checkpoints`` (the last: ``horizon``).

    Bin ``i`` holds the leads in ``(edges[i], edges[i + 1]]``: ``edges[0] = 0``, the inner
    edges the geometric means of neighbouring checkpoints, ``edges[-1] = horizon``. Every
    lead in ``(0, horizon]`` falls into exactly one bin.
    """
    c = [float(x) for x in checkpoints]
    inner = [math.sqrt(a * b) for a, b in zip(c[:-1], c[1:])]
    return np.array([0.0] + inner + [float(horizon)])


def _merge_work(a, b):
    for kind, keys in b.items():
        acc = a.setdefault(kind, {})
        for key, (total, mx, count) in keys.items():
            t = acc.setdefault(key, [0.0, -math.inf, 0])
            t[0] += total
            t[1] = max(t[1], mx)
            t[2] += count


def merge_counts(a, b):
    """Return the sum of two counter mappings (nested mappings are merged the same way)."""
    out = dict(a)
    for key, val in b.items():
        if isinstance(val, dict):
            out[key] = merge_counts(out.get(key, {}), val)
        else:
            out[key] = out.get(key, 0) + val
    return out


class ReplayStatistics:
    """All statistics of a replay, mergeable exactly across replays of the same layout.

    ``coordinates``: names of the error columns (velocity coordinates); ``checkpoints`` and
    ``horizon`` define the lead bins (:func:`lead_bin_edges`). One-step predictions (lead:
    the sample interval) have statistics of their own; horizon predictions are compared at
    every recorded sample time within the horizon, each comparison in its lead bin.
    Calibration statistics (:class:`CalibrationStats`) of the position (max-norm over the
    coordinates of ``pin.difference``) and velocity errors, per lead bin and for the one
    step, each judging the estimate above its floor (``calibration_floor``: position,
    velocity; :class:`CalibrationStats`). ``counts``: the replay's counters
    (:func:`merge_counts` adds them).
    """

    def __init__(self, coordinates, checkpoints, horizon, calibration_floor=(0.0, 0.0)):
        self.coordinates = list(coordinates)
        self.checkpoints = [float(c) for c in checkpoints]
        self.horizon = float(horizon)
        fq, fv = (float(x) for x in calibration_floor)
        self.calibration_floor = (fq, fv)
        self.edges = lead_bin_edges(self.checkpoints, self.horizon)
        n, nb = len(self.coordinates), len(self.checkpoints)
        self.one_pos, self.one_vel = ErrorStats(n), ErrorStats(n)
        self.one_lead = LeadStats(1)
        self.pos, self.vel = ErrorStats(n, nb), ErrorStats(n, nb)
        self.lead = LeadStats(nb)
        self.one_cal_q, self.one_cal_v = CalibrationStats(1, fq), CalibrationStats(1, fv)
        self.cal_q, self.cal_v = CalibrationStats(nb, fq), CalibrationStats(nb, fv)
        self.time_one, self.time_h = ScalarStats(), ScalarStats()
        self.work = {}
        self.counts = {}

    @property
    def nbins(self):
        """Number of lead bins."""
        return len(self.checkpoints)

    def bins(self, leads):
        """Lead bin of each lead (in ``(0, horizon]``)."""
        return np.searchsorted(self.edges[1:-1], np.asarray(leads, dtype=float), side='left')

    def add_work(self, kind, key, total, mx, count):
        """Accumulate a work counter: its ``total``, ``max`` and number of predictions."""
        t = self.work.setdefault(kind, {}).setdefault(key, [0.0, -math.inf, 0])
        t[0] += total
        if mx > t[1]:
            t[1] = mx
        t[2] += count

    _PARTS = ('one_pos', 'one_vel', 'one_lead', 'pos', 'vel', 'lead', 'one_cal_q',
              'one_cal_v', 'cal_q', 'cal_v', 'time_one', 'time_h')

    def merge(self, other):
        """Add the statistics of ``other`` (same coordinates and lead bins); return self."""
        if (other.coordinates != self.coordinates or other.checkpoints != self.checkpoints
                or other.horizon != self.horizon):
            raise ValueError('cannot merge replay statistics of different coordinates or '
                             f'lead bins: {self.coordinates} {self.checkpoints} vs '
                             f'{other.coordinates} {other.checkpoints}')
        if other.calibration_floor != self.calibration_floor:
            raise ValueError('cannot merge replay statistics of different calibration floors: '
                             f'{self.calibration_floor} vs {other.calibration_floor}')
        for part in self._PARTS:
            getattr(self, part).merge(getattr(other, part))
        _merge_work(self.work, other.work)
        self.counts = merge_counts(self.counts, other.counts)
        return self

    def to_state(self):
        """Return a JSON-ready state (:meth:`from_state` rebuilds what merges the same)."""
        out = {'format': 'dynamic_predictor.replay.statistics/1',
               'coordinates': self.coordinates, 'checkpoints': self.checkpoints,
               'horizon': self.horizon, 'calibration_floor': list(self.calibration_floor),
               'counts': self.counts,
               'work': {k: {n: [t, m if math.isfinite(m) else repr(m), c]
                            for n, (t, m, c) in v.items()} for k, v in self.work.items()}}
        for part in self._PARTS:
            out[part] = getattr(self, part).to_state()
        return out

    @classmethod
    def from_state(cls, state):
        """Rebuild from :meth:`to_state`'s output."""
        out = cls(state['coordinates'], state['checkpoints'], state['horizon'],
                  state.get('calibration_floor', (0.0, 0.0)))
        for part in cls._PARTS:
            setattr(out, part, type(getattr(out, part)).from_state(state[part]))
        out.work = {k: {n: [t, float(m), c] for n, (t, m, c) in v.items()}
                    for k, v in state['work'].items()}
        out.counts = dict(state['counts'])
        return out

    def summary(self, min_bin_samples=1):
        """``one_step``, ``horizon`` (one entry per lead bin), ``solve_time`` and ``work``."""
        one_lead = self.one_lead.summary(0)
        one = {'mean_lead': one_lead['mean'], 'lead': one_lead,
               'position': self.one_pos.summary(), 'velocity': self.one_vel.summary(),
               'calibration': {'position': self.one_cal_q.summary(0),
                               'velocity': self.one_cal_v.summary(0)}}
        horizon = []
        for i, c in enumerate(self.checkpoints):
            lead = self.lead.summary(i)
            horizon.append({
                'checkpoint': c, 'lead_range': [float(self.edges[i]), float(self.edges[i + 1])],
                'count': lead['count'], 'too_few': lead['count'] < min_bin_samples,
                'mean_lead': lead['mean'], 'min_lead': lead['min'], 'max_lead': lead['max'],
                'position': self.pos.summary(i), 'velocity': self.vel.summary(i),
                'calibration': {'position': self.cal_q.summary(i),
                                'velocity': self.cal_v.summary(i)}})
        work = {kind: {k: {'mean': total / count if count else math.nan, 'max': mx,
                           'total': total} for k, (total, mx, count) in keys.items()}
                for kind, keys in self.work.items()}
        return {'one_step': one, 'horizon': horizon,
                'solve_time': {'one_step': self.time_one.summary(),
                               'horizon': self.time_h.summary()},
                'work': work}

    def bin_warnings(self, min_bin_samples):
        """One line per lead bin with fewer than ``min_bin_samples`` comparisons."""
        out = []
        for i, c in enumerate(self.checkpoints):
            n = int(self.lead.count[i])
            if n < min_bin_samples:
                lo, hi = self.edges[i] * 1e3, self.edges[i + 1] * 1e3
                out.append(f'lead bin {c * 1e3:g} ms (leads in ({lo:.3g}, {hi:.3g}] ms): '
                           f'{n} comparisons, fewer than min_bin_samples = {min_bin_samples}'
                           + (' -- no recorded sample at these leads' if n == 0 else ''))
        return out
