# SPDX-License-Identifier: Apache-2.0
"""Message intake of the replay: stamps, the reorder window, base states (odometry, /tf).

ROS-free helpers of :mod:`.replayer`: :class:`Reorder` puts messages back in stamp order within
a window of joint-state samples; :class:`BaseStates` interpolates base states (lerp, slerp) to
joint-state times; :class:`TfBase` derives each /tf pose's twist (:func:`tf_twist`, the
replayer module's docstring).
"""

from collections import deque
from dataclasses import dataclass
import heapq
import math

import numpy as np
import pinocchio as pin

from dynamic_predictor.ros.conversions import InvalidInput

from .bagio import JOINT_COMMAND

__all__ = ['COMMAND_TYPES', 'EPS_T', 'FLOAT64_ARRAY', 'JOINT_STATE', 'JOINT_TRAJECTORY',
           'ODOMETRY', 'TF_MESSAGE', 'BaseStates', 'Reorder', 'Sample', 'TfBase', 'stamp_ns',
           'tf_twist']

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

