# SPDX-License-Identifier: Apache-2.0
"""The replay: stream a bag, predict at recorded samples, compare with the recording.

:func:`replay` is a pure function of the bag and the configuration (files are only read; an
optional ``sink`` receives every prediction, e.g. the output-bag writer of the CLI) and returns
a :class:`ReplayResult`, whose :attr:`~ReplayResult.statistics` merge exactly with those of
other replays (:class:`~.stats.ReplayStatistics`).

What is predicted
-----------------
At a sample ``i`` (time ``t_i``, recorded state ``q_i, v_i``) predictions start from the
recorded state: ONE STEP to the next sample ``t_{i+1}`` (at every ``every``-th sample) and a
HORIZON ``H`` ahead (at every ``horizon_every``-th sample). Offline the future inputs are
known, and they are applied as recorded, zero-order held (``hold: zero``) or linear between
consecutive samples (``hold: first_order``, for plants that followed continuous set points):

* ``torque_source: command`` -- the command topic's messages:

  - ``dynamic_predictor_interfaces/JointCommand`` drives the actuator model
    ``tau = tau_ff + kp (q_des - q) + kd (v_des - v)``; each command is in effect from its
    stamp until the next one;
  - ``trajectory_msgs/JointTrajectory`` is executed as ros2_control's
    joint_trajectory_controller does, by the node's own implementation
    (:mod:`dynamic_predictor.trajectory_command`, ``trajectory:`` its mode and the
    controller's parameters): splines from the recorded state at its receipt (the last
    joint-state sample at or before it; at equal stamps the sample comes first), through the
    points, the last one held; it takes over at its receipt (its stamp on the replay's
    clock). The model's gains are the controller's PD. Piecewise-constant set points (mode
    ``hold``, or a single point already due) enter the zero-order hold of the one-step
    batches; splines are polynomial and their one steps run one at a time;
  - ``std_msgs/Float64MultiArray`` (ros2_control's forward effort controllers,
    ``/<controller>/commands``): joint torques in the controller's joint order
    (``command_joints``, or the ``joints`` of the controller in the ``controllers``
    parameters YAML), stamped with the log time (the message has no header);

  before the first command the actuator applies nothing.
* ``torque_source: effort`` -- the recorded ``JointState.effort`` of sample ``k`` is applied
  over ``[t_k, t_{k+1})`` (a :class:`~dynamic_predictor.inputs.TorqueSchedule`); no actuator.
* ``torque_source: zero`` -- no input (springs and dampers of the model still act).

Floating base: the base pose and twist at each joint-state time come from
``nav_msgs/Odometry`` (twist in the child, base, frame: REP 105) or from ``/tf``
(``tf2_msgs/TFMessage``, the transform ``tf_frames.parent`` -> ``tf_frames.child``, default
``odom`` -> the model's root link). A ``/tf`` pose carries no twist: it is derived from
consecutive transforms ``T_{k-1}, T_k, T_{k+1}`` (steps ``h1 = t_k - t_{k-1}``, ``h2 =
t_{k+1} - t_k``) as the derivative at ``t_k`` of ``log6(T_k^-1 T(t))`` (whose derivative at
``t_k`` is exactly the body twist) by the second-order central difference on uneven steps::

    V_k = (h1^2 log6(T_k^-1 T_{k+1}) - h2^2 log6(T_k^-1 T_{k-1})) / (h1 h2 (h1 + h2))

-- linear and angular velocity of the base in the base frame, REP 105 odometry's convention
and Pinocchio's free-flyer velocity; error O(h^2). The first and last transforms have no
twist (samples there are unsynced). Between base samples, poses are interpolated (lerp and
slerp) and twists linearly, over gaps up to ``odom_max_gap``.

Comparisons
-----------
Errors are compared at recorded sample times only. The one step at ``t_{i+1}``; a horizon
prediction at EVERY recorded sample time within ``(t_i, t_i + H]`` (dense output,
``Trajectory.at``), each comparison in the lead bin of its lead ``t_k - t_i``: the bins are
centred (in log) on the ``checkpoints`` (the last one ``H``) and together cover ``(0, H]``
(:func:`~.stats.lead_bin_edges`), so every comparison counts and a bin is empty only when no
recorded sample lies at its leads -- then, and when it holds fewer than ``min_bin_samples``
comparisons, a warning says so. The position error is ``pin.difference(q_recorded,
q_predicted)`` (nv; for a floating base the first six entries are the base displacement in
the recorded base frame), the velocity error ``v_pred - v_rec``. Samples within ``H`` of the
end of the bag get no horizon prediction. When ``H`` equals the sample interval the one-step
prediction is also the horizon prediction (it is not solved twice).

Error estimates: a prediction that carries one (``Trajectory.error_at(times)``, a step
result's or ``StepBatch``'s ``error_q`` / ``error_v``: estimated max-norm errors of q and v)
enters calibration statistics beside its actual error (the same max-norms): per lead bin the
ratio actual / estimated (median, p95, max) and the fraction of comparisons whose actual
error exceeded the estimate, of the comparisons whose actual error is above
``calibration_floor`` (position, velocity); those at or below it are counted
(``below_floor``) but do not judge the estimate -- there the recording cannot resolve the
error (rounding, a simulation's own accuracy, a sensor's resolution), and a ratio would
measure the recording. The estimates enter at one place: :func:`horizon_estimate` and
:func:`step_estimate`.

The applied torque reported at ``t_{i+1}`` (``PredictionRecord.one_step``, the output bag's
effort) is that of the input in effect at ``t_{i+1}`` (a command stamped there counts).

Defective bags
--------------
Messages (of every replayed topic) are put back in stamp order within a window of
``reorder_window`` joint-state samples (a message logged up to that many samples late
takes its place); a joint state later than that is dropped and counted (``out_of_order``),
a command still applied from the time it was read (``late_commands``); a duplicate stamp is
dropped (``duplicate_samples``). A sample followed by a gap longer than ``max(H, 10 x`` the
median of the recent sample intervals``)`` gets no prediction across it (``gaps``). What the
bag reader skipped (messages that did not decode, damaged chunks; :class:`~.bagio.BagSource`)
is counted too. Every counter that is not zero is a warning, in ``summary.json`` and on the
console; a bag without any usable sample gives ``usable = False`` and a ``reason``.

One-step predictions
--------------------
With a predictor that has ``predict_steps`` (:class:`~dynamic_predictor.predictor.
Predictor`) the one steps of up to ``STEP_BATCH`` samples are predicted in one call (one call
into C++), in sample order; their errors are taken when the batch returns. Otherwise
``predict_step`` (one compiled step, no Trajectory) or ``predict`` + ``Trajectory.at``. The
numbers are the same (``test/test_replay_one_step.py``); the work counters are those the
predictor reports per row; a one step's solve time is then its row's share of the batch.
With ``overlap`` (the default) a batch is computed in a worker thread while the next samples
are read and decoded (the compiled stepper releases the GIL); every other prediction waits
for it, so the predictor sees the same calls in the same order and the results are the same
bit for bit. ``hold: first_order`` inputs are polynomial, not piecewise constant: their one
steps go through ``predict_step`` one at a time.

Memory
------
Only a window of samples covering ``H`` (plus one sample), the reorder window and the
commands in effect inside it are kept, plus the rows of at most two batches of one steps (one
queued, one in flight); statistics are streaming accumulators (:mod:`.stats`, added in fixed
blocks); the plot traces are a fixed-size buffer (``trace_samples``).
"""

from bisect import bisect_right
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
import heapq
import math
import re
import time

import numpy as np
import pinocchio as pin

from dynamic_predictor.inputs import (CommandSchedule, CommandSpline, PiecewisePolynomial,
                                      TorqueSchedule)
from dynamic_predictor.msgs.codecs import FastOdometry, FastTransformStamped
from dynamic_predictor.msgs.conversions import (
    base_state_from_arrays, ConfigurationMap, InvalidInput, joint_command_to_arrays,
    JointStateMatcher, odometry_to_base_state)

from .bagio import JOINT_COMMAND, BagSource
from .config import ReplayConfig, make_predictor
from .robot import read_controller_joints, resolve_robot, RobotChoice, RobotNotFound
from .stats import QUANTILE_RESOLUTION, ReplayStatistics

__all__ = ['replay', 'ReplayResult', 'ReplayInputError', 'PredictionRecord',
           'horizon_estimate', 'step_estimate']

JOINT_STATE = 'sensor_msgs/msg/JointState'
JOINT_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
ODOMETRY = 'nav_msgs/msg/Odometry'
FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
COMMAND_TYPES = (JOINT_TRAJECTORY, JOINT_COMMAND, FLOAT64_ARRAY)
_EPS_T = 1e-9  # s; stamps are integer nanoseconds, so 1 ns decides "same time"
#: one-step predictions per predict_steps call (rows wait at most this many samples). With
#: ``overlap`` a batch is computed while the next one is read: a longer batch spreads the two
#: hand-overs of the GIL per batch (up to the 5 ms switch interval each) over more rows;
#: solo12 bag, every sample: 4.8x real time with 128, 6.0x with 256, 5.8x with 512 (2 s bag:
#: 1024 leaves two batches, 4.2x).
STEP_BATCH = 256
#: a sample interval longer than this many times the median of the recent ones (and than the
#: horizon) is a gap: no prediction across it
GAP_FACTOR = 10.0
#: recent sample intervals whose median defines a gap
_GAP_HISTORY = 15
#: failures kept as text (the counters count all of them)
MAX_FAILURES = 20


class ReplayInputError(ValueError):
    """The bag cannot be replayed with this configuration (missing topics, joints, ...)."""


class _Unrepresentable(Exception):
    """Inputs of one prediction that no input object describes (the prediction is skipped)."""


# ------------------------------------------------------------------ error estimates
# The one place where a prediction's error estimate enters the replay: the calibration
# statistics compare it with the actual error. A prediction without one (no ``error_at``,
# no ``error_q`` / ``error_v``) is counted as a comparison without estimate.
def horizon_estimate(traj, times):
    """Return a Trajectory's estimated errors at ``times``, or None without an estimate.

    ``(eq, ev)`` arrays (len(times)): the estimated max-norm errors of q and v
    (``Trajectory.error_at``).
    """
    error_at = getattr(traj, 'error_at', None)
    if error_at is None:
        return None
    eq, ev = error_at(times)
    n = len(times)
    return (np.broadcast_to(np.asarray(eq, dtype=float), (n,)),
            np.broadcast_to(np.asarray(ev, dtype=float), (n,)))


def step_estimate(result, row=None):
    """Return ``(eq, ev)`` of a one-step result (``row`` of a ``StepBatch``), or None."""
    eq, ev = getattr(result, 'error_q', None), getattr(result, 'error_v', None)
    if eq is None or ev is None:
        return None
    if row is not None:
        eq, ev = eq[row], ev[row]
    return float(eq), float(ev)


# ------------------------------------------------------------------ records and results
@dataclass
class _Sample:
    t: float
    q: np.ndarray
    v: np.ndarray
    effort: np.ndarray | None
    index: int
    log_ns: int = 0
    effort_full: np.ndarray | None = None  # the effort as an nv vector, when needed
    gap_after: bool = False  # a gap to the next sample (no prediction across it)


class _Pending:
    """A sample's predictions in progress (the one step may wait for its batch)."""

    __slots__ = ('head', 'nxt', 'dt', 'full_horizon', 'targets', 'same', 'horizon', 'inputs',
                 'one', 'hz', 'step')

    def __init__(self, head, nxt, dt, full_horizon, targets, same, one, hz):
        self.head, self.nxt, self.dt = head, nxt, dt
        self.full_horizon, self.targets, self.same = full_horizon, targets, same
        self.one, self.hz = one, hz
        self.horizon = None
        self.inputs = None
        self.step = True  # a one step to predict (False: a horizon alone)


class _Deferred:
    """A horizon prediction submitted to the worker thread (resolved in sample order)."""

    __slots__ = ('future', 't0')

    def __init__(self, future, t0):
        self.future, self.t0 = future, t0


class _StepBatchJob:
    """One ``predict_steps`` call: run on ``worker`` (a one-thread executor) or at once.

    The predictor is called from one thread at a time: the replay waits for the job
    (:meth:`wait`) before any other prediction, so the calls happen in the same order with or
    without the worker thread, and the results are the same.
    """

    def __init__(self, rows, predict_steps, args, kwargs, worker):
        self.rows = rows
        if predict_steps is None:  # (rows without a one step: nothing to compute)
            self._future, self._value = None, None
            self.empty = True
            return
        self.empty = False
        if worker is None:
            self._future = None
            self._value = self._run(predict_steps, args, kwargs)
        else:
            self._future = worker.submit(self._run, predict_steps, args, kwargs)

    @staticmethod
    def _run(predict_steps, args, kwargs):
        try:
            return predict_steps(*args, **kwargs)
        except Exception:  # e.g. one bad row: every row on its own (failures counted there)
            return None

    def wait(self):
        if self._future is not None:
            self._value = self._future.result()
            self._future = None

    def result(self):
        self.wait()
        return self._value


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


#: counters of a replay, in the order they are reported
COUNTERS = (
    'messages', 'joint_states', 'samples', 'nan_samples', 'invalid_samples', 'out_of_order',
    'duplicate_samples', 'reordered', 'unsynced_samples', 'gaps', 'commands',
    'invalid_commands', 'late_commands', 'out_of_order_commands', 'commands_before_state',
    'unrepresentable_inputs', 'odometry', 'tf_base_poses',
    'tf_without_base', 'late_base_poses', 'predictions_one_step', 'predictions_horizon',
    'failed_one_step', 'failed_horizon', 'horizon_skipped_at_end', 'hold_fallbacks',
    'undecodable_messages', 'unknown_channel_messages', 'damaged_chunks', 'resyncs',
    'skipped_bytes')
#: counters that describe a defect of the bag or the replay (a warning when not zero)
WARN_COUNTERS = (
    'nan_samples', 'invalid_samples', 'out_of_order', 'duplicate_samples', 'reordered',
    'unsynced_samples', 'gaps', 'invalid_commands', 'late_commands', 'out_of_order_commands',
    'commands_before_state', 'unrepresentable_inputs', 'late_base_poses', 'failed_one_step',
    'failed_horizon', 'hold_fallbacks', 'undecodable_messages', 'unknown_channel_messages',
    'damaged_chunks', 'resyncs')


@dataclass
class ReplayResult:
    """What a replay measured (``to_dict()`` gives the JSON summary body).

    ``usable`` is False when no joint-state sample could be used (``reason`` says why).
    ``complete`` is False when part of the bag was lost to damage (``error`` says why; what
    could be read was replayed). ``counts`` holds the counters (:data:`COUNTERS`),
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
        return _json_ready(out)


def _json_ready(x):
    if isinstance(x, dict):
        return {str(k): _json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_ready(v) for v in x]
    if isinstance(x, np.ndarray):
        return _json_ready(x.tolist())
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


def _stamp_ns(stamp, log_ns, time_source):
    """Integer nanoseconds of a header stamp (0 or ``time_source: log``: the log time)."""
    if time_source == 'header' and (stamp.sec or stamp.nanosec):
        return stamp.sec * 1_000_000_000 + stamp.nanosec
    return int(log_ns)


# ------------------------------------------------------------------ intake
class _Reorder:
    """Messages in stamp order within a window of ``window`` joint-state samples.

    :meth:`push` takes ``(t, kind, payload)``; :meth:`ready` yields the events that can no
    longer be overtaken: the earliest while more than ``window`` joint states are held (or
    more than ``cap`` events, for streams without joint states), all of them at the end.
    At equal stamps joint states come first, then the rest in the order of arrival. An event
    earlier than the last one released is *late* (:meth:`push` returns ``'late'`` and keeps
    it out); one earlier than an event that arrived before it but still in time is
    *reordered* (returns ``'reordered'``).
    """

    def __init__(self, window):
        self.window = window
        self.cap = max(64, 64 * window)
        self.heap = []
        self.seq = 0
        self.n_js = 0
        self.released = -math.inf
        self.newest = -math.inf

    def push(self, t, kind, payload):
        if t < self.released - _EPS_T:
            return 'late'
        status = 'reordered' if t < self.newest - _EPS_T else 'ok'
        if t > self.newest:
            self.newest = t
        self.seq += 1
        # (equal stamps: joint states first -- the state a command received then starts from)
        heapq.heappush(self.heap, (t, kind != 'js', self.seq, kind, payload))
        if kind == 'js':
            self.n_js += 1
        return status

    def ready(self, final=False):
        heap = self.heap
        while heap and (final or self.n_js > self.window or len(heap) > self.cap):
            t, _, _, kind, payload = heapq.heappop(heap)
            if kind == 'js':
                self.n_js -= 1
            self.released = t
            yield t, kind, payload


class _Odometry:
    """Buffer of base states; interpolates (lerp, slerp) to joint-state times."""

    def __init__(self, max_gap):
        self.buf = deque()
        self.max_gap = max_gap

    def add(self, t, qb, vb):
        """Add a base state; False if it is not later than the last one (not added)."""
        if self.buf and t <= self.buf[-1][0]:
            if t == self.buf[-1][0]:
                self.buf[-1] = (t, qb, vb)
                return True
            return False
        self.buf.append((t, qb, vb))
        return True

    def lookup(self, t):
        """Return ``(qb, vb)`` at t, ``'wait'`` or ``'miss'``."""
        buf = self.buf
        while len(buf) >= 2 and buf[1][0] <= t:
            buf.popleft()
        if not buf or buf[0][0] > t + _EPS_T:
            return 'miss' if buf else 'wait'
        t0, q0, v0 = buf[0]
        if abs(t0 - t) <= _EPS_T:
            return q0, v0
        if len(buf) < 2:
            return 'wait'
        t1, q1, v1 = buf[1]
        if t1 - t0 > self.max_gap:
            return 'miss'
        s = (t - t0) / (t1 - t0)
        qb = np.empty(7)
        qb[:3] = (1 - s) * q0[:3] + s * q1[:3]
        a, b = pin.Quaternion(q0[3:7]), pin.Quaternion(q1[3:7])
        qb[3:7] = a.slerp(s, b).coeffs()
        return qb, (1 - s) * v0 + s * v1


def tf_twist(t0, T0, t1, T1, t2, T2):
    """Return the body twist at ``t1`` of the poses ``T0, T1, T2`` at ``t0 < t1 < t2``.

    Poses ``pin.SE3``; the twist (6: linear, angular; base frame) is the second-order
    central difference of ``log6(T1^-1 T(t))`` (module docstring).
    """
    h1, h2 = t1 - t0, t2 - t1
    inv = T1.inverse()
    fwd = pin.log6(inv * T2).vector
    bwd = pin.log6(inv * T0).vector
    return (h1 * h1 * fwd - h2 * h2 * bwd) / (h1 * h2 * (h1 + h2))


class _TfBase:
    """Base states from /tf poses: each pose gets its twist when the next pose arrives."""

    def __init__(self):
        self.last = deque(maxlen=3)

    def add(self, t, pose):
        """Add a pose ``[x, y, z, qx, qy, qz, qw]``; return the previous one with its twist.

        ``(t, qb, vb)`` once the previous pose has a twist (a pose after it), else None.
        """
        quat = np.asarray(pose[3:7], dtype=float)
        norm = float(np.linalg.norm(quat))
        if not (np.all(np.isfinite(pose)) and abs(norm - 1.0) < 1e-3):
            raise InvalidInput('tf: non-finite pose or unnormalised rotation')
        qb = np.concatenate([np.asarray(pose[:3], dtype=float), quat / norm])
        if self.last and t <= self.last[-1][0] + _EPS_T:
            return None  # (not later than the previous pose: ignored)
        self.last.append((t, qb, pin.XYZQUATToSE3(qb)))
        if len(self.last) < 3:
            return None
        (t0, _, T0), (t1, q1, T1), (t2, _, T2) = self.last
        return t1, q1, tf_twist(t0, T0, t1, T1, t2, T2)


def _linear(times, values, after):
    """Return the first-order hold through ``(times, values)`` and then ``after``.

    A piecewise-linear signal; ``after``: ``(t, value)``, or None: the last value held.
    """
    T = [float(x) for x in times]
    V = [np.asarray(v, dtype=float) for v in values]
    if after is not None and after[0] > T[-1] + _EPS_T:
        T.append(float(after[0]))
        V.append(np.asarray(after[1], dtype=float))
    keep_t, keep_v = [T[0]], [V[0]]
    for t, v in zip(T[1:], V[1:]):  # (equal times: the later value is the one in effect)
        if t <= keep_t[-1] + _EPS_T:
            keep_v[-1] = v
        else:
            keep_t.append(t)
            keep_v.append(v)
    if len(keep_t) == 1:
        return PiecewisePolynomial.constant(keep_v[0], keep_t[0])
    breaks = np.array(keep_t)
    vals = np.array(keep_v)
    slopes = np.diff(vals, axis=0) / np.diff(breaks)[:, None]
    return PiecewisePolynomial(breaks, np.stack([vals[:-1], slopes], axis=1))


def _constant_pieces(spline):
    """Return True when every set point of a CommandSpline is piecewise constant."""
    return all(pp is None or pp.degree == 0 for pp in spline.signals())


def _held_entries(tc, origin_ns, t, n):
    """Return the pieces of a piecewise-constant TrajectoryCommand from ``t`` on.

    Command entries ``(time, (q_des, v_des, tau_ff, kp, kd))`` on the replay's axis (seconds
    since ``origin_ns``): the piece in effect at ``t``, then one entry per later break.
    """
    cmd = tc.command
    pps = cmd.signals()
    offset = (tc.start_ns - origin_ns) * 1e-9
    breaks = pps[0].breaks
    if not all(pp is None or pp.breaks is breaks or np.array_equal(pp.breaks, breaks)
               for pp in pps[1:]):  # (the pieces of all set points at the union of breaks)
        breaks = np.unique(np.concatenate([pp.breaks for pp in pps if pp is not None]))
    edges = breaks.tolist()
    zero = np.zeros(n)
    local = t - offset
    first = bisect_right(edges, local) - 1
    out = []
    for i in range(first, len(edges)):
        if i == first:
            x, when = local, t
        else:
            x = edges[i]
            if x <= local + _EPS_T:
                continue
            when = x + offset
        vals = []
        for pp in pps:
            if pp is None:
                vals.append(zero)
            elif pp.breaks is breaks:
                vals.append(pp.outside[0] if i < 0 else pp.outside[1]
                            if i >= len(edges) - 1 else pp.coeffs[i, 0])
            else:
                vals.append(pp(x))
        out.append((when, (vals[0], vals[1], vals[2], cmd.kp, cmd.kd)))
    return out


class _SplineInputs:
    """Inputs over a prediction that include a spline.

    ``parts``: the entries ``(t, spec)`` in effect, in time order (a spec is a command tuple
    or a CommandSpline).
    """

    __slots__ = ('parts',)

    def __init__(self, parts):
        self.parts = parts


def _splice(parts):
    """One CommandSpline of command parts ``(t_from, spec)``, each in effect until the next.

    A constant part is one constant piece; a spline part its pieces from ``t_from`` on
    (Taylor coefficients at each piece's start: exact for polynomials). Returns None when
    the parts' gains differ (a CommandSpline has fixed gains).
    """
    gains = [(p[1].kp, p[1].kd) if isinstance(p[1], CommandSpline) else (p[1][3], p[1][4])
             for p in parts]
    if any(not (np.array_equal(g[0], gains[0][0]) and np.array_equal(g[1], gains[0][1]))
           for g in gains):
        return None
    degree = max((pp.degree for _, spec in parts if isinstance(spec, CommandSpline)
                  for pp in spec.signals() if pp is not None), default=0)
    n = len(np.atleast_1d(gains[0][0]))
    signals = []
    for i in range(3):
        breaks, coeffs = [], []
        for k, (a, spec) in enumerate(parts):
            b = parts[k + 1][0] if k + 1 < len(parts) else math.inf
            if b <= a + _EPS_T:
                continue
            if isinstance(spec, CommandSpline):
                pp = spec.signals()[i]
                if pp is None:
                    pts = [a]
                else:
                    pts = [a] + [x for x in pp.breaks if a + _EPS_T < x < b - _EPS_T]
                for x in pts:
                    breaks.append(x)
                    coeffs.append(np.zeros((degree + 1, n)) if pp is None
                                  else pp.taylor(x, degree))
            else:
                breaks.append(a)
                c = np.zeros((degree + 1, n))
                c[0] = spec[i]
                coeffs.append(c)
        last = parts[-1][1]
        end = breaks[-1] + 1.0
        if isinstance(last, CommandSpline) and last.signals()[i] is not None:
            end = max(end, float(last.signals()[i].breaks[-1]))
        breaks.append(end)
        signals.append(PiecewisePolynomial(np.array(breaks), np.array(coeffs)))
    return CommandSpline(signals[0], signals[1], signals[2], gains[0][0], gains[0][1])


# ------------------------------------------------------------------ the replay
class _Replayer:
    def __init__(self, source, config, predictor, sink, progress, robot_choice=None):
        self.source = source
        self.cfg = config
        self.pred = predictor
        self.model = predictor.model
        self.sink = sink
        self.progress = progress
        self.robot_choice = robot_choice or RobotChoice('predictor', self.model.name,
                                                        f'robot {self.model.name} (the '
                                                        'predictor\'s model)')
        m = self.model
        self.joints = list(m.joint_names)
        self.nj = len(self.joints)
        self.act_v = np.array([j.idx_v for j in m.joints], dtype=int)
        self.nv = m.nv
        coords = [''] * m.nv
        if m.floating_base:
            coords[:6] = ['base_x', 'base_y', 'base_z', 'base_rx', 'base_ry', 'base_rz']
        for j in m.joints:
            coords[j.idx_v] = j.name
        self.coords = coords
        self.cps = list(config.checkpoints)
        floor = config.calibration_floor
        self.st = ReplayStatistics(coords, self.cps, config.horizon,
                                   (floor['position'], floor['velocity']))
        self.counts = dict.fromkeys(COUNTERS, 0)
        self.invalid_reasons = {}
        self.failures = []
        self.window = deque()
        self.pending = deque()
        self.commands = deque()
        self.command_serial = 0
        self.command_kind = None      # 'actuator' | 'effort' (Float64MultiArray)
        self.command_msgtype = None
        self.invalid_command_reasons = {}
        self.last_state = None        # (t, q, v, effort) of the last joint state, joint order
        self.command_index = None     # Float64MultiArray data -> velocity coordinates
        self.schedule_cache = {}  # (first, last serial, snap time, after) -> schedule
        self.last_command_t = -math.inf
        self.odom = _Odometry(config.odom_max_gap) if m.floating_base else None
        self.base_kind = None         # 'odom' | 'tf': the base-pose source in use
        self.tf_base = _TfBase()
        self.tf_child = None
        self.last_t = -math.inf
        self.first_t = None
        self.origin_ns = None
        self.intervals = deque(maxlen=_GAP_HISTORY)
        self.names_checked = None
        self.matcher = JointStateMatcher(self.joints)
        self.cmap = ConfigurationMap(m)
        self.reorder = _Reorder(config.reorder_window)
        self.euclidean = m.nq == m.nv  # pin.difference is a subtraction
        n = int(config.trace_samples)
        self.trace = {'t': np.empty(n), 'q_rec': np.empty((n, self.nj)),
                      'q_pred': np.empty((n, self.nj)), 'v_rec': np.empty((n, self.nj)),
                      'v_pred': np.empty((n, self.nj)), 't_h': np.empty(n),
                      'qh_rec': np.empty((n, self.nj)), 'qh_pred': np.empty((n, self.nj))}
        self.n_trace = 0
        self.n_trace_h = 0
        self.kp = np.asarray(m.kp, dtype=float)[self.act_v]
        self.kd = np.asarray(m.kd, dtype=float)[self.act_v]
        self._predict_step = getattr(predictor, 'predict_step', None)
        # one steps in batches (a Predictor's predict_steps); rows wait in step_queue. A
        # first-order hold is polynomial: predict_steps would take every row on its own
        self._predict_steps = (getattr(predictor, 'predict_steps', None)
                               if config.hold == 'zero' else None)
        self.step_queue = []
        self.step_queue_kind = None
        # a computed-or-computing batch whose rows are finished when the next one is submitted
        # (or at the end); with a worker thread it runs while the next samples are read
        self.in_flight = None
        self.last_job = None  # the horizon last submitted to the worker
        self.worker = None
        self.zero_command = tuple(np.zeros(self.nj) for _ in range(5))

    # ------------------------------------------------------------------ message intake
    def _seconds(self, ns):
        """Seconds since the replay's time origin (the first message's stamp).

        Stamps are subtracted as integers: float seconds since 1970 resolve only ~0.2 us.
        """
        if self.origin_ns is None:
            self.origin_ns = ns
        return (ns - self.origin_ns) * 1e-9

    def intake(self, kind, msgtype, msg, log_ns):
        """Stamp a message and put it into the reorder window; dispatch what is ready."""
        ts = self.cfg.time_source
        if kind == 'tf':
            tr = self._base_transform(msg)
            if tr is None:
                self.counts['tf_without_base'] += 1
                return
            ns = _stamp_ns(tr.header.stamp, log_ns, ts)
            payload = (tr, log_ns)
        elif kind == 'cmd' and msgtype == FLOAT64_ARRAY:
            ns = int(log_ns)  # (no header)
            payload = (msg, msgtype, log_ns)
        else:
            ns = _stamp_ns(msg.header.stamp, log_ns, ts)
            payload = (msg, msgtype, log_ns)
        t = self._seconds(ns)
        status = self.reorder.push(t, kind, payload)
        if status == 'late':
            self._late(t, kind, payload)
        elif status == 'reordered':
            self.counts['reordered'] += 1
        for item in self.reorder.ready():
            self._dispatch(*item)

    def flush_intake(self):
        for item in self.reorder.ready(final=True):
            self._dispatch(*item)

    def _late(self, t, kind, payload):
        if kind == 'js':
            self.counts['joint_states'] += 1
            self.counts['out_of_order'] += 1
        elif kind == 'cmd':
            self.counts['late_commands'] += 1
            self._dispatch(t, kind, payload)  # (in effect from now on)
        else:
            self.counts['late_base_poses'] += 1

    def _dispatch(self, t, kind, payload):
        limit = self.cfg.max_samples
        if limit is not None and self.counts['samples'] >= limit:
            return  # (released after the last sample replayed: no prediction needs it)
        if kind == 'js':
            self.on_joint_state(t, *payload)
        elif kind == 'cmd':
            self.on_command(t, *payload)
        elif kind == 'odom':
            self.on_odometry(t, payload[0])
        else:
            self.on_tf(t, payload[0])

    def _invalid(self, reason):
        self.counts['invalid_samples'] += 1
        self.invalid_reasons[reason] = self.invalid_reasons.get(reason, 0) + 1

    def on_joint_state(self, t, msg, msgtype, log_ns):
        c = self.counts
        c['joint_states'] += 1
        if self.names_checked != msg.name:  # (a list, as names_checked; else checked anew)
            missing = [j for j in self.joints if j not in set(msg.name)]
            if missing and c['samples']:
                # after good samples: a damaged message (bags without CRCs) or a foreign
                # publisher -- unusable, counted, not fatal
                self._invalid('joints missing')
                if len(self.failures) < MAX_FAILURES:
                    self.failures.append({'kind': 'joint_state', 't0': None,
                                          'message': f'joints missing: {missing}'})
                return
            if missing:
                raise ReplayInputError(
                    f'joint names of {self.cfg.topics["joint_states"]} do not match the model '
                    f'{self.model.name!r} ({self.robot_choice.note}): missing {missing}; the '
                    f'message has {list(msg.name)}')
            self.names_checked = list(msg.name)
        try:
            qj, vj, eff = self.matcher(msg.name, msg.position, msg.velocity, msg.effort)
        except InvalidInput as err:
            text = str(err)
            if 'non-finite' in text:
                c['nan_samples'] += 1
            else:
                self._invalid(text.split(':')[-1].strip() if ':' in text else text)
            return
        if vj is None:
            self._invalid('no velocities (JointState.velocity empty)')
            return
        if self.cfg.torque_source == 'effort' and eff is None:
            self._invalid('no efforts (JointState.effort empty; torque_source: effort)')
            return
        if t <= self.last_t + _EPS_T:
            c['duplicate_samples' if t >= self.last_t - _EPS_T else 'out_of_order'] += 1
            return
        self.last_t = t
        self.last_state = (t, qj, vj, eff)
        self.pending.append((t, qj, vj, eff, log_ns))
        self._resolve()

    def on_odometry(self, t, msg):
        if self.base_kind is None:
            self.base_kind = 'odom'
        elif self.base_kind != 'odom':
            return
        self.counts['odometry'] += 1
        try:
            if isinstance(msg, FastOdometry):  # the fields straight from the message bytes
                qb, vb = base_state_from_arrays(*msg.pose_twist())
            else:
                qb, vb = odometry_to_base_state(msg.pose.pose.position,
                                                msg.pose.pose.orientation,
                                                msg.twist.twist.linear, msg.twist.twist.angular)
        except InvalidInput:
            return
        if not self.odom.add(t, qb, vb):
            self.counts['late_base_poses'] += 1
        self._resolve()

    def _base_transform(self, msg):
        """Return the transform of the base (``tf_frames``) in a TFMessage, or None."""
        parent = self.cfg.tf_frames['parent']
        child = self.tf_child
        for tr in msg.transforms:
            p, c = tr.header.frame_id.lstrip('/'), tr.child_frame_id.lstrip('/')
            if p == parent and c == child:
                return tr
        return None

    def on_tf(self, t, tr):
        if self.base_kind is None:
            self.base_kind = 'tf'
        elif self.base_kind != 'tf':
            return
        self.counts['tf_base_poses'] += 1
        if isinstance(tr, FastTransformStamped):
            pose = tr.pose()
        else:
            r, q = tr.transform.translation, tr.transform.rotation
            pose = np.array([r.x, r.y, r.z, q.x, q.y, q.z, q.w], dtype=float)
        try:
            out = self.tf_base.add(t, pose)
        except InvalidInput:
            return
        if out is not None:
            if not self.odom.add(*out):
                self.counts['late_base_poses'] += 1
            self._resolve()

    def _effort_command_joints(self):
        """Velocity coordinates of the data of Float64MultiArray commands, in their order."""
        cfg = self.cfg
        topic = cfg.topics['command']
        joints = cfg.command_joints
        if joints == 'model':
            joints = list(self.joints)
        elif joints is None and cfg.controllers is not None:
            controller = topic.strip('/').split('/')[-2] if topic.count('/') >= 2 else ''
            try:
                joints, interface = read_controller_joints(cfg.controllers, controller)
            except (OSError, ValueError) as err:
                raise ReplayInputError(f'{topic}: {err}') from None
            if interface not in (None, 'effort'):
                raise ReplayInputError(
                    f'{topic}: controller {controller!r} commands the {interface} interface; '
                    'the replay applies Float64MultiArray commands as efforts only')
        elif joints is None:
            raise ReplayInputError(
                f'{topic} carries std_msgs/Float64MultiArray commands, which name no joints: '
                'give their order with --command-joints j1,j2,... (command_joints:, or '
                "'model' for the model's order) or --controllers <ros2_control parameters "
                'YAML>')
        unknown = [j for j in joints if j not in self.joints]
        if unknown:
            raise ReplayInputError(f'{topic}: command joints {unknown} are not in the model '
                                   f'{self.model.name!r} (its joints: {self.joints})')
        if len(set(joints)) != len(joints):
            raise ReplayInputError(f'{topic}: command joints repeat: {joints}')
        order = {n: i for i, n in enumerate(self.joints)}
        return self.act_v[[order[j] for j in joints]]

    def on_command(self, t, msg, msgtype, log_ns):
        if msgtype == JOINT_TRAJECTORY:
            self.on_trajectory(t, msg, log_ns)
            return
        if msgtype == FLOAT64_ARRAY:
            if self.command_index is None:
                self.command_index = self._effort_command_joints()
            self.command_kind = 'effort'
            data = np.asarray(msg.data, dtype=float)
            if data.size != self.command_index.size or not np.all(np.isfinite(data)):
                self.counts['invalid_commands'] += 1
                return
            cmd = np.zeros(self.nv)
            cmd[self.command_index] = data
        else:
            self.command_kind = 'actuator'
            try:
                cmd = joint_command_to_arrays(msg.name, msg.position, msg.velocity, msg.kp,
                                              msg.kd, msg.effort_ff, self.joints)
            except InvalidInput as err:
                if 'not in the model' in str(err):
                    raise ReplayInputError(
                        f'{self.cfg.topics["command"]}: {err} (model {self.model.name!r})'
                    ) from None
                self.counts['invalid_commands'] += 1
                return
        if t < self.last_command_t:
            self.counts['out_of_order_commands'] += 1
            return
        self.last_command_t = t
        self.counts['commands'] += 1
        # a command is in effect from its stamp until the next one
        while self.commands and self.commands[-1][0] >= t:
            self.commands.pop()
        self._add_command(t, cmd)

    def on_trajectory(self, t, msg, log_ns):
        """Take a JointTrajectory as ros2_control's joint_trajectory_controller executes it.

        :func:`dynamic_predictor.trajectory_command.trajectory_command` (the node's own
        semantics) turns it into set points from the recorded state at its receipt -- the
        last joint-state sample at or before it; the receipt is the message's time on the
        replay's clock (its stamp, or the log time for a stamp of 0 or ``time_source:
        log``, when the trajectory also starts at receipt). It takes over at its receipt:
        the command entries from then on are replaced by its own -- the constant pieces of a
        held trajectory as entries of the zero-order hold, a spline as one entry.
        """
        from dynamic_predictor.trajectory_command import (InvalidTrajectory,
                                                          trajectory_command)

        self.command_kind = 'actuator'
        self.command_msgtype = JOINT_TRAJECTORY
        c = self.counts
        if t < self.last_command_t:
            c['out_of_order_commands'] += 1
            return
        if self.last_state is None:
            c['commands_before_state'] += 1  # (no state to start the trajectory from)
            return
        header = msg.header.stamp
        stamp_ns = (0 if self.cfg.time_source == 'log'
                    else header.sec * 1_000_000_000 + header.nanosec)
        receipt_ns = self.origin_ns + int(round(t * 1e9))
        points = [(p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec,
                   p.positions, p.velocities, p.accelerations, p.effort) for p in msg.points]
        _, qj, vj, eff = self.last_state
        opts = self.cfg.trajectory
        try:
            tc = trajectory_command(
                msg.joint_names, points, stamp_ns, receipt_ns, self.joints, qj, vj, self.kp,
                self.kd, current_effort=eff, mode=opts['mode'],
                allow_partial_joints_goal=opts['allow_partial_joints_goal'],
                allow_nonzero_velocity_at_trajectory_end=opts[
                    'allow_nonzero_velocity_at_trajectory_end'])
        except InvalidTrajectory as err:
            text = str(err)
            if 'not in the model' in text:
                raise ReplayInputError(f'{self.cfg.topics["command"]}: {text} (model '
                                       f'{self.model.name!r})') from None
            c['invalid_commands'] += 1
            # counted by kind (the text without its numbers), the first ones kept in full
            reason = re.sub(r'\s*\([^)]*\)|\s*\[[^\]]*\]', '', text.split(': ', 1)[-1])
            self.invalid_command_reasons[reason] = (
                self.invalid_command_reasons.get(reason, 0) + 1)
            if len(self.failures) < MAX_FAILURES:
                self.failures.append({'kind': 'command', 't0': t, 'message': text})
            return
        self.last_command_t = t
        c['commands'] += 1
        while self.commands and self.commands[-1][0] >= t:
            self.commands.pop()
        if _constant_pieces(tc.command):
            for x, cmd in _held_entries(tc, self.origin_ns, t, self.nj):
                self._add_command(x, cmd)
        else:
            self._add_command(t, tc.relative_to(self.origin_ns))  # seconds since the origin

    def _add_command(self, t, cmd):
        # (a constant command tuple, an effort vector, or a CommandSpline in effect from t)
        # entries carry a serial number: the schedule cache of _inputs is keyed by them
        self.command_serial += 1
        self.commands.append((t, cmd, self.command_serial))

    def _resolve(self, final=False):
        """Turn pending joint states into samples (with the base state for a floating base)."""
        limit = self.cfg.max_samples
        while self.pending:
            if limit is not None and self.counts['samples'] >= limit:
                self.pending.clear()  # (beyond max_samples)
                return
            t, qj, vj, eff, log_ns = self.pending[0]
            qb = vb = None
            if self.odom is not None:
                res = self.odom.lookup(t)
                if isinstance(res, str):
                    if res == 'wait' and not final:
                        return
                    self.pending.popleft()
                    self.counts['unsynced_samples'] += 1
                    continue
                qb, vb = res
            self.pending.popleft()
            q = self.cmap.to_q(qj, qb)
            v = self.cmap.to_v(vj, vb)
            s = _Sample(t, q, v, eff, self.counts['samples'], log_ns)
            self.counts['samples'] += 1
            if self.first_t is None:
                self.first_t = t
            elif self.window:
                prev = self.window[-1]
                if t - prev.t > self.cfg.horizon + _EPS_T and t - prev.t > self._gap_limit():
                    prev.gap_after = True  # no prediction across it
                    self.counts['gaps'] += 1
                else:
                    self.intervals.append(t - prev.t)
            self.window.append(s)
            self._process(final=False)

    # ------------------------------------------------------------------ predictions
    def _process(self, final):
        H = self.cfg.horizon
        w = self.window
        while len(w) >= 2:
            head = w[0]
            if not final and w[-1].t <= head.t + H + _EPS_T:
                return
            try:
                self._predict_at(head, full_horizon=w[-1].t > head.t + H + _EPS_T)
            except _Unrepresentable:  # (counted where found)
                pass
            w.popleft()
        if final and w:
            w.popleft()

    def _input_rows(self, t0, t_end, t_at=None):
        """Return the inputs in effect over ``[t0, t_end)``, or None.

        ``(key, times, rows, after)``: ``times[0] = t0``; torque source ``effort``: ``rows``
        are joint torques (nv) held from each sample; ``command``: actuator commands
        ``(q_des, v_des, tau_ff, kp, kd)`` or effort commands (nv), the last one at or before
        ``t0`` (zeros -- actuator off -- when the first one comes later), then those inside;
        ``key`` names the commands (None for efforts). ``after``: the first input at or
        after ``t_end`` as ``(t, row)`` (the end of a first-order hold's last piece; None:
        none known), and the first row's own time replaces ``t0`` for a first-order hold.
        ``t_at``: inputs within 1 ns of it are put at ``t_at`` (a one step's end: the input
        starting there is in effect at the end, whatever the rounding of its time).
        """
        foh = self.cfg.hold == 'first_order'
        if self.cfg.torque_source == 'effort':
            times, rows, after = [], [], None
            for s in self.window:
                full = s.effort_full
                if full is None:  # (one array per sample: batches recognise it)
                    full = s.effort_full = np.zeros(self.nv)
                    full[self.act_v] = s.effort
                if s.t >= t_end - _EPS_T:
                    after = (s.t, full)
                    break
                times.append(s.t)
                rows.append(full)
            return None, times, rows, after
        cmds = self.commands
        while len(cmds) >= 2 and cmds[1][0] <= t0 + _EPS_T:
            cmds.popleft()
        if not cmds:
            return None
        # the commands in effect over [t0, t_end): the last one at or before t0, then those
        # inside; they are consecutive entries of the deque, named by their serial numbers
        first = last = None
        after = None
        for t, cmd, serial in cmds:
            if t >= t_end - _EPS_T:
                after = (t, cmd)
                break
            if first is None or t <= t0 + _EPS_T:
                first = serial
            last = serial
        if first is None:
            return None
        zero = self.zero_command if self.command_kind == 'actuator' else np.zeros(self.nv)
        rows, times = [], []
        snapped = None
        spline = False
        for t, cmd, serial in cmds:
            if serial > last:
                break
            if serial < first:
                continue
            spline = spline or isinstance(cmd, CommandSpline)
            if t <= t0 + _EPS_T:
                rows, times = [cmd], [t if foh else t0]
            else:
                if not rows:  # first command inside the interval: actuator off before it
                    rows.append(zero)
                    times.append(t0)
                if t_at is not None and abs(t - t_at) <= _EPS_T:
                    t = snapped = t_at
                rows.append(cmd)
                times.append(t)
        if spline:  # (a trajectory's spline among them: no zero-order hold)
            return (first, last, None, 'spline'), times, rows, _SplineInputs(
                list(zip([max(x, t0) for x in times], rows)))
        key = (first, last, snapped, None if after is None or not foh else after[0])
        return key, times, rows, after

    def _schedule(self, sel):
        """Return ``(torque, command)`` inputs of :meth:`_input_rows`' selection."""
        _, times, rows, after = sel
        if isinstance(after, _SplineInputs):
            command = _splice(after.parts)
            if command is None:  # (actuator off, then a trajectory: gains change inside)
                self.counts['unrepresentable_inputs'] += 1
                raise _Unrepresentable
            return None, command
        effort = self.cfg.torque_source == 'effort' or self.command_kind == 'effort'
        if self.cfg.hold == 'first_order' and self.command_msgtype != JOINT_TRAJECTORY:
            if effort:
                return _linear(times, rows, after), None
            cols = list(zip(*rows))
            kp, kd = np.array(cols[3]), np.array(cols[4])
            if after is not None:
                kp = np.vstack([kp, after[1][3]])
                kd = np.vstack([kd, after[1][4]])
            if np.all(kp == kp[0]) and np.all(kd == kd[0]):  # (a spline has fixed gains)
                a = None if after is None else (after[0], after[1][:3])

                def signal(i):
                    return _linear(times, cols[i], None if a is None else (a[0], a[1][i]))

                return None, CommandSpline(signal(0), signal(1), signal(2), kp[0], kd[0])
            self.counts['hold_fallbacks'] += 1  # gains change inside: held commands
        if effort:
            return TorqueSchedule(times, rows), None
        cols = list(zip(*rows))
        return None, CommandSchedule(times, *[np.array(c) for c in cols])

    def _inputs(self, t0, t_end, t_at=None):
        if self.cfg.torque_source == 'zero':
            return None, None
        sel = self._input_rows(t0, t_end, t_at)
        if sel is None:
            return None, None
        key = sel[0]
        cache = self.schedule_cache
        if key is not None and key in cache:
            # the same commands as at an earlier prediction: its schedule, whose first time
            # is that prediction's start (earlier) -- the same inputs at every t >= t0
            return cache[key]
        inputs = self._schedule(sel)
        if key is not None:
            if len(cache) >= 4:  # (one step and horizon alternate: a few are enough)
                del cache[next(iter(cache))]
            cache[key] = inputs
        return inputs

    def _call(self, kind, q0, v0, horizon, t0, torque, command):
        self._quiesce()
        return self._accept(kind, t0, *self._timed_predict(q0, v0, horizon, t0, torque,
                                                           command))

    def _timed_predict(self, q0, v0, horizon, t0, torque, command):
        """Run one ``predict`` call: ``(Trajectory or None, seconds, error text)``."""
        start = time.perf_counter()
        try:
            traj = self.pred.predict(q0, v0, horizon, t0=t0, torque=torque, command=command)
        except Exception as err:  # a predictor crash is a failed solve, counted and reported
            return None, 0.0, f'{type(err).__name__}: {err}'
        return traj, time.perf_counter() - start, ''

    def _accept(self, kind, t0, traj, elapsed, error):
        """Return the Trajectory of a ``predict`` call if it succeeded (accounted), else None."""
        if traj is None:
            self._fail(kind, t0, error)
            return None
        if not traj.success:
            self._fail(kind, t0, str(traj.message))
            return None
        self._account(kind, elapsed, traj.info)
        return traj

    def _horizon(self, head, torque, command):
        """Predict ``head``'s horizon; with the worker thread, in it (a :class:`_Deferred`).

        The worker runs its jobs in the order they were submitted, batches and horizons
        alike: the predictor sees the same calls in the same order as without it.
        """
        if self.worker is None:
            return self._call('horizon', head.q, head.v, self.cfg.horizon, head.t, torque,
                              command)
        fut = self.worker.submit(self._timed_predict, head.q, head.v, self.cfg.horizon,
                                 head.t, torque, command)
        self.last_job = fut
        return _Deferred(fut, head.t)

    def _one_step(self, q0, v0, dt, t0, torque, command):
        """Predict one step: ``(q1, v1, tau1, estimate)`` at ``t0 + dt``, or None (failed).

        With a predictor that has ``predict_step`` (the compiled single fixed step, same
        numbers as ``predict``) no :class:`Trajectory` is built when the step is one fixed
        step. ``tau1``: the applied joint torque at ``t0 + dt`` (actuated joints) or None;
        ``estimate``: :func:`step_estimate` / :func:`horizon_estimate` of the result.
        """
        self._quiesce()
        step = self._predict_step
        if step is None:
            traj = self._call('one_step', q0, v0, dt, t0, torque, command)
            return None if traj is None else self._end_state(traj, t0 + dt)
        start = time.perf_counter()
        try:
            out = step(q0, v0, dt, t0=t0, torque=torque, command=command)
        except Exception as err:  # a predictor crash is a failed solve, counted and reported
            self._fail('one_step', t0, f'{type(err).__name__}: {err}')
            return None
        elapsed = time.perf_counter() - start
        if not out.success:
            self._fail('one_step', t0, str(out.message))
            return None
        self._account('one_step', elapsed, out.info)
        # a step result (t, q, v, a, tau, success, message, info, error_q, error_v)
        tau = getattr(out, 'tau', None)
        return (out.q, out.v, None if tau is None else np.asarray(tau)[self.act_v],
                step_estimate(out))

    def _end_state(self, traj, t1):
        q1, v1 = traj.at([t1])
        tau1 = None
        tau = getattr(traj, 'tau', None)
        if tau is not None and len(tau):
            tau1 = np.asarray(tau[-1])[self.act_v]
        est = horizon_estimate(traj, np.array([t1]))
        if est is not None:
            est = (float(est[0][0]), float(est[1][0]))
        return q1[0], v1[0], tau1, est

    def _account(self, kind, elapsed, info):
        """Solve time and the predictor's numeric work counters (``info``) of one prediction."""
        (self.st.time_one if kind == 'one_step' else self.st.time_h).push(elapsed)
        if not info:
            return
        add = self.st.add_work
        for key, val in info.items():
            # timings (solve_time, *_seconds) are not work: they differ between equal solves
            timing = key == 'solve_time' or key.endswith('_seconds')
            if timing or val.__class__ is bool or not isinstance(
                    val, (int, float, np.integer, np.floating)):
                continue
            val = float(val)
            add(kind, key, val, val, 1)

    def _fail(self, kind, t0, message):
        self.counts['failed_' + kind] += 1
        if len(self.failures) < MAX_FAILURES:
            self.failures.append({'kind': kind, 't0': t0, 'message': message})

    def _errors(self, q_rec, v_rec, q_pred, v_pred):
        if self.euclidean:
            return q_pred - q_rec, v_pred - v_rec
        return pin.difference(self.model.pin_model, q_rec, q_pred), v_pred - v_rec

    def _errors_rows(self, Q_rec, V_rec, Q_pred, V_pred):
        if self.euclidean:
            return Q_pred - Q_rec, V_pred - V_rec
        pm = self.model.pin_model
        dq = np.array([pin.difference(pm, a, b) for a, b in zip(Q_rec, Q_pred)])
        return dq, V_pred - V_rec

    def _gap_limit(self):
        iv = sorted(self.intervals)
        typical = 0.5 * (iv[(len(iv) - 1) // 2] + iv[len(iv) // 2]) if iv else 0.0  # median
        return max(self.cfg.horizon, GAP_FACTOR * typical) + _EPS_T

    def _predict_at(self, head, full_horizon):
        cfg = self.cfg
        one = head.index % cfg.every == 0
        hz = head.index % cfg.horizon_every == 0
        if not (one or hz):
            return
        w = self.window
        nxt = w[1]
        H = cfg.horizon
        t0 = head.t
        dt = nxt.t - t0
        if head.gap_after:
            return
        targets = []
        if hz and full_horizon:
            t_h = t0 + H + _EPS_T
            if len(w) > 2 and w[2].t <= t_h:
                targets = [s for s in list(w)[1:] if s.t <= t_h]
            elif nxt.t <= t_h:
                targets = [nxt]
            # (a horizon shorter than the sample period has nothing to compare)
        elif hz:
            self.counts['horizon_skipped_at_end'] += 1
            hz = False
        same = bool(targets) and abs(H - dt) <= _EPS_T  # the horizon is the one step
        if not (one or targets):
            return
        row = _Pending(head, nxt, dt, full_horizon, targets, same, one, hz)
        if not (one or same):  # the horizon alone
            torque, command = self._inputs(t0, t0 + H)
            if self._predict_steps is not None:  # (finished in sample order with the batch)
                row.horizon = self._horizon(head, torque, command)
                row.step = False
                self.step_queue.append(row)
            else:
                row.horizon = self._call('horizon', head.q, head.v, H, t0, torque, command)
                self._finish(row, None)
            return
        if self._predict_steps is not None:  # the one step joins the batch
            if not same and targets:
                torque, command = self._inputs(t0, max(t0 + H, nxt.t))
                row.horizon = self._horizon(head, torque, command)
            self._queue_step(row)
            return
        # the one step's inputs, up to and including one that starts at its end (the input
        # in effect there: the applied torque reported at t1)
        torque, command = self._inputs(t0, nxt.t + 2 * _EPS_T, t_at=nxt.t)
        res = self._one_step(head.q, head.v, dt, t0, torque, command)
        if targets and (res is None or not same):
            # (one step failed: the horizon of one step is predicted on its own)
            row.same = False
            torque, command = self._inputs(t0, max(t0 + H, nxt.t))
            row.horizon = self._call('horizon', head.q, head.v, H, t0, torque, command)
        self._finish(row, res)

    # -- one-step predictions in batches (Predictor.predict_steps)
    def _queue_step(self, row):
        """Queue ``row``'s one step; a batch runs when full or when the inputs' kind changes."""
        t0 = row.head.t
        if self.cfg.torque_source == 'zero':
            sel = None
        else:
            sel = self._input_rows(t0, row.nxt.t + 2 * _EPS_T, t_at=row.nxt.t)  # as above
        if sel is not None and isinstance(sel[3], _SplineInputs):
            # a trajectory's spline: not piecewise constant, no batch -- this row alone, in
            # sample order after the rows before it
            self._flush_steps()
            self._drain()
            row.step = False
            torque, command = self._schedule(sel)
            res = self._one_step(row.head.q, row.head.v, row.dt, t0, torque, command)
            self._horizon_of_failed_step(row, res, torque, command)
            self._finish(row, res)
            return
        kind = sel is not None
        if self.step_queue_kind is not None and kind != self.step_queue_kind:
            self._flush_steps()
        self.step_queue_kind = kind
        row.inputs = sel
        self.step_queue.append(row)
        if len(self.step_queue) >= STEP_BATCH:
            self._flush_steps()

    def _flush_steps(self):
        """Predict the queued one steps in one ``predict_steps`` call and finish their rows.

        The rows' inputs are concatenated into one schedule. Consecutive rows (one ends where
        the next starts) whose input at the junction is the same command (or effort) share it;
        where the next row starts with another input than the one the previous row has at its
        end (a command replaced after the previous row was queued), the next row and its
        inputs move to a stretch of the time axis of their own, one longest step later (the
        dynamics depend on time only through the inputs): no row sees another row's input.
        The rows run in sample order, as one step at a time would.
        """
        queued = self.step_queue
        if not queued:
            return
        self.step_queue = []
        self.step_queue_kind = None
        rows = [r for r in queued if r.step]
        if not rows:  # horizons alone: finished in order after the batch in flight
            job = _StepBatchJob(queued, None, None, None, None)
            previous, self.in_flight = self.in_flight, job
            if previous is not None:
                self._finish_batch(previous)
            return
        n = len(rows)
        T0 = np.array([r.head.t for r in rows])
        DT = np.array([r.dt for r in rows])
        gap = float(DT.max())
        T0s = np.empty(n)  # the rows' start on the schedule's time axis
        times, vals = [], []
        with_inputs = rows[0].inputs is not None
        for k, r in enumerate(rows):
            share = False
            if k == 0:
                T0s[0] = T0[0]
            elif abs(T0[k] - (T0[k - 1] + DT[k - 1])) <= _EPS_T:  # starts at the previous end
                end = T0s[k - 1] + DT[k - 1]
                share = not with_inputs or r.inputs[2][0] is vals[-1]
                T0s[k] = end if share else end + gap
            else:
                T0s[k] = T0[k] + (T0s[k - 1] - T0[k - 1])  # the previous row's shift
            if not with_inputs:
                continue
            t_in, v_in = r.inputs[1], r.inputs[2]
            if not share:
                times.append(T0s[k])
                vals.append(v_in[0])
            shift = T0s[k] - T0[k]
            t_end = T0[k] + DT[k] - _EPS_T
            end = T0s[k] + DT[k]
            for t, v in zip(t_in[1:], v_in[1:]):
                times.append(end if t >= t_end else t + shift)  # (at the end: exactly there)
                vals.append(v)
        torque = command = None
        if with_inputs:
            torque, command = self._schedule((None, times, vals, None))
        Q = np.empty((n, self.model.nq))
        V = np.empty((n, self.nv))
        for k, r in enumerate(rows):
            Q[k] = r.head.q
            V[k] = r.head.v
        job = _StepBatchJob(queued, self._predict_steps, (Q, V, DT, T0s),
                            {'torque': torque, 'command': command}, self.worker)
        previous, self.in_flight = self.in_flight, job
        if previous is not None:
            self._finish_batch(previous)

    def _quiesce(self):
        """Wait until the worker's jobs (if any) are computed: the predictor is then free."""
        if self.in_flight is not None:
            self.in_flight.wait()
        if self.last_job is not None:
            self.last_job.result()
            self.last_job = None

    def _drain(self):
        """Finish the batch in flight."""
        job, self.in_flight = self.in_flight, None
        if job is not None:
            self._finish_batch(job)

    def _finish_batch(self, job):
        """Errors, statistics and records of a computed batch's rows, in sample order."""
        batch = job.result()   # None: predict_steps raised -- every row on its own below
        rows = job.rows
        if batch is not None:
            ok = np.asarray(batch.success, dtype=bool)
            self._account_batch(ok, batch.info)
            seconds = batch.info.get('solve_time')
        act = self.act_v
        k = -1
        for r in rows:
            if not r.step:  # a horizon alone (predicted already)
                self._finish(r, None)
                continue
            k += 1
            if batch is None:
                self._quiesce()   # (the next batch may be running: the predictor is shared)
                tq, cm = (None, None) if r.inputs is None else self._schedule(r.inputs)
                res = self._one_step(r.head.q, r.head.v, r.dt, r.head.t, tq, cm)
                self._horizon_of_failed_step(r, res, tq, cm)
            elif ok[k]:
                if seconds is not None:
                    self.st.time_one.push(float(seconds[k]))
                res = (batch.q[k], batch.v[k], batch.tau[k][act], step_estimate(batch, k))
            else:
                self._fail('one_step', r.head.t, str(batch.message[k]))
                res = None
                if r.same:
                    tq, cm = (None, None) if r.inputs is None else self._schedule(r.inputs)
                    self._horizon_of_failed_step(r, res, tq, cm)
            self._finish(r, res)

    def _account_batch(self, ok, info):
        """Work counters (per-row arrays ``info``) of the successful rows of a batch."""
        good = np.flatnonzero(ok)
        if not good.size:
            return
        for key, arr in info.items():
            if key == 'solve_time' or key.endswith('_seconds'):
                continue
            vals = np.asarray(arr)[good].astype(float)
            self.st.add_work('one_step', key, float(vals.sum()), float(vals.max()),
                             int(vals.size))

    def _horizon_of_failed_step(self, row, res, torque, command):
        """Predict the horizon on its own when it was the one step and that failed."""
        if row.same and res is None:
            row.same = False  # (the inputs of the one step: those of the horizon, H = dt)
            row.horizon = self._call('horizon', row.head.q, row.head.v, self.cfg.horizon,
                                     row.head.t, torque, command)

    def _finish(self, row, res):
        """Errors, calibration, traces and the sink record of one sample's predictions.

        ``res``: ``(q1, v1, tau1, estimate)`` of the one step, or None (failed or none);
        ``row.horizon``: the horizon's Trajectory (None: failed or none) unless ``row.same``
        (the one step).
        """
        head, nxt, dt = row.head, row.nxt, row.dt
        t0 = head.t
        st = self.st
        if isinstance(row.horizon, _Deferred):  # computed in the worker thread
            row.horizon = self._accept('horizon', t0, *row.horizon.future.result())
        one_rec = None
        if res is not None:
            q1, v1, tau1, est1 = res
            dq1, dv1 = self._errors(nxt.q, nxt.v, q1, v1)
            if row.one:
                self.counts['predictions_one_step'] += 1
                st.one_lead.add_one(0, dt)
                st.one_pos.push(dq1)
                st.one_vel.push(dv1)
                if est1 is not None:
                    st.one_cal_q.push(0, np.abs(dq1).max(), est1[0])
                    st.one_cal_v.push(0, np.abs(dv1).max(), est1[1])
                else:
                    st.one_cal_q.no_estimate[0] += 1
                    st.one_cal_v.no_estimate[0] += 1
                one_rec = (nxt.t, q1, v1, tau1)
                k = self.n_trace
                if k < self.trace['t'].shape[0]:
                    tr = self.trace
                    tr['t'][k] = nxt.t
                    tr['q_rec'][k] = self._joint_pos(nxt.q)
                    tr['q_pred'][k] = self._joint_pos(q1)
                    tr['v_rec'][k] = nxt.v[self.act_v]
                    tr['v_pred'][k] = v1[self.act_v]
                    self.n_trace += 1
        h_rec = None
        targets = row.targets
        same = row.same and res is not None
        if row.hz and targets and (same or row.horizon is not None):
            self.counts['predictions_horizon'] += 1
            times = np.array([s.t for s in targets])
            leads = times - t0
            if same:  # (any target past t1 lies within 1 ns of t1 = t0 + H)
                qh = np.repeat(q1[None], len(targets), 0)
                vh = np.repeat(v1[None], len(targets), 0)
                est = None if est1 is None else (np.full(len(targets), est1[0]),
                                                 np.full(len(targets), est1[1]))
            else:  # within 1 ns of t0 + H
                clipped = np.minimum(times, t0 + self.cfg.horizon)
                qh, vh = row.horizon.at(clipped)
                est = horizon_estimate(row.horizon, clipped)
            h_rec = (times, qh, vh)
            if same and len(targets) == 1:
                dq, dv = dq1[None], dv1[None]
            else:
                Qr = np.array([s.q for s in targets])
                Vr = np.array([s.v for s in targets])
                dq, dv = self._errors_rows(Qr, Vr, qh, vh)
            bins = st.bins(leads)
            st.pos.add_block(bins, dq)
            st.vel.add_block(bins, dv)
            st.lead.add(bins, leads)
            if est is not None:
                st.cal_q.add(bins, np.max(np.abs(dq), axis=1), est[0])
                st.cal_v.add(bins, np.max(np.abs(dv), axis=1), est[1])
            else:
                np.add.at(st.cal_q.no_estimate, bins, 1)
                np.add.at(st.cal_v.no_estimate, bins, 1)
            k = self.n_trace_h
            if k < self.trace['t_h'].shape[0]:
                self.trace['t_h'][k] = times[-1]
                self.trace['qh_rec'][k] = self._joint_pos(targets[-1].q)
                self.trace['qh_pred'][k] = self._joint_pos(qh[-1])
                self.n_trace_h += 1
        if self.sink is not None and (one_rec is not None or h_rec is not None):
            self.sink(PredictionRecord(t0, head.log_ns, one_rec, h_rec, self.origin_ns))

    def _joint_pos(self, q):
        return self.cmap.joints_q(q)

    # ------------------------------------------------------------------ run
    def run(self):
        if self.cfg.overlap and self._predict_steps is not None:
            self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix='replay-steps')
        try:
            self._run()
        finally:
            if self.worker is not None:
                self.worker.shutdown(wait=True)
                self.worker = None

    def _wanted(self):
        """Topic -> kind of the topics to read (the base pose: odometry and/or /tf)."""
        cfg = self.cfg
        topics = cfg.topics
        wanted = {topics['joint_states']: 'js'}
        if cfg.torque_source == 'command':
            wanted[topics['command']] = 'cmd'
        if self.odom is not None:
            present = self.source.topics
            base = cfg.base_pose
            if base == 'auto' and present is not None:  # (neither: both reported missing)
                if topics['odom'] in present:
                    base = 'odom'
                elif topics['tf'] in present:
                    base = 'tf'

            if base in ('auto', 'odom'):
                wanted[topics['odom']] = 'odom'
            if base in ('auto', 'tf'):
                wanted[topics['tf']] = 'tf'
                self.tf_child = cfg.tf_frames.get('child') or self._root_link()
        return wanted

    def _root_link(self):
        """Return the model's root link: the frame of its first body (the URDF's)."""
        pm = self.model.pin_model
        root_joint = 1 if self.model.floating_base else 0
        for f in pm.frames:
            if f.type == pin.FrameType.BODY and f.parentJoint == root_joint:
                return f.name
        return 'base_link'

    def _run(self):
        cfg = self.cfg
        src = self.source
        wanted = self._wanted()
        if src.topics is not None:
            self._check_topics(src.topics, wanted)
        span = None
        if src.start_ns is not None and src.end_ns is not None and src.end_ns > src.start_ns:
            span = (src.start_ns, src.end_ns)
        next_report = 0.0
        max_samples = cfg.max_samples
        expected = {'js': (JOINT_STATE,), 'cmd': COMMAND_TYPES, 'odom': (ODOMETRY,),
                    'tf': (TF_MESSAGE,)}
        for topic, msgtype, log_ns, msg in src.messages(wanted):
            self.counts['messages'] += 1
            kind = wanted[topic]
            if msgtype not in expected[kind]:
                raise ReplayInputError(f'{topic} has type {msgtype}, expected '
                                       f'{" or ".join(expected[kind])}')
            self.intake(kind, msgtype, msg, log_ns)
            if self.progress is not None and span is not None:
                frac = (log_ns - span[0]) / (span[1] - span[0])
                if frac >= next_report:
                    self.progress(min(frac, 1.0), self.counts['samples'],
                                  (log_ns - span[0]) * 1e-9)
                    next_report = frac + 0.001
            if max_samples is not None and self.counts['samples'] >= max_samples:
                break
        self.flush_intake()
        if src.topics is None:
            self._check_topics(src.topics_seen, wanted, partial=not src.complete)
        self._resolve(final=True)
        self._process(final=True)
        self._flush_steps()
        self._drain()
        if self.progress is not None:
            self.progress(1.0, self.counts['samples'],
                          (span[1] - span[0]) * 1e-9 if span is not None else None)

    def _check_topics(self, present, wanted, partial=False):
        missing = [t for t, kind in wanted.items() if t not in present]
        base = [t for t, kind in wanted.items() if kind in ('odom', 'tf')]
        if len(base) == 2 and any(t in present for t in base):  # (either base source will do)
            missing = [t for t in missing if t not in base]
        if not missing:
            return
        if partial and self.counts['samples']:
            return
        listing = ', '.join(f'{t} [{ty}]' for t, ty in sorted(present.items())) or 'none'
        raise ReplayInputError(f'topics missing from the bag: {missing}; topics present: '
                               f'{listing} (set them with --joint-states-topic / '
                               '--command-topic / --odom-topic / --tf-topic or topics: in the '
                               'config)')

    def _no_sample_reason(self):
        c = self.counts
        topic = self.cfg.topics['joint_states']
        if c['joint_states'] == 0:
            return f'no joint state on {topic} was read'
        parts = [f'{n} {r}' for r, n in sorted(self.invalid_reasons.items(),
                                               key=lambda x: -x[1])]
        for key, text in (('nan_samples', 'with non-finite values'),
                          ('out_of_order', 'out of order beyond the reorder window'),
                          ('duplicate_samples', 'with a duplicate stamp'),
                          ('unsynced_samples', 'without a base pose at their time (odometry '
                                               'or /tf)')):
            if c[key]:
                parts.append(f'{c[key]} {text}')
        detail = '; '.join(parts) if parts else 'none usable'
        need = ''
        if 'no velocities (JointState.velocity empty)' in self.invalid_reasons:
            need = ' -- a prediction starts from the recorded position AND velocity'
        return (f'no usable joint-state sample: of {c["joint_states"]} joint states on '
                f'{topic}: {detail}{need}')

    def result(self, wall, method, bag):
        cfg = self.cfg
        src = self.source
        for key, val in src.report().items():
            if key in self.counts:
                self.counts[key] = val
        st = self.st
        st.counts = dict(self.counts)
        summary = st.summary(cfg.min_bin_samples)
        tr = {k: v[:(self.n_trace_h if k in ('t_h', 'qh_rec', 'qh_pred') else self.n_trace)]
              for k, v in self.trace.items()}
        tr['joints'] = self.joints
        warnings = []
        if not src.complete:
            warnings.append(f'bag damaged: {src.error} (the rest was replayed; see counts '
                            'and damage_notes)')
        for key in WARN_COUNTERS:
            if self.counts[key]:
                warnings.append(f'{key}: {self.counts[key]}')
        for reason, n in self.invalid_reasons.items():
            warnings.append(f'invalid samples, {reason}: {n}')
        for reason, n in self.invalid_command_reasons.items():
            warnings.append(f'invalid commands, {reason}: {n}')
        usable = self.counts['samples'] > 0
        reason = '' if usable else self._no_sample_reason()
        if not usable:
            warnings.append(reason)
        elif self.counts['predictions_horizon']:
            warnings.extend(st.bin_warnings(cfg.min_bin_samples))
        last = self.last_t if self.counts['samples'] else math.nan
        inputs = {'hold': cfg.hold, 'torque_source': cfg.torque_source}
        if cfg.torque_source == 'command':
            inputs['commands'] = {'actuator': 'actuator set points (JointCommand)',
                                  'effort': 'joint torques (Float64MultiArray)',
                                  None: 'none read'}[self.command_kind]
            if self.command_msgtype == JOINT_TRAJECTORY:
                opts = cfg.trajectory
                inputs['commands'] = (f'actuator set points (JointTrajectory as '
                                      f'joint_trajectory_controller, mode {opts["mode"]})')
                inputs['trajectory'] = dict(opts)
            if self.command_index is not None:
                inputs['command_joints'] = [self.coords[i] for i in self.command_index]
        if self.odom is not None:
            inputs['base_pose'] = {'odom': f'{cfg.topics["odom"]} (nav_msgs/Odometry)',
                                   'tf': f'{cfg.topics["tf"]} {cfg.tf_frames["parent"]} -> '
                                         f'{self.tf_child} (twist by central differences on '
                                         'SE(3))',
                                   None: 'none read'}[self.base_kind]
        rc = self.robot_choice
        return ReplayResult(
            robot=self.model.name, method=dict(method), predictor=describe_predictor(self.pred),
            bag=str(bag), topics=dict(cfg.topics), torque_source=cfg.torque_source,
            config=cfg.to_dict(), coordinates=self.coords, statistics=st,
            robot_source={'source': rc.source, 'name': rc.name, 'note': rc.note},
            inputs=inputs, usable=usable, reason=reason,
            complete=src.complete, error=src.error, warnings=warnings,
            counts=dict(self.counts), invalid_reasons=dict(self.invalid_reasons),
            invalid_command_reasons=dict(self.invalid_command_reasons),
            damage_notes=list(src.damage.notes) + list(src.decode_errors),
            one_step=summary['one_step'], horizon=summary['horizon'],
            solve_time=summary['solve_time'], work=summary['work'],
            time_span=(self.first_t if self.first_t is not None else math.nan, last),
            time_origin_ns=self.origin_ns,
            wall_time=wall, traces=tr, failures=self.failures)


def prepare(bag, config=None):
    """Return ``(BagSource, RobotModel, RobotChoice)`` of a replay of ``bag``.

    The robot is that of the configuration, or (``robot: auto``) found in the bag
    (:func:`~.robot.resolve_robot`).

    Raises
    ------
    BagError
        A path that is no bag at all.
    ReplayInputError
        ``robot: auto`` and no robot found (the message lists the bag's joints and the
        bundled robots).
    """
    cfg = config if config is not None else ReplayConfig()
    source = BagSource(bag)
    try:
        model, choice = resolve_robot(cfg, source)
    except RobotNotFound as err:
        raise ReplayInputError(str(err)) from None
    return source, model, choice


def replay(bag, config=None, predictor=None, sink=None, progress=None, robot_choice=None):
    """Replay ``bag`` with ``config`` and return a :class:`ReplayResult`.

    Parameters
    ----------
    bag : path
        A bare ``.mcap`` file or a rosbag2 directory.
    config : ReplayConfig, optional
        Defaults to ``ReplayConfig()``.
    predictor : object, optional
        Any object with the predictor interface (``model``, ``predict``); default: built from
        the robot (:func:`prepare`) and ``config.method`` (:func:`~.config.make_predictor`).
    sink : callable, optional
        Called with every :class:`PredictionRecord` (e.g. an output-bag writer).
    progress : callable, optional
        Called as ``progress(fraction_of_bag_time, samples, bag_seconds)`` now and then.
    robot_choice : RobotChoice, optional
        Where the predictor's robot came from (:func:`prepare`), for the summary.

    Raises
    ------
    ReplayInputError
        Missing topics (the message lists those present), joint names not in the model,
        wrong message types, no robot for ``robot: auto``. A bag without any usable sample is
        *not* an exception: the result has ``usable = False`` and ``reason`` set.
    BagError
        A path that is no bag at all. A bag damaged after its start is *not* an exception:
        what can be read is replayed, the result has ``complete = False`` and ``error`` set.
    """
    cfg = config if config is not None else ReplayConfig()
    if predictor is None:
        source, model, robot_choice = prepare(bag, cfg)
        predictor = make_predictor(model, cfg.method)
    else:
        source = BagSource(bag)
    start = time.perf_counter()
    rep = _Replayer(source, cfg, predictor, sink, progress, robot_choice)
    rep.run()
    return rep.result(time.perf_counter() - start, cfg.method, bag)
