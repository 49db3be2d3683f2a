# SPDX-License-Identifier: Apache-2.0
"""The node beside a controller over real Fast DDS: commands, time, concurrency, QoS,
feed-forward, diagnostics, floating base, lifecycle.

Each test drives the node (its own process, its own domain) with exactly the inputs it needs
and asserts what those inputs determine (counters, stamps, values), never timing outcomes.
The docstring of each says what it checks and which failure it catches.
"""

import math
import signal
import subprocess
import time

import numpy as np
import pytest

from conftest import child_env, PYTHON, ROOT
from test_node import DISCOVERY_TIMEOUT, joint_state, NodeProcess, Peer, STARTUP_TIMEOUT

S = 1_000_000_000
MS = 1_000_000
UR5 = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
       'wrist_2_joint', 'wrist_3_joint']
Q_UR5 = [0.2, -1.2, 1.0, -0.4, 0.3, 0.1]


def stamp_ns(ns):
    from builtin_interfaces.msg import Time
    return Time(sec=ns // S, nanosec=ns % S)


def ns_of(stamp):
    return stamp.sec * S + stamp.nanosec


def state_ns(names, t_ns, q, v, effort=None, frame_id=''):
    msg = joint_state(names, 0.0, q, v, effort)
    msg.header.stamp = stamp_ns(t_ns)
    msg.header.frame_id = frame_id
    return msg


def joint_command(names, t_ns, q_des, kp, kd):
    from dynamic_predictor_interfaces.msg import JointCommand
    n = len(names)
    msg = JointCommand(name=list(names), position=[float(x) for x in q_des],
                       velocity=[0.0] * n, kp=[float(kp)] * n, kd=[float(kd)] * n,
                       effort_ff=[0.0] * n)
    msg.header.stamp = stamp_ns(t_ns)
    return msg


def level_of(peer):
    """Level (int) and message of the node's latest /diagnostics status."""
    status = peer.got['diag'][-1].status[0]
    return status.level[0], status.message


def start(tmp_path, domain, ros_context, params, floating=False, **peer_kw):
    """Start the node process and the test's peer; the node is stopped if either fails."""
    node = NodeProcess(tmp_path, domain, params)
    peer = None
    try:
        node.wait_ready()
        peer = Peer(ros_context, **peer_kw)
        peer.wait_connected(floating=floating)
    except BaseException:
        if peer is not None:
            peer.close()
        node.stop()
        raise
    return node, peer


def stop(node, peer):
    peer.close()
    code = node.stop()
    assert code == 0, node.log.read_text()[-3000:]


def test_a_command_stamped_after_its_state_still_applies(tmp_path, ros_context,
                                                         ros_domain_id):
    """A command newer than the joint state is not stale.

    With a JointCommand per joint state stamped a little after it (a controller stamps the command
    it computed when it sends it), the command applies to the state; a freshness rule of state
    stamp >= command stamp would silently fall back to the joint-state effort in those predictions.
    Here every command arrives before its state and is stamped 0.3 ms after it: each predicted
    state must carry the PD torque of the command (the states' own effort is zero), and no command
    may count as stale. A command stamped beyond the tolerance (5 ms after the state,
    ``command_tolerance`` 1 ms) does not apply to it (``commands_ahead``).
    """
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'publish.predicted_trajectory': False, 'publish.feedforward': False,
        'diagnostics_period': 0.1, 'command_timeout': 0.05})
    try:
        t0 = 500 * S
        # beyond the tolerance: the state is predicted with its own (zero) effort
        peer.jcmd.publish(joint_command(UR5, t0 - 45 * MS, np.add(Q_UR5, 0.05), 200.0, 5.0))
        peer.spin(0.005)
        peer.js.publish(state_ns(UR5, t0 - 50 * MS, Q_UR5, [0.0] * 6, [0.0] * 6, 'ahead'))
        peer.wait_counter('commands_ahead', 1)
        assert peer.spin_until(lambda: peer.got['state'], 5.0)
        ahead = peer.got['state'].pop()
        assert ahead.header.frame_id == 'ahead' and list(ahead.effort) == [0.0] * 6
        n = 20
        for k in range(n):
            t = t0 + k * 10 * MS
            peer.jcmd.publish(joint_command(UR5, t + 300_000, np.add(Q_UR5, 0.05), 200.0, 5.0))
            peer.spin(0.005)             # the command is taken before its state
            peer.js.publish(state_ns(UR5, t, Q_UR5, [0.0] * 6, [0.0] * 6))
            peer.spin(0.02)
        assert peer.spin_until(lambda: len(peer.got['state']) >= n - 2, 10.0), peer.counters()
        # every prediction counted has arrived (a state may still be on its way when the
        # counters of the previous diagnostics are read)
        assert peer.spin_until(lambda: peer.counters().get('predictions') == str(
            len(peer.got['state']) + 1), 10.0), (peer.counters(), len(peer.got['state']))
        c = peer.counters()
        assert c['stale_commands'] == '0' and c['commands_ahead'] == '1', c
        # every prediction applied the command: its PD torque (2-10 N m here), never the
        # zero effort of the states
        for msg in peer.got['state']:
            assert min(abs(e) for e in msg.effort) > 1.0, msg.effort
    finally:
        stop(node, peer)


def test_stamp_outliers_and_loops_keep_the_stream_predicted(tmp_path, ros_context,
                                                            ros_domain_id):
    """An isolated future stamp is an outlier; a jump back (a bag loop) resets.

    A backward stamp is not judged against the largest ever seen (then one stamp 0.9 s
    ahead would blank the following states, and after a 10 s jump back every later message
    would be rejected). Exactly the two jump candidates go unpredicted: the outlier (the
    stream goes on past it) and the first state of the loop (the next confirms it).
    """
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'publish.predicted_trajectory': False, 'diagnostics_period': 0.1,
        'max_future': 3600.0})
    sent = []
    try:
        base = time.time_ns() - 60 * S
        stamps = [base + k * 5 * MS for k in range(5)]
        stamps.append(base + 900 * MS)                          # isolated, 0.9 s ahead
        stamps += [base + k * 5 * MS for k in range(5, 10)]
        stamps += [base - 10 * S + k * 5 * MS for k in range(6)]   # loop: 10 s back
        for k, t in enumerate(stamps):
            peer.js.publish(state_ns(UR5, t, Q_UR5, [0.0] * 6, frame_id=str(k)))
            sent.append(t)
            peer.spin(0.03)
        peer.wait_counter('joint_states', len(stamps))
        peer.wait_counter('predictions', len(stamps) - 2)
        c = peer.counters()
        assert (c['stamp_jumps'], c['stamp_outliers'], c['time_resets']) == ('2', '1', '1'), c
        assert c['stamp_backwards'] == '0' and c['stamp_future'] == '0', c
        peer.spin(0.3)
        predicted = sorted(int(m.header.frame_id) for m in peer.got['state'])
        assert predicted == [k for k in range(len(stamps)) if k not in (5, 11)], predicted
    finally:
        stop(node, peer)


def test_use_sim_time_with_a_looping_clock(tmp_path, ros_context, ros_domain_id):
    """``use_sim_time`` with ``/clock`` looping back starts a new time line.

    After the simulated clock loops back, the joint states are not rejected as going
    backwards. Here the node follows /clock; a jump of the clock back resets the time
    line at once (``clock_jumps``), so the states of the new loop are all predicted.
    """
    from rosgraph_msgs.msg import Clock
    node = NodeProcess(tmp_path, ros_domain_id, {
        'robot': 'ur5', 'use_sim_time': True, 'publish.predicted_trajectory': False,
        'diagnostics_period': 0.1})
    peer = Peer(ros_context)
    clock = peer.node.create_publisher(Clock, '/clock', 10)
    try:
        node.wait_ready()
        # the node's timers run on the simulated clock: it must tick for diagnostics
        deadline = time.monotonic() + DISCOVERY_TIMEOUT
        k = 0
        while not peer.got['diag'] and time.monotonic() < deadline:
            clock.publish(Clock(clock=stamp_ns(S + k * 50 * MS)))
            peer.spin(0.05)
            k += 1
        peer.wait_connected()
        def run_loop(t_start):
            # the clock first, until the node's diagnostics are stamped by it
            for _ in range(200):
                clock.publish(Clock(clock=stamp_ns(t_start)))
                peer.spin(0.02)
                if peer.got['diag'] and ns_of(peer.got['diag'][-1].header.stamp) == t_start:
                    break
            else:
                raise AssertionError('the node does not follow /clock')
            for k in range(10):
                t = t_start + k * 10 * MS
                clock.publish(Clock(clock=stamp_ns(t)))
                peer.js.publish(state_ns(UR5, t, Q_UR5, [0.0] * 6))
                peer.spin(0.03)
        run_loop(20 * S)
        peer.wait_counter('predictions', 10)
        jumps = int(peer.counters()['clock_jumps'])      # the switch to /clock, its start
        run_loop(5 * S)                   # the simulation restarts: /clock 15 s back
        peer.wait_counter('predictions', 20)
        c = peer.counters()
        assert int(c['clock_jumps']) == jumps + 1 and c['stamp_jumps'] == '0', c
        assert c['stamp_backwards'] == '0' and c['stamp_future'] == '0', c
        # predicted stamps follow the simulated time: input + 5 ms
        assert ns_of(peer.got['state'][-1].header.stamp) == 5 * S + 90 * MS + 5 * MS
    finally:
        stop(node, peer)


def test_long_service_calls_do_not_starve_the_commands(tmp_path, ros_context, ros_domain_id):
    """~/predict has a thread (and a process) of its own.

    The service runs beside ~/command without delaying it: long requests do not hold up the
    trajectory commands (a service in the node's single-threaded executor would serve
    concurrent long requests one after another while the commands wait, and the predictions
    meanwhile would use stale commands). Here three 2 s requests are in flight while joint
    states stream with a fresh JointTrajectory command before each (stale 50 ms after its
    point: a command held up by the executor would be): no prediction may see a stale
    command, and every request is answered.
    """
    from dynamic_predictor_interfaces.srv import Predict
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'publish.predicted_trajectory': False, 'publish.feedforward': False,
        'command_timeout': 0.05, 'trajectory.timeout': 0.05, 'diagnostics_period': 0.1,
        'service.max_horizon': 2.0, 'method.step': 0.001, 'output_step': 0.001,
        'gains.kp': [300.0], 'gains.kd': [20.0]})
    client = peer.node.create_client(Predict, '/dynamic_predictor/predict')
    try:
        assert client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT)
        request = Predict.Request(horizon=2.0, step=0.001)
        request.initial_state = joint_state(UR5, 0.0, Q_UR5, [0.0] * 6)
        # the arm held where it is (PD, the node's gains): it stays within its limits
        request.command = JointTrajectory(joint_names=UR5, points=[JointTrajectoryPoint(
            positions=Q_UR5)])
        futures = [client.call_async(request) for _ in range(3)]
        t0 = time.time_ns()
        n = 0
        while not all(f.done() for f in futures) or n < 50:
            t = t0 + n * 20 * MS
            cmd = JointTrajectory(joint_names=UR5, points=[JointTrajectoryPoint(
                positions=[float(x) + 0.01 for x in Q_UR5])])
            cmd.header.stamp = stamp_ns(t)
            peer.cmd.publish(cmd)
            peer.spin(0.01)
            peer.js.publish(state_ns(UR5, t + 1 * MS, Q_UR5, [0.0] * 6))
            peer.spin(0.01)
            n += 1
            assert n < 3000, 'requests not answered'
        responses = [f.result() for f in futures]
        assert all(r.success for r in responses), [r.message for r in responses]
        assert all(len(r.trajectory.points) == 2000 for r in responses)
        peer.spin_until(lambda: int(peer.counters().get('joint_states', 0)) >= n - 5, 10.0)
        c = peer.counters()
        assert c['stale_commands'] == '0', c
        peer.wait_counter('requests', 3)
        c = peer.counters()
        assert int(c['predictions']) >= n - 5 and c['failed_requests'] == '0', c
    finally:
        stop(node, peer)


def test_best_effort_commands_are_accepted_and_incompatible_publishers_logged(
        tmp_path, ros_context, ros_domain_id):
    """~/joint_command accepts best-effort publishers; QoS mismatches are logged.

    A best-effort publisher (what a 1 kHz controller uses) matches ~/joint_command, and a publisher
    that cannot match is reported (a reliable subscription with QoS events off would never match
    it, and nothing would say so). Here a best-effort JointCommand publisher drives the
    predictions, and a best-effort publisher on the reliable ~/command is reported (log and
    ``incompatible_qos``).
    """
    from rclpy.qos import qos_profile_sensor_data
    from dynamic_predictor_interfaces.msg import JointCommand
    from trajectory_msgs.msg import JointTrajectory
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'publish.predicted_trajectory': False, 'publish.feedforward': False,
        'diagnostics_period': 0.1})
    try:
        be_cmd = peer.node.create_publisher(JointCommand, '/dynamic_predictor/joint_command',
                                            qos_profile_sensor_data)
        be_traj = peer.node.create_publisher(JointTrajectory, '/dynamic_predictor/command',
                                             qos_profile_sensor_data)
        assert peer.spin_until(lambda: be_cmd.get_subscription_count() > 0, DISCOVERY_TIMEOUT)
        peer.wait_counter('incompatible_qos', 1)
        assert be_traj.get_subscription_count() == 0
        log = node.log.read_text()
        assert "on '/dynamic_predictor/command' offer QoS" in log and 'RELIABILITY' in log, log
        t = time.time_ns()
        be_cmd.publish(joint_command(UR5, t, np.add(Q_UR5, 0.05), 200.0, 5.0))
        peer.spin(0.1)
        peer.js.publish(state_ns(UR5, t + 1 * MS, Q_UR5, [0.0] * 6, [0.0] * 6))
        peer.wait_counter('predictions', 1)
        assert peer.counters()['commands'] == '1'
        assert min(abs(e) for e in peer.got['state'][-1].effort) > 1.0   # the PD torque
    finally:
        stop(node, peer)


def test_feedforward_for_an_effort_controller(tmp_path, ros_context, ros_domain_id):
    """~/feedforward per commanded input, in the controller's joint order.

    The feed-forward has a stamped twin, comes in the joint order the controller chooses (not only
    URDF order), can be the whole torque rather than the torque on top of the PD term (an effort
    controller applies what it gets as the whole torque), and goes on as zeros when the command
    goes stale (were it to stop, a forward-command controller would hold the last value). Here, in
    ``total`` mode with the joints reversed: one message per commanded input, stamped with the
    input (the stamped twin), equal to the solved tau_ff plus the PD term at the state; a stale
    command gives zeros, counted.
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from dynamic_predictor.inputs import CommandSchedule
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.predictor import Predictor, PredictorConfig
    order = list(reversed(UR5))
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'feedforward.mode': 'total', 'feedforward.joints': order,
        'publish.predicted_trajectory': False, 'command_timeout': 0.05,
        'diagnostics_period': 0.1})
    stamped, arrays = [], []
    peer.node.create_subscription(JointState, '/dynamic_predictor/feedforward_stamped',
                                  stamped.append, 100)
    peer.node.create_subscription(Float64MultiArray, '/dynamic_predictor/feedforward',
                                  arrays.append, 100)
    try:
        q = np.array(Q_UR5)
        q_des = q + 0.01
        kp, kd = 300.0, 20.0
        t0 = time.time_ns()
        n = 4
        for k in range(n):            # slow inputs: the feed-forward of each one is solved
            t = t0 + k * 20 * MS
            peer.jcmd.publish(joint_command(UR5, t, q_des, kp, kd))
            peer.spin(0.05)
            peer.js.publish(state_ns(UR5, t + 1 * MS, q, [0.0] * 6))
            assert peer.spin_until(lambda k=k: len(stamped) == k + 1, 20.0), peer.counters()
        # stale: 0.2 s after the last command (timeout 0.05 s)
        t_stale = t0 + (n - 1) * 20 * MS + 200 * MS
        peer.js.publish(state_ns(UR5, t_stale, q, [0.0] * 6))
        assert peer.spin_until(lambda: len(stamped) == n + 1, 20.0), peer.counters()
        assert peer.spin_until(lambda: len(arrays) == n + 1, 5.0)
        peer.wait_counter('stale_feedforwards', 1)
        c = peer.counters()
        assert c['feedforwards'] == str(n) and c['stale_commands'] == '1', c
        assert [ns_of(m.header.stamp) for m in stamped] == \
            [t0 + k * 20 * MS + 1 * MS for k in range(n)] + [t_stale]
        assert all(list(m.name) == order for m in stamped)
        assert [a.layout.dim[0].label for a in arrays] == ['joints'] * (n + 1)
        # the value: the same solve through the API, plus the PD term, in reversed order
        model = RobotModel.from_config('ur5')
        pd = CommandSchedule.hold(q_des, np.zeros(6), np.zeros(6), np.full(6, kp),
                                  np.full(6, kd))
        ff = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=0.005)).feedforward(
            q, np.zeros(6), q_des, np.zeros(6), 0.005, command=pd)
        total = ff.tau0 + kp * (q_des - q)
        # another process, the same deterministic solve: round-off of a Newton solve
        np.testing.assert_allclose(stamped[0].effort, total[::-1], rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(arrays[0].data, stamped[0].effort)
        assert list(stamped[-1].effort) == [0.0] * 6 and list(arrays[-1].data) == [0.0] * 6
    finally:
        stop(node, peer)


def test_diagnostics_levels_say_what_happens_now(tmp_path, ros_context, ros_domain_id):
    """OK, WARN, ERROR and STALE from the last window, and back to OK.

    The level and message describe the last window: diagnostics do not stay WARN for ever after one
    bad message, say STALE (not OK) when no input arrives and ERROR (not WARN) when nothing can be
    published, and the message is not the last error ever seen. Driven here: good states (OK), then
    a share of invalid ones (WARN), then only invalid ones (ERROR: inputs, nothing published), then
    nothing (STALE), then good ones again (OK).
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'publish.predicted_trajectory': False, 'diagnostics_period': 0.1,
        'diagnostics_window': 0.5, 'diagnostics_warn_ratio': 0.2})
    t = [time.time_ns()]

    def feed(seconds, bad_every=0, only_bad=False):
        deadline = time.monotonic() + seconds
        k = 0
        while time.monotonic() < deadline:
            t[0] += 10 * MS
            bad = only_bad or (bad_every and k % bad_every == 0)
            q = [float('nan')] + Q_UR5[1:] if bad else Q_UR5
            peer.js.publish(state_ns(UR5, t[0], q, [0.0] * 6))
            peer.spin(0.01)
            k += 1

    def wait_level(level, feed_kw=None, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if feed_kw is None:
                peer.spin(0.1)
            else:
                feed(0.1, **feed_kw)
            if peer.got['diag'] and level_of(peer)[0] == level[0]:
                return level_of(peer)[1]
        raise AssertionError(f'level {level} not reached: {level_of(peer)}')
    try:
        assert 'no joint state' in wait_level(DiagnosticStatus.STALE)
        assert 'predicting' in wait_level(DiagnosticStatus.OK, {})
        assert 'invalid' in wait_level(DiagnosticStatus.WARN, {'bad_every': 2})
        assert 'none predicted' in wait_level(DiagnosticStatus.ERROR, {'only_bad': True})
        assert 'no joint state' in wait_level(DiagnosticStatus.STALE)
        assert 'predicting' in wait_level(DiagnosticStatus.OK, {})
        log = node.log.read_text()
        for name in ('STALE', 'WARN', 'ERROR', 'OK'):
            assert f'diagnostics {name}' in log, log
    finally:
        stop(node, peer)


def test_predicted_stamps_are_exact(tmp_path, ros_context, ros_domain_id):
    """Predicted stamps are the input's plus output_step, to the nanosecond.

    Stamps stay integer nanoseconds: through float seconds most predicted stamps would differ from
    input + 5 ms by up to 119 ns and ExactTime synchronisers could not match them. Here inputs
    carry epoch stamps with arbitrary nanoseconds; every predicted state is stamped exactly
    input + 5 000 000 ns, every trajectory header exactly the input and its points exactly
    k * 5 ms after it.
    """
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'horizon': 0.02, 'diagnostics_period': 0.1})
    try:
        rng = np.random.default_rng(9)
        base = time.time_ns() // S * S
        sent = {}
        for k in range(30):
            t = base + k * 7 * MS + int(rng.integers(0, 10**6))
            sent[str(k)] = t
            peer.js.publish(state_ns(UR5, t, Q_UR5, [0.0] * 6, frame_id=str(k)))
            peer.spin(0.03)
        assert peer.spin_until(lambda: len(peer.got['traj']) >= 25, 10.0), peer.counters()
        assert peer.spin_until(lambda: len(peer.got['traj_error']) == len(peer.got['traj'])
                               and len(peer.got['state_error']) == len(peer.got['state']), 5.0)
        for msg in peer.got['state'] + peer.got['state_error']:
            assert ns_of(msg.header.stamp) == sent[msg.header.frame_id] + 5 * MS
        for traj in peer.got['traj'] + peer.got['traj_error']:
            assert ns_of(traj.header.stamp) == sent[traj.header.frame_id]
        for traj in peer.got['traj']:
            assert [ns_of(p.time_from_start) for p in traj.points] == [5 * MS * k
                                                                       for k in range(1, 5)]
        for err in peer.got['traj_error']:       # the estimates of the same points
            assert [ns_of(d) for d in err.time_from_start] == [5 * MS * k for k in range(1, 5)]
            assert len(err.position_error) == len(err.velocity_error) == 4
    finally:
        stop(node, peer)


def test_error_estimates_are_published_and_max_error_withholds(tmp_path, ros_context,
                                                              ros_domain_id):
    """Every prediction's error estimate, stamped as it; ``max_error`` withholds and counts.

    Each prediction goes out with its error estimate, and ``max_error`` keeps a prediction
    whose estimate is large from being published. Here (20 ms steps at 2 rad/s:
    estimates ~1e-9 rad, growing along the horizon) the node publishes the engine's estimate
    of each predicted state and trajectory with its header, equal to the in-process
    prediction's; with ``max_error`` between the state's estimate and the trajectory's
    largest, the state is published and the trajectory withheld; below the state's, nothing
    is published, the predictions are counted (``inaccurate_predictions``), logged, and the
    diagnostics say why.
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.online import OnlineConfig, OnlinePredictor
    from dynamic_predictor.predictor import PredictorConfig
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'method.step': 0.02, 'output_step': 0.02, 'horizon': 0.08,
        'torque_source': 'zero', 'max_error': 1.0, 'diagnostics_period': 0.1,
        'diagnostics_window': 0.3})
    set_params = peer.node.create_client(SetParameters, '/dynamic_predictor/set_parameters')

    def set_max_error(value):
        result = _call(peer, set_params, SetParameters.Request(parameters=[Parameter(
            name='max_error', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                   double_value=value))])).results[0]
        assert result.successful, result.reason
    try:
        q, v = np.array(Q_UR5), np.full(6, 2.0)
        op = OnlinePredictor(RobotModel.from_config('ur5'), PredictorConfig(
            p=2, q=3, integrals=2, step=0.02, recompute_rate=1e-2), OnlineConfig(
                horizon=0.08, output_step=0.02, torque_source='zero', max_error=1.0))
        job = op.prepare(0, q, v)
        first = op.finish(job, op.run_first(job))
        want = op.finish_rest(first, op.run_rest(job, first)).error_q     # (4,), growing
        t0 = time.time_ns()
        got = peer.got
        peer.js.publish(state_ns(UR5, t0, Q_UR5, v, frame_id='a'))
        assert peer.spin_until(lambda: got['traj_error'] and got['state_error'], 10.0)
        state_err, traj_err = got['state_error'][0], got['traj_error'][0]
        assert (ns_of(state_err.header.stamp), state_err.header.frame_id) == (t0 + 20 * MS, 'a')
        assert ns_of(got['state'][0].header.stamp) == t0 + 20 * MS
        assert [ns_of(d) for d in state_err.time_from_start] == [0]
        assert (ns_of(traj_err.header.stamp), traj_err.header.frame_id) == (t0, 'a')
        assert [ns_of(d) for d in traj_err.time_from_start] == [20 * MS * k for k in (1, 2, 3, 4)]
        # the same prediction in this process: the same estimates (to Newton's round-off)
        np.testing.assert_allclose(traj_err.position_error, want, rtol=1e-6)
        assert state_err.position_error[0] == traj_err.position_error[0]
        assert list(state_err.velocity_error) == list(traj_err.velocity_error[:1])
        # between the state's estimate and the trajectory's largest: the trajectory withheld
        set_max_error(float(np.sqrt(want[0] * want[-1])))
        peer.js.publish(state_ns(UR5, t0 + 100 * MS, Q_UR5, v, frame_id='b'))
        peer.wait_counter('inaccurate_predictions', 1)
        peer.wait_counter('predictions', 2)
        assert [m.header.frame_id for m in got['state']] == ['a', 'b']
        assert [m.header.frame_id for m in got['state_error']] == ['a', 'b']
        assert len(got['traj']) == len(got['traj_error']) == 1
        # below the state's own estimate: nothing published; ERROR says why
        set_max_error(0.5 * float(want[0]))
        peer.spin(0.4)                                    # the window forgets 'a' and 'b'
        peer.js.publish(state_ns(UR5, t0 + 200 * MS, Q_UR5, v, frame_id='c'))
        peer.wait_counter('inaccurate_predictions', 2)
        assert peer.spin_until(lambda: level_of(peer)[0] == DiagnosticStatus.ERROR[0], 5.0)
        assert 'inaccurate_predictions 1' in level_of(peer)[1], level_of(peer)
        c = peer.counters()
        assert c['predictions'] == '2' and c['failed_predictions'] == '0', c
        # the largest estimate of the published states ('a', 'b'; six digits in diagnostics)
        assert float(c['position_error_max']) == pytest.approx(state_err.position_error[0],
                                                               rel=1e-5)
        assert len(got['state']) == len(got['state_error']) == 2 and len(got['traj']) == 1
        # logged, throttled to one a second (the state's, 0.5 s later, is not repeated)
        log = node.log.read_text()
        assert 'predicted trajectory: estimated position error' in log, log
    finally:
        stop(node, peer)


def _odometry(t_ns, quat=(0.0, 0.0, 0.0, 1.0), z=0.5, frame='odom', child='base_link'):
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header.stamp = stamp_ns(t_ns)
    msg.header.frame_id, msg.child_frame_id = frame, child
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = quat
    msg.pose.pose.position.z = z
    msg.twist.twist.linear.x = 0.1
    return msg


def test_floating_base_is_served_on_topics_and_service(tmp_path, ros_context, ros_domain_id):
    """Predicted base pose, odometry stamp 0, one validation for topic and service.

    The predicted base pose is published, an odometry stamp 0 is read as "now" (not as
    'seconds from the joint state'), and the service validates as the topic does: it
    neither normalizes silently a quaternion of norm 2 that the topic rejects nor takes a
    missing base state as the identity at the origin. Here: ~/predicted_odometry carries the
    predicted base state (REP 105 frames from the input); stamps 0 are now; the service
    refuses what the topic refuses, and a request without its base state.
    """
    from dynamic_predictor_interfaces.srv import Predict
    from nav_msgs.msg import Odometry
    from dynamic_predictor.model import RobotModel
    names = RobotModel.from_config('solo12').joint_names
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'solo12', 'horizon': 0.01, 'output_step': 0.005, 'diagnostics_period': 0.1,
        'odom_timeout': 1.0}, floating=True)
    odoms = []
    peer.node.create_subscription(Odometry, '/dynamic_predictor/predicted_odometry',
                                  odoms.append, 10)
    client = peer.node.create_client(Predict, '/dynamic_predictor/predict')
    try:
        peer.odom.publish(_odometry(0))                  # stamp 0: now
        peer.spin(0.02)
        peer.js.publish(state_ns(names, 0, np.zeros(12), np.zeros(12)))
        peer.wait_counter('predictions', 1)
        assert peer.counters()['missing_odometry'] == '0'
        assert peer.spin_until(lambda: odoms, 5.0)
        odom = odoms[-1]
        assert (odom.header.frame_id, odom.child_frame_id) == ('odom', 'base_link')
        assert ns_of(odom.header.stamp) == ns_of(peer.got['state'][-1].header.stamp)
        p = odom.pose.pose.position
        # 5 ms of free fall and 0.1 m/s forward from z = 0.5: z = 0.5 - g h^2 / 2
        assert abs(p.z - (0.5 - 0.5 * 9.81 * 0.005 ** 2)) < 1e-6, p
        assert abs(p.x - 0.1 * 0.005) < 1e-9, p
        assert abs(odom.twist.twist.linear.z + 9.81 * 0.005) < 1e-6
        # the topic rejects a quaternion of norm 2; so does the service
        peer.odom.publish(_odometry(time.time_ns(), quat=(0.0, 0.0, 0.0, 2.0)))
        peer.wait_counter('invalid_odometry', 1)
        assert client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT)

        def call(base):
            request = Predict.Request(horizon=0.02, step=0.01)
            request.initial_state = joint_state(names, 0.0, np.zeros(12), np.zeros(12))
            if base is not None:
                request.initial_base_state = base
            future = client.call_async(request)
            assert peer.spin_until(future.done, 30.0)
            return future.result()
        bad = call(_odometry(0, quat=(0.0, 0.0, 0.0, 2.0)))
        assert not bad.success and 'quaternion norm 2' in bad.message, bad.message
        missing = call(None)
        assert not missing.success and 'base state' in missing.message, missing.message
        good = call(_odometry(0))
        assert good.success, good.message
        assert len(good.base_trajectory) == 2 and good.base_trajectory[0].header.frame_id == \
            'odom'
        assert abs(good.base_trajectory[0].pose.pose.position.z
                   - (0.5 - 0.5 * 9.81 * 0.01 ** 2)) < 1e-6
    finally:
        stop(node, peer)


@pytest.mark.parametrize('mode', ['interpolate', 'hold'])
def test_trajectory_commands_follow_the_trajectory_controller(tmp_path, ros_context,
                                                              ros_domain_id, mode):
    """~/command as joint_trajectory_controller executes it (hold: an option).

    A one-point goal at time_from_start = 2 s is not applied at once (that would predict an
    effort of kp * 0.9 in the first milliseconds, as if the arm were told to be there now).
    The controller interpolates from the state at receipt to the point over the 2 s: the
    predicted effort is the PD torque of a set point 1 ms into that ramp. The node's
    prediction equals the in-process one of the same semantics
    (``trajectory_command`` + ``OnlinePredictor``); ``trajectory.mode: hold`` holds the
    point from receipt (the goal at once, kp * 0.9, on purpose).
    """
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.online import OnlineConfig, OnlinePredictor
    from dynamic_predictor.predictor import PredictorConfig
    from dynamic_predictor.trajectory_command import trajectory_command, TrajectoryPoint
    kp, kd = 100.0, 10.0
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'publish.predicted_trajectory': False, 'publish.feedforward': False,
        'gains.kp': [kp], 'gains.kd': [kd], 'trajectory.mode': mode,
        'diagnostics_period': 0.1})
    try:
        q = np.array(Q_UR5)
        goal = q + 0.9
        t0 = time.time_ns()
        peer.js.publish(state_ns(UR5, t0, q, [0.0] * 6))       # the state at receipt
        peer.wait_counter('predictions', 1)
        traj = JointTrajectory(joint_names=UR5, points=[JointTrajectoryPoint(
            positions=goal.tolist())])
        traj.points[0].time_from_start.sec = 2
        peer.cmd.publish(traj)                                 # stamp 0: starts at receipt
        peer.wait_counter('commands', 1)
        peer.js.publish(state_ns(UR5, t0 + MS, q, [0.0] * 6))
        peer.wait_counter('predictions', 2)
        assert peer.spin_until(lambda: len(peer.got['state']) == 2, 5.0)
        effort = np.array(peer.got['state'][-1].effort)
        model = RobotModel.from_config('ur5')
        op = OnlinePredictor(model, PredictorConfig(p=2, q=3, integrals=2, step=0.005,
                                                    recompute_rate=1e-2),
                             OnlineConfig(trajectory=False))
        assert op.step(t0, q, np.zeros(6)) is not None
        op.set_trajectory(trajectory_command(UR5, [TrajectoryPoint(2 * S, goal)], 0, t0, UR5,
                                             q, np.zeros(6), kp, kd, mode=mode))
        want = op.step(t0 + MS, q, np.zeros(6))
        assert want.source == 'command'
        # the same semantics and solve in another process: equal to Newton's tolerance
        # (the solver's history differs: ~1e-4 N m measured)
        np.testing.assert_allclose(effort, want.joint_tau[0], rtol=0, atol=0.01)
        if mode == 'interpolate':      # 6 ms into a 2 s ramp: a few N m, not kp * 0.9
            assert np.abs(effort).max() < 0.2 * kp * 0.9, effort
        else:     # the goal at once: kp * 0.9 less what moved (the light wrists move most)
            assert np.abs(effort[:3]).min() > 0.8 * kp * 0.9, effort
        assert peer.counters()['stale_commands'] == '0'
    finally:
        stop(node, peer)


def _call(peer, client, request, timeout=30.0):
    assert client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT), client.srv_name
    future = client.call_async(request)
    assert peer.spin_until(future.done, timeout), f'no answer from {client.srv_name}'
    return future.result()


def test_managed_node_through_the_lifecycle_services(tmp_path, ros_context, ros_domain_id):
    """The lifecycle variant: configure, activate, deactivate, cleanup through its services.

    The node runs as a managed node. Unconfigured it has no outputs; configured
    (inactive) it discards its inputs (the counters after activation count only what came
    later); active it predicts; deactivated its service refuses; cleaned up its outputs go.
    """
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from dynamic_predictor_interfaces.srv import Predict
    node = NodeProcess(tmp_path, ros_domain_id, {'robot': 'ur5', 'diagnostics_period': 0.1,
                                                 'publish.predicted_trajectory': False},
                       managed=True)
    peer = Peer(ros_context)
    try:
        get_state = peer.node.create_client(GetState, '/dynamic_predictor/get_state')
        change = peer.node.create_client(ChangeState, '/dynamic_predictor/change_state')
        predict = peer.node.create_client(Predict, '/dynamic_predictor/predict')

        def state():
            return _call(peer, get_state, GetState.Request()).current_state.id

        def transition(tid):
            request = ChangeState.Request()
            request.transition.id = tid
            assert _call(peer, change, request).success, node.log.read_text()
        assert state() == State.PRIMARY_STATE_UNCONFIGURED
        assert peer.node.count_publishers('/dynamic_predictor/predicted_joint_states') == 0
        transition(Transition.TRANSITION_CONFIGURE)
        assert state() == State.PRIMARY_STATE_INACTIVE
        assert 'listening on' in node.log.read_text()
        assert peer.spin_until(lambda: peer.js.get_subscription_count() > 0, DISCOVERY_TIMEOUT)
        for k in range(3):                      # inactive: discarded
            peer.js.publish(joint_state(UR5, 1.0 + 0.01 * k, Q_UR5, [0.0] * 6))
            peer.spin(0.05)
        transition(Transition.TRANSITION_ACTIVATE)
        assert state() == State.PRIMARY_STATE_ACTIVE
        peer.js.publish(joint_state(UR5, 2.0, Q_UR5, [0.0] * 6))
        peer.wait_counter('predictions', 1)
        assert peer.counters()['joint_states'] == '1'
        transition(Transition.TRANSITION_DEACTIVATE)
        assert state() == State.PRIMARY_STATE_INACTIVE
        request = Predict.Request(horizon=0.01)
        request.initial_state = joint_state(UR5, 0.0, Q_UR5, [0.0] * 6)
        response = _call(peer, predict, request)
        assert not response.success and 'not active' in response.message
        transition(Transition.TRANSITION_CLEANUP)
        assert state() == State.PRIMARY_STATE_UNCONFIGURED
        assert peer.spin_until(lambda: peer.node.count_publishers(
            '/dynamic_predictor/predicted_joint_states') == 0, DISCOVERY_TIMEOUT)
        transition(Transition.TRANSITION_CONFIGURE)       # and again
        transition(Transition.TRANSITION_ACTIVATE)
        peer.js.publish(joint_state(UR5, 3.0, Q_UR5, [0.0] * 6))
        assert peer.spin_until(lambda: len(peer.got['state']) == 2, 10.0)
    finally:
        stop(node, peer)


def test_robot_model_from_the_robot_description_topic(tmp_path, ros_context, ros_domain_id):
    """``model_source: topic``: the URDF of /robot_description (transient local) is the model.

    robot_description is taken from the topic, not only as a parameter: a Jazzy system
    publishes it on /robot_description (robot_state_publisher, transient local). Here it is
    published before the node starts; the node loads it and predicts with it.
    """
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from dynamic_predictor.model import example_robot_data_dir
    urdf = (example_robot_data_dir() / 'ur_description' / 'urdf' / 'ur5_robot.urdf').read_text()
    peer = Peer(ros_context)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    description = peer.node.create_publisher(String, '/robot_description', latched)
    description.publish(String(data=urdf))
    node = NodeProcess(tmp_path, ros_domain_id, {
        'model_source': 'topic', 'robot': 'no_such_robot', 'diagnostics_period': 0.1,
        'publish.predicted_trajectory': False})
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while 'listening on' not in node.log.read_text() and time.monotonic() < deadline:
            assert node.proc.poll() is None, node.log.read_text()
            peer.spin(0.1)
        log = node.log.read_text()
        assert 'waiting for the robot model on /robot_description' in log, log
        assert "robot 'ur5'" in log and 'listening on' in log, log
        peer.wait_connected()
        peer.js.publish(joint_state(UR5, 1.0, Q_UR5, [0.0] * 6))
        peer.wait_counter('predictions', 1)
    finally:
        stop(node, peer)


def test_a_urdf_on_the_command_line_is_refused_with_a_message(ros_domain_id):
    """A URDF as ``-p robot_description:=...``: a clear error, no traceback.

    rcl cannot parse an XML document as a parameter override; main() does not let the error
    of ``rclpy.init`` out as a traceback but exits with code 2 and a short message that
    points to ``model_source:=topic``.
    """
    from dynamic_predictor.model import example_robot_data_dir
    urdf = (example_robot_data_dir() / 'ur_description' / 'urdf' / 'ur5_robot.urdf').read_text()
    out = subprocess.run(
        [PYTHON, '-m', 'dynamic_predictor.ros.node', '--ros-args', '-p',
         f'robot_description:={urdf}'], cwd=ROOT, env=child_env(ros_domain_id),
        capture_output=True, text=True, timeout=STARTUP_TIMEOUT)
    assert out.returncode == 2, out.stderr[-2000:]
    assert 'Traceback' not in out.stderr and 'cannot read the command line' in out.stderr
    assert 'model_source:=topic' in out.stderr and len(out.stderr) < 2000, out.stderr


def test_parameters_are_ranged_and_implausible_states_refused(tmp_path, ros_context,
                                                              ros_domain_id):
    """Declared ranges, typed empty lists, refused changes; a joint state at 1e300 rad.

    The parameter descriptors carry the ranges that are enforced, and a change out of range
    is refused; ``gains.kp`` and ``springs.stiffness`` are typed empty lists by default (no
    ``[0.0]`` sentinel for "the robot config"); a joint state at 1e300 rad is refused as
    implausible, not predicted and published.
    """
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'diagnostics_period': 0.1})
    try:
        describe = peer.node.create_client(DescribeParameters,
                                           '/dynamic_predictor/describe_parameters')
        names = ['method.step', 'qos.depth', 'diagnostics_period', 'gains.kp',
                 'feedforward.joints', 'trajectory.timeout', 'max_error']
        d = {x.name: x for x in _call(peer, describe, DescribeParameters.Request(
            names=names)).descriptors}
        step = d['method.step'].floating_point_range[0]
        assert (step.from_value, step.to_value) == (1e-6, 1.0)
        depth = d['qos.depth'].integer_range[0]
        assert (depth.from_value, depth.to_value) == (1, 10000) and d['qos.depth'].read_only
        assert d['diagnostics_period'].floating_point_range[0].to_value == 1.0
        assert d['gains.kp'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
        assert d['feedforward.joints'].type == ParameterType.PARAMETER_STRING_ARRAY
        assert math.isinf(d['trajectory.timeout'].floating_point_range[0].to_value)
        max_error = d['max_error'].floating_point_range[0]
        assert (max_error.from_value, max_error.to_value) == (1e-12, 1.0)
        get = peer.node.create_client(GetParameters, '/dynamic_predictor/get_parameters')
        values = _call(peer, get, GetParameters.Request(names=['gains.kp', 'springs.stiffness']))
        assert [list(v.double_array_value) for v in values.values] == [[], []]
        assert [v.type for v in values.values] == [ParameterType.PARAMETER_DOUBLE_ARRAY] * 2
        set_ = peer.node.create_client(SetParameters, '/dynamic_predictor/set_parameters')
        result = _call(peer, set_, SetParameters.Request(parameters=[Parameter(
            name='diagnostics_period', value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=5.0))])).results[0]
        assert not result.successful, result
        # a joint state at 1e300 rad: refused as implausible, nothing published
        peer.js.publish(joint_state(UR5, 1.0, [1e300] + Q_UR5[1:], [0.0] * 6))
        peer.wait_counter('implausible_joint_states', 1)
        peer.js.publish(joint_state(UR5, 1.01, Q_UR5, [0.0] * 6))
        peer.wait_counter('predictions', 1)
        assert peer.spin_until(lambda: len(peer.got['state']) == 1, 5.0)
        assert peer.got['state'][0].position[0] == pytest.approx(Q_UR5[0], abs=0.01)
        assert 'shoulder_pan_joint 1e+300 outside' in node.log.read_text()
    finally:
        stop(node, peer)


def test_shutdown_under_load_is_clean(tmp_path, ros_context, ros_domain_id):
    """SIGINT while joint states and commands stream in: exit 0, nothing published late.

    The node stops its threads and processes before the context goes: a SIGINT under load
    does not shut the context down while the node's threads are publishing (that would log
    "publisher's context is invalid").
    """
    node, peer = start(tmp_path, ros_domain_id, ros_context, {
        'robot': 'ur5', 'diagnostics_period': 0.1})
    try:
        t = time.time_ns()
        for k in range(400):
            t += MS
            peer.jcmd.publish(joint_command(UR5, t, np.add(Q_UR5, 0.01), 100.0, 5.0))
            peer.js.publish(state_ns(UR5, t, Q_UR5, [0.0] * 6))
            if k == 300:
                node.proc.send_signal(signal.SIGINT)
            time.sleep(0.001)
        node.proc.wait(timeout=30)
    finally:
        peer.close()
        code = node.stop()
    log = node.log.read_text()
    assert code == 0, log[-3000:]
    for text in ('context is invalid', 'Traceback', 'Error', 'error'):
        assert text not in log, log[-3000:]
