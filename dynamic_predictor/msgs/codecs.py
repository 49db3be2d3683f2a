# SPDX-License-Identifier: Apache-2.0
"""Serialized (little-endian CDR) messages <-> Python objects, without rclpy or rosbags.

Decoders return lightweight objects with the field names of the ROS message classes (arrays
are read-only views of the bytes) or None for an encoding they do not read (big-endian), so
that the caller falls back to a full deserializer; encoders return the bytes
``rclpy.serialization.serialize_message`` would give. One implementation for the node (raw
subscriptions and publishers) and the replay (bag records).
"""

import struct

import numpy as np

from .cdr import (align as _align, CdrHeader, CdrStamp, cdr_doubles as _cdr_doubles,
                  cdr_string, check_end as _check_end, pad as _cdr_pad)
from .conversions import InvalidInput, NS_PER_S

_Header, _Stamp, _cdr_string = CdrHeader, CdrStamp, cdr_string



#: bytes from ``pose.pose`` to ``twist.twist`` in a serialized nav_msgs/Odometry (the pose's
#: 7 doubles and its 36 covariance doubles)
ODOM_TWIST_OFFSET = 8 * (7 + 36)


def odometry_cdr_layout(data):
    """Header and field offset of a serialized nav_msgs/Odometry (little-endian plain CDR).

    ``data``: the message as serialized by the RMW or stored in a bag (4-byte encapsulation
    header, then CDR). Returns ``(sec, nanosec, frame_id, child_frame_id, pos)`` with ``pos``
    the offset of ``pose.pose`` (``twist.twist`` is ``ODOM_TWIST_OFFSET`` further), or None
    for an encoding it does not read (the caller then deserializes the message in full). The
    one reader of these bytes for the node (:func:`odometry_fields_from_cdr`) and the replay
    (:class:`OdometryDecoder`).

    Raises
    ------
    InvalidInput
        On data too short for its string lengths, or a string without its NUL.
    """
    if len(data) < 4 or data[0] != 0 or data[1] != 1:   # the encapsulation header
        return None
    try:
        sec, nanosec = struct.unpack_from('<iI', data, 4)
        frame_id, pos = cdr_string(data, 12)
        child, pos = cdr_string(data, pos)
    except struct.error as exc:
        raise InvalidInput(f'Odometry: truncated message ({len(data)} bytes)') from exc
    return sec, nanosec, frame_id, child, 4 + ((pos - 4 + 7) & ~7)   # 8-aligned doubles


def odometry_fields_from_cdr(data):
    """Read the fields a base state needs from a serialized nav_msgs/Odometry (no rclpy).

    Returns ``(sec, nanosec, frame_id, child_frame_id, pose, twist)`` -- the header, ``pose.
    pose`` as ``(px, py, pz, qx, qy, qz, qw)`` and ``twist.twist`` as ``(vx, vy, vz, wx, wy,
    wz)`` -- or None for an encoding :func:`odometry_cdr_layout` does not read. Building the
    nested rclpy message costs ~55 us; this a few.

    Raises
    ------
    InvalidInput
        On data too short for its fields.
    """
    layout = odometry_cdr_layout(data)
    if layout is None:
        return None
    sec, nanosec, frame_id, child, pos = layout
    try:
        pose = struct.unpack_from('<7d', data, pos)
        twist = struct.unpack_from('<6d', data, pos + ODOM_TWIST_OFFSET)
    except struct.error as exc:
        raise InvalidInput(f'Odometry: truncated message ({len(data)} bytes)') from exc
    return sec, nanosec, frame_id, child, pose, twist



class FastJointState:
    """A decoded sensor_msgs/JointState (same field names; arrays are read-only views)."""

    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')
    FIELDS = ('position', 'velocity', 'effort')


class FastJointCommand:
    """A decoded dynamic_predictor_interfaces/JointCommand (same field names)."""

    __slots__ = ('header', 'name', 'position', 'velocity', 'kp', 'kd', 'effort_ff')
    FIELDS = ('position', 'velocity', 'kp', 'kd', 'effort_ff')


class JointStateDecoder:
    """Decode little-endian CDR ``sensor_msgs/msg/JointState`` without building message objects.

    About 4x faster than the generic deserializer on 1 kHz streams: the joint names are
    decoded once and reused while the bytes of the name list repeat. Returns None for data
    it does not handle (big-endian), so that the caller falls back to the typestore.
    Equality with the typestore's result is tested in test_replay_io.py; the node reads its
    joint_states with it too (raw subscription). ``JointStateDecoder(FastJointCommand)``
    decodes ``JointCommand`` (the same layout: header, names, float64 arrays), tested in
    test_node_conversions.py.
    """

    def __init__(self, kind=FastJointState):
        self._kind = kind
        self._name_bytes = None
        self._names = None

    def __call__(self, data):
        """Return a :class:`FastJointState` (or the ``kind`` given) or None."""
        if len(data) < 4 or data[1] != 1:
            return None
        unpack = struct.unpack_from
        sec, nanosec, n = unpack('<iII', data, 4)
        pos = 16
        frame_id = bytes(data[pos:pos + n - 1]).decode() if n else ''
        pos += n
        pos = 4 + ((pos - 4 + 3) & ~3)
        start = pos
        cached = self._name_bytes
        if cached is not None and data[start:start + len(cached)] == cached:
            names = self._names
            pos = start + len(cached)
        else:
            (count,) = unpack('<I', data, pos)
            pos += 4
            names = []
            for _ in range(count):
                pos = 4 + ((pos - 4 + 3) & ~3)
                (ln,) = unpack('<I', data, pos)
                pos += 4
                names.append(bytes(data[pos:pos + ln - 1]).decode())
                pos += ln
            self._name_bytes = bytes(data[start:pos])
            self._names = names
        msg = self._kind()
        for field in self._kind.FIELDS:
            pos = 4 + ((pos - 4 + 3) & ~3)
            (k,) = unpack('<I', data, pos)
            pos += 4
            if k:
                pos = 4 + ((pos - 4 + 7) & ~7)
            setattr(msg, field, np.frombuffer(data, dtype='<f8', count=k, offset=pos))
            pos += 8 * k
        msg.header = CdrHeader(CdrStamp(sec, nanosec), frame_id)
        msg.name = list(names)
        return msg




class JointStateEncoder:
    """Serialize ``sensor_msgs/msg/JointState`` of fixed joint names (little-endian CDR).

    ``JointStateEncoder(names)(sec, nanosec, frame_id, position, velocity, effort)`` returns
    the bytes ``rclpy.serialization.serialize_message`` gives for that message (tested in
    test_node_conversions.py), for ``Publisher.publish(bytes)``: the node's predicted state
    is published so, without building the Python message and converting it to C. The name
    list is encoded once; ``position``, ``velocity``, ``effort`` are float arrays of
    ``len(names)`` entries (or empty).
    """

    def __init__(self, names):
        self.names = list(names)
        block = bytearray(b'\0\1\0\0')     # the names start 4-aligned: their bytes are fixed
        block += struct.pack('<I', len(self.names))
        for name in self.names:
            _cdr_pad(block, 4)
            raw = name.encode()
            block += struct.pack('<I', len(raw) + 1) + raw + b'\0'
        self._names = bytes(block[4:])

    def __call__(self, sec, nanosec, frame_id, position, velocity, effort):
        """Return the serialized message (bytes)."""
        fid = frame_id.encode()
        out = bytearray(b'\0\1\0\0')
        out += struct.pack('<iII', sec, nanosec, len(fid) + 1)
        out += fid
        out += b'\0'
        _cdr_pad(out, 4)
        out += self._names
        for values in (position, velocity, effort):
            _cdr_pad(out, 4)
            arr = np.asarray(values, dtype='<f8')
            out += struct.pack('<I', arr.size)
            if arr.size:
                _cdr_pad(out, 8)
                out += arr.tobytes()
        return bytes(out)


class PredictionErrorEncoder:
    """Serialize ``dynamic_predictor_interfaces/msg/PredictionError`` (little-endian CDR).

    ``PredictionErrorEncoder()(sec, nanosec, frame_id, offsets_ns, position_error,
    velocity_error)`` returns the bytes of the message with that header, ``time_from_start =
    offsets_ns`` (integer nanoseconds, non-negative) and the two error arrays (floats, one
    per point), for ``Publisher.publish(bytes)`` (tested against rclpy's deserialization in
    test_node_conversions.py): the node publishes one with every predicted state.
    """

    def __call__(self, sec, nanosec, frame_id, offsets_ns, position_error, velocity_error):
        """Return the serialized message (bytes)."""
        fid = frame_id.encode()
        out = bytearray(b'\0\1\0\0')
        out += struct.pack('<iII', sec, nanosec, len(fid) + 1)
        out += fid
        out += b'\0'
        _cdr_pad(out, 4)
        offsets = [divmod(int(t), NS_PER_S) for t in offsets_ns]
        out += struct.pack(f'<I{2 * len(offsets)}i', len(offsets),
                           *(x for pair in offsets for x in pair))
        for values in (position_error, velocity_error):
            _cdr_pad(out, 4)
            arr = np.asarray(values, dtype='<f8')
            out += struct.pack('<I', arr.size)
            if arr.size:
                _cdr_pad(out, 8)
                out += arr.tobytes()
        return bytes(out)


class OdometryEncoder:
    """Serialize ``nav_msgs/msg/Odometry`` (little-endian CDR) of fixed frame ids.

    ``OdometryEncoder(frame_id, child_frame_id)(sec, nanosec, pose, twist)`` returns the bytes
    of the message with ``pose.pose = pose`` (``x, y, z, qx, qy, qz, qw``), ``twist.twist =
    twist`` (``vx, vy, vz, wx, wy, wz``) and zero covariances, for ``Publisher.publish(bytes)``
    (tested against rclpy's deserialization in test_node_conversions.py): building the nested
    Python message costs more than the rest of a prediction's publishing.
    """

    def __init__(self, frame_id, child_frame_id):
        self.frame_id, self.child_frame_id = frame_id, child_frame_id
        head = bytearray(b'\0\1\0\0') + bytes(8)          # header.stamp filled per call
        for text in (frame_id, child_frame_id):
            _cdr_pad(head, 4)
            raw = text.encode()
            head += struct.pack('<I', len(raw) + 1) + raw + b'\0'
        _cdr_pad(head, 8)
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


class FastJointTrajectory:
    """A decoded trajectory_msgs/JointTrajectory (same field names; read-only arrays)."""

    __slots__ = ('header', 'joint_names', 'points')


class FastJointTrajectoryPoint:
    """A decoded trajectory_msgs/JointTrajectoryPoint."""

    __slots__ = ('positions', 'velocities', 'accelerations', 'effort', 'time_from_start')



_ODOM = struct.Struct('<85d')


class OdometryDecoder:
    """Decode little-endian CDR ``nav_msgs/msg/Odometry`` without building rosbags objects.

    Returns a :class:`FastOdometry` or None for data it does not handle (big-endian, a
    message that is not exactly the ROS 2 definition), so that the caller falls back to the
    typestore. Equality with the typestore's result is tested in test_replay_decoders.py.
    """

    def __call__(self, data):
        """Return a :class:`FastOdometry` or None."""
        layout = odometry_cdr_layout(data)
        if layout is None:
            return None
        sec, nanosec, frame_id, child, pos = layout
        end = pos + _ODOM.size
        _check_end(data, end)
        msg = FastOdometry()
        msg.header = _Header(_Stamp(sec, nanosec), frame_id)
        msg.child_frame_id = child
        msg._data, msg._pos = data, pos
        msg._pose = msg._twist = None
        return msg


class JointTrajectoryDecoder:
    """Decode little-endian CDR ``trajectory_msgs/msg/JointTrajectory`` (rosbags-free).

    As :class:`JointStateDecoder`: the joint names are decoded once and reused while the bytes
    of the name list repeat; None for data it does not handle (big-endian, a message that is
    not exactly the ROS 2 definition). Equality with the typestore's result is tested in
    test_replay_decoders.py.
    """

    def __init__(self):
        self._name_bytes = None
        self._names = None

    def __call__(self, data):
        """Return a :class:`FastJointTrajectory` or None."""
        if len(data) < 4 or data[1] != 1:
            return None
        unpack = struct.unpack_from
        sec, nanosec = unpack('<iI', data, 4)
        frame_id, pos = _cdr_string(data, 12)
        start = pos = 4 + ((pos - 4 + 3) & ~3)
        cached = self._name_bytes
        if cached is not None and data[start:start + len(cached)] == cached:
            names = self._names
            pos = start + len(cached)
        else:
            (count,) = unpack('<I', data, pos)
            pos += 4
            if count > len(data):
                raise ValueError('implausible joint_names length')
            names = []
            for _ in range(count):
                name, pos = _cdr_string(data, pos)
                names.append(name)
            self._name_bytes = bytes(data[start:pos])
            self._names = names
        pos = 4 + ((pos - 4 + 3) & ~3)
        (count,) = unpack('<I', data, pos)
        pos += 4
        if count > len(data):
            raise ValueError('implausible points length')
        points = []
        for _ in range(count):
            pt = FastJointTrajectoryPoint()
            pt.positions, pos = _cdr_doubles(data, pos)
            pt.velocities, pos = _cdr_doubles(data, pos)
            pt.accelerations, pos = _cdr_doubles(data, pos)
            pt.effort, pos = _cdr_doubles(data, pos)
            pos = 4 + ((pos - 4 + 3) & ~3)
            pt.time_from_start = _Stamp(*unpack('<iI', data, pos))
            pos += 8
            points.append(pt)
        _check_end(data, pos)
        msg = FastJointTrajectory()
        msg.header = _Header(_Stamp(sec, nanosec), frame_id)
        msg.joint_names = list(names)
        msg.points = points
        return msg


class FastFloat64MultiArray:
    """A decoded std_msgs/Float64MultiArray.

    ``data`` (read-only array); ``layout`` holds ``dim`` (a list of ``(label, size,
    stride)``) and ``data_offset``.
    """

    __slots__ = ('layout', 'data')


class _Layout:
    __slots__ = ('dim', 'data_offset')


class Float64MultiArrayDecoder:
    """Decode little-endian CDR ``std_msgs/msg/Float64MultiArray`` (rosbags-free).

    None for big-endian data. Equality with the typestore's result: test_replay_decoders.py.
    """

    def __call__(self, data):
        """Return the decoded message or None."""
        if len(data) < 4 or data[1] != 1:
            return None
        unpack = struct.unpack_from
        (count,) = unpack('<I', data, 4)
        if count > len(data):
            raise ValueError('implausible layout.dim length')
        pos = 8
        dims = []
        for _ in range(count):
            label, pos = _cdr_string(data, pos)
            pos = _align(pos, 4)
            size, stride = unpack('<II', data, pos)
            pos += 8
            dims.append((label, size, stride))
        pos = _align(pos, 4)
        (offset,) = unpack('<I', data, pos)
        values, pos = _cdr_doubles(data, pos + 4)
        _check_end(data, pos)
        msg = FastFloat64MultiArray()
        msg.layout = _Layout()
        msg.layout.dim, msg.layout.data_offset = dims, offset
        msg.data = values
        return msg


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


class TFMessageDecoder:
    """Decode little-endian CDR ``tf2_msgs/msg/TFMessage`` (rosbags-free).

    None for big-endian data. Equality with the typestore's result: test_replay_decoders.py.
    """

    def __call__(self, data):
        """Return the decoded message or None."""
        if len(data) < 4 or data[1] != 1:
            return None
        unpack = struct.unpack_from
        (count,) = unpack('<I', data, 4)
        if count > len(data):
            raise ValueError('implausible transforms length')
        pos = 8
        out = []
        for _ in range(count):
            pos = _align(pos, 4)
            sec, nanosec = unpack('<iI', data, pos)
            frame_id, pos = _cdr_string(data, pos + 8)
            child, pos = _cdr_string(data, _align(pos, 4))
            pos = _align(pos, 8)
            if pos + 56 > len(data):
                raise ValueError('transform runs past the message')
            tr = FastTransformStamped()
            tr.header = _Header(_Stamp(sec, nanosec), frame_id)
            tr.child_frame_id = child
            tr._data, tr._pos, tr._transform = data, pos, None
            out.append(tr)
            pos += 56
        _check_end(data, pos)
        msg = FastTFMessage()
        msg.transforms = out
        return msg


def fast_decoders():
    """Return the rosbags-free decoders by message type (each returns None to decline)."""
    return {'sensor_msgs/msg/JointState': JointStateDecoder(),
            'nav_msgs/msg/Odometry': OdometryDecoder(),
            'trajectory_msgs/msg/JointTrajectory': JointTrajectoryDecoder(),
            'std_msgs/msg/Float64MultiArray': Float64MultiArrayDecoder(),
            'tf2_msgs/msg/TFMessage': TFMessageDecoder()}

