# SPDX-License-Identifier: Apache-2.0
"""Message conversions of the node's hot path against rclpy's own (de)serialization."""

import numpy as np
import pytest

from dynamic_predictor.msgs.codecs import odometry_fields_from_cdr
from dynamic_predictor.msgs.conversions import InvalidInput


def _odometry(rng, frame_id, child_frame_id):
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header.stamp.sec = int(rng.integers(0, 2**31 - 1))
    msg.header.stamp.nanosec = int(rng.integers(0, 10**9))
    msg.header.frame_id, msg.child_frame_id = frame_id, child_frame_id
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(x) for x in rng.normal(size=7))
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = (float(x) for x in rng.normal(size=6))
    msg.pose.covariance = rng.normal(size=36).tolist()     # must be skipped, not read
    msg.twist.covariance = rng.normal(size=36).tolist()
    return msg


def test_odometry_fields_from_cdr_equal_the_deserialized_message():
    from rclpy.serialization import deserialize_message, serialize_message
    from nav_msgs.msg import Odometry
    rng = np.random.default_rng(11)
    # every string length 0..9 on both strings: all alignments of the pose after them
    for a in range(10):
        for b in range(10):
            msg = _odometry(rng, 'f' * a, 'c' * b)
            data = serialize_message(msg)
            back = deserialize_message(data, Odometry)
            sec, nanosec, frame_id, child, pose, twist = odometry_fields_from_cdr(data)
            p, o = back.pose.pose.position, back.pose.pose.orientation
            lin, ang = back.twist.twist.linear, back.twist.twist.angular
            assert (sec, nanosec) == (back.header.stamp.sec, back.header.stamp.nanosec)
            assert (frame_id, child) == ('f' * a, 'c' * b)
            # the same bytes read as doubles: bit-equal
            assert pose == (p.x, p.y, p.z, o.x, o.y, o.z, o.w), (a, b)
            assert twist == (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z), (a, b)


def test_odometry_fields_from_cdr_refuses_what_it_does_not_read():
    from rclpy.serialization import serialize_message
    data = serialize_message(_odometry(np.random.default_rng(12), 'odom', 'base_link'))
    big_endian = bytes([0, 0]) + bytes(data[2:])
    assert odometry_fields_from_cdr(big_endian) is None
    with pytest.raises(InvalidInput, match='shorter than the 4-byte encapsulation header'):
        odometry_fields_from_cdr(b'')
    with pytest.raises(InvalidInput, match='Odometry: the message ends inside pose and twist'):
        odometry_fields_from_cdr(bytes(data[:100]))


def test_node_odometry_callback_reads_raw_messages_like_deserialized_ones(ros_context,
                                                                         monkeypatch):
    """The node's raw odometry callback: CDR fast path and full deserialization agree."""
    import rclpy
    from rclpy.serialization import serialize_message
    from dynamic_predictor.ros.node import DynamicPredictorNode
    import dynamic_predictor.ros.receiver as receiver_module
    node = DynamicPredictorNode(threads=False, context=ros_context, parameter_overrides=[
        rclpy.parameter.Parameter('robot', value='solo12')])
    try:
        rng = np.random.default_rng(13)
        msg = _odometry(rng, 'odom', 'base_link')
        o = msg.pose.pose.orientation
        norm = np.sqrt(o.x ** 2 + o.y ** 2 + o.z ** 2 + o.w ** 2)
        o.x, o.y, o.z, o.w = o.x / norm, o.y / norm, o.z / norm, o.w / norm
        data = serialize_message(msg)
        node.receiver.on_odometry(data)
        fast = node.online._odom
        assert node.online.counters['odometry'] == 1 and fast is not None, node.online.last_error
        node.receiver.on_odometry(bytes(data[:60]))          # truncated: counted, not raised
        assert node.online.counters['invalid_odometry'] == 1 and node.online._odom is fast
        monkeypatch.setattr(receiver_module, 'odometry_fields_from_cdr', lambda data: None)
        node.receiver.on_odometry(data)
        slow = node.online._odom
        assert slow is not fast and node.online.counters['invalid_odometry'] == 1
        assert slow[0] == fast[0] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        np.testing.assert_array_equal(slow[1], fast[1])
        np.testing.assert_array_equal(slow[2], fast[2])
        lin = msg.twist.twist.linear
        np.testing.assert_array_equal(fast[2][:3], [lin.x, lin.y, lin.z])
        node.receiver.on_odometry(bytes(data[:60]))          # the full deserializer refuses it too
        assert node.online.counters['invalid_odometry'] == 2
    finally:
        node.destroy_node()


def test_odometry_encoder_round_trips_through_rclpy():
    """The node's serialized predicted odometry reads back as the message it stands for."""
    from rclpy.serialization import deserialize_message
    from nav_msgs.msg import Odometry
    from dynamic_predictor.msgs.codecs import OdometryEncoder
    rng = np.random.default_rng(14)
    for a in range(9):            # every alignment of the doubles after the two strings
        for b in (0, 1, 4, 9):
            encode = OdometryEncoder('o' * a, 'b' * b)
            pose, twist = rng.normal(size=7), rng.normal(size=6)
            sec, nanosec = int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))
            msg = deserialize_message(encode(sec, nanosec, pose, twist), Odometry)
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
            assert (msg.header.frame_id, msg.child_frame_id) == ('o' * a, 'b' * b)
            p, o = msg.pose.pose.position, msg.pose.pose.orientation
            lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
            assert [p.x, p.y, p.z, o.x, o.y, o.z, o.w] == pose.tolist()      # bit-exact
            assert [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z] == twist.tolist()
            assert not any(msg.pose.covariance) and not any(msg.twist.covariance)


def test_prediction_error_encoder_round_trips_through_rclpy():
    """The node's serialized error estimates read back as the message they stand for."""
    from rclpy.serialization import deserialize_message
    from dynamic_predictor_interfaces.msg import PredictionError
    from dynamic_predictor.msgs.codecs import PredictionErrorEncoder
    rng = np.random.default_rng(15)
    encode = PredictionErrorEncoder()
    for fid_len in range(9):          # every alignment of the doubles after the frame id
        for m in (0, 1, 2, 10):
            offsets = [int(x) for x in rng.integers(0, 3 * 10**9, size=m)]
            eq, ev = rng.uniform(0.0, 1e-3, size=m), rng.uniform(0.0, 1e-1, size=m)
            sec, nanosec = int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))
            msg = deserialize_message(encode(sec, nanosec, 'f' * fid_len, offsets, eq, ev),
                                      PredictionError)
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
            assert msg.header.frame_id == 'f' * fid_len
            assert [d.sec * 10**9 + d.nanosec for d in msg.time_from_start] == offsets
            assert all(0 <= d.nanosec < 10**9 for d in msg.time_from_start)
            assert list(msg.position_error) == eq.tolist()       # bit-exact
            assert list(msg.velocity_error) == ev.tolist()


def test_stamp_conversions_are_exact():
    from builtin_interfaces.msg import Time
    from dynamic_predictor.msgs.conversions import ns_to_stamp_fields, stamp_to_ns
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_797_598_144_651_462_655):
        sec, nanosec = ns_to_stamp_fields(ns)
        assert stamp_to_ns(Time(sec=sec, nanosec=nanosec)) == ns and 0 <= nanosec < 10**9


@pytest.mark.parametrize('names', [[], ['a'], ['j1', 'joint_two', 'x' * 7],
                                   [f'leg_{i}_joint' for i in range(12)]])
def test_joint_state_encoder_round_trips_through_rclpy(names):
    """The node's serialized predicted state reads back as the message it stands for.

    Compared after rclpy's deserialization, not byte by byte: rclpy's own serializer leaves
    its padding bytes uninitialised. Every frame_id length 0..8 shifts the doubles through
    every 8-byte alignment; empty velocity/effort arrays skip their padding.
    """
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from dynamic_predictor.msgs.codecs import JointStateDecoder, JointStateEncoder
    rng = np.random.default_rng(len(names))
    n = len(names)
    encode, decode = JointStateEncoder(names), JointStateDecoder()
    for fid_len in range(9):
        frame_id = 'f' * fid_len
        for sizes in ((n, n, n), (n, n, 0), (n, 0, 0)):
            arrays = [rng.normal(size=k) for k in sizes]
            sec, nanosec = int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))
            data = encode(sec, nanosec, frame_id, *arrays)
            msg = deserialize_message(data, JointState)
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
            assert msg.header.frame_id == frame_id and list(msg.name) == names
            for got, want in zip((msg.position, msg.velocity, msg.effort), arrays):
                np.testing.assert_array_equal(np.asarray(got), want)   # bit-exact doubles
            fast = decode(data)            # the node's reader of the same bytes
            assert fast.name == names and fast.header.frame_id == frame_id
            for got, want in zip((fast.position, fast.velocity, fast.effort), arrays):
                np.testing.assert_array_equal(got, want)


def test_joint_command_decoder_equals_the_deserialized_message():
    """JointStateDecoder(FastJointCommand): the node's reader of raw JointCommands."""
    from rclpy.serialization import deserialize_message, serialize_message
    from dynamic_predictor_interfaces.msg import JointCommand
    from dynamic_predictor.msgs.codecs import FastJointCommand, JointStateDecoder
    rng = np.random.default_rng(5)
    decode = JointStateDecoder(FastJointCommand)
    fields = ('position', 'velocity', 'kp', 'kd', 'effort_ff')
    for fid_len in range(9):
        for names in (['a'], [f'j{i}' for i in range(12)]):
            n = len(names)
            sizes = rng.choice([0, n], size=5)
            msg = JointCommand(name=names, **{f: rng.normal(size=k).tolist()
                                              for f, k in zip(fields, sizes)})
            msg.header.stamp.sec, msg.header.stamp.nanosec = 7, 123456789
            msg.header.frame_id = 'x' * fid_len
            data = serialize_message(msg)
            got, want = decode(data), deserialize_message(data, JointCommand)
            assert got.name == list(want.name) and got.header.frame_id == want.header.frame_id
            assert (got.header.stamp.sec, got.header.stamp.nanosec) == (7, 123456789)
            for f in fields:
                np.testing.assert_array_equal(getattr(got, f), np.asarray(getattr(want, f)))


def test_node_counts_malformed_raw_messages_and_keeps_predicting(ros_context):
    """Malformed bytes on the raw subscriptions: counted invalid with the decoder's reason."""
    import rclpy
    from dynamic_predictor.msgs.codecs import JointStateEncoder
    from dynamic_predictor.ros.node import DynamicPredictorNode
    node = DynamicPredictorNode(threads=False, context=ros_context, parameter_overrides=[
        rclpy.parameter.Parameter('robot', value='ur5')])
    try:
        published = []
        node.outputs.state.publish = published.append
        names = list(node.model.joint_names)
        good = JointStateEncoder(names)(0, 0, 'base', np.zeros(len(names)),
                                        np.zeros(len(names)), [])
        end = good.index(b'base\0') + 4                       # the frame id's NUL
        malformed = {'bytes after the last field': good + bytes(9),
                     'without its terminating NUL': good[:end] + b'x' + good[end + 1:],
                     'the message ends inside': good[:-3],
                     'is not an encapsulation identifier': b'\x01' + good[1:],
                     'run past the end': good[:24] + b'\xff\xff\xff\x00' + good[28:]}
        node.receiver.predict(good)
        c = node.online.counters
        assert c['predictions'] == 1 and len(published) == 1, (c, node.online.last_error)
        for k, (reason, data) in enumerate(malformed.items(), start=1):
            node.receiver.predict(data)
            assert c['invalid_joint_states'] == k, reason
            assert node.online.last_error.startswith('joint_states: JointState: ')
            assert reason in node.online.last_error
        node.receiver.predict(good)                        # and goes on
        assert c['predictions'] == 2 and len(published) == 2
        node.receiver.on_joint_command(b'\x00\x01\x00\x00' + bytes(7))
        assert c['invalid_commands'] == 1
        assert node.online.last_error.startswith('JointCommand: the message ends inside')
    finally:
        node.destroy_node()
