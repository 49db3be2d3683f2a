# SPDX-License-Identifier: Apache-2.0
"""What a replay returns: :class:`ReplayResult` and the per-sample :class:`PredictionRecord`."""

from dataclasses import dataclass, field
import math

import numpy as np

from .stats import QUANTILE_RESOLUTION, ReplayStatistics

__all__ = ['PredictionRecord', 'ReplayResult', 'describe_predictor', 'json_ready']


@dataclass
class PredictionRecord:
    """One sample's predictions, as handed to a ``sink``.

    Times are seconds since ``origin_ns`` (the stamp of the bag's first message, integer
    nanoseconds). ``t0``: prediction start; ``log_ns``: log time of the sample; ``one_step``:
    ``(t1, q, v, tau)`` at the next sample (``tau`` the applied joint torque at ``t1`` when the
    predictor provides it, else None); ``horizon``: ``(times, q, v)`` at the recorded sample
    times within the horizon, or None.
    """

    t0: float
    log_ns: int
    one_step: tuple | None
    horizon: tuple | None
    origin_ns: int = 0

    def stamp_ns(self, t):
        """Return the absolute stamp (integer ns) of a replay time ``t``."""
        return self.origin_ns + int(round(t * 1e9))



@dataclass
class ReplayResult:
    """What a replay measured (``to_dict()`` gives the JSON summary body).

    ``usable`` is False when no joint-state sample could be used (``reason`` says why).
    ``complete`` is False when part of the bag was lost to damage (``error`` says why; what
    could be read was replayed). ``counts`` holds the counters (:data:`~.accounting.COUNTERS`),
    ``statistics`` the mergeable statistics (:class:`~.stats.ReplayStatistics`) from which
    ``one_step``, ``horizon`` (one entry per lead bin), ``solve_time`` and ``work`` are
    summarised; ``traces`` the first ``trace_samples`` one-step predictions (for plots).
    """

    robot: str
    method: dict
    predictor: str
    bag: str
    topics: dict
    torque_source: str
    config: dict
    coordinates: list
    statistics: ReplayStatistics = field(repr=False, default=None)
    robot_source: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)
    usable: bool = True
    reason: str = ''
    complete: bool = True
    error: str = ''
    warnings: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    invalid_reasons: dict = field(default_factory=dict)
    invalid_command_reasons: dict = field(default_factory=dict)
    damage_notes: list = field(default_factory=list)
    one_step: dict = field(default_factory=dict)
    horizon: list = field(default_factory=list)
    solve_time: dict = field(default_factory=dict)
    work: dict = field(default_factory=dict)
    time_span: tuple = (math.nan, math.nan)
    time_origin_ns: int | None = None
    wall_time: float = 0.0
    traces: dict = field(default_factory=dict, repr=False)
    failures: list = field(default_factory=list)

    @property
    def samples_per_second(self):
        """Processed joint-state samples per wall-clock second."""
        return self.counts.get('samples', 0) / self.wall_time if self.wall_time > 0 else 0.0

    @property
    def real_time_factor(self):
        """Replayed bag time per wall-clock second (x real time)."""
        span = self.time_span[1] - self.time_span[0]
        return span / self.wall_time if self.wall_time > 0 and span == span else 0.0

    @property
    def calibrated(self):
        """True when the predictions carried error estimates (calibration statistics)."""
        st = self.statistics
        return bool(st is not None and (st.one_cal_q.with_estimate()
                                        or st.cal_q.with_estimate()))

    def to_dict(self, state=True):
        """Return a JSON-ready dict (NaN/inf become None); traces are left out.

        ``state``: include ``statistics_state`` (:meth:`ReplayStatistics.to_state`), from
        which statistics of several replays merge exactly.
        """
        out = {
            'robot': self.robot, 'robot_source': self.robot_source, 'method': self.method,
            'predictor': self.predictor, 'bag': self.bag, 'topics': self.topics,
            'torque_source': self.torque_source, 'inputs': self.inputs, 'config': self.config,
            'coordinates': self.coordinates, 'usable': self.usable, 'reason': self.reason,
            'complete': self.complete, 'error': self.error, 'warnings': self.warnings,
            'counts': self.counts, 'invalid_reasons': self.invalid_reasons,
            'invalid_command_reasons': self.invalid_command_reasons,
            'damage_notes': self.damage_notes, 'one_step': self.one_step,
            'horizon': self.horizon, 'solve_time': self.solve_time, 'work': self.work,
            'time_span': list(self.time_span), 'time_origin_ns': self.time_origin_ns,
            'wall_time': self.wall_time,
            'samples_per_second': self.samples_per_second,
            'real_time_factor': self.real_time_factor,
            'failures': self.failures,
            'statistics_note': (
                'errors at recorded sample times; position error = pin.difference(recorded, '
                'predicted) per velocity coordinate, velocity error = predicted - recorded; '
                'horizon: every recorded sample within the horizon, in the lead bin of its '
                'lead (lead_range); calibration: actual / estimated max-norm error; '
                'median/p95 from a log-spaced histogram, relative resolution '
                f'{QUANTILE_RESOLUTION:.3%}'),
        }
        if state and self.statistics is not None:
            out['statistics_state'] = self.statistics.to_state()
        return json_ready(out)


def json_ready(x):
    """Return ``x`` with numpy values as Python ones and NaN / inf as None (for JSON)."""
    if isinstance(x, dict):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_ready(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    return x


def describe_predictor(pred):
    """Return a readable description of a predictor object (class and configuration)."""
    cls = type(pred)
    name = f'{cls.__module__}.{cls.__qualname__}'
    if cls.__repr__ is not object.__repr__:
        return repr(pred)
    config = getattr(pred, 'config', None)
    return f'{name}({config!r})' if config is not None else name

