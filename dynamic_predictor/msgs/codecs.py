# SPDX-License-Identifier: Apache-2.0
"""Serialized messages (little-endian CDR) <-> Python objects, without rclpy or rosbags.

Decoders return light objects with the field names of the ROS message classes (arrays are
read-only views of the bytes), or None for big-endian CDR, which the caller's full
deserializer reads; data that does not hold the definition raises
:class:`~.cdr.MalformedMessage` (a ``ValueError`` naming the type and what is wrong).
Encoders return the bytes ``rclpy.serialization.serialize_message`` gives (up to padding
bytes, which rclpy leaves uninitialised). One implementation for the node (raw
subscriptions and serialized publishing) and the replay (bag records); each is tested
against rclpy's (de)serialization and fuzzed in test_msgs_codecs.py.
"""

import struct

import numpy as np

from .cdr import (CdrReader, MalformedMessage, message_start, pad,
                  put_doubles, put_header, put_string, StringListCache)
from .conversions import NS_PER_S

__all__ = ['FastFloat64MultiArray', 'FastJointCommand', 'FastJointState',
           'FastJointTrajectory', 'FastJointTrajectoryPoint', 'FastOdometry',
           'FastTFMessage', 'FastTransformStamped', 'Float64MultiArrayDecoder',
           'JointStateDecoder', 'JointStateEncoder', 'JointTrajectoryDecoder',
           'MalformedMessage', 'ODOM_TWIST_OFFSET', 'OdometryDecoder', 'OdometryEncoder',
           'PredictionErrorEncoder', 'TFMessageDecoder', 'fast_decoders',
           'odometry_fields_from_cdr']


# ------------------------------------------------------------------------------------------
# sensor_msgs/JointState and dynamic_predictor_interfaces/JointCommand
# ------------------------------------------------------------------------------------------
class FastJointState:
    """A decoded sensor_msgs/JointState (same field names; arrays are read-only views)."""

    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')
    TYPE = 'JointState'
    FIELDS = ('position', 'velocity', 'effort')


class FastJointCommand:
    """A decoded dynamic_predictor_interfaces/JointCommand (same field names)."""

    __slots__ = ('header', 'name', 'position', 'velocity', 'kp', 'kd', 'effort_ff')
    TYPE = 'JointCommand'
    FIELDS = ('position', 'velocity', 'kp', 'kd', 'effort_ff')


class JointStateDecoder:
    """Decode ``sensor_msgs/msg/JointState`` without building message objects.

    About 4x faster than the generic deserializers on 1 kHz streams: the joint names are
    decoded once and reused while the bytes of the name list repeat
    (:class:`~.cdr.StringListCache`). ``JointStateDecoder(FastJointCommand)`` decodes
    ``JointCommand`` (the same layout: header, names, float64 arrays). Returns None for
    big-endian CDR; raises :class:`~.cdr.MalformedMessage` on malformed data.
    """

    def __init__(self, kind=FastJointState):
        self._kind = kind
        self._names = StringListCache()

    def __call__(self, data):
        """Return a :class:`FastJointState` (or the ``kind`` given) or None."""
        kind = self._kind
        r = CdrReader.open(data, kind.TYPE)
        if r is None:
            return None
        msg = kind()
        msg.header = r.header()
        msg.name = self._names.read(r, 'name')
        for field in kind.FIELDS:
            setattr(msg, field, r.doubles(field))
        r.finish()
        return msg


class JointStateEncoder:
    """Serialize ``sensor_msgs/msg/JointState`` of fixed joint names.

    ``JointStateEncoder(names)(sec, nanosec, frame_id, position, velocity, effort)`` returns
    the serialized message, for ``Publisher.publish(bytes)``: the node's predicted state is
    published so, without building the Python message and converting it to C. The name
    list is encoded once; ``position``, ``velocity``, ``effort`` are float arrays of
    ``len(names)`` entries (or empty).
    """

    def __init__(self, names):
        self.names = list(names)
        block = message_start()      # the names start 4-aligned: their bytes are fixed
        block += struct.pack('<I', len(self.names))
        for name in self.names:
            put_string(block, name)
        self._names = bytes(block[4:])

    def __call__(self, sec, nanosec, frame_id, position, velocity, effort):
        """Return the serialized message (bytes)."""
        out = message_start()
        put_header(out, sec, nanosec, frame_id)
        pad(out, 4)
        out += self._names
        for values in (position, velocity, effort):
            put_doubles(out, values)
        return bytes(out)


# ------------------------------------------------------------------------------------------
# dynamic_predictor_interfaces/PredictionError
# ------------------------------------------------------------------------------------------
class PredictionErrorEncoder:
    """Serialize ``dynamic_predictor_interfaces/msg/PredictionError``.

    ``PredictionErrorEncoder()(sec, nanosec, frame_id, offsets_ns, position_error,
    velocity_error)`` returns the message with that header, ``time_from_start = offsets_ns``
    (integer nanoseconds, non-negative) and the two error arrays (floats, one per point),
    for ``Publisher.publish(bytes)``: the node publishes one with every predicted state.
    """

    def __call__(self, sec, nanosec, frame_id, offsets_ns, position_error, velocity_error):
        """Return the serialized message (bytes)."""
        out = message_start()
        put_header(out, sec, nanosec, frame_id)
        pad(out, 4)
        offsets = [divmod(int(t), NS_PER_S) for t in offsets_ns]
        out += struct.pack(f'<I{2 * len(offsets)}i', len(offsets),
                           *(x for pair in offsets for x in pair))
        for values in (position_error, velocity_error):
            put_doubles(out, values)
        return bytes(out)


# ------------------------------------------------------------------------------------------
# nav_msgs/Odometry
# ------------------------------------------------------------------------------------------
#: bytes from ``pose.pose`` to ``twist.twist`` in a serialized nav_msgs/Odometry (the pose's
#: 7 doubles and its 36 covariance doubles)
ODOM_TWIST_OFFSET = 8 * (7 + 36)
_ODOM = struct.Struct('<85d')   # pose (7), its covariance (36), twist (6), its covariance (36)


def _odometry_layout(data):
    """Return ``(header, child_frame_id, pos)`` of serialized Odometry, or None (big-endian).

    ``pos``: the offset of ``pose.pose``; the 85 doubles after it fill the message.
    """
    r = CdrReader.open(data, 'Odometry')
    if r is None:
        return None
    header = r.header()
    child = r.string('child_frame_id')
    pos = r.fixed_doubles(_ODOM.size // 8, 'pose and twist')
    r.finish()
    return header, child, pos


def odometry_fields_from_cdr(data):
    """Read the fields a base state needs from a serialized nav_msgs/Odometry.

    Returns ``(sec, nanosec, frame_id, child_frame_id, pose, twist)`` -- the header, ``pose.
    pose`` as ``(px, py, pz, qx, qy, qz, qw)`` and ``twist.twist`` as ``(vx, vy, vz, wx, wy,
    wz)`` -- or None for big-endian CDR. Building the nested rclpy message costs ~55 us;
    this a few.

    Raises
    ------
    MalformedMessage
        On data that is not a serialized Odometry.
    """
    layout = _odometry_layout(data)
    if layout is None:
        return None
    header, child, pos = layout
    return (header.stamp.sec, header.stamp.nanosec, header.frame_id, child,
            struct.unpack_from('<7d', data, pos),
            struct.unpack_from('<6d', data, pos + ODOM_TWIST_OFFSET))


class _Xyz:
    __slots__ = ('x', 'y', 'z')

    def __init__(self, x, y, z):
        self.x, self.y, self.z = x, y, z


class _Xyzw:
    __slots__ = ('x', 'y', 'z', 'w')

    def __init__(self, x, y, z, w):
        self.x, self.y, self.z, self.w = x, y, z, w


class _Pose:
    __slots__ = ('position', 'orientation')

    def __init__(self, position, orientation):
        self.position, self.orientation = position, orientation


class _Twist:
    __slots__ = ('linear', 'angular')

    def __init__(self, linear, angular):
        self.linear, self.angular = linear, angular


class _PoseWithCovariance:
    __slots__ = ('pose', 'covariance')

    def __init__(self, pose, covariance):
        self.pose, self.covariance = pose, covariance


class _TwistWithCovariance:
    __slots__ = ('twist', 'covariance')

    def __init__(self, twist, covariance):
        self.twist, self.covariance = twist, covariance


class FastOdometry:
    """A decoded nav_msgs/Odometry (same field names; covariances are read-only arrays).

    ``pose`` and ``twist`` are built from the message bytes when first read;
    :meth:`pose_twist` gives the pose ``[x, y, z, qx, qy, qz, qw]`` and the twist
    ``[vx, vy, vz, wx, wy, wz]`` as read-only arrays without building them.
    """

    __slots__ = ('header', 'child_frame_id', '_data', '_pos', '_pose', '_twist')

    def pose_twist(self):
        """Return ``(pose (7), twist (6))``: read-only float64 views of the message bytes."""
        data, pos = self._data, self._pos
        return (np.frombuffer(data, dtype='<f8', count=7, offset=pos),
                np.frombuffer(data, dtype='<f8', count=6, offset=pos + ODOM_TWIST_OFFSET))

    @property
    def pose(self):
        """geometry_msgs/PoseWithCovariance."""
        if self._pose is None:
            v = _ODOM.unpack_from(self._data, self._pos)
            self._pose = _PoseWithCovariance(
                _Pose(_Xyz(v[0], v[1], v[2]), _Xyzw(v[3], v[4], v[5], v[6])),
                np.frombuffer(self._data, dtype='<f8', count=36, offset=self._pos + 56))
        return self._pose

    @property
    def twist(self):
        """geometry_msgs/TwistWithCovariance."""
        if self._twist is None:
            v = _ODOM.unpack_from(self._data, self._pos)
            self._twist = _TwistWithCovariance(
                _Twist(_Xyz(v[43], v[44], v[45]), _Xyz(v[46], v[47], v[48])),
                np.frombuffer(self._data, dtype='<f8', count=36, offset=self._pos + 392))
        return self._twist


class OdometryDecoder:
    """Decode ``nav_msgs/msg/Odometry`` into a :class:`FastOdometry` (None: big-endian)."""

    def __call__(self, data):
        """Return a :class:`FastOdometry` or None."""
        layout = _odometry_layout(data)
        if layout is None:
            return None
        msg = FastOdometry()
        msg.header, msg.child_frame_id, msg._pos = layout
        msg._data = data
        msg._pose = msg._twist = None
        return msg


class OdometryEncoder:
    """Serialize ``nav_msgs/msg/Odometry`` of fixed frame ids.

    ``OdometryEncoder(frame_id, child_frame_id)(sec, nanosec, pose, twist)`` returns the
    message with ``pose.pose = pose`` (``x, y, z, qx, qy, qz, qw``), ``twist.twist = twist``
    (``vx, vy, vz, wx, wy, wz``) and zero covariances, for ``Publisher.publish(bytes)``:
    building the nested Python message costs more than the rest of a prediction's
    publishing.
    """

    def __init__(self, frame_id, child_frame_id):
        self.frame_id, self.child_frame_id = frame_id, child_frame_id
        head = message_start()
        put_header(head, 0, 0, frame_id)             # header.stamp filled per call
        put_string(head, child_frame_id)
        pad(head, 8)
        self._head = bytes(head)
        self._zeros36 = bytes(8 * 36)

    def __call__(self, sec, nanosec, pose, twist):
        """Return the serialized message (bytes)."""
        out = bytearray(self._head)
        struct.pack_into('<iI', out, 4, sec, nanosec)
        out += np.asarray(pose, dtype='<f8').tobytes()
        out += self._zeros36
        out += np.asarray(twist, dtype='<f8').tobytes()
        out += self._zeros36
        return bytes(out)


# ------------------------------------------------------------------------------------------
# trajectory_msgs/JointTrajectory
# ------------------------------------------------------------------------------------------
class FastJointTrajectory:
    """A decoded trajectory_msgs/JointTrajectory (same field names; read-only arrays)."""

    __slots__ = ('header', 'joint_names', 'points')


class FastJointTrajectoryPoint:
    """A decoded trajectory_msgs/JointTrajectoryPoint."""

    __slots__ = ('positions', 'velocities', 'accelerations', 'effort', 'time_from_start')


#: the smallest serialized JointTrajectoryPoint: four empty arrays and a Duration
_MIN_POINT_BYTES = 4 * 4 + 8


class JointTrajectoryDecoder:
    """Decode ``trajectory_msgs/msg/JointTrajectory`` (None: big-endian).

    As :class:`JointStateDecoder`: the joint names are decoded once and reused while the
    bytes of the name list repeat.
    """

    def __init__(self):
        self._names = StringListCache()

    def __call__(self, data):
        """Return a :class:`FastJointTrajectory` or None."""
        r = CdrReader.open(data, 'JointTrajectory')
        if r is None:
            return None
        msg = FastJointTrajectory()
        msg.header = r.header()
        msg.joint_names = self._names.read(r, 'joint_names')
        points = []
        for i in range(r.length('points', _MIN_POINT_BYTES)):
            pt = FastJointTrajectoryPoint()
            pt.positions = r.doubles(f'points[{i}].positions')
            pt.velocities = r.doubles(f'points[{i}].velocities')
            pt.accelerations = r.doubles(f'points[{i}].accelerations')
            pt.effort = r.doubles(f'points[{i}].effort')
            pt.time_from_start = r.stamp(f'points[{i}].time_from_start')
            points.append(pt)
        r.finish()
        msg.points = points
        return msg


# ------------------------------------------------------------------------------------------
# std_msgs/Float64MultiArray
# ------------------------------------------------------------------------------------------
class FastFloat64MultiArray:
    """A decoded std_msgs/Float64MultiArray.

    ``data`` (read-only array); ``layout`` holds ``dim`` (a list of ``(label, size,
    stride)``) and ``data_offset``.
    """

    __slots__ = ('layout', 'data')


class _Layout:
    __slots__ = ('dim', 'data_offset')


#: the smallest serialized MultiArrayDimension: an empty label, size and stride
_MIN_DIM_BYTES = 4 + 4 + 4


class Float64MultiArrayDecoder:
    """Decode ``std_msgs/msg/Float64MultiArray`` (None: big-endian)."""

    def __call__(self, data):
        """Return a :class:`FastFloat64MultiArray` or None."""
        r = CdrReader.open(data, 'Float64MultiArray')
        if r is None:
            return None
        dims = []
        for i in range(r.length('layout.dim', _MIN_DIM_BYTES)):
            label = r.string(f'layout.dim[{i}].label')
            dims.append((label, r.uint32(f'layout.dim[{i}].size'),
                         r.uint32(f'layout.dim[{i}].stride')))
        msg = FastFloat64MultiArray()
        msg.layout = _Layout()
        msg.layout.dim, msg.layout.data_offset = dims, r.uint32('layout.data_offset')
        msg.data = r.doubles('data')
        r.finish()
        return msg


# ------------------------------------------------------------------------------------------
# tf2_msgs/TFMessage
# ------------------------------------------------------------------------------------------
class FastTransformStamped:
    """A decoded geometry_msgs/TransformStamped (``transform`` built when first read).

    :meth:`pose` gives ``[x, y, z, qx, qy, qz, qw]`` without building it.
    """

    __slots__ = ('header', 'child_frame_id', '_data', '_pos', '_transform')

    def pose(self):
        """Return the translation and rotation as a read-only float64 array of 7."""
        return np.frombuffer(self._data, dtype='<f8', count=7, offset=self._pos)

    @property
    def transform(self):
        """geometry_msgs/Transform."""
        if self._transform is None:
            v = struct.unpack_from('<7d', self._data, self._pos)
            self._transform = _Transform(_Xyz(v[0], v[1], v[2]), _Xyzw(v[3], v[4], v[5], v[6]))
        return self._transform


class _Transform:
    __slots__ = ('translation', 'rotation')

    def __init__(self, translation, rotation):
        self.translation, self.rotation = translation, rotation


class FastTFMessage:
    """A decoded tf2_msgs/TFMessage: ``transforms``, a list of :class:`FastTransformStamped`."""

    __slots__ = ('transforms',)


#: the smallest serialized TransformStamped: stamp, two empty strings, 7 doubles
_MIN_TRANSFORM_BYTES = 8 + 4 + 4 + 56


class TFMessageDecoder:
    """Decode ``tf2_msgs/msg/TFMessage`` (None: big-endian)."""

    def __call__(self, data):
        """Return a :class:`FastTFMessage` or None."""
        r = CdrReader.open(data, 'TFMessage')
        if r is None:
            return None
        out = []
        for i in range(r.length('transforms', _MIN_TRANSFORM_BYTES)):
            tr = FastTransformStamped()
            tr.header = r.header(f'transforms[{i}].header')
            tr.child_frame_id = r.string(f'transforms[{i}].child_frame_id')
            tr._pos = r.fixed_doubles(7, f'transforms[{i}].transform')
            tr._data, tr._transform = data, None
            out.append(tr)
        r.finish()
        msg = FastTFMessage()
        msg.transforms = out
        return msg


def fast_decoders():
    """Return the decoders by ROS 2 message type name (each returns None to decline)."""
    return {'sensor_msgs/msg/JointState': JointStateDecoder(),
            'nav_msgs/msg/Odometry': OdometryDecoder(),
            'trajectory_msgs/msg/JointTrajectory': JointTrajectoryDecoder(),
            'std_msgs/msg/Float64MultiArray': Float64MultiArrayDecoder(),
            'tf2_msgs/msg/TFMessage': TFMessageDecoder()}
