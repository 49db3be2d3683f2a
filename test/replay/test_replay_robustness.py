# SPDX-License-Identifier: Apache-2.0
"""Replay robustness: damaged bags, missing topics, foreign joints, NaN samples, odd inputs.

Most checks use a HARNESS TEST DOUBLE predictor (constant-velocity extrapolation, exact on the
bags written here, whose joints move at constant velocity) -- it tests the harness, not a
prediction method.
"""

import shutil

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.model import RobotModel
from dynamic_predictor.replay import (BagError, make_predictor, replay, ReplayConfig,
                                      ReplayInputError)
from dynamic_predictor.replay.writer import BagWriter, joint_state_msg, odometry_msg

NAMES = ['joint1', 'joint2']  # the double pendulum's joints
V = np.array([0.5, -0.25])
DT = 0.001


class ConstantVelocityTestDouble:
    """HARNESS TEST DOUBLE: q(t) = integrate(q0, (t - t0) v0), v(t) = v0 (no dynamics)."""

    def __init__(self, model, fail_every=0):
        self.model = model
        self.calls = 0
        self.fail_every = fail_every

    def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
        self.calls += 1
        traj = _Traj(self.model.pin_model, np.array(q0), np.array(v0), t0, horizon)
        if self.fail_every and self.calls % self.fail_every == 0:
            traj.success, traj.message = False, 'test double: planned failure'
        return traj


class _Traj:
    def __init__(self, pm, q0, v0, t0, h):
        self.pm, self.q0, self.v0, self.t0 = pm, q0, v0, t0
        self.success, self.message = True, ''
        self.t = np.array([t0, t0 + h])
        self.q = np.array([q0, pin.integrate(pm, q0, h * v0)])
        self.v = np.array([v0, v0])
        self.a = np.zeros((2, v0.size))
        self.tau = np.zeros((2, v0.size))
        self.info = {'steps': 1, 'newton_iterations': 2}

    def at(self, times):
        times = np.asarray(times, dtype=float)
        assert np.all(times >= self.t0 - 1e-12) and np.all(times <= self.t[-1] + 1e-12)
        q = np.array([pin.integrate(self.pm, self.q0, (t - self.t0) * self.v0) for t in times])
        return q, np.repeat(self.v0[None], times.size, 0)


def model():
    return RobotModel.from_config('double_pendulum')


def cfg(**kw):
    base = dict(robot='double_pendulum', method={'name': 'test-double'}, torque_source='zero',
                horizon=0.005, checkpoints=[0.001, 0.002])
    base.update(kw)
    base.setdefault('horizon_every', base.get('every', 1))  # a horizon where a one step
    return ReplayConfig(**base)


def write_bag(path, n, nan_at=(), names=NAMES, t0=1.0, extra_topic=False, compression=None):
    topics = {'/joint_states': 'sensor_msgs/msg/JointState'}
    if extra_topic:
        topics['/other'] = 'sensor_msgs/msg/JointState'
    with BagWriter(path, topics, compression=compression) as w:
        for k in range(n):
            t = t0 + k * DT
            q = k * DT * V
            if k in nan_at:
                q = np.array([np.nan, 0.0])
            ns = int(round(t * 1e9))
            w.write('/joint_states', ns, joint_state_msg(w.store, ns, names, q, V))
            if extra_topic:
                w.write('/other', ns, joint_state_msg(w.store, ns, names, q, V))
    return path


def mcap_of(bag_dir):
    return next(bag_dir.glob('*.mcap'))


def test_bare_mcap_file_and_directory_give_the_same_result(tmp_path):
    bag = write_bag(tmp_path / 'b', 300)
    a = replay(bag, cfg(), predictor=ConstantVelocityTestDouble(model()))
    b = replay(mcap_of(bag), cfg(), predictor=ConstantVelocityTestDouble(model()))
    assert a.complete and b.complete
    assert a.counts == b.counts
    assert a.counts['samples'] == 300
    assert a.counts['predictions_one_step'] == 299
    assert a.counts['predictions_horizon'] == 300 - 6  # the last 5 lack a full horizon
    assert a.to_dict()['one_step'] == b.to_dict()['one_step']
    # the double is exact on this bag: round-off only (a sample paired with the wrong time
    # would show |V| * 1 ms = 5e-4)
    assert max(a.one_step['position']['max_abs']) < 1e-12
    assert a.work['one_step']['newton_iterations']['mean'] == 2.0


def test_truncated_bag_reports_error_and_keeps_what_was_read(tmp_path):
    bag = write_bag(tmp_path / 'b', 30_000)  # ~2.6 MB: several 1 MiB chunks
    data = mcap_of(bag).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:int(0.6 * len(data))])
    res = replay(cut, cfg(every=100), predictor=ConstantVelocityTestDouble(model()))
    assert not res.complete
    assert 'cut.mcap' in res.error
    assert any('damaged' in w for w in res.warnings)
    # the complete chunks before the cut were replayed (each chunk holds ~12k messages)
    assert 10_000 < res.counts['samples'] < 18_000
    # every 100th sample predicts; all of them but possibly the last have a successor
    assert res.counts['predictions_one_step'] in ((res.counts['samples'] + 99) // 100,
                                                  (res.counts['samples'] + 99) // 100 - 1)
    assert max(res.one_step['position']['max_abs']) < 1e-12
    assert res.to_dict()['complete'] is False


def test_corrupt_compressed_chunk_is_skipped_and_the_rest_replayed(tmp_path):
    from mcap.reader import make_reader

    bag = write_bag(tmp_path / 'b', 30_000, compression='zstd')
    with open(mcap_of(bag), 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 3
    data = bytearray(mcap_of(bag).read_bytes())
    mid = chunks[1].chunk_start_offset + chunks[1].chunk_length // 2
    data[mid:mid + 64] = bytes(64)  # zero 64 bytes inside the second compressed chunk
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(data))
    res = replay(bad, cfg(every=100), predictor=ConstantVelocityTestDouble(model()))
    assert not res.complete and 'decompression failed' in res.error
    # exactly the second chunk's messages are lost (one message per millisecond of log time)
    lost = (chunks[1].message_end_time - chunks[1].message_start_time) // 1_000_000 + 1
    assert 0 < lost < 30_000
    c = res.counts
    assert c['samples'] == 30_000 - lost and c['damaged_chunks'] == 1
    # the hole is a gap: no prediction across it (one would be off by |V| x the hole, > 1 rad)
    assert c['gaps'] == 1
    assert max(res.one_step['position']['max_abs']) < 1e-12


def test_corrupt_message_bytes_in_an_uncompressed_bag_are_counted(tmp_path):
    # rosbags writes chunk CRCs of 0 (not computed): damage inside an uncompressed bag can
    # be told only from the structure. 64 zero bytes over one message record (its header and
    # the start of its data): that message is lost and counted, the read goes on past it
    from dynamic_predictor.replay.reader import make_typestore

    bag = write_bag(tmp_path / 'b', 30_000)
    data = bytearray(mcap_of(bag).read_bytes())
    k = 15_000
    store = make_typestore()
    ns = int(round((1.0 + k * DT) * 1e9))
    raw = bytes(store.serialize_cdr(joint_state_msg(store, ns, NAMES, k * DT * V, V),
                                    'sensor_msgs/msg/JointState'))
    pos = bytes(data).find(raw) - 31  # the record's opcode (header: 9 + 22 bytes)
    assert pos > 0 and data[pos] == 0x05
    data[pos:pos + 64] = bytes(64)
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(data))
    res = replay(bad, cfg(every=100), predictor=ConstantVelocityTestDouble(model()))
    c = res.counts
    assert c['joint_states'] == c['samples'] == 29_999
    assert c['resyncs'] == 1 and c['skipped_bytes'] > 0
    assert not res.complete and any('damaged' in w for w in res.warnings)
    # no damaged value entered the statistics (one would show as an error of 1e-3 or more)
    assert max(res.one_step['position']['max_abs']) < 1e-12


def test_not_a_bag(tmp_path):
    p = tmp_path / 'x.mcap'
    p.write_text('hello')
    with pytest.raises(BagError, match='not an MCAP file'):
        replay(p, cfg(), predictor=ConstantVelocityTestDouble(model()))
    with pytest.raises(BagError, match='no such file'):
        replay(tmp_path / 'missing', cfg(), predictor=ConstantVelocityTestDouble(model()))
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match='not a rosbag2 directory'):
        replay(tmp_path / 'empty_dir', cfg(), predictor=ConstantVelocityTestDouble(model()))


def test_missing_topic_lists_the_topics_present(tmp_path):
    bag = write_bag(tmp_path / 'b', 20, extra_topic=True)
    c = cfg().replace(topics={'joint_states': '/robot/joint_states'})
    with pytest.raises(ReplayInputError) as err:
        replay(bag, c, predictor=ConstantVelocityTestDouble(model()))
    text = str(err.value)
    assert '/robot/joint_states' in text
    assert '/joint_states [sensor_msgs/msg/JointState]' in text and '/other' in text
    # the command topic is needed only with torque_source: command
    with pytest.raises(ReplayInputError, match='/dynamic_predictor/command'):
        replay(bag, cfg(torque_source='command'), predictor=ConstantVelocityTestDouble(model()))


def test_missing_topic_in_a_truncated_bag_without_summary(tmp_path):
    bag = write_bag(tmp_path / 'b', 30_000)
    data = mcap_of(bag).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:int(0.6 * len(data))])
    c = cfg().replace(topics={'joint_states': '/nope'})
    with pytest.raises(ReplayInputError, match=r"topics present: /joint_states"):
        replay(cut, c, predictor=ConstantVelocityTestDouble(model()))


def test_floating_base_needs_odometry(tmp_path):
    bag = write_bag(tmp_path / 'b', 20)
    solo = RobotModel.from_config('solo12')
    with pytest.raises(ReplayInputError, match='/odom'):
        replay(bag, cfg(robot='solo12'), predictor=ConstantVelocityTestDouble(solo))


def test_joint_names_not_in_the_model_are_named(tmp_path):
    bag = write_bag(tmp_path / 'b', 20, names=['hip', 'knee'])
    with pytest.raises(ReplayInputError) as err:
        replay(bag, cfg(), predictor=ConstantVelocityTestDouble(model()))
    assert "missing ['joint1', 'joint2']" in str(err.value)
    assert "['hip', 'knee']" in str(err.value)


def test_nan_samples_are_skipped_and_counted(tmp_path):
    nan_at = {10, 11, 50}
    bag = write_bag(tmp_path / 'b', 200, nan_at=nan_at)
    res = replay(bag, cfg(), predictor=ConstantVelocityTestDouble(model()))
    assert res.complete
    assert res.counts['nan_samples'] == 3
    assert res.counts['samples'] == 197
    assert any('nan_samples: 3' in w for w in res.warnings)
    # predictions across the gap compare at the real next sample time: still exact
    assert max(res.one_step['position']['max_abs']) < 1e-12
    assert np.isfinite(res.one_step['position']['rmse']).all()


def test_failed_solves_are_counted_and_not_used(tmp_path):
    bag = write_bag(tmp_path / 'b', 100)
    res = replay(bag, cfg(), predictor=ConstantVelocityTestDouble(model(), fail_every=3))
    c = res.counts
    attempts = c['predictions_one_step'] + c['failed_one_step']
    assert attempts == 99
    assert c['failed_one_step'] + c['failed_horizon'] == (99 + 95) // 3
    assert res.one_step['position']['count'] == c['predictions_one_step']
    assert res.failures[0]['message'] == 'test double: planned failure'


def test_out_of_order_and_duplicate_stamps_are_skipped(tmp_path):
    path = tmp_path / 'b'
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState'}) as w:
        for k in [0, 1, 2, 2, 1, 3, 4, 5, 6, 7, 8, 9]:
            ns = 10 ** 9 + k * 10 ** 6
            w.write('/joint_states', ns, joint_state_msg(w.store, ns, NAMES, k * DT * V, V))
    # within the reorder window the late sample 1 takes its place: a duplicate then
    res = replay(path, cfg(), predictor=ConstantVelocityTestDouble(model()))
    c = res.counts
    assert (c['reordered'], c['duplicate_samples'], c['out_of_order']) == (1, 2, 0)
    assert c['samples'] == 10 and c['joint_states'] == 12
    assert max(res.one_step['position']['max_abs']) < 1e-12
    assert 'reordered: 1' in res.warnings and 'duplicate_samples: 2' in res.warnings
    # without a window: the second 2 is a duplicate, the late 1 out of order (dropped)
    res = replay(path, cfg(reorder_window=0), predictor=ConstantVelocityTestDouble(model()))
    c = res.counts
    assert (c['reordered'], c['duplicate_samples'], c['out_of_order']) == (0, 1, 1)
    assert c['samples'] == 10 and c['joint_states'] == 12
    assert max(res.one_step['position']['max_abs']) < 1e-12


def test_every_k_and_max_samples(tmp_path):
    bag = write_bag(tmp_path / 'b', 100)
    dbl = ConstantVelocityTestDouble(model())
    res = replay(bag, cfg(every=10, max_samples=60), predictor=dbl)
    assert res.counts['samples'] == 60
    assert res.counts['predictions_one_step'] == 6  # samples 0, 10, ..., 50
    assert res.counts['predictions_horizon'] == 6  # samples up to 59 cover 50's 5 ms horizon


def test_odometry_interpolated_and_unsynced(tmp_path):
    """Odometry at half the joint-state rate is interpolated (lerp + slerp) in between."""
    solo = RobotModel.from_config('solo12')
    names = solo.joint_names
    path = tmp_path / 'b'
    w_b = np.array([0.0, 0.0, 0.4])  # constant yaw rate about the base z axis
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                          '/odom': 'nav_msgs/msg/Odometry'}) as w:
        for k in range(60):
            t = k * DT
            ns = 10 ** 9 + k * 10 ** 6
            if k % 2 == 0 and k >= 4:  # no odometry for the first 4 ms
                yaw = 0.4 * t
                qb = [0.1 * t, 0, 0.3, 0, 0, np.sin(yaw / 2), np.cos(yaw / 2)]
                vb = np.concatenate([[0.1 * np.cos(yaw), -0.1 * np.sin(yaw), 0], w_b])
                w.write('/odom', ns, odometry_msg(w.store, ns, qb, vb))
            w.write('/joint_states', ns, joint_state_msg(w.store, ns, names, np.zeros(12),
                                                         np.zeros(12)))
    res = replay(path, cfg(robot='solo12', horizon=0.002, checkpoints=[]),
                 predictor=ConstantVelocityTestDouble(solo))
    # 4 before the first odometry, 1 after the last one (k = 59)
    assert res.counts['unsynced_samples'] == 5
    assert res.counts['samples'] == 60 - 5
    # interpolated base states agree with the exact motion: errors of the double's linear
    # extrapolation of a rotating base only (~ |w| |v| dt^2 / 2 = 2e-8), not of the lookup
    assert max(res.one_step['position']['max_abs']) < 1e-7


def test_method_selection():
    m = model()
    pred = make_predictor(m, {'name': 'dop853', 'rtol': 1e-8})
    assert pred.rtol == 1e-8 and pred.method == 'DOP853'
    assert make_predictor(m, {'name': 'radau'}).method == 'Radau'
    with pytest.raises(ValueError, match='unknown method'):
        make_predictor(m, {'name': 'euler'})
    with pytest.raises(ValueError, match='unknown dop853 parameters'):
        make_predictor(m, {'name': 'dop853', 'p': 2})
    from dynamic_predictor.predictor import Predictor

    hop = make_predictor(m, {'name': 'hop', 'p': 2, 'q': 3, 'integrals': 0, 'step': 0.001})
    assert isinstance(hop, Predictor) and hop.model is m
    assert (hop.config.p, hop.config.q, hop.config.step) == (2, 3, 0.001)
    with pytest.raises(ValueError, match='unknown hop parameters'):
        make_predictor(m, {'name': 'hop', 'rtol': 1e-8})


def test_a_missing_hop_predictor_is_an_error(monkeypatch, tmp_path):
    import sys
    import types

    m = model()
    # the module missing (a partial install): its ImportError, naming it, from make_predictor
    # and from replay() -- no replay runs without the predictor it was asked for
    monkeypatch.setitem(sys.modules, 'dynamic_predictor.predictor', None)
    with pytest.raises(ImportError, match='dynamic_predictor.predictor'):
        make_predictor(m, {'name': 'hop'})
    bag = write_bag(tmp_path / 'b', 20)
    with pytest.raises(ImportError, match='dynamic_predictor.predictor'):
        replay(bag, cfg(method={'name': 'hop', 'p': 2, 'q': 3, 'integrals': 0,
                                'step': 0.001}))
    # the module present but broken (here: no Predictor in it): that import error, unchanged
    monkeypatch.setitem(sys.modules, 'dynamic_predictor.predictor',
                        types.ModuleType('dynamic_predictor.predictor'))
    with pytest.raises(ImportError, match="cannot import name 'Predictor'"):
        make_predictor(m, {'name': 'hop'})


def test_config_rejects_unknown_keys(tmp_path):
    from dynamic_predictor.replay import load_config

    p = tmp_path / 'c.yaml'
    p.write_text('robot: ur5\nhorizn: 0.1\n')
    with pytest.raises(ValueError, match='horizn'):
        load_config(p)
    with pytest.raises(ValueError, match='torque_source'):
        ReplayConfig(torque_source='magic')


def test_sqlite3_rosbag2_directory(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    from dynamic_predictor.replay.reader import make_typestore

    store = make_typestore()
    path = tmp_path / 'sq'
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection('/joint_states', 'sensor_msgs/msg/JointState', typestore=store)
        for k in range(50):
            ns = 10 ** 9 + k * 10 ** 6
            w.write(conn, ns, store.serialize_cdr(
                joint_state_msg(store, ns, NAMES, k * DT * V, V), 'sensor_msgs/msg/JointState'))
    res = replay(path, cfg(), predictor=ConstantVelocityTestDouble(model()))
    assert res.complete and res.counts['samples'] == 50
    assert max(res.one_step['position']['max_abs']) < 1e-12
    shutil.rmtree(path)


def _mcap_ros2_bag(path, n, compression):
    """A JointState bag written by mcap-ros2-support (not rosbags): chunk CRCs are stored."""
    from mcap_ros2.writer import Writer

    msgdef = ('std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n'
              'float64[] effort\n================================================================'
              '================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\n'
              'string frame_id\n================================================================'
              '================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n')
    with open(path, 'wb') as fh:
        w = Writer(fh, chunk_size=64 * 1024, compression=compression)
        schema = w.register_msgdef('sensor_msgs/msg/JointState', msgdef)
        for k in range(n):
            ns = 10 ** 9 + k * 10 ** 6
            q = k * DT * V
            w.write_message('/joint_states', schema, {
                'header': {'stamp': {'sec': ns // 10 ** 9, 'nanosec': ns % 10 ** 9},
                           'frame_id': ''},
                'name': NAMES, 'position': q.tolist(), 'velocity': V.tolist(), 'effort': []},
                log_time=ns, publish_time=ns)
        w.finish()
    return path


def test_foreign_writer_and_crc_check(tmp_path):
    from mcap.reader import make_reader
    from mcap.writer import CompressionType

    good = _mcap_ros2_bag(tmp_path / 'good.mcap', 5000, CompressionType.NONE)
    res = replay(good, cfg(every=10), predictor=ConstantVelocityTestDouble(model()))
    assert res.complete and res.counts['samples'] == 5000
    assert max(res.one_step['position']['max_abs']) < 1e-12
    with open(good, 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 3
    data = bytearray(good.read_bytes())
    # flip one byte inside a message of the second (uncompressed) chunk: only the CRC can tell
    mid = chunks[1].chunk_start_offset + chunks[1].chunk_length // 2
    data[mid] ^= 0x01
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(data))
    res = replay(bad, cfg(every=10), predictor=ConstantVelocityTestDouble(model()))
    assert not res.complete and 'CRC' in res.error
    # the damaged chunk is skipped whole, the rest is read: every sample but the chunk's
    n_chunk = (chunks[1].message_end_time - chunks[1].message_start_time) // 10 ** 6 + 1
    assert res.counts['damaged_chunks'] == 1
    assert res.counts['samples'] == 5000 - n_chunk
    # no prediction across the hole (a gap), the others are exact
    assert res.counts['gaps'] == 1
    before = (chunks[1].message_start_time - 10 ** 9) // 10 ** 6  # samples before the hole
    predicted = [i for i in range(5000 - n_chunk - 1) if i % 10 == 0 and i != before - 1]
    assert res.counts['predictions_one_step'] == len(predicted)
    assert max(res.one_step['position']['max_abs']) < 1e-12
