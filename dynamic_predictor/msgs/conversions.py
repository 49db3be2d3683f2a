# SPDX-License-Identifier: Apache-2.0
"""Conversions between ROS message fields and the arrays of the numerical core (no ROS).

One implementation, shared by the node and the offline replay harness.
"""

import math

import numpy as np


class InvalidInput(ValueError):
    """A message that cannot be used; the text says why."""



def joint_state_to_arrays(names, positions, velocities, efforts, model_joints):
    """Match a JointState's joints to the model's joints by name.

    Parameters
    ----------
    names, positions, velocities, efforts : sequences
        The message fields. ``velocities`` and ``efforts`` may be empty.
    model_joints : sequence of str
        The joint names of the model, in model order.

    Returns
    -------
    q, v, tau : ndarray or None
        Arrays in model order; ``v``/``tau`` are None when the message carries none.
        Extra joints in the message are ignored.

    Raises
    ------
    InvalidInput
        On mismatched array lengths, duplicate names, missing model joints or non-finite values.
    """
    n = len(names)
    if len(positions) != n:
        raise InvalidInput(f'{len(positions)} positions for {n} names')
    for field, values in (('velocity', velocities), ('effort', efforts)):
        if len(values) not in (0, n):
            raise InvalidInput(f'{len(values)} {field} values for {n} names')
    index = {}
    for i, name in enumerate(names):
        if name in index:
            raise InvalidInput(f'duplicate joint name {name!r}')
        index[name] = i
    missing = [j for j in model_joints if j not in index]
    if missing:
        if len(missing) == len(model_joints):
            raise InvalidInput(f'no joint of the model in the message (got {list(names)[:5]}...)')
        raise InvalidInput(f'joints missing from the message: {missing}')
    order = np.fromiter((index[j] for j in model_joints), dtype=np.intp, count=len(model_joints))

    def pick(values, field):
        if len(values) == 0:
            return None
        out = np.asarray(values, dtype=float)[order]
        if not np.all(np.isfinite(out)):
            bad = [model_joints[i] for i in np.flatnonzero(~np.isfinite(out))]
            raise InvalidInput(f'non-finite {field} for joints {bad}')
        return out

    return pick(positions, 'position'), pick(velocities, 'velocity'), pick(efforts, 'effort')


NS_PER_S = 1_000_000_000


def stamp_to_seconds(stamp):
    """Return a builtin_interfaces/Time as float seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def stamp_to_ns(stamp):
    """Return a builtin_interfaces/Time (or Duration) as integer nanoseconds (exact)."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp_fields(ns):
    """Split integer nanoseconds into (sec, nanosec) for builtin_interfaces/Time (exact)."""
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return sec, nanosec


def seconds_to_stamp_fields(t):
    """Split float seconds into (sec, nanosec) for builtin_interfaces/Time."""
    sec = math.floor(t)
    nanosec = int(round((t - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return int(sec), nanosec


# ------------------------------------------------------------------------------------------
# Commands: dynamic_predictor_interfaces/JointCommand (a JointTrajectory:
# dynamic_predictor.trajectory_command)
# ------------------------------------------------------------------------------------------
def _model_order(names, model_joints, what):
    """Return ``(rows, cols)``: message index and model index of every commanded joint."""
    index = {}
    for i, name in enumerate(names):
        if name in index:
            raise InvalidInput(f'{what}: duplicate joint name {name!r}')
        index[name] = i
    unknown = [n for n in names if n not in set(model_joints)]
    if unknown:
        raise InvalidInput(f'{what}: joints not in the model: {unknown}')
    cols = [k for k, j in enumerate(model_joints) if j in index]
    rows = [index[model_joints[k]] for k in cols]
    return np.asarray(rows, dtype=np.intp), np.asarray(cols, dtype=np.intp)


def _field(values, n, name, what):
    if len(values) not in (0, n):
        raise InvalidInput(f'{what}: {len(values)} {name} values for {n} names')
    out = np.asarray(values, dtype=float)
    if out.size and not _all_finite(out):
        raise InvalidInput(f'{what}: non-finite {name}')
    return out


def joint_command_to_arrays(names, position, velocity, kp, kd, effort_ff, model_joints):
    """Convert a JointCommand's fields to actuator arrays in model joint order.

    Returns ``(q_des, v_des, tau_ff, kp, kd)``, each of ``len(model_joints)``. Joints absent
    from the message get no actuator torque (all five zero). As the message definition says,
    an empty ``effort_ff``/``kp``/``kd`` means 0 and an empty ``position``/``velocity`` means
    no target: the matching gain (``kp``/``kd``) is then 0.

    Raises
    ------
    InvalidInput
        On unknown or duplicate joint names, wrong field lengths or non-finite values.
    """
    what = 'JointCommand'
    n = len(names)
    rows, cols = _model_order(names, model_joints, what)
    m = len(model_joints)
    out = [np.zeros(m) for _ in range(5)]
    fields = [_field(v, n, f, what) for v, f in ((position, 'position'),
                                                 (velocity, 'velocity'),
                                                 (effort_ff, 'effort_ff'), (kp, 'kp'),
                                                 (kd, 'kd'))]
    for arr, src in zip(out, fields):
        if src.size:
            arr[cols] = src[rows]
    q_des, v_des, tau_ff, kp_o, kd_o = out
    if fields[0].size == 0:
        kp_o[:] = 0.0
    if fields[1].size == 0:
        kd_o[:] = 0.0
    return q_des, v_des, tau_ff, kp_o, kd_o


# ------------------------------------------------------------------------------------------
# Odometry (nav_msgs/Odometry) <-> Pinocchio free-flyer state
# ------------------------------------------------------------------------------------------
def odometry_to_base_state(position, orientation, linear, angular):
    """Return the free-flyer ``(q_base (7), v_base (6))`` of an Odometry message.

    REP 105 / nav_msgs: the pose is the child (base) frame in the parent (world/odom) frame;
    the twist is expressed in the child frame. Pinocchio's free-flyer ``q = [p, qx, qy, qz,
    qw]`` and ``v = [linear, angular]`` in the base frame -- so the twist maps one to one, and
    the quaternion is normalized. Arguments are objects with ``x, y, z`` (``w``) fields.

    Raises
    ------
    InvalidInput
        On non-finite values or a zero quaternion.
    """
    return base_state_from_arrays(
        (position.x, position.y, position.z, orientation.x, orientation.y, orientation.z,
         orientation.w), (linear.x, linear.y, linear.z, angular.x, angular.y, angular.z))


def base_state_from_arrays(pose, twist):
    """Return the free-flyer state of an Odometry pose and twist given as sequences.

    ``pose = [x, y, z, qx, qy, qz, qw]``, ``twist = [vx, vy, vz, wx, wy, wz]`` (the message's
    fields in order, e.g. from a decoder of the raw bytes); the rules and errors of
    :func:`odometry_to_base_state`, which calls it.
    """
    q = np.array(pose, dtype=float)
    v = np.array(twist, dtype=float)
    if not (_all_finite(q) and _all_finite(v)):
        raise InvalidInput('Odometry: non-finite pose or twist')
    quat = q[3:7]
    norm = math.sqrt(quat.dot(quat))  # what np.linalg.norm computes for a vector
    if norm < 1e-9:
        raise InvalidInput('Odometry: zero quaternion')
    q[3:7] /= norm
    return q, v


# ------------------------------------------------------------------------------------------
# Joint coordinates <-> Pinocchio configuration
# ------------------------------------------------------------------------------------------
class ConfigurationMap:
    """Joint coordinates (``model.joint_names`` order) <-> Pinocchio ``q``/``v``.

    ``model`` is a :class:`~dynamic_predictor.model.RobotModel` (only ``nq``, ``nv``,
    ``joints`` and ``floating_base`` are used). Continuous joints take an angle and are stored
    as (cos, sin); the free-flyer pose ``q_base`` (7) and twist ``v_base`` (6) are required
    for a floating base. The index maps are computed once.
    """

    def __init__(self, model):
        self.nq, self.nv = model.nq, model.nv
        self.floating = bool(model.floating_base)
        joints = list(model.joints)
        cont = np.array([j.kind == 'continuous' for j in joints], dtype=bool)
        self.iq = np.array([j.idx_q for j in joints], dtype=np.intp)
        self.iv = np.array([j.idx_v for j in joints], dtype=np.intp)
        self.cont = cont
        self.any_cont = bool(cont.any())
        self.lin = ~cont

    def to_q(self, q_joints, q_base=None):
        """Return Pinocchio ``q`` (nq)."""
        q = np.zeros(self.nq)
        qj = np.asarray(q_joints, dtype=float)
        if self.any_cont:
            q[self.iq[self.lin]] = qj[self.lin]
            c = self.iq[self.cont]
            q[c] = np.cos(qj[self.cont])
            q[c + 1] = np.sin(qj[self.cont])
        else:
            q[self.iq] = qj
        if self.floating:
            if q_base is None:
                raise InvalidInput('a floating-base robot needs the base pose')
            q[:7] = q_base
        return q

    def to_v(self, v_joints, v_base=None):
        """Return Pinocchio ``v`` (nv)."""
        v = np.zeros(self.nv)
        v[self.iv] = v_joints
        if self.floating:
            if v_base is None:
                raise InvalidInput('a floating-base robot needs the base twist')
            v[:6] = v_base
        return v

    def joints_q(self, q):
        """Return the joint positions of ``q`` (angles for continuous joints)."""
        out = np.asarray(q, dtype=float)[self.iq]
        if self.any_cont:
            c = self.iq[self.cont]
            out[self.cont] = np.arctan2(q[c + 1], q[c])
        return out

    def joints_v(self, v):
        """Return the joint rates of ``v``."""
        return np.asarray(v, dtype=float)[self.iv]


def joints_to_configuration(model, q_joints, q_base=None):
    """Return Pinocchio ``q`` from joint positions (see :class:`ConfigurationMap`)."""
    return ConfigurationMap(model).to_q(q_joints, q_base)


def joints_to_velocity(model, v_joints, v_base=None):
    """Return Pinocchio ``v`` from joint rates and the base twist."""
    return ConfigurationMap(model).to_v(v_joints, v_base)


def configuration_to_joints(model, q):
    """Return the joint positions (model joint order) of a Pinocchio ``q``.

    Continuous joints give their angle.
    """
    return ConfigurationMap(model).joints_q(q)


def velocity_to_joints(model, v):
    """Return the joint rates (model joint order) of a Pinocchio ``v``."""
    return ConfigurationMap(model).joints_v(v)


def _all_finite(x):
    """Return True when every entry of the float array ``x`` is finite (fast path: the sum)."""
    return math.isfinite(float(x.sum())) or bool(np.all(np.isfinite(x)))


class JointStateMatcher:
    """:func:`joint_state_to_arrays` for a stream of messages, with the name matching cached.

    ``JointStateMatcher(model_joints)(names, positions, velocities, efforts)`` returns and
    raises exactly what ``joint_state_to_arrays(names, ..., model_joints)`` does; while the
    ``names`` stay the same as in the previous message, the name matching is not redone
    (a 1 kHz stream repeats its names).
    """

    def __init__(self, model_joints):
        self.model_joints = list(model_joints)
        self._names = None
        self._order = None

    def __call__(self, names, positions, velocities, efforts):
        """Return ``(q, v, tau)`` in model order (``v``/``tau`` None when absent)."""
        n = len(names)
        if self._names is None or names != self._names:
            out = joint_state_to_arrays(names, positions, velocities, efforts,
                                        self.model_joints)
            index = {name: i for i, name in enumerate(names)}
            self._order = np.fromiter((index[j] for j in self.model_joints), dtype=np.intp,
                                      count=len(self.model_joints))
            self._names = list(names)
            return out
        if (len(positions) != n or len(velocities) not in (0, n)
                or len(efforts) not in (0, n)):
            return joint_state_to_arrays(names, positions, velocities, efforts,
                                         self.model_joints)
        order = self._order
        res = []
        for values in (positions, velocities, efforts):
            if len(values) == 0:
                res.append(None)
                continue
            arr = np.asarray(values, dtype=float)[order]
            if not _all_finite(arr):
                return joint_state_to_arrays(names, positions, velocities, efforts,
                                             self.model_joints)
            res.append(arr)
        return res[0], res[1], res[2]

