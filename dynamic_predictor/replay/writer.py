# SPDX-License-Identifier: Apache-2.0
"""Bag output for the replay harness and the tests (``rosbags``; no rclpy).

:class:`BagWriter` writes a rosbag2 directory (version 9, MCAP storage) with ``rosbags``'
``Writer`` one message at a time (streaming); readable by ``rosbags`` and
``mcap-ros2-support``. The message builders (``joint_state_msg``, ...) make ``rosbags`` message
objects with the field names of rclpy's.
"""

from pathlib import Path

import numpy as np

from dynamic_predictor.msgs.conversions import seconds_to_stamp_fields

from .reader import JOINT_COMMAND, make_typestore

__all__ = ['BagWriter', 'float64_multi_array_msg', 'joint_command_msg', 'joint_state_msg',
           'joint_trajectory_msg', 'odometry_msg', 'string_msg', 'tf_message_msg',
           'transform_stamped']


class BagWriter:
    """Stream messages into a new rosbag2 directory (version 9, MCAP storage).

    ``BagWriter(path, topics, compression=None)`` with ``topics`` a mapping topic -> message
    type (``compression='zstd'``: ZSTD chunk compression); use
    :meth:`write` (``topic``, ``log_time_ns``, ``message``) and :meth:`close` (or ``with``).
    ``store`` is the typestore used to build and serialize messages.
    """

    def __init__(self, path, topics, store=None, compression=None):
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        self.path = Path(path)
        self.store = store or make_typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == 'zstd':  # chunk compression: the mode mcap-ros2-support reads
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        elif compression is not None:
            raise ValueError("compression must be None or 'zstd'")
        self._writer.open()
        self._conns = {}
        self.counts = {}
        for topic, msgtype in topics.items():
            self._conns[topic] = self._writer.add_connection(topic, msgtype,
                                                             typestore=self.store)
            self.counts[topic] = 0

    def write(self, topic, log_time_ns, message):
        """Serialize and write one message."""
        conn = self._conns[topic]
        self._writer.write(conn, int(log_time_ns),
                           self.store.serialize_cdr(message, conn.msgtype))
        self.counts[topic] += 1

    def close(self):
        """Finish the bag (writes metadata.yaml and the MCAP summary)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ------------------------------------------------------------------------------------------
# message builders (rosbags classes; same field names as rclpy's)
# ------------------------------------------------------------------------------------------
def _time(store, t):
    """builtin_interfaces/Time of ``t``: float seconds, or an ``int`` of nanoseconds (exact)."""
    if isinstance(t, (int, np.integer)):
        sec, nanosec = divmod(int(t), 1_000_000_000)
    else:
        sec, nanosec = seconds_to_stamp_fields(t)
    return store.types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)


def _header(store, t, frame_id=''):
    return store.types['std_msgs/msg/Header'](stamp=_time(store, t), frame_id=frame_id)


def joint_state_msg(store, t, names, position, velocity=(), effort=()):
    """Return a sensor_msgs/JointState stamped ``t`` (float seconds or int nanoseconds)."""
    return store.types['sensor_msgs/msg/JointState'](
        header=_header(store, t), name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64))


def odometry_msg(store, t, q_base, v_base, frame_id='odom', child_frame_id='base_link'):
    """Return a nav_msgs/Odometry from a free-flyer ``q_base`` (7) and ``v_base`` (6).

    The twist is in the child (base) frame (REP 105), which is Pinocchio's convention.
    """
    T = store.types
    vec = T['geometry_msgs/msg/Vector3']
    pose = T['geometry_msgs/msg/Pose'](
        position=T['geometry_msgs/msg/Point'](x=float(q_base[0]), y=float(q_base[1]),
                                              z=float(q_base[2])),
        orientation=T['geometry_msgs/msg/Quaternion'](x=float(q_base[3]), y=float(q_base[4]),
                                                      z=float(q_base[5]), w=float(q_base[6])))
    twist = T['geometry_msgs/msg/Twist'](
        linear=vec(x=float(v_base[0]), y=float(v_base[1]), z=float(v_base[2])),
        angular=vec(x=float(v_base[3]), y=float(v_base[4]), z=float(v_base[5])))
    return T['nav_msgs/msg/Odometry'](
        header=_header(store, t, frame_id), child_frame_id=child_frame_id,
        pose=T['geometry_msgs/msg/PoseWithCovariance'](pose=pose,
                                                       covariance=np.zeros(36)),
        twist=T['geometry_msgs/msg/TwistWithCovariance'](twist=twist,
                                                         covariance=np.zeros(36)))


def joint_trajectory_msg(store, t, names, points):
    """Return a trajectory_msgs/JointTrajectory stamped ``t``.

    ``points``: sequence of ``(time_from_start, positions, velocities, accelerations,
    effort)`` (any array may be empty).
    """
    T = store.types
    out = []
    for tfs, pos, vel, acc, eff in points:
        sec, nanosec = seconds_to_stamp_fields(tfs)
        out.append(T['trajectory_msgs/msg/JointTrajectoryPoint'](
            positions=np.asarray(pos, dtype=np.float64),
            velocities=np.asarray(vel, dtype=np.float64),
            accelerations=np.asarray(acc, dtype=np.float64),
            effort=np.asarray(eff, dtype=np.float64),
            time_from_start=T['builtin_interfaces/msg/Duration'](sec=sec, nanosec=nanosec)))
    return T['trajectory_msgs/msg/JointTrajectory'](header=_header(store, t),
                                                    joint_names=list(names), points=out)


def joint_command_msg(store, t, names, position=(), velocity=(), kp=(), kd=(), effort_ff=()):
    """Return a dynamic_predictor_interfaces/JointCommand stamped ``t``."""

    def arr(x):
        return np.asarray(x, dtype=np.float64)

    return store.types[JOINT_COMMAND](
        header=_header(store, t), name=list(names), position=arr(position),
        velocity=arr(velocity), kp=arr(kp), kd=arr(kd), effort_ff=arr(effort_ff))


def float64_multi_array_msg(store, values, labels=()):
    """Return a std_msgs/Float64MultiArray of ``values``.

    One dimension per entry of ``labels`` (none: no layout dimension).
    """
    T = store.types
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    dims = [T['std_msgs/msg/MultiArrayDimension'](label=str(lb), size=values.size,
                                                  stride=values.size) for lb in labels]
    return T['std_msgs/msg/Float64MultiArray'](
        layout=T['std_msgs/msg/MultiArrayLayout'](dim=dims, data_offset=0), data=values)


def transform_stamped(store, t, parent, child, q_base):
    """Return a geometry_msgs/TransformStamped ``parent`` -> ``child`` stamped ``t``.

    ``q_base``: a free-flyer pose ``[x, y, z, qx, qy, qz, qw]``.
    """
    T = store.types
    q = [float(x) for x in q_base]
    return T['geometry_msgs/msg/TransformStamped'](
        header=_header(store, t, parent), child_frame_id=child,
        transform=T['geometry_msgs/msg/Transform'](
            translation=T['geometry_msgs/msg/Vector3'](x=q[0], y=q[1], z=q[2]),
            rotation=T['geometry_msgs/msg/Quaternion'](x=q[3], y=q[4], z=q[5], w=q[6])))


def tf_message_msg(store, transforms):
    """Return a tf2_msgs/TFMessage of TransformStamped messages."""
    return store.types['tf2_msgs/msg/TFMessage'](transforms=list(transforms))


def string_msg(store, text):
    """Return a std_msgs/String (e.g. the URDF of /robot_description)."""
    return store.types['std_msgs/msg/String'](data=str(text))
