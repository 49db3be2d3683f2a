# SPDX-License-Identifier: Apache-2.0
"""Replay I/O: the predictions bag (rosbags and mcap-ros2-support), summary.json, the fast
JointState decoder, the JointCommand definition, the conversions."""

import json
from pathlib import Path

import numpy as np
import pytest

from dynamic_predictor.model import RobotModel
from dynamic_predictor.replay import ReplayConfig, replay
from dynamic_predictor.msgs.codecs import JointStateDecoder
from dynamic_predictor.msgs.conversions import (ConfigurationMap, InvalidInput,
                                                JointStateMatcher, joint_command_to_arrays,
                                                joint_state_to_arrays, odometry_to_base_state)
from dynamic_predictor.replay.reader import JOINT_COMMAND, JOINT_COMMAND_MSG, make_typestore
from dynamic_predictor.replay.writer import (BagWriter, joint_command_msg, joint_state_msg,
                                             odometry_msg)
from dynamic_predictor.replay.outputs import (PREDICTED_JOINT_STATES, PREDICTED_ODOM,
                                              PREDICTED_TRAJECTORY, PredictionBagSink,
                                              write_summary)

ROOT = Path(__file__).resolve().parents[2]
T0_NS = 1_767_225_600_000_000_000  # 2026-01-01: float seconds would resolve only 0.24 us


def test_joint_command_definition_copy_matches_the_interface_file():
    text = (ROOT / 'dynamic_predictor_interfaces' / 'msg' / 'JointCommand.msg').read_text()
    fields = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith('#')]
    assert fields == JOINT_COMMAND_MSG.strip().splitlines()
    store = make_typestore()
    msg = joint_command_msg(store, 1.5, ['a'], [1.0], [2.0], [3.0], [4.0], [5.0])
    raw = store.serialize_cdr(msg, JOINT_COMMAND)
    back = store.deserialize_cdr(raw, JOINT_COMMAND)
    assert back.name == ['a'] and back.effort_ff.tolist() == [5.0]
    assert back.header.stamp.sec == 1 and back.header.stamp.nanosec == 500_000_000


def test_fast_joint_state_decoder_equals_the_typestore():
    store = make_typestore()
    dec = JointStateDecoder()
    rng = np.random.default_rng(3)
    names_pool = ['j', 'joint_1', 'ü_hip', 'a' * 7, 'knee_joint_long_name']
    for trial in range(300):
        n = int(rng.integers(0, 5))
        names = list(rng.choice(names_pool, n, replace=False)) if n else []
        if trial % 3 == 0:  # repeated name lists exercise the cache
            names = ['joint_1', 'j']
            n = 2
        lens = [n, [0, n][int(rng.integers(2))], [0, n][int(rng.integers(2))]]
        msg = joint_state_msg(store, int(rng.integers(0, 2 ** 31 * 10 ** 9)), names,
                              rng.normal(size=lens[0]), rng.normal(size=lens[1]),
                              rng.normal(size=lens[2]))
        msg.header.frame_id = 'f' * int(rng.integers(0, 6))
        raw = store.serialize_cdr(msg, 'sensor_msgs/msg/JointState')
        ref = store.deserialize_cdr(raw, 'sensor_msgs/msg/JointState')
        got = dec(raw)
        assert got.header.stamp.sec == ref.header.stamp.sec
        assert got.header.stamp.nanosec == ref.header.stamp.nanosec
        assert got.header.frame_id == ref.header.frame_id
        assert got.name == ref.name
        for f in ('position', 'velocity', 'effort'):
            assert np.array_equal(getattr(got, f), getattr(ref, f))  # bit-exact
    # big-endian CDR is left to the typestore
    assert dec(b'\x00\x00\x00\x00' + raw[4:]) is None


def test_joint_state_matcher_equals_joint_state_to_arrays():
    joints = ['b', 'a']
    m = JointStateMatcher(joints)
    cases = [(['a', 'b'], [1.0, 2.0], [3.0, 4.0], []),
             (['a', 'b'], [1.5, 2.5], [], [5.0, 6.0]),
             (['a', 'b'], [np.nan, 2.5], [1.0, 1.0], []),
             (['a', 'b'], [1.0], [1.0, 1.0], []),
             (['a', 'c'], [1.0, 2.0], [], []),
             (['a', 'b', 'x'], [1.0, 2.0, 3.0], [1.0, 2.0, np.inf], [])]
    for names, p, v, e in cases:
        try:
            ref = joint_state_to_arrays(names, p, v, e, joints)
        except InvalidInput as err:
            with pytest.raises(InvalidInput, match=str(err).replace('[', r'\[')):
                m(names, p, v, e)
            continue
        got = m(names, p, v, e)
        for r, g in zip(ref, got):
            assert (r is None and g is None) or np.array_equal(r, g)


def test_conversions_odometry_and_commands():
    class P:
        def __init__(self, **kw):
            self.__dict__.update(kw)

    q, v = odometry_to_base_state(P(x=1, y=2, z=3), P(x=0, y=0, z=0, w=2.0),
                                  P(x=0.1, y=0.2, z=0.3), P(x=-1, y=-2, z=-3))
    assert q.tolist() == [1, 2, 3, 0, 0, 0, 1.0] and v.tolist() == [0.1, 0.2, 0.3, -1, -2, -3]
    with pytest.raises(InvalidInput):
        odometry_to_base_state(P(x=1, y=2, z=3), P(x=0, y=0, z=0, w=0.0), P(x=0, y=0, z=0),
                               P(x=0, y=0, z=0))
    q_des, v_des, ff, kp, kd = joint_command_to_arrays(['b'], [1.0], [], [10.0], [2.0], [],
                                                       ['a', 'b'])
    # joint a not commanded: no actuator; empty velocity: no target, kd = 0
    assert q_des.tolist() == [0, 1.0] and kp.tolist() == [0, 10.0] and kd.tolist() == [0, 0]
    with pytest.raises(InvalidInput, match='not in the model'):
        joint_command_to_arrays(['z'], [1.0], [], [], [], [], ['a', 'b'])
    solo = RobotModel.from_config('solo12')
    cm = ConfigurationMap(solo)
    qj = np.linspace(-1, 1, 12)
    qq = cm.to_q(qj, np.array([0, 0, 0, 0, 0, 0, 1.0]))
    assert np.array_equal(cm.joints_q(qq), qj) and qq.shape == (19,)


class ExactTestDouble:
    """HARNESS TEST DOUBLE: returns the recorded trajectory of the bag below (not a method)."""

    def __init__(self, model, fun):
        self.model = model
        self.fun = fun

    def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
        fun = self.fun

        class Traj:
            success, message, info = True, '', {}
            t = np.array([t0, t0 + horizon])
            q = np.array([fun(t0)[0], fun(t0 + horizon)[0]])
            v = np.array([fun(t0)[1], fun(t0 + horizon)[1]])
            a = np.zeros_like(v)
            tau = np.full_like(v, 0.25)

            def at(self, times):
                return (np.array([fun(t)[0] for t in times]),
                        np.array([fun(t)[1] for t in times]))

        return Traj()


def solo_motion(t):
    """A smooth floating-base motion in Pinocchio conventions (rotation about a fixed axis)."""
    ang = 0.3 + 0.5 * t
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    qb = np.concatenate([[0.1 * t, 0.2, 0.3 - 0.05 * t], axis * np.sin(ang / 2),
                         [np.cos(ang / 2)]])
    from dynamic_predictor.baseline import _quat_matrix
    R = _quat_matrix(*qb[3:7])
    vb = np.concatenate([R.T @ np.array([0.1, 0.0, -0.05]), 0.5 * axis])
    qj = 0.1 * np.sin(t + np.arange(12))
    vj = 0.1 * np.cos(t + np.arange(12))
    return np.concatenate([qb, qj]), np.concatenate([vb, vj])


def test_predictions_bag_readable_by_rosbags_and_mcap_ros2(tmp_path):
    import warnings

    with warnings.catch_warnings():  # mcap_ros2.reader warns about its own deprecation
        warnings.simplefilter('ignore', DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    solo = RobotModel.from_config('solo12')
    names = solo.joint_names
    bag = tmp_path / 'in'
    n = 40
    with BagWriter(bag, {'/joint_states': 'sensor_msgs/msg/JointState',
                         '/odom': 'nav_msgs/msg/Odometry'}) as w:
        for k in range(n):
            ns = T0_NS + k * 1_000_000
            q, v = solo_motion(k * 1e-3)
            w.write('/odom', ns, odometry_msg(w.store, ns, q[:7], v[:6]))
            w.write('/joint_states', ns, joint_state_msg(w.store, ns, names, q[7:], v[6:]))
    sink = PredictionBagSink(tmp_path / 'pred', solo)
    cfg = ReplayConfig(robot='solo12', method={'name': 'test-double'}, torque_source='zero',
                       horizon=0.005, checkpoints=[0.002], horizon_every=1)
    res = replay(bag, cfg, predictor=ExactTestDouble(solo, solo_motion), sink=sink)
    sink.close()
    assert res.complete and res.counts['samples'] == n
    assert res.time_origin_ns == T0_NS
    # the double returns the exact motion: errors are round-off of the conversions only
    # (quaternion/odometry round trip, float64): 1e-12
    assert max(res.one_step['position']['max_abs']) < 1e-12
    assert max(res.one_step['velocity']['max_abs']) < 1e-12
    counts = sink.counts
    assert counts[PREDICTED_JOINT_STATES] == n - 1 and counts[PREDICTED_ODOM] == n - 1
    # full 5 ms horizons only, predicted once a sample beyond t0 + 5 ms has arrived
    assert counts[PREDICTED_TRAJECTORY] == n - 6

    def check_js(msg, k):
        stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        assert stamp == T0_NS + (k + 1) * 1_000_000  # at the predicted time, exact ns
        q, v = solo_motion((k + 1) * 1e-3)
        np.testing.assert_allclose(msg.position, q[7:], rtol=0, atol=1e-15)  # float64 copy
        assert list(msg.name) == names and list(msg.effort) == [0.25] * 12

    # rosbags
    with AnyReader([tmp_path / 'pred']) as reader:
        got = {c.topic: c.msgtype for c in reader.connections}
        assert got[PREDICTED_TRAJECTORY] == 'trajectory_msgs/msg/JointTrajectory'
        js = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
              if c.topic == PREDICTED_JOINT_STATES]
        assert len(js) == n - 1
        for k, msg in enumerate(js):
            check_js(msg, k)
    # mcap-ros2-support
    mcap_file = next((tmp_path / 'pred').glob('*.mcap'))
    seen = {PREDICTED_JOINT_STATES: 0, PREDICTED_TRAJECTORY: 0, PREDICTED_ODOM: 0}
    for m in read_ros2_messages(str(mcap_file)):
        topic = m.channel.topic
        if topic == PREDICTED_JOINT_STATES:
            check_js(m.ros_msg, seen[topic])
        elif topic == PREDICTED_TRAJECTORY:
            traj = m.ros_msg
            assert len(traj.points) == 5  # the recorded samples within the horizon
            assert traj.points[-1].time_from_start.nanosec == 5_000_000
        else:
            o = m.ros_msg
            k = seen[topic]
            q, v = solo_motion((k + 1) * 1e-3)
            np.testing.assert_allclose(
                [o.pose.pose.orientation.x, o.pose.pose.orientation.w,
                 o.twist.twist.angular.z], [q[3], q[6], v[5]], atol=1e-12)  # conversions
        seen[topic] += 1
    assert seen == counts


def test_summary_is_self_describing(tmp_path):
    model = RobotModel.from_config('double_pendulum')
    bag = tmp_path / 'in'
    with BagWriter(bag, {'/joint_states': 'sensor_msgs/msg/JointState'}) as w:
        for k in range(20):
            ns = T0_NS + k * 1_000_000
            w.write('/joint_states', ns,
                    joint_state_msg(w.store, ns, model.joint_names, [k * 1e-3, 0], [1.0, 0]))

    def fun(t):
        return np.array([t, 0.0]), np.array([1.0, 0.0])

    res = replay(bag, ReplayConfig(robot='double_pendulum', method={'name': 'x'},
                                   torque_source='zero', horizon=0.002, horizon_every=1),
                 predictor=ExactTestDouble(model, fun))
    path = write_summary(tmp_path / 'summary.json', res, {'outputs': {}})
    d = json.loads(path.read_text())
    for key in ('robot', 'method', 'predictor', 'bag', 'topics', 'torque_source', 'config',
                'versions', 'counts', 'one_step', 'horizon', 'solve_time', 'complete',
                'coordinates', 'statistics_note', 'time_origin_ns'):
        assert key in d, key
    assert d['versions']['pinocchio'] and d['versions']['python']
    assert d['versions']['rosbags'] not in ('unknown', 'not installed')
    assert d['robot'] == 'double_pendulum' and d['complete'] is True
    assert d['one_step']['position']['count'] == 19
    assert d['horizon'][-1]['checkpoint'] == 0.002
