# SPDX-License-Identifier: Apache-2.0
"""A JointTrajectory command as ros2_control's joint_trajectory_controller executes it.

The node (``~/command``) and the bag replay (recorded ``trajectory_msgs/JointTrajectory``)
both turn a trajectory message into actuator set points with :func:`trajectory_command`, and
pick the command in effect at a time with :class:`CommandHistory`. The semantics follow
``joint_trajectory_controller`` of ros2_controllers, Jazzy branch (``src/trajectory.cpp``:
``Trajectory::sample``, ``interpolate_between_points``, ``deduce_from_derivatives``;
``src/joint_trajectory_controller.cpp``: ``validate_trajectory_msg``, ``fill_partial_goal``,
``topic_callback``, ``update``; ``doc/trajectory.rst``), for a joint with an ``effort``
command interface, whose command is ``effort + PID(position error, velocity error)``. Here
the actuator is ``tau = tau_ff + kp (q_des - q) + kd (v_des - v)`` (the controller's PID with
``i = 0`` and its default ``ff_velocity_scale = 0``). No ROS here: plain numbers in, a
:class:`~dynamic_predictor.inputs.CommandSpline` out.

======================== ============================================ ======================
situation                ``'interpolate'`` (default; the              ``'hold'``
                         controller's ``interpolation_method:
                         splines``)
======================== ============================================ ======================
time origin ``start``    ``header.stamp``; a stamp of 0 means the     same
                         receipt time ("start now")
takes over               at receipt, replacing the active command     same
                         entirely (Jazzy "forgets the old
                         trajectory"), even when ``start`` is later
receipt → first point    a spline from the current state at receipt   point 0 held
(``start + t_0``)        (q, v; acceleration 0; ``current_effort``)
                         to point 0; none if point 0 is already due
point i → point i+1      positions only: linear; with velocities:     point i held
                         cubic; with velocities and accelerations:
                         quintic (the fields both ends carry decide)
after the last point     the last point held: its positions,          the last point held
                         velocities (zero, see below), effort
``v_des``                the spline's derivative (after the end: the  the point's velocities
                         last point's velocities)                     (0 when empty)
``tau_ff``               the points' effort, linear between points    the point's effort
                         (start: ``current_effort``); empty = 0
missing joints           rejected (``allow_partial_joints_goal``      same
                         false, the controller's default); when
                         allowed: held at the current position,
                         velocity, acceleration and effort 0
======================== ============================================ ======================

Before its receipt a command is not in effect (:class:`CommandHistory` gives the one that
is); its spline holds its first knot there. ``'hold'`` is the zero-order hold of the points;
the controller's ``interpolation_method: none`` differs from it (it commands the state at
receipt until point 0 is due, then the *next* point of each segment).

Rejected with :class:`InvalidTrajectory` (the controller rejects the same and keeps its
active trajectory): no joint names, an unknown or duplicate joint, missing joints (unless
``allow_partial_joints_goal``), no points, positions missing or of the wrong length,
velocities / accelerations / effort neither empty nor of the right length, accelerations
without velocities (the controller's interpolation has no case for them), non-finite values,
a negative first ``time_from_start`` or one not strictly increasing, a last point moving
faster than ``float`` epsilon (unless ``allow_nonzero_velocity_at_trajectory_end``, the
controller's default false) and, with a non-zero stamp, a trajectory that ends before its
receipt. The controller takes a new message at its next control update and interpolates
from the state it reads then; here that instant is the receipt time and the state is the one
given. Continuous-joint wrap-around and ``cmd_timeout`` are not modelled.

Times are integer nanoseconds (ROS ``Time``/``Duration``); a spline's time axis is seconds
since one instant, obtained from exact integer differences (a float of epoch seconds,
~1.8e9 s, resolves only ~2e-7 s and is never formed).
"""

from bisect import bisect_right, insort_right
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from dynamic_predictor.inputs import CommandSpline, PiecewisePolynomial

NS_PER_S = 1_000_000_000
INTERPOLATE = 'interpolate'
HOLD = 'hold'
MODES = (INTERPOLATE, HOLD)
# The controller rejects a last point with |velocity| above single-precision epsilon.
END_VELOCITY_TOL = float(np.finfo(np.float32).eps)
# Quintic pieces (positions, velocities, accelerations at both ends) are the highest degree.
MAX_DEGREE = 5
# A command with one knot is one constant piece of this length (then held): a
# PiecewisePolynomial needs two breaks.
SINGLE_PIECE_S = 1.0


class InvalidTrajectory(ValueError):
    """A trajectory message that the trajectory controller would reject; says why."""


class TrajectoryPoint(NamedTuple):
    """One ``trajectory_msgs/JointTrajectoryPoint`` as plain data (fields may be empty)."""

    time_from_start_ns: int
    positions: Sequence[float] = ()
    velocities: Sequence[float] = ()
    accelerations: Sequence[float] = ()
    effort: Sequence[float] = ()


@dataclass(frozen=True)
class TrajectoryCommand:
    """A trajectory message made actuator set points.

    ``command``: a :class:`CommandSpline` over the model's actuated joints whose time axis is
    seconds since ``start_ns`` (the instant ``time_from_start`` counts from: the header stamp,
    or the receipt when the stamp is 0). ``receipt_ns``: when it took over. ``knot_ns``: the
    absolute times of the knots (the receipt first when a start segment leads to point 0);
    the last point is held from ``end_ns`` on.
    """

    command: CommandSpline
    start_ns: int
    receipt_ns: int
    knot_ns: tuple
    mode: str

    @property
    def end_ns(self):
        """Time of the last point (held after it)."""
        return self.knot_ns[-1]

    def relative_to(self, reference_ns):
        """Return the same command on the axis of seconds since ``reference_ns`` (integer ns)."""
        offset_ns = self.start_ns - _integer_ns(reference_ns, 'reference time')
        if offset_ns == 0:
            return self.command
        return self.command.shifted(offset_ns / NS_PER_S)


class CommandHistory:
    """Commands by the time they take effect: which one is in effect when.

    The controller's topic rule: a valid new message replaces the active one entirely from
    its receipt on (an invalid one, rejected by :func:`trajectory_command`, changes nothing),
    so the command in effect at ``t`` is the one received last at or before ``t``. Commands
    may be added out of receipt order (a bag logs some late); on equal receipt times the one
    added later wins. ``maxlen``: keep only that many (the latest received). ``key``: the
    instant (integer ns) a command takes effect, by default its ``receipt_ns`` (a
    :class:`TrajectoryCommand`); the node keeps its JointCommands, in effect from their
    stamps, in the same history.
    """

    def __init__(self, maxlen=None, key=None):
        if maxlen is not None and maxlen < 1:
            raise ValueError('maxlen must be at least 1 (or None)')
        self.maxlen = maxlen
        self._key = _receipt if key is None else key
        self._commands = []

    def __len__(self):
        return len(self._commands)

    def add(self, command):
        """Record ``command`` at the instant it takes effect (``key(command)``)."""
        try:
            t_ns = self._key(command)
        except AttributeError:
            raise TypeError(f'{type(command).__name__} has no instant it takes effect (a '
                            'TrajectoryCommand, or the key given)') from None
        _integer_ns(t_ns, 'the instant a command takes effect', TypeError)
        insort_right(self._commands, command, key=self._key)
        if self.maxlen is not None and len(self._commands) > self.maxlen:
            del self._commands[0]

    def at(self, t_ns):
        """Return the command in effect at ``t_ns`` (integer ns); None before the first."""
        i = bisect_right(self._commands, _integer_ns(t_ns, 'time'), key=self._key)
        return self._commands[i - 1] if i else None

    def forget_before(self, t_ns):
        """Forget the commands replaced before ``t_ns`` (the one in effect then stays)."""
        i = bisect_right(self._commands, _integer_ns(t_ns, 'time'), key=self._key)
        if i > 1:
            del self._commands[:i - 1]

    def keep_between(self, lo_ns, hi_ns):
        """Forget every command taking effect outside ``[lo_ns, hi_ns]``."""
        key = self._key
        self._commands = [c for c in self._commands if lo_ns <= key(c) <= hi_ns]

    def clear(self):
        """Forget every command (for example after the clock jumped back)."""
        self._commands.clear()


def _receipt(command):
    return command.receipt_ns


def trajectory_command(joint_names, points, stamp_ns, receipt_ns, model_joints,
                       current_positions, current_velocities, kp, kd, *,
                       current_effort=None, mode=INTERPOLATE, allow_partial_joints_goal=False,
                       allow_nonzero_velocity_at_trajectory_end=False):
    """Turn one JointTrajectory message into the set points a trajectory controller follows.

    Parameters
    ----------
    joint_names : sequence of str
        The message's ``joint_names``.
    points : sequence of :class:`TrajectoryPoint` (or 5-tuples in its field order)
        The message's points; ``time_from_start_ns`` integer nanoseconds, the other fields
        sequences of floats, each empty or one value per message joint.
    stamp_ns, receipt_ns : int
        The header stamp (0: start at receipt) and the time the message was received.
    model_joints : sequence of str
        The model's actuated joints: the order of every output array.
    current_positions, current_velocities : array_like (len(model_joints),)
        The joints' state at receipt, where the start segment begins (velocities None: 0).
    kp, kd : float or array_like (len(model_joints),)
        The PD gains of the command.
    current_effort : array_like, optional
        Where the feed-forward effort of the start segment begins (the controller starts it
        at the joint's effort command); default 0.
    mode : {'interpolate', 'hold'}
        See the module's table.
    allow_partial_joints_goal, allow_nonzero_velocity_at_trajectory_end : bool
        The controller's parameters of the same name (defaults as there).

    Returns
    -------
    TrajectoryCommand

    Raises
    ------
    InvalidTrajectory
        On a message the controller rejects (the reason is the message).
    ValueError
        On a bad mode, current state or gains (the caller's data, not the message's).
    """
    if mode not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
    model_joints = list(model_joints)
    m = len(model_joints)
    q_now = _state(current_positions, m, 'current_positions')
    v_now = np.zeros(m) if current_velocities is None else _state(current_velocities, m,
                                                                  'current_velocities')
    e_now = np.zeros(m) if current_effort is None else _state(current_effort, m,
                                                              'current_effort')
    kp, kd = (_state(_per_joint(g, m, name), m, name) for g, name in ((kp, 'kp'), (kd, 'kd')))
    stamp_ns = _integer_ns(stamp_ns, 'header stamp', InvalidTrajectory)
    receipt_ns = _integer_ns(receipt_ns, 'receipt time')
    if stamp_ns < 0:
        raise InvalidTrajectory(f'JointTrajectory: negative header stamp {stamp_ns} ns')

    cols, missing = _joint_columns(joint_names, model_joints, allow_partial_joints_goal)
    tfs, q, v, a, eff, has_v, has_a, has_eff = _points(points, cols, missing, q_now, m)
    if not allow_nonzero_velocity_at_trajectory_end:
        fast = np.abs(v[-1]) > END_VELOCITY_TOL
        if has_v[-1] and np.any(fast):
            names = [model_joints[j] for j in np.flatnonzero(fast)]
            raise InvalidTrajectory(
                f'JointTrajectory: the last point moves (velocity {v[-1][fast].tolist()} of '
                f'{names}); the trajectory controller rejects this unless '
                'allow_nonzero_velocity_at_trajectory_end')
    start_ns = receipt_ns if stamp_ns == 0 else stamp_ns
    times = [start_ns + t for t in tfs]
    if stamp_ns != 0 and times[-1] < receipt_ns:
        raise InvalidTrajectory(
            f'JointTrajectory: ends {(receipt_ns - times[-1]) / NS_PER_S:.9f} s before its '
            'receipt (stamp + last time_from_start)')

    if mode == HOLD:
        command = _held(times, start_ns, q, v, eff, has_eff, kp, kd)
        return TrajectoryCommand(command, start_ns, receipt_ns, tuple(times), mode)
    if receipt_ns < times[0]:                    # the start segment, from the current state
        times = [receipt_ns] + times
        q, v = np.vstack([q_now, q]), np.vstack([v_now, v])
        a, eff = np.vstack([np.zeros(m), a]), np.vstack([e_now, eff])
        has_v, has_a = np.r_[has_v[0], has_v], np.r_[has_a[0], has_a]
        has_eff = has_eff or current_effort is not None
    command = _interpolated(times, start_ns, q, v, a, eff, has_v, has_a, has_eff, kp, kd)
    return TrajectoryCommand(command, start_ns, receipt_ns, tuple(times), mode)


# ------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------
def _integer_ns(value, what, error=ValueError):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise error(f'{what} must be integer nanoseconds, got {value!r}')
    return int(value)


def _per_joint(gain, m, name):
    gain = np.asarray(gain, dtype=float)
    if gain.ndim == 0:
        return np.full(m, float(gain))
    return gain


def _state(values, m, name):
    arr = np.array(values, dtype=float)
    if arr.shape != (m,):
        raise ValueError(f'{name}: shape {arr.shape}, expected ({m},)')
    if not np.isfinite(arr).all():
        raise ValueError(f'{name}: non-finite values')
    return arr


def _joint_columns(joint_names, model_joints, allow_partial):
    """Model column of each message joint, and the model columns the message lacks."""
    key = (tuple(joint_names), tuple(model_joints), bool(allow_partial))
    cached = _COLUMNS.get(key)
    if cached is None:
        cached = _columns(*key)
        if len(_COLUMNS) >= _COLUMNS_CACHE:
            _COLUMNS.pop(next(iter(_COLUMNS)))
        _COLUMNS[key] = cached
    return cached


#: joint orders already mapped to model columns (a recording repeats one or a few orders)
_COLUMNS = {}
_COLUMNS_CACHE = 64


def _columns(names, model_joints, allow_partial):
    if not names:
        raise InvalidTrajectory('JointTrajectory: no joint names')
    seen, duplicates = set(), []
    for name in names:
        if name in seen and name not in duplicates:
            duplicates.append(name)
        seen.add(name)
    if duplicates:
        raise InvalidTrajectory(f'JointTrajectory: duplicate joint names {duplicates}')
    index = {name: j for j, name in enumerate(model_joints)}
    unknown = [name for name in names if name not in index]
    if unknown:
        raise InvalidTrajectory(f'JointTrajectory: joints {unknown} are not in the model '
                                f'(its joints: {list(model_joints)})')
    missing = [j for j, name in enumerate(model_joints) if name not in seen]
    if missing and not allow_partial:
        raise InvalidTrajectory(
            f'JointTrajectory: joints {[model_joints[j] for j in missing]} are missing '
            '(a partial goal; allow_partial_joints_goal is off)')
    cols = np.array([index[name] for name in names], dtype=int)
    cols.flags.writeable = False  # (shared by every message with this joint order)
    gone = np.array(missing, dtype=int)
    gone.flags.writeable = False
    return cols, gone


def _field(values, n, name, i, required):
    """Point ``i``'s field as an array of ``n``, or None when empty (and allowed).

    Finiteness is checked by :func:`_points` over all points at once.
    """
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InvalidTrajectory(f'JointTrajectory: point {i}: {name} are not numbers') from None
    if arr.ndim != 1:
        raise InvalidTrajectory(f'JointTrajectory: point {i}: {name} must be a flat sequence')
    if arr.size == 0 and not required:
        return None
    if arr.size != n:
        raise InvalidTrajectory(f'JointTrajectory: point {i}: {arr.size} {name} for {n} '
                                'joint names')
    return arr


def _points(points, cols, missing, q_now, m):
    """Return the points in model order: times (ns) and (P, m) arrays with field flags.

    A missing joint (a partial goal) holds its current position with velocity, acceleration
    and effort 0, as the controller fills it.
    """
    points = list(points)
    if not points:
        raise InvalidTrajectory('JointTrajectory: no points')
    n, P = len(cols), len(points)
    tfs = []
    fields_pm = np.zeros((4, P, m))             # positions, velocities, accelerations, effort
    q, v, a, eff = fields_pm
    has_v, has_a = np.zeros(P, dtype=bool), np.zeros(P, dtype=bool)
    has_eff = False
    fields = len(TrajectoryPoint._fields)
    for i, point in enumerate(points):
        if len(point) != fields:
            raise InvalidTrajectory(f'JointTrajectory: point {i} is not '
                                    f'{TrajectoryPoint._fields}')
        t_ns, pos, vel, acc, effort = point
        t_ns = _integer_ns(t_ns, f'point {i}: time_from_start', InvalidTrajectory)
        if i == 0 and t_ns < 0:
            raise InvalidTrajectory(f'JointTrajectory: point 0: negative time_from_start '
                                    f'{t_ns} ns')
        if i > 0 and t_ns <= tfs[-1]:
            raise InvalidTrajectory(f'JointTrajectory: time_from_start not strictly increasing '
                                    f'at point {i} ({tfs[-1]} ns then {t_ns} ns)')
        tfs.append(t_ns)
        q[i, cols] = _field(pos, n, 'positions', i, required=True)
        for arr, flags, values, name in ((v, has_v, vel, 'velocities'),
                                         (a, has_a, acc, 'accelerations')):
            field = _field(values, n, name, i, required=False)
            if field is not None:
                arr[i, cols] = field
                flags[i] = True
        if has_a[i] and not has_v[i]:
            raise InvalidTrajectory(f'JointTrajectory: point {i}: accelerations without '
                                    'velocities')
        field = _field(effort, n, 'effort', i, required=False)
        if field is not None:
            eff[i, cols] = field
            has_eff = True
    # every number at once (the filled columns are the current state's: finite); the first
    # point and field with a non-finite value named
    if not np.isfinite(fields_pm).all():
        for i in range(P):
            for arr, name in ((q, 'positions'), (v, 'velocities'), (a, 'accelerations'),
                              (eff, 'effort')):
                if not np.isfinite(arr[i]).all():
                    raise InvalidTrajectory(f'JointTrajectory: point {i}: non-finite {name}')
    if missing.size:
        q[:, missing] = q_now[missing]
    return tfs, q, v, a, eff, has_v, has_a, has_eff


# ------------------------------------------------------------------------------------------
# Set points
# ------------------------------------------------------------------------------------------
def _breaks(times, start_ns):
    return np.array([(t - start_ns) / NS_PER_S for t in times])


def _held(times, start_ns, q, v, eff, has_eff, kp, kd):
    """Each point held from its time to the next; point 0 before, the last one after."""
    breaks = _breaks(times, start_ns)
    if breaks.size == 1:
        breaks = np.array([breaks[0], breaks[0] + SINGLE_PIECE_S])
        pieces = slice(0, 1)
    else:
        pieces = slice(0, -1)

    def held(values):  # (breaks and values validated: finite, breaks increasing)
        return PiecewisePolynomial._checked(breaks, values[pieces][:, None, :], values[0],
                                            values[-1])

    return CommandSpline(held(q), held(v), held(eff) if has_eff else None, kp, kd)


def _interpolated(times, start_ns, q, v, a, eff, has_v, has_a, has_eff, kp, kd):
    """Splines through the knots; each piece's degree set by the fields both ends carry."""
    K, m = q.shape
    if K == 1:                                   # one point, already due: held
        return _held(times, start_ns, q, v, eff, has_eff, kp, kd)
    coeffs = np.zeros((K - 1, MAX_DEGREE + 1, m))
    tau = np.zeros((K - 1, 2, m))
    for k in range(K - 1):
        T = (times[k + 1] - times[k]) / NS_PER_S     # exact integer difference, then seconds
        if has_a[k] and has_a[k + 1]:
            coeffs[k] = _quintic(T, q[k], v[k], a[k], q[k + 1], v[k + 1], a[k + 1])
        elif has_v[k] and has_v[k + 1]:
            coeffs[k, :4] = _cubic(T, q[k], v[k], q[k + 1], v[k + 1])
        else:
            coeffs[k, :2] = q[k], (q[k + 1] - q[k]) / T
        tau[k] = eff[k], (eff[k + 1] - eff[k]) / T
    breaks = _breaks(times, start_ns)
    v_end = v[-1] if has_v[-1] else np.zeros(m)
    q_pp = PiecewisePolynomial(breaks, coeffs, (q[0], q[-1]))
    rates = coeffs[:, 1:] * np.arange(1, MAX_DEGREE + 1)[None, :, None]
    v_pp = PiecewisePolynomial(breaks, rates, (v[0], v_end))
    tau_pp = PiecewisePolynomial(breaks, tau, (eff[0], eff[-1])) if has_eff else None
    return CommandSpline(q_pp, v_pp, tau_pp, kp, kd)


def _cubic(T, q0, v0, q1, v1):
    """Return the power-basis coefficients (4, m) of the cubic through the ends.

    Value and rate ``q0, v0`` at 0 and ``q1, v1`` at ``T``.
    """
    gap = q1 - q0 - v0 * T                       # what the rate at 0 alone does not cover
    dv = (v1 - v0) * T
    return np.array([q0, v0, (3.0 * gap - dv) / T ** 2, (dv - 2.0 * gap) / T ** 3])


def _quintic(T, q0, v0, a0, q1, v1, a1):
    """Return the power-basis coefficients (6, m) of the quintic through the ends.

    Value, rate and acceleration ``q0, v0, a0`` at 0 and ``q1, v1, a1`` at ``T``.
    """
    # What the quadratic q0 + v0 t + a0 t^2 / 2 misses at T, scaled by powers of T; the
    # coefficients x_k / T^k of t^3, t^4, t^5 solve the 3x3 system of the end conditions.
    r0 = q1 - (q0 + v0 * T + 0.5 * a0 * T ** 2)
    r1 = (v1 - (v0 + a0 * T)) * T
    r2 = (a1 - a0) * T ** 2
    x3 = 10.0 * r0 - 4.0 * r1 + 0.5 * r2
    x4 = -15.0 * r0 + 7.0 * r1 - r2
    x5 = 6.0 * r0 - 3.0 * r1 + 0.5 * r2
    return np.array([q0, v0, 0.5 * a0, x3 / T ** 3, x4 / T ** 4, x5 / T ** 5])
