# SPDX-License-Identifier: Apache-2.0
"""The replay: stream a bag, predict at every (k-th) sample, compare with the recording.

:func:`replay` is a pure function of the bag and the configuration (files are only read; an
optional ``sink`` receives every prediction, e.g. the output-bag writer of the CLI) and returns
a :class:`ReplayResult`.

What is predicted
-----------------
At a sample ``i`` (time ``t_i``, recorded state ``q_i, v_i``) two predictions start from the
recorded state: ONE STEP to the next sample ``t_{i+1}``, and a HORIZON ``H`` ahead. Offline
the future inputs are known, and they are applied as recorded, zero-order held:

* ``torque_source: command`` -- the command messages (JointTrajectory or JointCommand) drive
  the actuator model ``tau = tau_ff + kp (q_des - q) + kd (v_des - v)``; each command is in
  effect from its time stamp until the next command (a :class:`~dynamic_predictor.inputs.
  CommandSchedule` with a breakpoint at every command); the points of a JointTrajectory take
  effect at ``stamp + time_from_start`` each, and a later command replaces the points of an
  earlier one that lie after its stamp; before the first command the actuator applies
  nothing.
* ``torque_source: effort`` -- the recorded ``JointState.effort`` of sample ``k`` is applied
  over ``[t_k, t_{k+1})`` (a :class:`~dynamic_predictor.inputs.TorqueSchedule`); no actuator.
* ``torque_source: zero`` -- no input (springs and dampers of the model still act).

Errors are compared at recorded sample times only: one step at ``t_{i+1}``; for each
checkpoint lead ``c`` (``checkpoints``, always including ``H``) at the first recorded sample
with lead ``>= c`` (and ``<= H``); the actual leads are averaged and reported. The position
error is ``pin.difference(q_recorded, q_predicted)`` (nv; for a floating base the first six
entries are the base displacement in the recorded base frame), the velocity error ``v_pred -
v_rec``. Samples within ``H`` of the end of the bag get a one-step prediction only. When ``H``
equals the sample interval the one-step prediction is also the horizon prediction (it is not
solved twice; its solve time is counted once, as a one-step time).

The applied torque reported at ``t_{i+1}`` (``PredictionRecord.one_step``, the output bag's
effort) is that of the input in effect at ``t_{i+1}`` (a command stamped there counts).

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
bit for bit.

Memory
------
Only a window of samples covering ``H`` (plus one sample) and the commands in effect inside
it are kept, plus the rows of at most two batches of one steps (one queued, one in flight);
statistics are streaming
accumulators (:mod:`.stats`, added in fixed blocks); the plot traces are a fixed-size buffer
(``trace_samples``).
"""

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
import math
import time

import numpy as np
import pinocchio as pin

from dynamic_predictor.inputs import CommandSchedule, TorqueSchedule
from dynamic_predictor.ros.conversions import (
    base_state_from_arrays, ConfigurationMap, InvalidInput, joint_command_to_arrays,
    JointStateMatcher, joint_trajectory_to_commands, odometry_to_base_state)

from .bagio import JOINT_COMMAND, BagSource, FastOdometry
from .config import ReplayConfig, load_robot, make_predictor
from .stats import QUANTILE_RESOLUTION, ErrorStats, ScalarStats

__all__ = ['replay', 'ReplayResult', 'ReplayInputError', 'PredictionRecord']

JOINT_STATE = 'sensor_msgs/msg/JointState'
JOINT_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
ODOMETRY = 'nav_msgs/msg/Odometry'
_EPS_T = 1e-9  # s; stamps are integer nanoseconds, so 1 ns decides "same time"
#: one-step predictions per predict_steps call (rows wait at most this many samples). With
#: ``overlap`` a batch is computed while the next one is read: a longer batch spreads the two
#: hand-overs of the GIL per batch (up to the 5 ms switch interval each) over more rows;
#: solo12 bag, every sample: 4.8x real time with 128, 6.0x with 256, 5.8x with 512 (2 s bag:
#: 1024 leaves two batches, 4.2x).
STEP_BATCH = 256


class ReplayInputError(ValueError):
    """The bag cannot be replayed with this configuration (missing topics, joints, ...)."""


@dataclass
class _Sample:
    t: float
    q: np.ndarray
    v: np.ndarray
    effort: np.ndarray | None
    index: int
    effort_full: np.ndarray | None = None  # the effort as an nv vector, when needed


class _Pending:
    """A sample's predictions in progress (the one step may wait for its batch)."""

    __slots__ = ('head', 'nxt', 'dt', 'full_horizon', 'targets', 'same', 'horizon', 'inputs')

    def __init__(self, head, nxt, dt, full_horizon, targets, same):
        self.head, self.nxt, self.dt = head, nxt, dt
        self.full_horizon, self.targets, self.same = full_horizon, targets, same
        self.horizon = None
        self.inputs = None


class _StepBatchJob:
    """One ``predict_steps`` call: run on ``worker`` (a one-thread executor) or at once.

    The predictor is called from one thread at a time: the replay waits for the job
    (:meth:`wait`) before any other prediction, so the calls happen in the same order with or
    without the worker thread, and the results are the same.
    """

    def __init__(self, rows, predict_steps, args, kwargs, worker):
        self.rows = rows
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
    ``(t1, q, v,
    tau)`` at the next sample (``tau`` the applied joint torque at ``t1`` when the trajectory
    provides it, else None); ``horizon``: ``(times, q, v)`` at the recorded sample times within
    the horizon, or None.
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

    ``complete`` is False when the bag was damaged and only the part before the damage was
    replayed (``error`` says why). ``counts`` holds sample and prediction counters,
    ``one_step``/``horizon`` the error statistics, ``solve_time``/``work`` the cost
    statistics, ``traces`` the first ``trace_samples`` one-step predictions (for plots).
    """

    robot: str
    method: dict
    predictor: str
    bag: str
    topics: dict
    torque_source: str
    config: dict
    coordinates: list
    complete: bool = True
    error: str = ''
    warnings: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)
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

    def to_dict(self):
        """Return a JSON-ready dict (NaN/inf become None); traces are left out."""
        out = {
            'robot': self.robot, 'method': self.method, 'predictor': self.predictor,
            'bag': self.bag, 'topics': self.topics, 'torque_source': self.torque_source,
            'config': self.config, 'coordinates': self.coordinates,
            'complete': self.complete, 'error': self.error, 'warnings': self.warnings,
            'counts': self.counts, 'one_step': self.one_step, 'horizon': self.horizon,
            'solve_time': self.solve_time, 'work': self.work,
            'time_span': list(self.time_span), 'time_origin_ns': self.time_origin_ns,
            'wall_time': self.wall_time,
            'samples_per_second': self.samples_per_second,
            'real_time_factor': self.real_time_factor,
            'failures': self.failures,
            'statistics_note': (
                'errors at recorded sample times; position error = pin.difference(recorded, '
                'predicted) per velocity coordinate, velocity error = predicted - recorded; '
                'median/p95 from a log-spaced histogram, relative resolution '
                f'{QUANTILE_RESOLUTION:.3%}'),
        }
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
    if isinstance(x, np.integer):
        return int(x)
    return x


def describe_predictor(pred):
    """Return a readable description of a predictor object (class and configuration)."""
    cls = type(pred)
    name = f'{cls.__module__}.{cls.__qualname__}'
    if cls.__repr__ is not object.__repr__:
        return repr(pred)
    config = getattr(pred, 'config', None)
    return f'{name}({config!r})' if config is not None else name


def _stamp_ns(msg, log_ns, time_source):
    """Integer nanoseconds of a message (header stamp; 0 or ``time_source: log``: log time)."""
    if time_source == 'header':
        st = msg.header.stamp
        if st.sec or st.nanosec:
            return st.sec * 1_000_000_000 + st.nanosec
    return int(log_ns)


class _Odometry:
    """Buffer of base states; interpolates (lerp, slerp) to joint-state times."""

    def __init__(self, max_gap):
        self.buf = deque()
        self.max_gap = max_gap

    def add(self, t, qb, vb):
        if self.buf and t <= self.buf[-1][0]:
            if t == self.buf[-1][0]:
                self.buf[-1] = (t, qb, vb)
            return
        self.buf.append((t, qb, vb))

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


class _Replayer:
    def __init__(self, source, config, predictor, sink, progress):
        self.source = source
        self.cfg = config
        self.pred = predictor
        self.model = predictor.model
        self.sink = sink
        self.progress = progress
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
        self.one_pos, self.one_vel = ErrorStats(m.nv), ErrorStats(m.nv)
        self.cps = list(config.checkpoints)
        self.h_pos = ErrorStats(m.nv, nrows=len(self.cps))
        self.h_vel = ErrorStats(m.nv, nrows=len(self.cps))
        self.h_lead = [0.0] * len(self.cps)
        self.one_lead = 0.0
        self.time_one, self.time_h = ScalarStats(), ScalarStats()
        self.work = {}
        self.counts = dict.fromkeys(
            ('messages', 'joint_states', 'samples', 'nan_samples', 'invalid_samples',
             'out_of_order', 'unsynced_samples', 'commands', 'invalid_commands', 'odometry',
             'predictions_one_step', 'predictions_horizon', 'failed_one_step',
             'failed_horizon', 'horizon_skipped_at_end'), 0)
        self.failures = []
        self.window = deque()
        self.pending = deque()
        self.commands = deque()
        self.command_serial = 0
        self.schedule_cache = {}  # (first, last serial, snap time) -> CommandSchedule
        self.last_command_t = -math.inf
        self.odom = _Odometry(config.odom_max_gap) if m.floating_base else None
        self.last_t = -math.inf
        self.first_t = None
        self.origin_ns = None
        self.names_checked = None
        self.matcher = JointStateMatcher(self.joints)
        self.cmap = ConfigurationMap(m)
        n = int(config.trace_samples)
        self.trace = {'t': np.empty(n), 'q_rec': np.empty((n, self.nj)),
                      'q_pred': np.empty((n, self.nj)), 'v_rec': np.empty((n, self.nj)),
                      'v_pred': np.empty((n, self.nj)), 't_h': np.empty(n),
                      'qh_rec': np.empty((n, self.nj)), 'qh_pred': np.empty((n, self.nj))}
        self.n_trace = 0
        self.n_trace_h = 0
        self.kp = np.asarray(m.kp, dtype=float)[self.act_v]
        self.kd = np.asarray(m.kd, dtype=float)[self.act_v]
        self.data = m.pin_model.createData()
        self._predict_step = getattr(predictor, 'predict_step', None)
        # one steps in batches (a Predictor's predict_steps); rows wait in step_queue
        self._predict_steps = getattr(predictor, 'predict_steps', None)
        self.step_queue = []
        self.step_queue_kind = None
        # a computed-or-computing batch whose rows are finished when the next one is submitted
        # (or at the end); with a worker thread it runs while the next samples are read
        self.in_flight = None
        self.worker = None
        self.zero_command = tuple(np.zeros(self.nj) for _ in range(5))

    # ------------------------------------------------------------------ message intake
    def _time(self, msg, log_ns):
        """Seconds since the replay's time origin (the first message's stamp).

        Stamps are subtracted as integers: float seconds since 1970 resolve only ~0.2 us.
        """
        ns = _stamp_ns(msg, log_ns, self.cfg.time_source)
        if self.origin_ns is None:
            self.origin_ns = ns
        return (ns - self.origin_ns) * 1e-9

    def on_joint_state(self, msg, log_ns):
        c = self.counts
        c['joint_states'] += 1
        if self.names_checked != msg.name:  # (a list, as names_checked; else checked anew)
            missing = [j for j in self.joints if j not in set(msg.name)]
            if missing and c['samples']:
                # after good samples: a damaged message (bags without CRCs) or a foreign
                # publisher -- unusable, counted, not fatal
                c['invalid_samples'] += 1
                if len(self.failures) < 20:
                    self.failures.append({'kind': 'joint_state', 't0': None,
                                          'message': f'joints missing: {missing}'})
                return
            if missing:
                raise ReplayInputError(
                    f'joint names of {self.cfg.topics["joint_states"]} do not match the model '
                    f'{self.model.name!r}: missing {missing}; the message has '
                    f'{list(msg.name)}')
            self.names_checked = list(msg.name)
        try:
            qj, vj, eff = self.matcher(msg.name, msg.position, msg.velocity, msg.effort)
        except InvalidInput as err:
            c['nan_samples' if 'non-finite' in str(err) else 'invalid_samples'] += 1
            return
        if vj is None or (self.cfg.torque_source == 'effort' and eff is None):
            c['invalid_samples'] += 1
            return
        t = self._time(msg, log_ns)
        if t <= self.last_t + _EPS_T:
            c['out_of_order'] += 1
            return
        self.last_t = t
        self.pending.append((t, qj, vj, eff, log_ns))
        self._resolve()

    def on_odometry(self, msg, log_ns):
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
        self.odom.add(self._time(msg, log_ns), qb, vb)
        self._resolve()

    def on_command(self, msg, msgtype, log_ns):
        offsets = None
        try:
            if msgtype == JOINT_COMMAND:
                cmd = joint_command_to_arrays(msg.name, msg.position, msg.velocity, msg.kp,
                                              msg.kd, msg.effort_ff, self.joints)
            else:
                offsets, arrays = joint_trajectory_to_commands(msg.joint_names, msg.points,
                                                               self.joints, self.kp, self.kd)
        except InvalidInput as err:
            if 'not in the model' in str(err):
                raise ReplayInputError(
                    f'{self.cfg.topics["command"]}: {err} (model {self.model.name!r})'
                ) from None
            self.counts['invalid_commands'] += 1
            return
        t = self._time(msg, log_ns)
        if t < self.last_command_t:
            self.counts['invalid_commands'] += 1
            return
        self.last_command_t = t
        self.counts['commands'] += 1
        # a new command replaces what is left of an earlier trajectory from its own stamp on
        # (as ros2_control's trajectory controller does); every point is then held until the
        # next one (time_from_start)
        while self.commands and self.commands[-1][0] >= t:
            self.commands.pop()
        if offsets is None:
            self._add_command(t, cmd)
        else:
            for i, off in enumerate(offsets):
                self._add_command(t + off, tuple(a[i] for a in arrays))

    def _add_command(self, t, cmd):
        # entries carry a serial number: the schedule cache of _inputs is keyed by them
        self.command_serial += 1
        self.commands.append((t, cmd, self.command_serial))

    def _resolve(self, final=False):
        """Turn pending joint states into samples (with the base state for a floating base)."""
        while self.pending:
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
            s = _Sample(t, q, v, eff, self.counts['samples'])
            s.log_ns = log_ns
            self.counts['samples'] += 1
            if self.first_t is None:
                self.first_t = t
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
            self._predict_at(head, full_horizon=w[-1].t > head.t + H + _EPS_T)
            w.popleft()
        if final and w:
            w.popleft()

    def _input_rows(self, t0, t_end, t_at=None):
        """Return the inputs in effect over ``[t0, t_end)``: ``(key, times, rows)`` or None.

        ``times[0] = t0``; torque source ``effort``: ``rows`` are joint torques (nv) held from
        each sample; ``command``: actuator commands ``(q_des, v_des, tau_ff, kp, kd)``, the
        last one at or before ``t0`` (zeros -- actuator off -- when the first one comes
        later), then those inside; ``key`` names the commands (None for efforts). ``t_at``:
        inputs within 1 ns of it are put at ``t_at`` (a one step's end: the input starting
        there is in effect at the end, whatever the rounding of its time).
        """
        if self.cfg.torque_source == 'effort':
            times, rows = [], []
            for s in self.window:
                if s.t >= t_end - _EPS_T:
                    break
                full = s.effort_full
                if full is None:  # (one array per sample: batches recognise it)
                    full = s.effort_full = np.zeros(self.nv)
                    full[self.act_v] = s.effort
                times.append(s.t)
                rows.append(full)
            return None, times, rows
        cmds = self.commands
        while len(cmds) >= 2 and cmds[1][0] <= t0 + _EPS_T:
            cmds.popleft()
        if not cmds:
            return None
        # the commands in effect over [t0, t_end): the last one at or before t0, then those
        # inside; they are consecutive entries of the deque, named by their serial numbers
        first = last = None
        for t, _, serial in cmds:
            if t >= t_end - _EPS_T:
                break
            if first is None or t <= t0 + _EPS_T:
                first = serial
            last = serial
        if first is None:
            return None
        rows, times = [], []
        snapped = None
        for t, cmd, serial in cmds:
            if serial > last:
                break
            if serial < first:
                continue
            if t <= t0 + _EPS_T:
                rows, times = [cmd], [t0]
            else:
                if not rows:  # first command inside the interval: actuator off before it
                    rows.append(self.zero_command)
                    times.append(t0)
                if t_at is not None and abs(t - t_at) <= _EPS_T:
                    t = snapped = t_at
                rows.append(cmd)
                times.append(t)
        return (first, last, snapped), times, rows

    def _schedule(self, times, rows):
        """Return ``(torque, command)`` schedules of input rows (see :meth:`_input_rows`)."""
        if self.cfg.torque_source == 'effort':
            return TorqueSchedule(times, rows), None
        cols = list(zip(*rows))
        return None, CommandSchedule(times, *[np.array(c) for c in cols])

    def _inputs(self, t0, t_end, t_at=None):
        if self.cfg.torque_source == 'zero':
            return None, None
        sel = self._input_rows(t0, t_end, t_at)
        if sel is None:
            return None, None
        key, times, rows = sel
        cache = self.schedule_cache
        if key is not None and key in cache:
            # the same commands as at an earlier prediction: its schedule, whose first time
            # is that prediction's start (earlier) -- the same inputs at every t >= t0
            return None, cache[key]
        torque, command = self._schedule(times, rows)
        if key is not None:
            if len(cache) >= 4:  # (one step and horizon alternate: a few are enough)
                del cache[next(iter(cache))]
            cache[key] = command
        return torque, command

    def _call(self, kind, q0, v0, horizon, t0, torque, command):
        self._quiesce()
        start = time.perf_counter()
        try:
            traj = self.pred.predict(q0, v0, horizon, t0=t0, torque=torque, command=command)
        except Exception as err:  # a predictor crash is a failed solve, counted and reported
            self._fail(kind, t0, f'{type(err).__name__}: {err}')
            return None
        elapsed = time.perf_counter() - start
        if not traj.success:
            self._fail(kind, t0, str(traj.message))
            return None
        self._account(kind, elapsed, traj.info)
        return traj

    def _one_step(self, q0, v0, dt, t0, torque, command):
        """Predict one step: ``(q1, v1, tau1)`` at ``t0 + dt``, or None (failed).

        With a predictor that has ``predict_step`` (the compiled single fixed step, same
        numbers as ``predict``) no :class:`Trajectory` is built when the step is one fixed
        step. ``tau1``: the applied joint torque at ``t0 + dt`` (actuated joints) or None.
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
        return out.q, out.v, out.tau[self.act_v]

    def _end_state(self, traj, t1):
        q1, v1 = traj.at([t1])
        tau1 = None
        tau = getattr(traj, 'tau', None)
        if tau is not None and len(tau):
            tau1 = np.asarray(tau[-1])[self.act_v]
        return q1[0], v1[0], tau1

    def _account(self, kind, elapsed, info):
        """Solve time and the predictor's numeric work counters (``info``) of one prediction."""
        (self.time_one if kind == 'one_step' else self.time_h).push(elapsed)
        if not info:
            return
        acc = self.work.get(kind)
        if acc is None:
            acc = self.work[kind] = {}
        for key, val in info.items():
            if key == 'solve_time' or val.__class__ is bool or not isinstance(
                    val, (int, float, np.integer, np.floating)):
                continue
            a = acc.get(key)
            if a is None:
                a = acc[key] = [0.0, -math.inf, 0]
            val = float(val)
            a[0] += val
            if val > a[1]:
                a[1] = val
            a[2] += 1

    def _fail(self, kind, t0, message):
        self.counts['failed_' + kind] += 1
        if len(self.failures) < 20:
            self.failures.append({'kind': kind, 't0': t0, 'message': message})

    def _errors(self, q_rec, v_rec, q_pred, v_pred):
        dq = pin.difference(self.model.pin_model, q_rec, q_pred)
        return dq, v_pred - v_rec

    def _predict_at(self, head, full_horizon):
        if head.index % self.cfg.every:
            return
        w = self.window
        nxt = w[1]
        H = self.cfg.horizon
        t0 = head.t
        dt = nxt.t - t0
        targets = []
        if full_horizon:
            t_h = t0 + H + _EPS_T
            if len(w) > 2 and w[2].t <= t_h:
                targets = [s for s in list(w)[1:] if s.t <= t_h]
            elif nxt.t <= t_h:
                targets = [nxt]
            # (a horizon shorter than the sample period has nothing to compare)
        same = bool(targets) and abs(H - dt) <= _EPS_T  # the horizon is the one step
        row = _Pending(head, nxt, dt, full_horizon, targets, same)
        if self._predict_steps is not None:  # the one step joins the batch
            if not same and targets:
                t_end = t0 + H if full_horizon else nxt.t
                torque, command = self._inputs(t0, max(t_end, nxt.t))
                row.horizon = self._call('horizon', head.q, head.v, H, t0, torque, command)
            self._queue_step(row)
            return
        # the one step's inputs, up to and including one that starts at its end (the input
        # in effect there: the applied torque reported at t1)
        torque, command = self._inputs(t0, nxt.t + 2 * _EPS_T, t_at=nxt.t)
        one = self._one_step(head.q, head.v, dt, t0, torque, command)
        if targets and (one is None or not same):
            # (one step failed: the horizon of one step is predicted on its own)
            row.same = False
            t_end = t0 + H if full_horizon else nxt.t
            torque, command = self._inputs(t0, max(t_end, nxt.t))
            row.horizon = self._call('horizon', head.q, head.v, H, t0, torque, command)
        self._finish(row, one)

    # -- one-step predictions in batches (Predictor.predict_steps)
    def _queue_step(self, row):
        """Queue ``row``'s one step; a batch runs when full or when the inputs' kind changes."""
        t0 = row.head.t
        if self.cfg.torque_source == 'zero':
            sel = None
        else:
            sel = self._input_rows(t0, row.nxt.t + 2 * _EPS_T, t_at=row.nxt.t)  # as above
        kind = sel is not None
        if self.step_queue and kind != self.step_queue_kind:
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
        rows = self.step_queue
        if not rows:
            return
        self.step_queue = []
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
            torque, command = self._schedule(times, vals)
        Q = np.empty((n, self.model.nq))
        V = np.empty((n, self.nv))
        for k, r in enumerate(rows):
            Q[k] = r.head.q
            V[k] = r.head.v
        job = _StepBatchJob(rows, self._predict_steps, (Q, V, DT, T0s),
                            {'torque': torque, 'command': command}, self.worker)
        previous, self.in_flight = self.in_flight, job
        if previous is not None:
            self._finish_batch(previous)

    def _quiesce(self):
        """Wait until the batch in flight (if any) is computed: the predictor is then free."""
        if self.in_flight is not None:
            self.in_flight.wait()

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
        for k, r in enumerate(rows):
            if batch is None:
                self._quiesce()   # (the next batch may be running: the predictor is shared)
                tq, cm = (None, None) if r.inputs is None else self._schedule(*r.inputs[1:])
                one = self._one_step(r.head.q, r.head.v, r.dt, r.head.t, tq, cm)
                self._horizon_of_failed_step(r, one, tq, cm)
            elif ok[k]:
                if seconds is not None:
                    self.time_one.push(float(seconds[k]))
                one = (batch.q[k], batch.v[k], batch.tau[k][act])
            else:
                self._fail('one_step', r.head.t, str(batch.message[k]))
                one = None
                if r.same:
                    tq, cm = ((None, None) if r.inputs is None
                              else self._schedule(*r.inputs[1:]))
                    self._horizon_of_failed_step(r, one, tq, cm)
            self._finish(r, one)

    def _account_batch(self, ok, info):
        """Work counters (per-row arrays ``info``) of the successful rows of a batch."""
        good = np.flatnonzero(ok)
        if not good.size:
            return
        acc = self.work.get('one_step')
        if acc is None:
            acc = self.work['one_step'] = {}
        for key, arr in info.items():
            if key == 'solve_time':
                continue
            vals = np.asarray(arr)[good].astype(float)
            a = acc.get(key)
            if a is None:
                a = acc[key] = [0.0, -math.inf, 0]
            a[0] += float(vals.sum())
            a[1] = max(a[1], float(vals.max()))
            a[2] += int(vals.size)

    def _horizon_of_failed_step(self, row, one, torque, command):
        """Predict the horizon on its own when it was the one step and that failed."""
        if row.same and one is None:
            row.same = False  # (the inputs of the one step: those of the horizon, H = dt)
            row.horizon = self._call('horizon', row.head.q, row.head.v, self.cfg.horizon,
                                     row.head.t, torque, command)

    def _finish(self, row, one):
        """Errors, traces and the sink record of one sample's predictions.

        ``one``: ``(q1, v1, tau1)`` of the one step, or None (failed); ``row.horizon``: the
        horizon's Trajectory (None: failed or none) unless ``row.same`` (the one step).
        """
        head, nxt, dt = row.head, row.nxt, row.dt
        t0 = head.t
        one_rec = None
        if one is not None:
            q1, v1, tau1 = one
            self.counts['predictions_one_step'] += 1
            dq1, dv1 = self._errors(nxt.q, nxt.v, q1, v1)
            self.one_lead += dt
            self.one_pos.push(dq1)
            self.one_vel.push(dv1)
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
        same = row.same and one is not None
        H = self.cfg.horizon
        if not row.full_horizon:
            self.counts['horizon_skipped_at_end'] += 1
        elif same or row.horizon is not None:
            self.counts['predictions_horizon'] += 1
            if same and len(targets) == 1:  # the common case, without arrays
                leads = (dt,)
                qh = vh = times = None
                if self.sink is not None or self.trace['t_h'].shape[0] > self.n_trace_h:
                    times, qh, vh = np.array([nxt.t]), q1[None], v1[None]
            else:
                times = np.array([s.t for s in targets])
                if same:  # (any target past t1 lies within 1 ns of t1 = t0 + H)
                    qh = np.repeat(q1[None], len(targets), 0)
                    vh = np.repeat(v1[None], len(targets), 0)
                else:  # within 1 ns of t0 + H
                    qh, vh = row.horizon.at(np.minimum(times, t0 + H))
                leads = times - t0
            if times is not None:  # (None: no sink and no trace room -- not needed)
                h_rec = (times, qh, vh)
            j = 0
            for ci, c in enumerate(self.cps):
                while j < len(targets) and leads[j] < c - _EPS_T:
                    j += 1
                if j == len(targets):
                    break
                if same and j == 0:  # the one step's errors
                    dq, dv = dq1, dv1
                else:
                    dq, dv = self._errors(targets[j].q, targets[j].v, qh[j], vh[j])
                self.h_pos.push(dq, ci)
                self.h_vel.push(dv, ci)
                self.h_lead[ci] += leads[j]
            k = self.n_trace_h
            if k < self.trace['t_h'].shape[0]:
                self.trace['t_h'][k] = times[-1]
                self.trace['qh_rec'][k] = self._joint_pos(targets[-1].q)
                self.trace['qh_pred'][k] = self._joint_pos(qh[-1])
                self.n_trace_h += 1
        if self.sink is not None and (one_rec is not None or h_rec is not None):
            self.sink(PredictionRecord(t0, getattr(head, 'log_ns', 0), one_rec, h_rec,
                                       self.origin_ns))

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

    def _run(self):
        cfg = self.cfg
        topics = cfg.topics
        src = self.source
        wanted = {topics['joint_states']: 'js'}
        if cfg.torque_source == 'command':
            wanted[topics['command']] = 'cmd'
        if self.odom is not None:
            wanted[topics['odom']] = 'odom'
        if src.topics is not None:
            self._check_topics(src.topics, wanted)
        span = None
        if src.start_ns is not None and src.end_ns is not None and src.end_ns > src.start_ns:
            span = (src.start_ns, src.end_ns)
        next_report = 0.0
        max_samples = cfg.max_samples
        for topic, msgtype, log_ns, msg in src.messages(wanted):
            self.counts['messages'] += 1
            kind = wanted[topic]
            if kind == 'js':
                if msgtype != JOINT_STATE:
                    raise ReplayInputError(f'{topic} has type {msgtype}, expected {JOINT_STATE}')
                self.on_joint_state(msg, log_ns)
            elif kind == 'cmd':
                if msgtype not in (JOINT_COMMAND, JOINT_TRAJECTORY):
                    raise ReplayInputError(f'{topic} has type {msgtype}, expected '
                                           f'{JOINT_TRAJECTORY} or {JOINT_COMMAND}')
                self.on_command(msg, msgtype, log_ns)
            else:
                if msgtype != ODOMETRY:
                    raise ReplayInputError(f'{topic} has type {msgtype}, expected {ODOMETRY}')
                self.on_odometry(msg, log_ns)
            if self.progress is not None and span is not None:
                frac = (log_ns - span[0]) / (span[1] - span[0])
                if frac >= next_report:
                    self.progress(min(frac, 1.0), self.counts['samples'])
                    next_report = frac + 0.001
            if max_samples is not None and self.counts['samples'] >= max_samples:
                break
        if src.topics is None:
            self._check_topics(src.topics_seen, wanted, partial=not src.complete)
        self._resolve(final=True)
        self._process(final=True)
        self._flush_steps()
        self._drain()
        if self.progress is not None:
            self.progress(1.0, self.counts['samples'])

    def _check_topics(self, present, wanted, partial=False):
        missing = [t for t in wanted if t not in present]
        if not missing:
            return
        if partial and self.counts['samples']:
            return
        listing = ', '.join(f'{t} [{ty}]' for t, ty in sorted(present.items())) or 'none'
        raise ReplayInputError(f'topics missing from the bag: {missing}; topics present: '
                               f'{listing} (set them with --joint-states-topic / '
                               '--command-topic / --odom-topic or topics: in the config)')

    def result(self, wall, method, bag):
        cfg = self.cfg
        horizon = []
        for ci, c in enumerate(self.cps):
            n = int(self.h_pos.counts[ci])
            horizon.append({'checkpoint': c,
                            'mean_lead': self.h_lead[ci] / n if n else math.nan,
                            'position': self.h_pos.summary(ci),
                            'velocity': self.h_vel.summary(ci)})
        work = {}
        for kind, keys in self.work.items():
            work[kind] = {k: {'mean': total / count, 'max': mx, 'total': total}
                          for k, (total, mx, count) in keys.items()}
        tr = {k: v[:(self.n_trace_h if k in ('t_h', 'qh_rec', 'qh_pred') else self.n_trace)]
              for k, v in self.trace.items()}
        tr['joints'] = self.joints
        warnings = []
        if not self.source.complete:
            warnings.append(f'bag damaged, replayed only what was read before: '
                            f'{self.source.error}')
        for key in ('nan_samples', 'invalid_samples', 'out_of_order', 'unsynced_samples',
                    'invalid_commands', 'failed_one_step', 'failed_horizon'):
            if self.counts[key]:
                warnings.append(f'{key}: {self.counts[key]}')
        if self.counts['samples'] == 0:
            warnings.append('no usable joint-state sample')
        last = self.last_t if self.counts['samples'] else math.nan
        return ReplayResult(
            robot=self.model.name, method=dict(method), predictor=describe_predictor(self.pred),
            bag=str(bag),
            topics=dict(cfg.topics), torque_source=cfg.torque_source, config=cfg.to_dict(),
            coordinates=self.coords, complete=self.source.complete, error=self.source.error,
            warnings=warnings, counts=dict(self.counts),
            one_step={'mean_lead': (self.one_lead / self.one_pos.count if self.one_pos.count
                                    else math.nan),
                      'position': self.one_pos.summary(), 'velocity': self.one_vel.summary()},
            horizon=horizon,
            solve_time={'one_step': self.time_one.summary(), 'horizon': self.time_h.summary()},
            work=work, time_span=(self.first_t if self.first_t is not None else math.nan, last),
            time_origin_ns=self.origin_ns,
            wall_time=wall, traces=tr, failures=self.failures)


def replay(bag, config=None, predictor=None, sink=None, progress=None):
    """Replay ``bag`` with ``config`` and return a :class:`ReplayResult`.

    Parameters
    ----------
    bag : path
        A bare ``.mcap`` file or a rosbag2 directory.
    config : ReplayConfig, optional
        Defaults to ``ReplayConfig()``.
    predictor : object, optional
        Any object with the predictor interface (``model``, ``predict``); default: built from
        ``config.robot`` and ``config.method`` (:func:`~.config.make_predictor`).
    sink : callable, optional
        Called with every :class:`PredictionRecord` (e.g. an output-bag writer).
    progress : callable, optional
        Called as ``progress(fraction_of_bag_time, samples)`` now and then.

    Raises
    ------
    ReplayInputError
        Missing topics (the message lists those present), joint names not in the model,
        wrong message types.
    BagError
        A path that is no bag at all. A bag damaged after its start is *not* an exception:
        the result has ``complete = False`` and ``error`` set.
    """
    cfg = config if config is not None else ReplayConfig()
    if predictor is None:
        predictor = make_predictor(load_robot(cfg), cfg.method)
    source = BagSource(bag)
    start = time.perf_counter()
    rep = _Replayer(source, cfg, predictor, sink, progress)
    rep.run()
    return rep.result(time.perf_counter() - start, cfg.method, bag)
