#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Latency of the ROS node: joint_states published -> matching prediction received.

For each robot, executor and input rate, runs ``dynamic_predictor_node`` (default method:
p=2, q=3, g=2, h=5 ms, 50 ms horizon) in its own process and, in the same run, a plain
republish node (subscribe JointState, publish it again) as the baseline; publishes joint states
at the rate from this process and matches each prediction to its input by ``header.frame_id``.
Reports p50/p99/max latency, the node's CPU share and dropped inputs. Both run over real Fast DDS
on localhost and on a domain of their own.

Usage: python benchmarks/bench_node.py [--quick] [--out benchmarks/results]
"""

import argparse
import datetime
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PYTHON = sys.executable

REPUBLISH = textwrap.dedent('''
    import sys
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('republish')
    pub = node.create_publisher(JointState, '/dynamic_predictor/predicted_joint_states', 10)
    node.create_subscription(JointState, 'joint_states', pub.publish, qos_profile_sensor_data)
    if sys.argv[1] == 'events':
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
    else:
        ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(node)
    print('listening on joint_states', flush=True)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
''')


def cpu_seconds(pid):
    """User + system CPU seconds of a process (from /proc)."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def start(kind, robot, executor, domain, tmp, mode='state'):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log = open(tmp / f'{kind}_{robot}_{executor}_{mode}.log', 'w')
    if kind == 'node':
        traj = 'true' if mode == 'trajectory' else 'false'
        cmd = [PYTHON, '-m', 'dynamic_predictor.ros.node', '--ros-args', '-p', f'robot:={robot}',
               '-p', f'executor:={executor}', '-p', f'publish.predicted_trajectory:={traj}']
    else:
        cmd = [PYTHON, '-c', REPUBLISH, executor]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if 'listening on' in (tmp / log.name).read_text():
            return proc, log
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise RuntimeError(f'{kind} did not start: {(tmp / log.name).read_text()}')


def run_one(kind, robot, executor, rate, duration, domain, tmp, mode='state'):
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from dynamic_predictor.model import RobotModel
    names = RobotModel.from_config(robot).joint_names
    floating = RobotModel.from_config(robot).floating_base
    proc, log = start(kind, robot, executor, domain, tmp, mode)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('bench_peer', context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    sent, received = {}, {}

    def on_pred(msg):
        received.setdefault(msg.header.frame_id, time.perf_counter())

    pub = node.create_publisher(JointState, 'joint_states', qos_profile_sensor_data)
    node.create_subscription(JointState, '/dynamic_predictor/predicted_joint_states', on_pred, 100)
    odom_pub = None
    if floating:
        from nav_msgs.msg import Odometry
        odom_pub = node.create_publisher(Odometry, 'odom', qos_profile_sensor_data)
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:     # let discovery of the output topic settle
        ex.spin_once(timeout_sec=0.05)
    q = [0.1] * len(names)
    period = 1.0 / rate
    n = int(duration * rate)
    cpu0, wall0 = cpu_seconds(proc.pid), time.perf_counter()
    t_next = time.perf_counter()
    base = time.time()
    for k in range(n):
        stamp_t = base + k * period
        if odom_pub is not None:
            from nav_msgs.msg import Odometry
            od = Odometry()
            od.header.stamp.sec, od.header.stamp.nanosec = int(stamp_t), int((stamp_t % 1) * 1e9)
            od.pose.pose.position.z = 0.5
            od.pose.pose.orientation.w = 1.0
            odom_pub.publish(od)
        msg = JointState(name=names, position=q, velocity=[0.0] * len(names))
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp_t), int((stamp_t % 1) * 1e9)
        msg.header.frame_id = str(k)
        sent[str(k)] = time.perf_counter()
        pub.publish(msg)
        t_next += period
        while True:
            remaining = t_next - time.perf_counter()
            if remaining <= 0:
                break
            ex.spin_once(timeout_sec=min(remaining, 0.0005))
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.01)
    cpu = (cpu_seconds(proc.pid) - cpu0) / (time.perf_counter() - wall0)
    node.destroy_node()
    ctx.try_shutdown()
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
    log.close()
    lat = np.array([received[k] - sent[k] for k in received if k in sent]) * 1e3
    return dict(kind=kind, robot=robot, executor=executor, rate=rate, mode=mode, sent=n,
                received=len(lat), p50=float(np.median(lat)) if lat.size else float('nan'),
                p99=float(np.quantile(lat, 0.99)) if lat.size else float('nan'),
                max=float(lat.max()) if lat.size else float('nan'), cpu=cpu)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='one short configuration')
    parser.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results'))
    args = parser.parse_args()
    robots = ['ur5'] if args.quick else ['ur5', 'solo12']
    executors = ['single'] if args.quick else ['single', 'events']
    rates = [250] if args.quick else [250, 500, 1000]
    duration = 1.0 if args.quick else 3.0
    rows = []
    domain = 60 + os.getpid() % 30
    with tempfile.TemporaryDirectory() as tmp:
        for robot in robots:
            for executor in executors:
                for rate in rates:
                    for kind, mode in (('republish', 'state'), ('node', 'state'),
                                       ('node', 'trajectory')):
                        r = run_one(kind, robot, executor, rate, duration, domain,
                                    pathlib.Path(tmp), mode)
                        rows.append(r)
                        print(r, flush=True)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip()
    lines = [
        '## ROS node latency (`python benchmarks/bench_node.py`)', '',
        f'Run {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC on commit '
        f'`{commit}`, {os.cpu_count()} cores, {duration:.0f} s per configuration. Latency: '
        'joint_states published -> prediction (or republished message) received, in the '
        'publishing process, matched by frame_id. Node: default method (p=2, q=3, g=2, '
        'h=5 ms). Outputs *state*: `~/predicted_joint_states` only '
        '(`publish.predicted_trajectory:=false`: one 5 ms step per input); *trajectory*: '
        'also `~/predicted_trajectory` over the default 50 ms horizon (10 steps per input; '
        'the latency is still to the predicted state, which is published first). Baseline: '
        'a plain republish node with the same executor, measured in the same run. CPU: share '
        'of one core used by the node process.', '',
        '| robot | executor | rate (Hz) | outputs | node p50 / p99 / max (ms) | republish p50 / '
        'p99 / max (ms) | added at p50 (ms) | node CPU | node answered |',
        '|---|---|---|---|---|---|---|---|---|']
    verdicts = []
    for robot in robots:
        for executor in executors:
            for rate in rates:
                rp = next(r for r in rows if r['kind'] == 'republish' and r['robot'] == robot
                          and r['executor'] == executor and r['rate'] == rate)
                for mode in ('state', 'trajectory'):
                    nd = next(r for r in rows if r['kind'] == 'node' and r['robot'] == robot
                              and r['executor'] == executor and r['rate'] == rate
                              and r['mode'] == mode)
                    added = nd['p50'] - rp['p50']
                    verdicts.append((mode, added))
                    lines.append(
                        f'| {robot} | {executor} | {rate} | {mode} | {nd["p50"]:.2f} / '
                        f'{nd["p99"]:.2f} / {nd["max"]:.1f} | {rp["p50"]:.2f} / '
                        f'{rp["p99"]:.2f} / {rp["max"]:.1f} | {added:.2f} | '
                        f'{100 * nd["cpu"]:.0f} % | {nd["received"]}/{nd["sent"]} |')
    lines.append('')
    for mode in ('state', 'trajectory'):
        added = [a for m, a in verdicts if m == mode]
        met = sum(a <= 0.5 for a in added)
        lines.append(f'Target (the node adds <= 0.5 ms at p50 over a plain republish), outputs '
                     f'*{mode}*: met in {met} of {len(added)} configurations (added p50 from '
                     f'{min(added):.2f} to {max(added):.2f} ms).')
    lines += ['', 'Inputs the node could not predict before the next one arrived are dropped '
              'and counted (the "answered" column).', '']
    (out / 'node.md').write_text('\n'.join(lines))
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
