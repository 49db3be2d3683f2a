# SPDX-License-Identifier: Apache-2.0
"""Message intake of the replay: stamps, the reorder window, base states (odometry, /tf).

:class:`Intake` turns the messages into samples and command entries. Its helpers:
:class:`Reorder` puts messages back in stamp order within a window of joint-state samples;
:class:`BaseStates` interpolates base states (lerp, slerp) to joint-state times;
:class:`TfBase` derives each /tf pose's twist (:func:`tf_twist`, the replayer module's
docstring).
"""

from collections import deque
from dataclasses import dataclass
import heapq
import math

import numpy as np
import pinocchio as pin

from dynamic_predictor.msgs.codecs import FastOdometry, FastTransformStamped
from dynamic_predictor.msgs.conversions import (
    base_state_from_arrays, InvalidInput, joint_command_to_arrays, JointStateMatcher,
    odometry_to_base_state)

from .reader import JOINT_COMMAND
from .robot import read_controller_joints

__all__ = ['COMMAND_TYPES', 'EPS_T', 'FLOAT64_ARRAY', 'JOINT_STATE', 'JOINT_TRAJECTORY',
           'ODOMETRY', 'TF_MESSAGE', 'BaseStates', 'Intake', 'ReplayInputError', 'Reorder',
           'Sample', 'TfBase', 'stamp_ns', 'tf_twist']

JOINT_STATE = 'sensor_msgs/msg/JointState'
JOINT_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
ODOMETRY = 'nav_msgs/msg/Odometry'
FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
COMMAND_TYPES = (JOINT_TRAJECTORY, JOINT_COMMAND, FLOAT64_ARRAY)
EPS_T = 1e-9  # s; stamps are integer nanoseconds, so 1 ns decides "same time"


@dataclass
class Sample:
    """A joint-state sample: time, state (model coordinates), effort, index, log time."""

    t: float
    q: np.ndarray
    v: np.ndarray
    effort: np.ndarray | None
    index: int
    log_ns: int = 0
    effort_full: np.ndarray | None = None  # the effort as an nv vector, when needed
    gap_after: bool = False  # a gap to the next sample (no prediction across it)



def stamp_ns(stamp, log_ns, time_source):
    """Integer nanoseconds of a header stamp (0 or ``time_source: log``: the log time)."""
    if time_source == 'header' and (stamp.sec or stamp.nanosec):
        return stamp.sec * 1_000_000_000 + stamp.nanosec
    return int(log_ns)



class Reorder:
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
        """Add an event; return 'ok', 'reordered' or 'late' (kept out)."""
        if t < self.released - EPS_T:
            return 'late'
        status = 'reordered' if t < self.newest - EPS_T else 'ok'
        if t > self.newest:
            self.newest = t
        self.seq += 1
        # (equal stamps: joint states first -- the state a command received then starts from)
        heapq.heappush(self.heap, (t, kind != 'js', self.seq, kind, payload))
        if kind == 'js':
            self.n_js += 1
        return status

    def ready(self, final=False):
        """Yield the events that can no longer be overtaken (all of them: ``final``)."""
        heap = self.heap
        while heap and (final or self.n_js > self.window or len(heap) > self.cap):
            t, _, _, kind, payload = heapq.heappop(heap)
            if kind == 'js':
                self.n_js -= 1
            self.released = t
            yield t, kind, payload


class BaseStates:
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
        if not buf or buf[0][0] > t + EPS_T:
            return 'miss' if buf else 'wait'
        t0, q0, v0 = buf[0]
        if abs(t0 - t) <= EPS_T:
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


class TfBase:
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
        if self.last and t <= self.last[-1][0] + EPS_T:
            return None  # (not later than the previous pose: ignored)
        self.last.append((t, qb, pin.XYZQUATToSE3(qb)))
        if len(self.last) < 3:
            return None
        (t0, _, T0), (t1, q1, T1), (t2, _, T2) = self.last
        return t1, q1, tf_twist(t0, T0, t1, T1, t2, T2)



class ReplayInputError(ValueError):
    """The bag cannot be replayed with this configuration (missing topics, joints, ...)."""


class Intake:
    """The messages of a bag made samples and command entries.

    :meth:`push` stamps a message (seconds since the first message's stamp) and puts it into
    the reorder window; what the window releases is dispatched by kind: joint states become
    :class:`Sample` objects (with the base state of a floating base, from odometry or /tf)
    handed to ``on_sample`` in time order; commands become the entries of ``inputs``
    (:class:`~.schedules.Inputs`). Counters and failures go to ``acc``
    (:class:`~.accounting.Accounting`).
    """

    def __init__(self, config, model, acc, inputs, robot_choice, on_sample):
        self.cfg = config
        self.model = m = model
        self.acc = acc
        self.counts = acc.counts
        self.inputs = inputs
        self.robot_choice = robot_choice
        self.on_sample = on_sample
        self.joints = list(m.joint_names)
        self.nj = len(self.joints)
        self.nv = m.nv
        self.act_v = np.array([j.idx_v for j in m.joints], dtype=int)
        self.kp = np.asarray(m.kp, dtype=float)[self.act_v]
        self.kd = np.asarray(m.kd, dtype=float)[self.act_v]
        self.cmap = acc.cmap
        self.matcher = JointStateMatcher(self.joints)
        self.reorder = Reorder(config.reorder_window)
        self.pending = deque()
        self.last_state = None        # (t, q, v, effort) of the last joint state, joint order
        self.command_index = None     # Float64MultiArray data -> velocity coordinates
        self.last_command_t = -math.inf
        self.odom = BaseStates(config.odom_max_gap) if m.floating_base else None
        self.base_kind = None         # 'odom' | 'tf': the base-pose source in use
        self.tf_base = TfBase()
        self.tf_child = None          # the /tf child frame of the base (set by the replayer)
        self.last_t = -math.inf
        self.origin_ns = None
        self.names_checked = None

    def _seconds(self, ns):
        """Seconds since the replay's time origin (the first message's stamp).

        Stamps are subtracted as integers: float seconds since 1970 resolve only ~0.2 us.
        """
        if self.origin_ns is None:
            self.origin_ns = ns
        return (ns - self.origin_ns) * 1e-9

    def push(self, kind, msgtype, msg, log_ns):
        """Stamp a message and put it into the reorder window; dispatch what is ready."""
        ts = self.cfg.time_source
        if kind == 'tf':
            tr = self._base_transform(msg)
            if tr is None:
                self.counts['tf_without_base'] += 1
                return
            ns = stamp_ns(tr.header.stamp, log_ns, ts)
            payload = (tr, log_ns)
        elif kind == 'cmd' and msgtype == FLOAT64_ARRAY:
            ns = int(log_ns)  # (no header)
            payload = (msg, msgtype, log_ns)
        else:
            ns = stamp_ns(msg.header.stamp, log_ns, ts)
            payload = (msg, msgtype, log_ns)
        t = self._seconds(ns)
        status = self.reorder.push(t, kind, payload)
        if status == 'late':
            self._late(t, kind, payload)
        elif status == 'reordered':
            self.counts['reordered'] += 1
        for item in self.reorder.ready():
            self._dispatch(*item)

    def flush(self):
        """Dispatch every event still in the reorder window (the end of the bag)."""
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

    def on_joint_state(self, t, msg, msgtype, log_ns):
        """Take a JointState: checked, matched to the model's joints, then a sample."""
        c = self.counts
        c['joint_states'] += 1
        if self.names_checked != msg.name:  # (a list, as names_checked; else checked anew)
            missing = [j for j in self.joints if j not in set(msg.name)]
            if missing and c['samples']:
                # after good samples: a damaged message (bags without CRCs) or a foreign
                # publisher -- unusable, counted, not fatal
                self.acc.invalid('joints missing')
                self.acc.note('joint_state', None, f'joints missing: {missing}')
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
                self.acc.invalid(text.split(':')[-1].strip() if ':' in text else text)
            return
        if vj is None:
            self.acc.invalid('no velocities (JointState.velocity empty)')
            return
        if self.cfg.torque_source == 'effort' and eff is None:
            self.acc.invalid('no efforts (JointState.effort empty; torque_source: effort)')
            return
        if t <= self.last_t + EPS_T:
            c['duplicate_samples' if t >= self.last_t - EPS_T else 'out_of_order'] += 1
            return
        self.last_t = t
        self.last_state = (t, qj, vj, eff)
        self.pending.append((t, qj, vj, eff, log_ns))
        self.resolve()

    def on_odometry(self, t, msg):
        """Take an Odometry message as a base state."""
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
        self.resolve()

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
        """Take the base's /tf transform (its twist once the next one arrives)."""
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
            self.resolve()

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
        """Take a command message: an entry in effect from its stamp until the next one."""
        if msgtype == JOINT_TRAJECTORY:
            self.on_trajectory(t, msg, log_ns)
            return
        if msgtype == FLOAT64_ARRAY:
            if self.command_index is None:
                self.command_index = self._effort_command_joints()
            self.inputs.kind = 'effort'
            data = np.asarray(msg.data, dtype=float)
            if data.size != self.command_index.size or not np.all(np.isfinite(data)):
                self.counts['invalid_commands'] += 1
                return
            cmd = np.zeros(self.nv)
            cmd[self.command_index] = data
        else:
            self.inputs.kind = 'actuator'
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
        self.inputs.replace_from(t)
        self.inputs.add(t, cmd)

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
        from .schedules import constant_pieces, held_entries  # (schedules imports this module)
        from dynamic_predictor.trajectory_command import (InvalidTrajectory,
                                                          trajectory_command)

        self.inputs.kind = 'actuator'
        self.inputs.msgtype = JOINT_TRAJECTORY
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
            self.acc.invalid_command(t, text)
            return
        self.last_command_t = t
        c['commands'] += 1
        self.inputs.replace_from(t)
        if constant_pieces(tc.command):
            for x, cmd in held_entries(tc, self.origin_ns, t, self.nj):
                self.inputs.add(x, cmd)
        else:
            self.inputs.add(t, tc.relative_to(self.origin_ns))  # seconds since the origin

    def resolve(self, final=False):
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
            s = Sample(t, q, v, eff, self.counts['samples'], log_ns)
            self.counts['samples'] += 1
            self.on_sample(s)
