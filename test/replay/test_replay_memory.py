# SPDX-License-Identifier: Apache-2.0
"""The replay streams: its peak memory does not grow with the length of the bag.

Bags of 1e5 and 5e5 JointState messages (1 kHz, 2 joints) are generated here cheaply (one
message serialized once, its stamp patched per message). They are replayed in two child
processes at once with a HARNESS TEST DOUBLE as predictor (constant-velocity extrapolation --
it exercises the harness, its numbers are not a prediction result), the output bag sink on.

Two measurements, because ``tracemalloc`` slows this allocation-heavy loop ~10x here
(5e5 messages would take minutes under it):

* peak RSS (``VmHWM``) of the child replaying 1e5 vs 5e5 messages: everything, C
  allocations included;
* ``tracemalloc`` peak of the Python heap replaying 2e4 vs 6e4 messages,
  predicting at every 100th sample, without the output bag (whose writer, rosbags, buffers a
  fixed 1 MiB chunk; it is in the RSS check). Both bags span more than one input chunk
  (1 MiB, ~12k messages): the peak includes one decompressed chunk and saturates once the
  first chunk is full (measured 1.6, 2.4, 3.7 MB for 5e3, 1e4, 2e4 messages).
"""

import json
import os
import struct
import subprocess
import sys

import numpy as np

from dynamic_predictor.replay.reader import make_typestore

from dynamic_predictor.replay.writer import joint_state_msg

CHILD = r'''
import json, sys, tracemalloc
import numpy as np
from dynamic_predictor.model import RobotModel
from dynamic_predictor.replay import ReplayConfig, replay
from dynamic_predictor.replay.outputs import PredictionBagSink


class ConstantVelocityTestDouble:
    """HARNESS TEST DOUBLE: q(t) = q0 + (t - t0) v0 (not a prediction method)."""

    def __init__(self, model):
        self.model = model

    def predict(self, q0, v0, horizon, t0=0.0, torque=None, command=None):
        return _Traj(np.array(q0), np.array(v0), t0, horizon)


class _Traj:
    success = True
    message = 'test double'

    def __init__(self, q0, v0, t0, h):
        self.q0, self.v0, self.t0 = q0, v0, t0
        self.t = np.array([t0, t0 + h])
        self.q = np.array([q0, q0 + h * v0])
        self.v = np.array([v0, v0])
        self.a = np.zeros((2, v0.size))
        self.tau = np.zeros((2, v0.size))
        self.info = {'steps': 1}

    def at(self, times):
        times = np.asarray(times, dtype=float)
        return self.q0 + (times - self.t0)[:, None] * self.v0, np.repeat(self.v0[None],
                                                                        times.size, 0)


def run(bag, out, every=1000, write=True):
    model = RobotModel.from_config('double_pendulum')
    cfg = ReplayConfig(robot='double_pendulum', method={'name': 'test-double'},
                       torque_source='zero', horizon=0.05, every=every, horizon_every=every,
                       trace_samples=100)
    sink = PredictionBagSink(out, model) if write else None
    try:
        res = replay(bag, cfg, predictor=ConstantVelocityTestDouble(model), sink=sink)
    finally:
        if sink is not None:
            sink.close()
    return res


mode = sys.argv[1]
result = {}
if mode == 'rss':
    res = run(sys.argv[2], sys.argv[3])
    # VmHWM: peak RSS of this process image (ru_maxrss would include the RSS the parent had
    # when it forked this child -- Linux keeps the maximum across exec)
    with open('/proc/self/status') as fh:
        hwm = [line for line in fh if line.startswith('VmHWM:')][0]
    result['peak_rss_kb'] = int(hwm.split()[1])
else:
    peaks = []
    run(sys.argv[2], sys.argv[3] + '_warmup')  # one-time allocations (caches) before tracing
    for bag, out in zip(sys.argv[2::2], sys.argv[3::2]):
        tracemalloc.start()
        res = run(bag, out, every=100, write=False)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    result['tracemalloc_peaks'] = peaks
result['samples'] = res.counts['samples']
result['one_step'] = res.counts['predictions_one_step']
result['horizon'] = res.counts['predictions_horizon']
result['max_error'] = max(res.one_step['position']['max_abs'])
print(json.dumps(result))
'''


def write_bag(path, n):
    """n JointState messages at 1 kHz; positions follow the constant velocity exactly."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = make_typestore()
    names = ['joint1', 'joint2']  # the double pendulum's joints
    sentinel = (1.2345e-7, 9.8765e-3)
    raw = bytearray(store.serialize_cdr(
        joint_state_msg(store, 0.0, names, sentinel, [0.5, -0.25]),
        'sensor_msgs/msg/JointState'))
    # the stamp is at bytes 4..12 (after the CDR header); find the positions' bytes
    pos_off = raw.find(struct.pack('<2d', *sentinel))
    assert pos_off > 0
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/joint_states', 'sensor_msgs/msg/JointState', typestore=store)
        for k in range(n):
            ns = 1_000_000_000 + k * 1_000_000
            struct.pack_into('<iI', raw, 4, ns // 1_000_000_000, ns % 1_000_000_000)
            struct.pack_into('<2d', raw, pos_off, 0.5e-3 * k, -0.25e-3 * k)
            w.write(conn, ns, bytes(raw))
    check = store.deserialize_cdr(bytes(raw), 'sensor_msgs/msg/JointState')
    assert check.header.stamp.sec == (1_000_000_000 + (n - 1) * 1_000_000) // 10 ** 9
    assert np.allclose(check.position, [0.5e-3 * (n - 1), -0.25e-3 * (n - 1)])


def test_peak_memory_does_not_grow_with_bag_length(tmp_path):
    sizes = {'small': 100_000, 'large': 500_000, 'tm1': 20_000, 'tm3': 60_000}
    bags = {}
    for key, n in sizes.items():
        bags[key] = tmp_path / f'bag_{key}'
        write_bag(bags[key], n)
    env = dict(os.environ)
    procs = {
        'large': subprocess.Popen([sys.executable, '-c', CHILD, 'rss', str(bags['large']),
                                   str(tmp_path / 'out_large')], stdout=subprocess.PIPE,
                                  text=True, env=env),
        'rest': subprocess.Popen(
            f'{sys.executable} -c "$CHILD" rss {bags["small"]} {tmp_path / "out_small"} && '
            f'{sys.executable} -c "$CHILD" tm {bags["tm1"]} {tmp_path / "out_tm1"} '
            f'{bags["tm3"]} {tmp_path / "out_tm3"}', shell=True, stdout=subprocess.PIPE,
            text=True, env=dict(env, CHILD=CHILD)),
    }
    outs = {}
    for key, p in procs.items():
        stdout, _ = p.communicate(timeout=170)
        assert p.returncode == 0, stdout
        outs[key] = [json.loads(line) for line in stdout.strip().splitlines()]
    large = outs['large'][0]
    small, tm = outs['rest']
    assert large['samples'] == 500_000 and small['samples'] == 100_000
    # every 1000th sample predicts (the last 50 samples lack a full horizon)
    assert large['one_step'] == 500 and small['one_step'] == 100
    assert large['horizon'] == 500 and small['horizon'] == 100
    # the bag follows the double's model exactly: errors are round-off (a wrong sample
    # pairing would show errors of 5e-4 rad per sample of offset)
    assert large['max_error'] < 1e-12
    growth_kb = large['peak_rss_kb'] - small['peak_rss_kb']
    print(f'peak RSS: 1e5 messages {small["peak_rss_kb"] / 1024:.1f} MiB, 5e5 messages '
          f'{large["peak_rss_kb"] / 1024:.1f} MiB; tracemalloc peaks 2e4 / 6e4 messages: '
          f'{tm["tracemalloc_peaks"][0] / 1e6:.2f} / {tm["tracemalloc_peaks"][1] / 1e6:.2f} MB')
    # 4e5 more messages: growth below 8 MiB means < 21 bytes per message -- anything kept per
    # message (a float64 state alone is 32 bytes here, a Python object >= 56) would exceed it.
    # Measured with 2e5 / 1e6 messages: 100.8 -> 101.1 MiB (output bag on).
    assert growth_kb < 8 * 1024
    p1, p3 = tm['tracemalloc_peaks']
    # Python-heap peak: 4e4 more messages may add < 0.25 MB (6 bytes per message; one kept
    # float per message would add 0.96 MB, a kept message object several MB)
    assert p3 - p1 < 0.25e6
