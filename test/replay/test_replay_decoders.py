# SPDX-License-Identifier: Apache-2.0
"""The rosbags-free CDR decoders of the replay (Odometry, JointTrajectory) equal rosbags.

Messages are serialized by rosbags' typestore (the writer of the bags) with frame ids and
joint names of every length modulo 4 and 8 (each shifts the alignment of what follows),
empty and non-empty arrays, zero, one and several trajectory points; the decoded fields are
compared with rosbags' own deserialization field by field, bit-exact. Data the decoders do
not handle (big-endian, truncated, another definition under the same name) must be declined
(None or an exception the stream catches), never decoded into wrong values.
"""

import dataclasses
import struct

import numpy as np
import pytest

from dynamic_predictor.msgs.codecs import (FastJointTrajectory, FastOdometry,
                                           JointTrajectoryDecoder, OdometryDecoder)
from dynamic_predictor.msgs.conversions import base_state_from_arrays, odometry_to_base_state
from dynamic_predictor.replay.reader import BagSource, make_typestore
from dynamic_predictor.replay.writer import BagWriter, joint_trajectory_msg, odometry_msg

ODOM = 'nav_msgs/msg/Odometry'
TRAJ = 'trajectory_msgs/msg/JointTrajectory'
DECLINED = (struct.error, ValueError, UnicodeDecodeError)  # what BagSource.messages catches


def same(ref, got, path='msg'):
    """Assert that ``got`` has every field of the rosbags message ``ref``, equal bit for bit."""
    if dataclasses.is_dataclass(ref):
        for f in dataclasses.fields(ref):
            if not f.name.startswith('__'):  # rosbags' class attribute __msgtype__
                same(getattr(ref, f.name), getattr(got, f.name), f'{path}.{f.name}')
    elif isinstance(ref, np.ndarray):
        assert isinstance(got, np.ndarray) and got.dtype == ref.dtype, path
        assert got.shape == ref.shape and np.array_equal(got, ref), path
        assert got.tobytes() == ref.tobytes(), path  # bit-exact (signed zeros, NaN payloads)
    elif isinstance(ref, list):
        assert isinstance(got, list) and len(got) == len(ref), path
        for i, (a, b) in enumerate(zip(ref, got)):
            same(a, b, f'{path}[{i}]')
    else:
        assert type(got) is type(ref) and got == ref, (path, ref, got)


def random_odometry(store, rng, k):
    q = np.concatenate([rng.normal(size=3), rng.normal(size=4)])
    msg = odometry_msg(store, int(rng.integers(0, 2 ** 31)) * 10 ** 9 + int(rng.integers(10 ** 9)),
                       q, rng.normal(size=6), frame_id='o' * (k % 9),
                       child_frame_id='base_' + 'ü' * (k // 9 % 5))
    msg.pose.covariance = rng.normal(size=36)
    msg.twist.covariance = rng.normal(size=36)
    return msg


def test_odometry_decoder_equals_the_typestore():
    store = make_typestore()
    dec = OdometryDecoder()
    rng = np.random.default_rng(5)
    for k in range(90):  # frame id lengths 0..8 x child frame id lengths 5..13 bytes
        msg = random_odometry(store, rng, k)
        raw = bytes(store.serialize_cdr(msg, ODOM))  # (the stream hands over bytes)
        got = dec(raw)
        assert isinstance(got, FastOdometry)
        ref = store.deserialize_cdr(raw, ODOM)
        pose, twist = got.pose_twist()  # (before the fields are built: from the bytes)
        p, o = ref.pose.pose.position, ref.pose.pose.orientation
        lin, ang = ref.twist.twist.linear, ref.twist.twist.angular
        assert pose.tolist() == [p.x, p.y, p.z, o.x, o.y, o.z, o.w]
        assert twist.tolist() == [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]
        # the replay's conversion of these arrays is the node's conversion of the fields
        for a, b in zip(base_state_from_arrays(pose, twist),
                        odometry_to_base_state(p, o, lin, ang)):
            assert a.tobytes() == b.tobytes()
        same(ref, got)


def random_trajectory(store, rng, names, n_points):
    n = len(names)
    points = []
    for i in range(n_points):
        sizes = [n if rng.random() < 0.6 else 0 for _ in range(4)]
        points.append((0.002 * i + float(rng.integers(0, 3)),
                       *(rng.normal(size=m) for m in sizes)))
    msg = joint_trajectory_msg(store, int(rng.integers(0, 2 ** 40)) * 1000, names, points)
    msg.header.frame_id = 'f' * int(rng.integers(0, 8))
    return msg


def test_joint_trajectory_decoder_equals_the_typestore():
    store = make_typestore()
    dec = JointTrajectoryDecoder()
    rng = np.random.default_rng(6)
    pool = ['a', 'hip', 'knee', 'FL_HAA', 'joint_5', 'ü_ankle', 'x' * 11]
    for trial in range(300):
        if trial % 3 == 0:  # repeated name lists exercise the cache
            names = ['FL_HAA', 'knee']
        else:
            names = list(rng.choice(pool, int(rng.integers(0, 5)), replace=False))
        msg = random_trajectory(store, rng, [str(x) for x in names],
                                int(rng.integers(0, 5)))
        raw = bytes(store.serialize_cdr(msg, TRAJ))
        got = dec(raw)
        assert isinstance(got, FastJointTrajectory)
        same(store.deserialize_cdr(raw, TRAJ), got)


def test_decoders_decline_what_they_do_not_handle():
    store = make_typestore()
    rng = np.random.default_rng(7)
    for dec, msg, name in ((OdometryDecoder(), random_odometry(store, rng, 3), ODOM),
                           (JointTrajectoryDecoder(),
                            random_trajectory(store, rng, ['a', 'bc'], 3), TRAJ)):
        raw = bytes(store.serialize_cdr(msg, name))
        big = bytes(store.serialize_cdr(msg, name, little_endian=False))
        assert dec(big) is None                                # big-endian CDR
        for cut in (len(raw) - 8, len(raw) // 2, 11):           # truncated
            with pytest.raises(DECLINED):
                dec(raw[:cut])
        with pytest.raises(DECLINED):                           # a longer definition
            dec(raw + bytes(9))


def test_bag_stream_uses_the_decoders(tmp_path):
    store = make_typestore()
    rng = np.random.default_rng(8)
    good = tmp_path / 'good'
    odom = [random_odometry(store, rng, k) for k in range(5)]
    traj = [random_trajectory(store, rng, ['j1', 'j22'], k) for k in range(1, 4)]
    with BagWriter(good, {'/odom': ODOM, '/cmd': TRAJ}, store=store) as w:
        for k, m in enumerate(odom):
            w.write('/odom', 10 + k, m)
        for k, m in enumerate(traj):
            w.write('/cmd', 20 + k, m)
    src = BagSource(good)
    got = list(src.messages(['/odom', '/cmd']))
    assert src.complete
    assert [type(m) for *_, m in got] == [FastOdometry] * 5 + [FastJointTrajectory] * 3
    for ref, (*_, m) in zip(odom + traj, got):
        same(store.deserialize_cdr(store.serialize_cdr(ref, ref.__msgtype__), ref.__msgtype__),
             m)

