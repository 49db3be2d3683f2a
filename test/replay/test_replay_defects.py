# SPDX-License-Identifier: Apache-2.0
"""Defective bags, made from MuJoCo recordings with held inputs (test/replay_cases.py):
late messages, damaged bytes, ROS 1 style schema names, joint states without velocities,
jittered stamps. Each is replayed with the SciPy DOP853 baseline, which reproduces a
prediction to the reference's accuracy, and the recovered samples and errors are asserted.

Reference level (test_replay_correctness.py, replay_cases.py): a DOP853 one step agrees with
these recordings to ~1e-14 rad and ~1e-11 rad/s; bounds below carry >= 10x margin. A lost or
misplaced input shows as 1e-7 rad/s and more.
"""

import numpy as np
import pytest

from dynamic_predictor.baseline import ScipyPredictor
from dynamic_predictor.model import RobotModel
from dynamic_predictor.replay import ReplayConfig, replay
from dynamic_predictor.replay.writer import BagWriter, float64_multi_array_msg, joint_state_msg

from replay_cases import ns, ur5_run

JS, CMD = '/joint_states', '/effort_controller/commands'
POS_REF, VEL_REF = 1e-12, 2e-10  # reference accuracy with margin (module docstring)


@pytest.fixture(scope='module')
def ur5():
    model = RobotModel.from_config('ur5')
    return model, ScipyPredictor(model, rtol=1e-12, atol=1e-12)


def _write(path, run, names, delay_ns=None, velocity=True, commands=False):
    """Joint states (effort = the held torque) of ``run``, logged in the order of their log
    times: stamp plus ``delay_ns`` (per sample); ``commands``: the torques also as
    Float64MultiArray effort commands on ``CMD``, logged at their time."""
    t, q, v, tau = run
    topics = {JS: 'sensor_msgs/msg/JointState'}
    if commands:
        topics[CMD] = 'std_msgs/msg/Float64MultiArray'
    events = []
    for k in range(len(t)):
        stamp = ns(t[k])
        if commands:
            events.append((stamp, 0, k))
        events.append((stamp + (0 if delay_ns is None else int(delay_ns[k])), 1, k))
    with BagWriter(path, topics) as w:
        for log, kind, k in sorted(events):
            if kind == 0:
                w.write(CMD, log, float64_multi_array_msg(w.store, tau[k]))
            else:
                w.write(JS, log, joint_state_msg(w.store, ns(t[k]), names, q[k],
                                                 v[k] if velocity else (), tau[k]))
    return path


def _cfg(**kw):
    base = dict(robot='ur5', method={'name': 'dop853'}, torque_source='effort',
                horizon=0.001, checkpoints=[], every=1, horizon_every=10 ** 9,
                min_bin_samples=1)
    base.update(kw)
    return ReplayConfig(**base)


def _max(res, what='position'):
    return max(res.one_step[what]['max_abs'])


def test_messages_logged_late_are_put_back_in_order(tmp_path, ur5):
    model, pred = ur5
    run = ur5_run(200)
    n = len(run[0])
    rng = np.random.default_rng(3)
    late = np.sort(rng.choice(np.arange(5, n - 5), size=n // 20, replace=False))  # 5 %
    delay = np.zeros(n)
    delay[late] = 3_000_000  # 3 ms after their stamp: behind the next three samples
    bag = _write(tmp_path / 'late', run, model.joint_names, delay_ns=delay)
    good = replay(bag, _cfg(), predictor=pred)
    assert good.counts['reordered'] == len(late)
    assert good.counts['samples'] == n and good.counts['out_of_order'] == 0
    assert 'reordered: 10' in good.warnings
    print(f'late messages reordered: max |dq| {_max(good):.1e}, |dv| {_max(good, "velocity"):.1e}')
    assert _max(good) < POS_REF and _max(good, 'velocity') < VEL_REF
    # without the window the late samples are dropped and their efforts lost: the error the
    # issue saw (1e-5 and more), 1e3 x the reordered replay's at least
    bad = replay(bag, _cfg(reorder_window=0), predictor=pred)
    assert bad.counts['out_of_order'] == len(late) and bad.counts['samples'] == n - len(late)
    print(f'without reordering: max |dv| {_max(bad, "velocity"):.1e}')
    assert _max(bad, 'velocity') > 1e3 * _max(good, 'velocity')
    # later than the window: dropped and counted, the rest exact
    delay[late] = 8_000_000
    bag = _write(tmp_path / 'later', run, model.joint_names, delay_ns=delay, commands=True)
    res = replay(bag, _cfg(torque_source='command', command_joints='model',
                           topics={'command': CMD}), predictor=pred)
    assert res.counts['out_of_order'] == len(late)
    assert res.counts['samples'] == n - len(late)
    # the efforts come from the command topic: no input is lost
    assert _max(res) < POS_REF and _max(res, 'velocity') < VEL_REF


def _message_offset(data, payload):
    """Offset of the MCAP message record whose data is ``payload`` (its opcode byte)."""
    pos = data.find(payload)
    assert pos > 0 and data.find(payload, pos + 1) < 0
    return pos - 31  # opcode, length, channel id, sequence, log and publish time


def _damaged_bag(tmp_path, run, names, k, where):
    """The bag with effort commands, and its joint state ``k`` damaged (uncompressed, CRC 0:
    rosbags writes none, so nothing but the structure can tell)."""
    from dynamic_predictor.replay.reader import make_typestore

    bag = _write(tmp_path / 'clean', run, names, commands=True)
    mcap = next(bag.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    store = make_typestore()
    t, q, v, tau = run
    raw = bytes(store.serialize_cdr(joint_state_msg(store, ns(t[k]), names, q[k], v[k], tau[k]),
                                    'sensor_msgs/msg/JointState'))
    rec = _message_offset(bytes(data), raw)
    if where == 'opcode':
        data[rec] ^= 0x40           # the record's opcode: no MCAP record starts here
    elif where == 'names_length':
        data[rec + 31 + 20 + 3] ^= 0x10   # the high byte of the name count: 2 -> 2**28 + 2
    elif where == 'frame_id_nul':
        data[rec + 31 + 16] = ord('x')    # the NUL of the empty frame id: a string without it
    elif where == 'zeros':
        data[rec:rec + 64] = bytes(64)    # 64 zero bytes over the record's head and data
    out = tmp_path / f'damaged_{where}.mcap'
    out.write_bytes(bytes(data))
    return out


@pytest.mark.parametrize('where, counter', [('opcode', 'resyncs'),
                                            ('names_length', 'undecodable_messages'),
                                            ('frame_id_nul', 'undecodable_messages'),
                                            ('zeros', 'resyncs')])
def test_damaged_message_in_an_unchecked_chunk_is_skipped_and_counted(tmp_path, ur5, where,
                                                                      counter):
    model, pred = ur5
    run = ur5_run(200)
    n = len(run[0])
    bad = _damaged_bag(tmp_path, run, model.joint_names, n // 2, where)
    cfg = _cfg(torque_source='command', command_joints='model', topics={'command': CMD})
    res = replay(bad, cfg, predictor=pred)
    c = res.counts
    # exactly the damaged joint state is lost; the read goes on to the end of the bag
    assert c['samples'] == n - 1 and c['commands'] == n
    assert c[counter] == 1
    assert not res.complete and res.error and res.usable
    assert any('damaged' in w for w in res.warnings) and res.damage_notes
    # the prediction across the missing sample is 2 ms long, its inputs are the commands':
    # every prediction at the reference level
    assert c['predictions_one_step'] == n - 2
    assert _max(res) < POS_REF and _max(res, 'velocity') < VEL_REF


def test_ros1_style_schema_names(tmp_path, ur5):
    """A bag whose schemas are named ``sensor_msgs/JointState`` and
    ``std_msgs/Float64MultiArray`` (no ``/msg/``) replays as the ROS 2 named one."""
    from mcap_ros2.writer import Writer

    model, pred = ur5
    run = ur5_run(200)
    t, q, v, tau = run
    names = model.joint_names
    js_def = ('std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n'
              'float64[] effort\n' + '=' * 80 + '\nMSG: std_msgs/Header\n'
              'builtin_interfaces/Time stamp\nstring frame_id\n' + '=' * 80 +
              '\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n')
    arr_def = ('std_msgs/MultiArrayLayout layout\nfloat64[] data\n' + '=' * 80 +
               '\nMSG: std_msgs/MultiArrayLayout\nstd_msgs/MultiArrayDimension[] dim\n'
               'uint32 data_offset\n' + '=' * 80 + '\nMSG: std_msgs/MultiArrayDimension\n'
               'string label\nuint32 size\nuint32 stride\n')
    path = tmp_path / 'ros1_names.mcap'
    with open(path, 'wb') as fh:
        w = Writer(fh)
        js = w.register_msgdef('sensor_msgs/JointState', js_def)
        arr = w.register_msgdef('std_msgs/Float64MultiArray', arr_def)
        for k in range(len(t)):
            stamp = ns(t[k])
            w.write_message(CMD, arr, {'layout': {'dim': [], 'data_offset': 0},
                                       'data': tau[k].tolist()}, log_time=stamp,
                            publish_time=stamp)
            w.write_message(JS, js, {
                'header': {'stamp': {'sec': stamp // 10 ** 9, 'nanosec': stamp % 10 ** 9},
                           'frame_id': ''},
                'name': names, 'position': q[k].tolist(), 'velocity': v[k].tolist(),
                'effort': tau[k].tolist()}, log_time=stamp, publish_time=stamp)
        w.finish()
    cfg = _cfg(torque_source='command', command_joints='model', topics={'command': CMD})
    res = replay(path, cfg, predictor=pred)
    ref = replay(_write(tmp_path / 'ros2', run, names, commands=True), cfg, predictor=pred)
    assert res.complete and res.usable and not res.warnings
    assert res.counts == ref.counts and res.counts['samples'] == len(t)
    assert res.one_step == ref.one_step  # the same messages, the same numbers
    assert _max(res) < POS_REF and _max(res, 'velocity') < VEL_REF


def test_joint_states_without_velocities_say_why_nothing_was_replayed(tmp_path, ur5):
    model, pred = ur5
    run = ur5_run(200)
    bag = _write(tmp_path / 'novel', run, model.joint_names, velocity=False)
    res = replay(bag, _cfg(), predictor=pred)
    assert not res.usable and res.counts['samples'] == 0
    assert res.counts['invalid_samples'] == len(run[0])
    assert res.invalid_reasons == {'no velocities (JointState.velocity empty)': len(run[0])}
    assert 'no usable joint-state sample' in res.reason
    assert f'{len(run[0])} no velocities' in res.reason
    assert 'velocity' in res.reason and res.reason in res.warnings
    assert res.to_dict()['usable'] is False


def _expected_bins(t, horizon, every, edges):
    """Comparisons per lead bin, counted from the stamps alone."""
    counts = np.zeros(len(edges) - 1, dtype=int)
    n = len(t)
    for i in range(0, n, every):
        if t[-1] <= t[i] + horizon + 1e-9:  # no full horizon
            continue
        for j in range(i + 1, n):
            lead = t[j] - t[i]
            if lead > horizon + 1e-9:
                break
            counts[np.searchsorted(edges[1:-1], lead, side='left')] += 1
    return counts


def test_jittered_stamps_fill_every_lead_bin(tmp_path, ur5):
    """+-30 % jitter on the sample intervals: each prediction is compared at the recorded
    sample times within its horizon, and every bin gets its comparisons."""
    from dynamic_predictor.replay.stats import lead_bin_edges

    model, pred = ur5
    run = ur5_run(200, jitter=0.3, seed=4)
    t = run[0]
    assert np.ptp(np.diff(t)) > 1e-3 * 0.5  # intervals from 0.7 to 1.3 ms
    bag = _write(tmp_path / 'jitter', run, model.joint_names)
    cps = [0.001, 0.002, 0.005, 0.01, 0.02]
    cfg = _cfg(horizon=0.02, checkpoints=cps, horizon_every=8, min_bin_samples=20)
    res = replay(bag, cfg, predictor=pred)
    expected = _expected_bins(t, 0.02, 8, lead_bin_edges(cps, 0.02))
    got = [h['count'] for h in res.horizon]
    assert got == expected.tolist() and min(got) >= 20
    assert not any('lead bin' in w for w in res.warnings)
    for h in res.horizon:
        lo, hi = h['lead_range']
        assert lo < h['min_lead'] <= h['mean_lead'] <= h['max_lead'] <= hi + 1e-9
        # a 20 ms DOP853 prediction through 20 held efforts: the reference level, a bit more
        assert max(h['position']['max_abs']) < 20 * POS_REF
    # a bin no recorded lead falls into is reported, not silently empty
    # (bins (0, 0.5], (0.5, 10], (10, 20] ms: no interval is shorter than 0.7 ms)
    res = replay(bag, cfg.replace(checkpoints=[0.00005, 0.005, 0.02], horizon_every=50),
                 predictor=pred)
    assert res.horizon[0]['count'] == 0 and res.horizon[0]['too_few']
    assert any('lead bin 0.05 ms' in w and '0 comparisons' in w for w in res.warnings)
    assert res.horizon[1]['count'] > 0
