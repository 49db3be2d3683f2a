#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Latency of the ROS node: joint_states published -> matching prediction received.

For each robot, executor and input rate, runs four processes at once on a domain of their
own (real Fast DDS on localhost): a plain republish node (subscribe JointState, publish it
again) as the baseline, ``dynamic_predictor_node`` with ``publish.predicted_trajectory:=false``
(*state*: one 5 ms step per input), one with the default 50 ms trajectory (*trajectory*) and
one as *state* that also gets a JointCommand before each joint state (*command*: the
predictions follow the command and each input asks for a feed-forward).
The default method: p=2, q=3, g=2, h=5 ms. This process publishes joint states at the rate
(and, for a floating base, odometry before each) to one of the four at a time, in turns of
``BLOCK`` seconds (after one unrecorded turn each), so that the baseline and the node see
the same machine load; each prediction is matched to its input by ``header.frame_id``.
The measuring process spins an EventsExecutor (``BENCH_PEER_EXECUTOR=single`` for the
single-threaded one): about 18 % of a core instead of 30-70 %, which leaves the two cores to
the processes under test. Reports p50/p99/max latency, the CPU share of each process while it
was fed and the inputs answered (dropped ones are counted by the node). A second table
gives the node's own cost per message, in-process (no DDS): :func:`in_process_cost`.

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

from common import command_line, git_commit

ROOT = pathlib.Path(__file__).resolve().parents[1]
PYTHON = sys.executable
BLOCK = 0.5        # s fed to one process before the next one's turn
GAP = 0.05         # s between turns: late answers of the previous turn still arrive
KINDS = (('republish', 'state'), ('node', 'state'), ('node', 'trajectory'), ('node', 'command'))
MODES = ('state', 'trajectory', 'command')
# *command*: outputs as *state*, and a JointCommand (PD targets 0.02 rad away) published
# before each joint state: the predictions use it and the node solves a feed-forward each

REPUBLISH = textwrap.dedent('''
    import sys
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('republish')
    pub = node.create_publisher(JointState, '/republish/predicted_joint_states', 10)
    node.create_subscription(JointState, sys.argv[2], pub.publish, qos_profile_sensor_data)
    if sys.argv[1] == 'events':
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
    else:
        ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(node)
    print('listening on', sys.argv[2], flush=True)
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
    """User + system CPU seconds of a process and its live child processes (from /proc).

    The children: the node's feed-forward process (*command*).
    """
    total = 0.0
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    total += (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    for task in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{task}/children') as fh:
                children = [int(c) for c in fh.read().split()]
        except OSError:
            continue
        total += sum(cpu_seconds(c) for c in children)
    return total


def topics(kind, mode):
    """(joint_states in, odom in, prediction out) of one of the four processes."""
    if kind == 'republish':
        return 'joint_states_republish', None, '/republish/predicted_joint_states'
    name = f'dp_{mode}'
    return f'joint_states_{mode}', f'odom_{mode}', f'/{name}/predicted_joint_states'


def start(kind, robot, executor, domain, tmp, mode='state', params=()):
    """Start one process; returns ``(Popen, log path)`` (not yet ready)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log = tmp / f'{kind}_{mode}_{robot}_{executor}.log'
    js, odom, _ = topics(kind, mode)
    if kind == 'node':
        traj = 'true' if mode == 'trajectory' else 'false'
        cmd = [PYTHON, '-m', 'dynamic_predictor.ros.node', '--ros-args', '-r',
               f'__node:=dp_{mode}', '-p', f'robot:={robot}', '-p', f'executor:={executor}',
               '-p', f'publish.predicted_trajectory:={traj}', '-p', f'topics.joint_states:={js}',
               '-p', f'topics.odom:={odom}']
        for p in params:
            cmd += ['-p', p]
    else:
        cmd = [PYTHON, '-c', REPUBLISH, executor, js]
    with open(log, 'w') as fh:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=fh, stderr=subprocess.STDOUT)
    return proc, log


def wait_ready(proc, log, timeout=90.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if 'listening on' in log.read_text():
            return
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise RuntimeError(f'{log.name} did not start: {log.read_text()}')


def stop(proc):
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_config(robot, executor, rate, duration, domain, tmp, params=()):
    """Feed the four processes in turns; one result dict per process (``KINDS`` order)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from nav_msgs.msg import Odometry

    from dynamic_predictor.model import RobotModel
    model = RobotModel.from_config(robot)
    names, floating = model.joint_names, model.floating_base
    procs = [start(kind, robot, executor, domain, tmp, mode, params) for kind, mode in KINDS]
    from dynamic_predictor_interfaces.msg import JointCommand
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    peer = rclpy.create_node('bench_peer', context=ctx)
    if os.environ.get('BENCH_PEER_EXECUTOR', 'events') == 'events':
        # the measuring process's own executor: the events executor takes about half the
        # CPU of the single-threaded one (ros2-wheels.md), which leaves more of the two
        # cores to the process under test
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor(context=ctx)
    else:
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(peer)
    try:
        for proc, log in procs:
            wait_ready(proc, log)
        sent = [{} for _ in KINDS]
        received = [{} for _ in KINDS]
        # *command*: the feed-forward of each input, matched by the stamp of its input
        ff_sent, ff_received = set(), set()
        pubs, odom_pubs, cmd_pubs = [], [], []
        for i, (kind, mode) in enumerate(KINDS):
            js, odom, out = topics(kind, mode)
            pubs.append(peer.create_publisher(JointState, js, qos_profile_sensor_data))
            odom_pubs.append(peer.create_publisher(Odometry, odom, qos_profile_sensor_data)
                             if floating and odom else None)
            cmd_pubs.append(peer.create_publisher(JointCommand, f'/dp_{mode}/joint_command', 10)
                            if mode == 'command' else None)
            peer.create_subscription(
                JointState, out,
                lambda msg, rec=received[i]: rec.setdefault(msg.header.frame_id,
                                                            time.perf_counter()), 100)
            if mode == 'command':
                peer.create_subscription(
                    JointState, f'/dp_{mode}/feedforward_stamped',
                    lambda msg: ff_received.add((msg.header.stamp.sec,
                                                 msg.header.stamp.nanosec)), 100)
        deadline = time.monotonic() + 30
        while (any(p.get_subscription_count() == 0 for p in pubs + cmd_pubs if p is not None)
               and time.monotonic() < deadline):
            ex.spin_once(timeout_sec=0.05)
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:     # let discovery of the output topics settle
            ex.spin_once(timeout_sec=0.05)
        q = [0.1] * len(names)
        q_des = [0.12] * len(names)
        period = 1.0 / rate
        per_block = max(1, int(round(BLOCK * rate)))
        n_total = int(duration * rate)
        cpu = [0.0] * len(KINDS)
        fed = [0.0] * len(KINDS)
        k = 0
        base = time.time()
        warm = [True] * len(KINDS)      # a first turn each, not recorded
        while min(len(x) for x in sent) < n_total:
            for i in range(len(KINDS)):
                n = per_block if warm[i] else min(per_block, n_total - len(sent[i]))
                if n <= 0:
                    continue
                pid = procs[i][0].pid
                cpu0, wall0 = cpu_seconds(pid), time.perf_counter()
                t_next = time.perf_counter()
                for _ in range(n):
                    stamp_t = base + k * period
                    sec, nanosec = int(stamp_t), int((stamp_t % 1) * 1e9)
                    if odom_pubs[i] is not None:
                        od = Odometry()
                        od.header.stamp.sec, od.header.stamp.nanosec = sec, nanosec
                        od.pose.pose.position.z = 0.5
                        od.pose.pose.orientation.w = 1.0
                        odom_pubs[i].publish(od)
                    if cmd_pubs[i] is not None:
                        cmd = JointCommand(name=names, position=q_des, velocity=[0.0] * len(names),
                                           kp=[50.0] * len(names), kd=[1.0] * len(names),
                                           effort_ff=[0.0] * len(names))
                        cmd.header.stamp.sec, cmd.header.stamp.nanosec = sec, nanosec
                        cmd_pubs[i].publish(cmd)
                    msg = JointState(name=names, position=q, velocity=[0.0] * len(names))
                    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
                    msg.header.frame_id = str(k)
                    if not warm[i]:
                        sent[i][str(k)] = time.perf_counter()
                        if cmd_pubs[i] is not None:
                            ff_sent.add((sec, nanosec))
                    pubs[i].publish(msg)
                    k += 1
                    t_next += period
                    while True:
                        remaining = t_next - time.perf_counter()
                        if remaining <= 0:
                            break
                        ex.spin_once(timeout_sec=min(remaining, 0.0005))
                t_gap = time.perf_counter() + GAP
                while time.perf_counter() < t_gap:
                    ex.spin_once(timeout_sec=0.005)
                if not warm[i]:
                    cpu[i] += cpu_seconds(pid) - cpu0
                    fed[i] += time.perf_counter() - wall0
                warm[i] = False
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        peer.destroy_node()
        ctx.try_shutdown()
        for proc, _ in procs:
            stop(proc)
    rows = []
    for i, (kind, mode) in enumerate(KINDS):
        lat = np.array([received[i][key] - sent[i][key] for key in received[i]
                        if key in sent[i]]) * 1e3
        rows.append(dict(
            kind=kind, robot=robot, executor=executor, rate=rate, mode=mode,
            sent=len(sent[i]), received=len(lat),
            p50=float(np.median(lat)) if lat.size else float('nan'),
            p99=float(np.quantile(lat, 0.99)) if lat.size else float('nan'),
            max=float(lat.max()) if lat.size else float('nan'), cpu=cpu[i] / max(fed[i], 1e-9),
            duration=duration, ff=len(ff_received & ff_sent) if mode == 'command' else None,
            ff_sent=len(ff_sent) if mode == 'command' else None))
    return rows


def in_process_cost(robot, mode, n=1500, warmup=300):
    """Wall time per joint-state message through the node's receiver, in one process.

    No DDS round trip: the node's receiver is driven directly (its threads not started;
    ``Receiver.on_joint_state`` with the serialized message, then ``Receiver.work`` rounds
    until it is idle), with real publishers, so this is the node's own cost per message, less
    noisy than the latency; with the trajectory, the whole includes the rest of the horizon
    (in the node computed one step per round between inputs). *command*: a JointCommand (the
    latency runs' targets and gains) through its callback before each joint state; its
    feed-forward is handed to the feed-forward thread (not started here: not timed). Returns
    medians in microseconds: to the predicted state published, the whole, the solve of the
    predicted state (``solve_time`` of the first output point) and, for a floating base, the
    odometry callback sent before each joint state; and the median number of (sub-)steps of
    that solve.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.serialization import serialize_message
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from dynamic_predictor_interfaces.msg import JointCommand
    from dynamic_predictor.ros.node import DynamicPredictorNode
    ctx = Context()
    rclpy.init(context=ctx, domain_id=90 + os.getpid() % 10)
    node = DynamicPredictorNode(threads=False, context=ctx, parameter_overrides=[
        rclpy.parameter.Parameter('robot', value=robot),
        rclpy.parameter.Parameter('publish.predicted_trajectory', value=mode == 'trajectory')])
    receiver = node.receiver
    try:
        names = list(node.model.joint_names)
        publish, marks = node.outputs.state.publish, []

        def publish_marked(msg):
            marks.append(time.perf_counter())
            publish(msg)
        node.outputs.state.publish = publish_marked
        online = node.online
        solve, steps = [], []
        run_first = online.run_first

        def timed_first(job):
            out = run_first(job)
            solve.append(getattr(out, 'solve_time', float('nan')))
            steps.append(out.info['steps'] if hasattr(out, 'info') else float('nan'))
            return out
        online.run_first = timed_first
        to_state, whole, odom = [], [], []
        for k in range(n):
            t = time.time()
            sec, nanosec = int(t), int((t % 1) * 1e9)
            if node.model.floating_base:
                od = Odometry()
                od.header.stamp.sec, od.header.stamp.nanosec = sec, nanosec
                od.pose.pose.position.z = 0.5
                od.pose.pose.orientation.w = 1.0
                data = serialize_message(od)      # the node subscribes odometry raw
                t0 = time.perf_counter()
                receiver.on_odometry(data)
                odom.append(time.perf_counter() - t0)
            if mode == 'command':                 # as in the latency runs
                cmd = JointCommand(name=names, position=[0.12] * len(names),
                                   velocity=[0.0] * len(names), kp=[50.0] * len(names),
                                   kd=[1.0] * len(names), effort_ff=[0.0] * len(names))
                cmd.header.stamp.sec, cmd.header.stamp.nanosec = sec, nanosec
                receiver.on_joint_command(serialize_message(cmd))      # subscribed raw too
            msg = JointState(name=names, position=[0.1] * len(names),
                             velocity=[0.0] * len(names))
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            msg.header.frame_id = str(k)
            data = serialize_message(msg)          # the node subscribes joint states raw
            marks.clear()
            t0 = time.perf_counter()
            receiver.on_joint_state(data)
            while receiver.work(0.0):
                pass
            t1 = time.perf_counter()
            if marks:
                to_state.append(marks[0] - t0)
                whole.append(t1 - t0)
        predicted = online.counters['predictions']
    finally:
        node.destroy_node()
        ctx.try_shutdown()

    def med(x):
        return float(np.median(np.array(x[warmup:]))) * 1e6 if len(x) > warmup else float('nan')
    return dict(robot=robot, mode=mode, to_state=med(to_state), whole=med(whole),
                solve=med(solve), odom=med(odom) if odom else 0.0, predicted=predicted, sent=n,
                steps=float(np.median(steps[warmup:])) if len(steps) > warmup else float('nan'))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='one short configuration')
    parser.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results'))
    parser.add_argument('--robots', nargs='+', help='robots (default ur5 solo12; quick: ur5)')
    parser.add_argument('--executors', nargs='+', choices=('single', 'events'),
                        help='executors (default both; quick: single)')
    parser.add_argument('--rates', nargs='+', type=int,
                        help='input rates in Hz (default 250 500 1000; quick: 250)')
    parser.add_argument('--duration', type=float,
                        help='seconds of input per process (default 3; quick: 1)')
    parser.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='a node parameter for every node run (repeatable), e.g. '
                        'max_error:=1e-4')
    parser.add_argument('--latency-only', action='store_true',
                        help='skip the in-process cost table')
    args = parser.parse_args()
    robots = args.robots or (['ur5'] if args.quick else ['ur5', 'solo12'])
    executors = args.executors or (['single'] if args.quick else ['single', 'events'])
    rates = args.rates or ([250] if args.quick else [250, 500, 1000])
    duration = args.duration or (1.0 if args.quick else 3.0)
    rows = []
    domain = 60 + os.getpid() % 30
    with tempfile.TemporaryDirectory() as tmp:
        for robot in robots:
            for executor in executors:
                for rate in rates:
                    for r in run_config(robot, executor, rate, duration, domain,
                                        pathlib.Path(tmp), params=args.param):
                        rows.append(r)
                        print(r, flush=True)
    costs = [] if args.latency_only else [
        in_process_cost(robot, mode, n=600 if args.quick else 1500,
                        warmup=100 if args.quick else 300)
        for robot in robots for mode in MODES]
    for c in costs:
        print(c, flush=True)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    commit = git_commit()
    lines = [
        f'## ROS node latency (`{command_line("bench_node.py", args.quick)}`)', '',
        f'Run {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC on commit '
        f'`{commit}`, {os.cpu_count()} cores, {duration:.0f} s of input per process and '
        'configuration. Latency: joint_states published -> prediction (or republished '
        'message) received, in the publishing process, matched by frame_id. Node: default '
        'method (p=2, q=3, g=2, h=5 ms), predictions in the node\'s receiver thread (an '
        'events executor of its own takes the joint_states, joint command and odometry '
        'messages, outside the node\'s executor; the rest of the horizon is computed one '
        'step at a time between inputs). Outputs *state*: '
        '`~/predicted_joint_states` only (`publish.predicted_trajectory:=false`: one 5 ms '
        'step per input); *trajectory*: '
        'also `~/predicted_trajectory` over the default 50 ms horizon (10 steps per input; '
        'the latency is to the predicted state, published before the rest of the horizon is '
        'solved; of the inputs that arrive while a trajectory is computed, the newest is next '
        'and the others\' trajectories are skipped and counted); *command*: as *state*, with '
        'a `~/joint_command` (PD targets 0.02 rad away, kp 50, kd 1) published before each '
        'joint state: the prediction applies it and the node solves a feed-forward for it in '
        'its feed-forward process. Executor: the node\'s (it serves trajectory commands, '
        'parameters and diagnostics; `~/predict` has a thread of its own). '
        'Baseline: a plain republish node '
        'with the same executor. The four '
        f'processes run at once and are fed in turns of {BLOCK} s (after one unrecorded '
        'turn each), so that they share the machine load of the run; the measuring process '
        'spins an EventsExecutor. CPU: share of one core used by the process (and its child '
        'processes: the feed-forward process of *command*) while fed.', '',
        '| robot | executor | rate (Hz) | outputs | node p50 / p99 / max (ms) | republish p50 / '
        'p99 / max (ms) | added at p50 (ms) | node CPU | node answered | feed-forwards |',
        '|---|---|---|---|---|---|---|---|---|---|']
    verdicts = []
    for robot in robots:
        for executor in executors:
            for rate in rates:
                rp = next(r for r in rows if r['kind'] == 'republish' and r['robot'] == robot
                          and r['executor'] == executor and r['rate'] == rate)
                for mode in MODES:
                    nd = next(r for r in rows if r['kind'] == 'node' and r['robot'] == robot
                              and r['executor'] == executor and r['rate'] == rate
                              and r['mode'] == mode)
                    added = nd['p50'] - rp['p50']
                    verdicts.append((mode, added))
                    lines.append(
                        f'| {robot} | {executor} | {rate} | {mode} | {nd["p50"]:.2f} / '
                        f'{nd["p99"]:.2f} / {nd["max"]:.1f} | {rp["p50"]:.2f} / '
                        f'{rp["p99"]:.2f} / {rp["max"]:.1f} | {added:.2f} | '
                        f'{100 * nd["cpu"]:.0f} % | {nd["received"]}/{nd["sent"]} | '
                        + (f'{nd["ff"]}/{nd["ff_sent"]} |' if nd['ff'] is not None else '|'))
    lines.append('')
    for mode in MODES:
        added = [a for m, a in verdicts if m == mode]
        met = sum(a <= 0.5 for a in added)
        lines.append(f'Target (the node adds <= 0.5 ms at p50 over a plain republish), outputs '
                     f'*{mode}*: met in {met} of {len(added)} configurations (added p50 from '
                     f'{min(added):.2f} to {max(added):.2f} ms).')
    ff_rows = [r for r in rows if r['ff'] is not None]
    if ff_rows:
        lines += ['', 'Feed-forwards (*command*): `~/feedforward_stamped` messages received for '
                  'the commanded inputs of the recorded turns, matched by the stamp of their '
                  'input; each is solved in the node\'s feed-forward process (compiled, '
                  '`Predictor.feedforward`), the newest commanded input first, the ones '
                  'overwritten before their solve started skipped and counted: ' + ', '.join(
                      f'{r["robot"]} {r["executor"]} {r["rate"]} Hz {r["ff"]}/{r["ff_sent"]} '
                      f'({r["ff"] / max(r["duration"], 1e-9):.0f}/s)' for r in ff_rows) + '.']
    lines += ['', 'Inputs the node could not predict before the next one arrived are dropped '
              'and counted (the "answered" column; the republish node answered '
              + ', '.join(f'{r["received"]}/{r["sent"]}' for r in rows
                          if r['kind'] == 'republish') + ').', '',
              '### Cost per message in-process', '',
              'The node\'s receiver driven directly, one process, no DDS round trip (real '
              'publishers): median wall time per joint state (its callback and the receiver '
              'rounds until idle), to the predicted state published and in all, and of the '
              'solve behind the '
              'predicted state (`predict_step`) with its number of (sub-)steps (the engine '
              'splits a 5 ms step until its local error estimate meets the tolerance); for '
              'the floating base also the odometry callback that precedes each joint state in '
              'the latency runs. *command*: a JointCommand through its callback before each '
              'joint state, as in the latency runs; its feed-forward is solved in the '
              'feed-forward process (not timed here).',
              '', '| robot | outputs | to state published (us) | whole, horizon included (us) | '
              'predict_step (us) | steps per predict_step | node Python to the state (us) | '
              'odometry callback (us) |',
              '|---|---|---|---|---|---|---|---|']
    for c in costs:
        lines.append(f'| {c["robot"]} | {c["mode"]} | {c["to_state"]:.0f} | {c["whole"]:.0f} | '
                     f'{c["solve"]:.0f} | {c["steps"]:.0f} | {c["to_state"] - c["solve"]:.0f} | '
                     f'{c["odom"]:.0f} |')
    lines.append('')
    (out / 'node.md').write_text('\n'.join(lines))
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
