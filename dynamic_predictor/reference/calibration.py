# SPDX-License-Identifier: Apache-2.0
"""How well a prediction's error estimate tracks its actual error against a reference.

For a prediction (:class:`dynamic_predictor.predictor.Trajectory`) and reference samples
``(t, q_ref, v_ref)`` (SciPy DOP853 / MuJoCo, :mod:`dynamic_predictor.reference`), the
*actual* error at a sample is the max-norm of ``pinocchio.difference(q_ref, q)`` and the
*estimated* one ``Trajectory.error_at``. Only samples whose actual error exceeds both an
absolute floor (1e-12 by default: below it rounding of the prediction and of the reference
decide) and ``REFERENCE_MARGIN`` times the reference's own uncertainty (for example the gap
between two independent references) are judged: below that the reference cannot tell.

The bounds a calibrated estimate meets (:data:`BOUNDS`): actual/estimated <= 3 for 95 % of
the judged samples and <= 10 for all of them (the estimate is not too small), and
estimated/actual <= 100 at the median (not vacuous).
"""

from dataclasses import dataclass

import numpy as np

__all__ = ['Calibration', 'calibrate', 'BOUNDS', 'ERROR_FLOOR', 'REFERENCE_MARGIN']

ERROR_FLOOR = 1e-12       # rad / m: actual errors below this are rounding, not judged
REFERENCE_MARGIN = 10.0   # judged only where the actual error is this x the reference's
#: (p95 of actual/estimated, max of actual/estimated, median of estimated/actual)
BOUNDS = (3.0, 10.0, 100.0)


@dataclass
class Calibration:
    """Actual against estimated errors of one prediction (see the module docstring)."""

    actual: np.ndarray       # (n,) max-norm position error at the samples
    estimated: np.ndarray    # (n,) the prediction's estimate there
    judged: np.ndarray       # (n,) bool: samples the reference can judge

    @property
    def ratios(self):
        """Actual / estimated at the judged samples."""
        est = np.maximum(self.estimated[self.judged], np.finfo(float).tiny)
        return self.actual[self.judged] / est

    def summary(self):
        """Median, p95 and max of actual/estimated, median of estimated/actual, counts."""
        r = self.ratios
        if not r.size:
            return dict(judged=0, samples=int(self.actual.size), median=np.nan, p95=np.nan,
                        max=np.nan, overestimate_median=np.nan,
                        max_actual=float(np.max(self.actual, initial=0.0)),
                        max_estimated=float(np.max(self.estimated, initial=0.0)))
        return dict(judged=int(r.size), samples=int(self.actual.size),
                    median=float(np.median(r)), p95=float(np.percentile(r, 95)),
                    max=float(r.max()), overestimate_median=float(np.median(1.0 / r)),
                    max_actual=float(self.actual.max()),
                    max_estimated=float(self.estimated.max()))

    def within_bounds(self, bounds=BOUNDS):
        """Return ``(ok, reason)``: whether the judged samples meet ``bounds``."""
        s = self.summary()
        if not s['judged']:
            return True, 'no sample above the floor'
        p95, worst, over = bounds
        if s['p95'] > p95:
            return False, f"actual/estimated p95 {s['p95']:.3g} > {p95}"
        if s['max'] > worst:
            return False, f"actual/estimated max {s['max']:.3g} > {worst}"
        if s['overestimate_median'] > over:
            return False, f"estimated/actual median {s['overestimate_median']:.3g} > {over}"
        return True, 'ok'


def calibrate(model, traj, t, q_ref, reference_gap=None, floor=ERROR_FLOOR):
    """Return the :class:`Calibration` of ``traj`` at the reference samples ``(t, q_ref)``.

    ``reference_gap`` (n,) or scalar: the reference's own uncertainty at the samples (e.g.
    the max-norm difference of two independent references), default 0. Its running maximum
    is used: a reference's error builds up along the trajectory, and two references can
    agree at a sample by chance.
    """
    import pinocchio as pin

    t = np.asarray(t, dtype=float)
    q, _ = traj.at(t)
    est, _ = traj.error_at(t)
    actual = np.array([np.abs(pin.difference(model.pin_model, a, b)).max()
                       for a, b in zip(q_ref, q)])
    gap = np.zeros_like(actual) if reference_gap is None else np.maximum.accumulate(
        np.broadcast_to(np.asarray(reference_gap, dtype=float), actual.shape))
    judged = (actual > floor) & (actual > REFERENCE_MARGIN * gap)
    return Calibration(actual, est, judged)
