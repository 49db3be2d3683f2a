# SPDX-License-Identifier: Apache-2.0
"""The ROS node in its own process, talked to over real Fast DDS (own domain, localhost only)."""

import math
import os
import signal
import subprocess
import textwrap
import time

import numpy as np
import pytest

from conftest import child_env, PYTHON, ROOT

STARTUP_TIMEOUT = 60.0   # s: imports + model load + kernel, a few seconds here
DISCOVERY_TIMEOUT = 20.0  # s: discovery takes 1.5-2.3 s here (ros2-wheels.md)


def stamp(t):
    from builtin_interfaces.msg import Time
    sec = math.floor(t)
    return Time(sec=int(sec), nanosec=int(round((t - sec) * 1e9)))


def secs(s):
    return s.sec + 1e-9 * s.nanosec


class NodeProcess:
    """``python -m dynamic_predictor.ros.node`` with a params file, on the test's domain."""

    def __init__(self, tmp_path, domain, params, managed=False):
        lines = ['/**:', '  ros__parameters:']
        for key, value in params.items():
            lines.append(f'    {key}: {value!r}' if not isinstance(value, bool)
                         else f'    {key}: {str(value).lower()}')
        self.params_file = tmp_path / 'params.yaml'
        self.params_file.write_text('\n'.join(lines) + '\n')
        self.log = tmp_path / 'node.log'
        self._log = open(self.log, 'w')
        # managed: the lifecycle variant (dynamic_predictor_managed_node)
        program = (['-c', 'import sys; from dynamic_predictor.ros.node import main_managed; '
                    'sys.exit(main_managed())'] if managed
                   else ['-m', 'dynamic_predictor.ros.node'])
        self.proc = subprocess.Popen(
            [PYTHON, *program, '--ros-args', '--params-file', str(self.params_file)],
            cwd=ROOT, env=child_env(domain), stdout=self._log, stderr=subprocess.STDOUT)

    def wait_ready(self):
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while time.monotonic() < deadline:
            if 'listening on' in self.log.read_text():
                return
            if self.proc.poll() is not None:
                raise AssertionError(f'node exited: {self.log.read_text()}')
            time.sleep(0.1)
        self.stop()               # not ready: never leave it running
        raise AssertionError(f'node not ready: {self.log.read_text()}')

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


class Peer:
    """The test's side: publishers and recording subscriptions on the node's topics."""

    def __init__(self, context, node_name='dynamic_predictor'):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from dynamic_predictor_interfaces.msg import JointCommand, PredictionError
        from nav_msgs.msg import Odometry
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from trajectory_msgs.msg import JointTrajectory
        self.node = rclpy.create_node('test_peer', context=context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        ns = f'/{node_name}'
        self.js = self.node.create_publisher(JointState, 'joint_states', qos_profile_sensor_data)
        self.cmd = self.node.create_publisher(JointTrajectory, f'{ns}/command', 10)
        self.jcmd = self.node.create_publisher(JointCommand, f'{ns}/joint_command', 10)
        self.odom = self.node.create_publisher(Odometry, 'odom', qos_profile_sensor_data)
        self.got = {'state': [], 'traj': [], 'ff': [], 'diag': [], 'state_error': [],
                    'traj_error': []}
        self.node.create_subscription(JointState, f'{ns}/predicted_joint_states',
                                      self.got['state'].append, 100)
        self.node.create_subscription(JointTrajectory, f'{ns}/predicted_trajectory',
                                      self.got['traj'].append, 100)
        self.node.create_subscription(PredictionError, f'{ns}/prediction_error',
                                      self.got['state_error'].append, 100)
        self.node.create_subscription(PredictionError, f'{ns}/predicted_trajectory_error',
                                      self.got['traj_error'].append, 100)
        self.node.create_subscription(Float64MultiArray, f'{ns}/feedforward',
                                      self.got['ff'].append, 100)
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      self.got['diag'].append, 100)

    def spin(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def spin_until(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        return predicate()

    def wait_connected(self, floating=False):
        pubs = [self.js, self.cmd, self.jcmd] + ([self.odom] if floating else [])
        assert self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs),
                               DISCOVERY_TIMEOUT), 'node subscriptions not discovered'
        assert self.spin_until(lambda: len(self.got['diag']) > 0, DISCOVERY_TIMEOUT)

    def counters(self):
        """Latest diagnostics key/values of the node."""
        if not self.got['diag']:
            return {}
        return {kv.key: kv.value for s in self.got['diag'][-1].status for kv in s.values}

    def wait_settled(self, keys, quiet=0.5, timeout=10.0):
        """Spin until the counters ``keys`` stayed the same for ``quiet`` seconds."""
        deadline = time.monotonic() + timeout
        last, since = None, time.monotonic()
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
            now = tuple(self.counters().get(k) for k in keys)
            if now != last:
                last, since = now, time.monotonic()
            elif time.monotonic() - since >= quiet:
                return
        raise AssertionError(f'counters {keys} still changing: {self.counters()}')

    def wait_counter(self, key, value, timeout=10.0):
        ok = self.spin_until(lambda: self.counters().get(key) == str(value), timeout)
        assert ok, f'{key} = {self.counters().get(key)} (want {value}); {self.counters()}'

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def ur5_node(tmp_path, ros_context, ros_domain_id):
    node = NodeProcess(tmp_path, ros_domain_id, {
        'robot': 'ur5', 'horizon': 0.02, 'output_step': 0.005, 'method.step': 0.005,
        'method.p': 2, 'method.q': 3, 'method.integrals': 2, 'torque_source': 'auto',
        'command_timeout': 0.05, 'trajectory.timeout': 0.05, 'diagnostics_period': 0.1,
        'service.max_horizon': 0.5})
    node.wait_ready()
    peer = Peer(ros_context)
    try:
        peer.wait_connected()
    except BaseException:
        peer.close()
        node.stop()
        raise
    yield node, peer
    peer.close()
    assert node.stop() == 0, node.log.read_text()[-3000:]


def joint_state(names, t, q, v, effort=None):
    from sensor_msgs.msg import JointState
    msg = JointState(name=list(names), position=[float(x) for x in q],
                     velocity=[float(x) for x in v])
    if effort is not None:
        msg.effort = [float(x) for x in effort]
    msg.header.stamp = stamp(t)
    return msg


def test_predictions_match_an_independent_reference(ur5_node):
    """Joint states of a DOP853 trajectory in; predicted states match its future."""
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.reference import simulate_aba
    node, peer = ur5_node
    model = RobotModel.from_config('ur5')
    names = model.joint_names
    tau = np.array([5.0, -20.0, 8.0, 1.0, 0.5, -0.2])   # held constant: the 'effort' source
    q0 = np.array([0.2, -1.2, 1.0, -0.4, 0.3, 0.1])
    v0 = np.array([0.1, 0.2, -0.3, 0.2, 0.0, 0.1])
    t = 100.0 + np.arange(0.0, 0.1, 0.005)
    ref = simulate_aba(model.pin_model, q0, v0, np.append(t, t[-1] + 0.005), torque=tau)
    for k, tk in enumerate(t):
        peer.js.publish(joint_state(names, tk, ref.q[k], ref.v[k], tau))
        peer.spin(0.03)
    assert peer.spin_until(lambda: len(peer.got['state']) >= len(t) - 2, 10.0), \
        (len(peer.got['state']), peer.counters())
    assert peer.spin_until(lambda: len(peer.got['state_error']) == len(peer.got['state']), 5.0)
    # each predicted state's error estimate: stamped as the state, one point at 0
    estimates = {(m.header.stamp.sec, m.header.stamp.nanosec): m
                 for m in peer.got['state_error']}
    errors = []
    for msg in peer.got['state']:
        tp = secs(msg.header.stamp)
        k = int(round((tp - t[0]) / 0.005))
        assert abs(ref.t[k] - tp) < 1e-9
        assert list(msg.name) == names
        actual = np.abs(np.array(msg.position) - ref.q[k]).max()
        errors.append(actual)
        assert np.allclose(msg.effort, tau)
        est = estimates[(msg.header.stamp.sec, msg.header.stamp.nanosec)]
        assert est.header.frame_id == msg.header.frame_id
        assert [(d.sec, d.nanosec) for d in est.time_from_start] == [(0, 0)]
        # the engine's estimate against DOP853 (the calibration's bound: at most 10x too
        # small), where the reference resolves the error at all
        assert 0.0 < est.position_error[0] and (actual <= 10 * est.position_error[0]
                                                or actual < 1e-12), (actual, est)
    # one 5 ms multi-integral step (order 5) of the same dynamics: measured ~1e-11 rad.
    assert max(errors) < 1e-8, max(errors)
    traj = peer.got['traj'][-1]
    assert len(traj.points) == 4 and len(traj.points[0].accelerations) == 6


def test_feedforward_matches_the_predictor_api(ur5_node):
    from dynamic_predictor.inputs import CommandSchedule
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.predictor import Predictor, PredictorConfig
    from dynamic_predictor_interfaces.msg import JointCommand
    node, peer = ur5_node
    model = RobotModel.from_config('ur5')
    names = model.joint_names
    q = np.array([0.2, -1.2, 1.0, -0.4, 0.3, 0.1])
    v = np.zeros(6)
    q_des, v_des = q + 0.01, np.full(6, 0.1)
    kp, kd = np.full(6, 300.0), np.full(6, 20.0)
    t = 50.0
    cmd = JointCommand(name=names, position=q_des.tolist(), velocity=v_des.tolist(),
                       kp=kp.tolist(), kd=kd.tolist(), effort_ff=[0.0] * 6)
    cmd.header.stamp = stamp(t)
    peer.jcmd.publish(cmd)
    peer.spin(0.3)
    peer.js.publish(joint_state(names, t + 0.001, q, v))
    assert peer.spin_until(lambda: len(peer.got['ff']) > 0, 10.0), peer.counters()
    ff_node = np.array(peer.got['ff'][-1].data)
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=0.005))
    pd = CommandSchedule.hold(q_des, v_des, np.zeros(6), kp, kd, t0=t + 0.001)
    ff = pred.feedforward(q, v, q_des, v_des, 0.005, t0=t + 0.001, command=pd)
    assert ff.success
    # Same computation in another process: equal to round-off of a Newton solve (1e-9 N m).
    assert np.abs(ff_node - ff.tau0).max() < 1e-6 * max(1.0, np.abs(ff.tau0).max())
    # The command drives the prediction: its effort is the PD torque, not zero.
    assert np.abs(peer.got['state'][-1].effort).max() > 0.1


def test_service_answers_and_refuses_beyond_limits(ur5_node):
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.predictor import Predictor, PredictorConfig
    from dynamic_predictor_interfaces.srv import Predict
    node, peer = ur5_node
    model = RobotModel.from_config('ur5')
    client = peer.node.create_client(Predict, '/dynamic_predictor/predict')
    assert client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT)

    def call(request):
        future = client.call_async(request)
        assert peer.spin_until(future.done, 30.0)
        return future.result()

    q = np.array([0.2, -1.2, 1.0, -0.4, 0.3, 0.1])
    request = Predict.Request(horizon=0.1, step=0.01)
    request.initial_state = joint_state(model.joint_names, 0.0, q, np.zeros(6))
    response = call(request)
    assert response.success, response.message
    points = response.trajectory.points
    assert len(points) == 10
    # the engine's error estimate of every point, on the trajectory's header and times
    err = response.error_estimate
    assert err.header == response.trajectory.header
    assert err.time_from_start == [p.time_from_start for p in points]
    assert len(err.position_error) == len(err.velocity_error) == 10
    # Zero torque, gravity only: the same prediction through the API, and its estimate.
    times = 0.01 * np.arange(1, 11)
    traj = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=0.005,
                                            recompute_rate=1e-2)).predict(q, np.zeros(6), 0.1)
    q_api, _ = traj.at(times)
    assert np.abs(np.array([p.positions for p in points]) - q_api).max() < 1e-10
    eq, ev = traj.error_at(times)
    # the same solve in another process: estimates equal to round-off of Newton's solves
    np.testing.assert_allclose(err.position_error, eq, rtol=1e-6, atol=0)
    np.testing.assert_allclose(err.velocity_error, ev, rtol=1e-6, atol=0)
    assert 0.0 < max(err.position_error) < 1e-5
    too_long = Predict.Request(horizon=5.0, step=0.01)
    too_long.initial_state = request.initial_state
    response = call(too_long)
    assert not response.success and 'horizon' in response.message
    missing = Predict.Request(horizon=0.1)
    missing.initial_state = joint_state(model.joint_names[:3], 0.0, q[:3], np.zeros(3))
    response = call(missing)
    assert not response.success and 'missing' in response.message


def test_bad_inputs_are_counted_and_never_published(ur5_node):
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from dynamic_predictor_interfaces.msg import JointCommand
    from sensor_msgs.msg import JointState
    node, peer = ur5_node
    names = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
             'wrist_2_joint', 'wrist_3_joint']
    q = [0.2, -1.2, 1.0, -0.4, 0.3, 0.1]
    z = [0.0] * 6
    t = 200.0
    bad_states = [
        joint_state(names, t, [float('nan')] + q[1:], z),                 # NaN
        joint_state(names, t, q, z[:5] + [float('inf')]),                 # Inf velocity
        JointState(name=names, position=q[:5]),                           # lengths differ
        joint_state(names[:4], t, q[:4], z[:4]),                          # missing joints
        joint_state(['a', 'b'], t, [0.0, 0.0], [0.0, 0.0]),               # unknown only
        joint_state([names[0]] * 6, t, q, z),                             # duplicates
    ]
    for msg in bad_states:
        peer.js.publish(msg)
        peer.spin(0.05)
    peer.wait_counter('invalid_joint_states', len(bad_states))
    # a good state, then one going backwards and one far in the future
    peer.js.publish(joint_state(names, t, q, z))
    peer.spin(0.2)
    peer.js.publish(joint_state(names, t - 0.1, q, z))     # within max_stamp_jump: out of order
    peer.spin(0.05)
    peer.js.publish(joint_state(names, time.time() + 3600.0, q, z))
    peer.wait_counter('stamp_backwards', 1)
    peer.wait_counter('stamp_future', 1)
    # commands: unknown joints, NaN, then a valid one that goes stale
    bad_cmd = JointCommand(name=['nope'], position=[0.0])
    peer.jcmd.publish(bad_cmd)
    nan_cmd = JointTrajectory(joint_names=names, points=[JointTrajectoryPoint(
        positions=[float('nan')] * 6)])
    peer.cmd.publish(nan_cmd)
    peer.wait_counter('invalid_commands', 2)
    good = JointTrajectory(joint_names=names, points=[JointTrajectoryPoint(positions=q)])
    good.header.stamp = stamp(t + 0.1)
    peer.cmd.publish(good)
    peer.spin(0.2)
    peer.js.publish(joint_state(names, t + 0.3, q, z))     # 0.2 s after the command: stale
    peer.wait_counter('stale_commands', 1)
    peer.wait_counter('predictions', 2)
    peer.spin(0.3)
    # exactly the two valid states were predicted and published; nothing non-finite
    assert len(peer.got['state']) == 2
    for msg in peer.got['state'] + [p for m in peer.got['traj'] for p in m.points]:
        values = list(getattr(msg, 'position', [])) + list(getattr(msg, 'positions', []))
        assert values and all(math.isfinite(x) for x in values)
    assert 'WARN' in node.log.read_text() or 'warn' in node.log.read_text().lower()


def test_floating_base_needs_valid_odometry(tmp_path, ros_context, ros_domain_id):
    from nav_msgs.msg import Odometry
    from dynamic_predictor.model import RobotModel
    node = NodeProcess(tmp_path, ros_domain_id, {'robot': 'solo12', 'diagnostics_period': 0.1,
                                                 'horizon': 0.01, 'output_step': 0.005})
    node.wait_ready()
    peer = Peer(ros_context)
    try:
        peer.wait_connected(floating=True)
        model = RobotModel.from_config('solo12')
        names = model.joint_names
        q = np.zeros(12)
        t = 10.0
        peer.js.publish(joint_state(names, t, q, np.zeros(12)))
        peer.wait_counter('missing_odometry', 1)

        def odom(quat, t_stamp):
            msg = Odometry()
            msg.header.stamp = stamp(t_stamp)
            o = msg.pose.pose.orientation
            o.x, o.y, o.z, o.w = quat
            msg.pose.pose.position.z = 0.5
            return msg
        peer.odom.publish(odom((0.0, 0.0, 0.0, 2.0), t))          # non-unit
        peer.odom.publish(odom((float('nan'), 0.0, 0.0, 1.0), t))  # NaN
        peer.wait_counter('invalid_odometry', 2)
        peer.odom.publish(odom((0.0, 0.0, 0.0, 1.0), t))
        peer.spin(0.2)
        peer.js.publish(joint_state(names, t + 0.001, q, np.zeros(12)))
        peer.wait_counter('predictions', 1)
        assert len(peer.got['state']) == 1
    finally:
        peer.close()
        assert node.stop() == 0


# Stiff springs with the multi-derivative p = 3, q = 4 at 5 ms. At k = 1e8 the first step's
# residual series does not converge down to the finest sub-step (h/1024): the engine ends the
# prediction ("accuracy not reached"). At k = 1e6 the first step is accurate but the engine's
# chained estimate passes its own limit (PredictorConfig.max_error, 1 rad) 0.2 s into the
# 2 s horizon (the node's max_error set to that limit too, so that the engine's ends it):
# the state is published, the trajectory is not. A prediction beyond the joint range (with
# the margin) is refused as implausible: here the true motion of the arm spinning at its
# velocity limit, no springs, over a 2 s horizon.
@pytest.mark.parametrize('stiffness,speed,max_error,counter,why', [
    (1.0e8, 5.0, 1e-3, 'failed_predictions', 'accuracy not reached'),
    (1.0e6, 5.0, 1.0, 'failed_predictions', 'exceeds max_error 1'),
    (0.0, 8.0, 1e-3, 'implausible_predictions', 'the solve diverged')])
def test_diverging_solve_is_reported_not_published(tmp_path, ros_context, ros_domain_id,
                                                   stiffness, speed, max_error, counter, why):
    """A failed or implausible prediction is counted, never published."""
    robot = tmp_path / 'stiff_rr.yaml'
    robot.write_text(textwrap.dedent(f'''\
        name: stiff_rr
        urdf: {ROOT / "config" / "robots" / "rr_manipulator.urdf"}
        springs:
          joint1: {{stiffness: {stiffness}, damping: 0.0, rest_position: 0.0}}
          joint2: {{stiffness: {stiffness}, damping: 0.0, rest_position: 0.0}}
        '''))
    node = NodeProcess(tmp_path, ros_domain_id, {
        'robot': str(robot), 'method.p': 3, 'method.q': 4, 'method.integrals': 0,
        'method.step': 0.005, 'horizon': 2.0, 'output_step': 0.005, 'diagnostics_period': 0.1,
        'torque_source': 'zero', 'max_error': max_error})
    node.wait_ready()
    peer = Peer(ros_context)
    try:
        peer.wait_connected()
        from dynamic_predictor.model import RobotModel
        from dynamic_predictor.predictor import Predictor, PredictorConfig
        model = RobotModel.from_config(str(robot))
        names = model.joint_names
        q0, v0 = np.array([0.3, -0.2]), np.array([speed, -speed])
        peer.js.publish(joint_state(names, 1.0, q0, v0))
        peer.wait_counter(counter, 1)
        peer.spin(0.3)
        assert peer.got['traj'] == [] and peer.got['traj_error'] == []
        c = peer.counters()
        assert c['inaccurate_predictions'] == '0', c
        if stiffness > 1e7:
            assert c['predictions'] == '0' and peer.got['state'] == [], c
        # a state published (its own step is accurate) comes with its estimate
        assert len(peer.got['state_error']) == len(peer.got['state'])
        for msg in peer.got['state']:
            assert np.abs(np.array(msg.position)).max() < 6.2832
        assert why in node.log.read_text(), node.log.read_text()
        same = Predictor(model, PredictorConfig(p=3, q=4, integrals=0, step=0.005)).predict(
            q0, v0, 2.0)
        # the same prediction in this process: failed, or successful beyond the joint range
        if counter == 'failed_predictions':
            assert not same.success and why in same.message, same.message
        else:
            assert same.success and np.abs(same.q).max() > 6.2832, same.message
    finally:
        peer.close()
        assert node.stop() == 0


@pytest.mark.parametrize('params,expected', [
    ({'robot': 'no_such_robot'}, 'no_such_robot'),
    ({'model_source': 'robot_description',
      'robot_description': '<robot name="x"><link name="a"/><joint name="j"'}, 'error'),
    ({'robot_description': '<robot name="x"/>'}, 'model_source:=robot_description'),
    ({'robot': 'ur5', 'floating_base': True}, 'fixed-base'),
    ({'robot': 'ur5', 'qos.depth': 0}, 'qos.depth'),
    ({'robot': 'ur5', 'feedforward.joints': ['elbow_joint', 'nope']}, 'feedforward.joints'),
    ({'robot': 'ur5', 'method.integrals': 7}, 'integrals'),
])
def test_start_up_errors_exit_nonzero_with_a_message(tmp_path, ros_domain_id, params,
                                                     expected):
    node = NodeProcess(tmp_path, ros_domain_id, params)
    try:
        node.proc.wait(timeout=STARTUP_TIMEOUT)
    finally:
        code = node.stop()
    log = node.log.read_text()
    assert code != 0, log
    assert expected in log and 'dynamic_predictor_node: error' in log, log


def test_invalid_parameter_change_is_refused(ur5_node, ros_context):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    node, peer = ur5_node
    client = peer.node.create_client(SetParameters, '/dynamic_predictor/set_parameters')
    assert client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT)

    def set_double(name, value):
        req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
        future = client.call_async(req)
        assert peer.spin_until(future.done, 10.0)
        return future.result().results[0]

    result = set_double('horizon', -1.0)
    assert not result.successful and 'horizon' in result.reason
    result = set_double('output_step', 0.01)     # still valid: accepted
    assert result.successful, result.reason
    assert os.path.exists(node.params_file)


def test_fast_messages_are_predicted_or_counted_as_dropped(tmp_path, ros_context,
                                                          ros_domain_id):
    """Inputs far faster than predictions, over DDS: each one taken is predicted or dropped.

    A 0.5 s horizon at 1 ms steps takes far longer than the 1 ms between messages. How many
    are dropped depends on the machine (test_receiver_predicts_the_newest_state_... fixes it);
    what holds always: every prediction counted was published, and predictions plus drops
    never exceed what was sent (the sensor-data QoS may lose a few before the node sees them).
    """
    node = NodeProcess(tmp_path, ros_domain_id, {
        'robot': 'ur5', 'horizon': 0.5, 'output_step': 0.05, 'method.step': 0.001,
        'diagnostics_period': 0.1})
    node.wait_ready()
    peer = Peer(ros_context)
    try:
        peer.wait_connected()
        from dynamic_predictor.model import RobotModel
        names = RobotModel.from_config('ur5').joint_names
        n = 60
        for k in range(n):
            peer.js.publish(joint_state(names, 1.0 + 1e-3 * k, [0.1] * 6, [0.0] * 6))
            time.sleep(0.001)
        assert peer.spin_until(lambda: int(peer.counters().get('predictions', 0)) >= 1, 30.0)
        # every message the node took is counted by now; nothing more arrives (diagnostics
        # every 0.1 s: 0.5 s is five unchanged reports)
        peer.wait_settled(('joint_states', 'predictions', 'dropped_joint_states'))
        assert peer.spin_until(lambda: peer.counters().get('predictions') == str(
            len(peer.got['state'])), 10.0), (peer.counters(), len(peer.got['state']))
        c = peer.counters()
        assert int(c['predictions']) + int(c['dropped_joint_states']) <= n, c
    finally:
        peer.close()
        assert node.stop() == 0


def test_spring_and_horizon_parameters_take_effect(tmp_path, ros_context, ros_domain_id):
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.predictor import Predictor, PredictorConfig
    rest = [0.25, -1.15, 1.05, -0.35, 0.35, 0.15]   # 0.05 rad from the state below
    node = NodeProcess(tmp_path, ros_domain_id, {
        'robot': 'ur5', 'springs.stiffness': [1.0e4], 'springs.damping': [2.0],
        'springs.rest_position': rest, 'horizon_steps': 4, 'output_step': 0.005,
        'torque_source': 'zero', 'diagnostics_period': 0.1})
    node.wait_ready()
    peer = Peer(ros_context)
    try:
        peer.wait_connected()
        model = RobotModel.from_config('ur5')
        q = np.array([0.2, -1.2, 1.0, -0.4, 0.3, 0.1])
        peer.js.publish(joint_state(model.joint_names, 5.0, q, np.zeros(6)))
        assert peer.spin_until(lambda: len(peer.got['traj']) > 0, 10.0), peer.counters()
        traj_msg = peer.got['traj'][-1]
        assert len(traj_msg.points) == 4            # 4 steps of 5 ms, one point per 5 ms
        for name, r in zip(model.joint_names, rest):
            model.set_joint_spring(name, stiffness=1.0e4, damping=2.0, rest_position=r)
        ref = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=0.005,
                                               recompute_rate=1e-2)).predict(
            q, np.zeros(6), 0.02, t0=5.0)
        q_ref, _ = ref.at([5.02])
        # the same prediction in another process (the springs pull, k dq ~ 500 N m), its
        # steps solved in another sequence (the node chains one-step solves): the two agree
        # within the prediction's error estimate (measured 2e-8 apart, estimate 4e-7)
        gap = np.abs(np.array(traj_msg.points[-1].positions) - q_ref[0]).max()
        assert gap <= ref.error_at([5.02])[0][0], gap
    finally:
        peer.close()
        assert node.stop() == 0


def receiver_node(context, **params):
    """A node whose receiver is driven by the test: no threads, inputs fed to its callbacks.

    Its predicted states and trajectories are collected instead of published: returns
    ``(node, states, trajectories)`` (states as JointState messages).
    """
    import rclpy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from dynamic_predictor.ros.node import DynamicPredictorNode
    overrides = [rclpy.parameter.Parameter('robot', value='ur5')] + [
        rclpy.parameter.Parameter(k.replace('__', '.'), value=v) for k, v in params.items()]
    node = DynamicPredictorNode(threads=False, context=context, parameter_overrides=overrides)
    states, trajectories = [], []
    node.outputs.state.publish = lambda data: states.append(
        deserialize_message(data, JointState))
    node.outputs.trajectory.publish = trajectories.append
    return node, states, trajectories


def serialized_state(names, t, q, frame_id):
    from rclpy.serialization import serialize_message
    msg = joint_state(names, t, q, [0.0] * len(names))
    msg.header.frame_id = frame_id
    return serialize_message(msg)


def test_receiver_predicts_the_newest_state_of_a_round_and_counts_the_others(ros_context):
    """States taken in one round of the receiver: the newest predicted, the rest dropped.

    The inputs are fed to the receiver's callback (what its executor calls for every message
    waiting in the reader) and the round run by the test: the counts are exact.
    """
    node, states, _ = receiver_node(ros_context, publish__predicted_trajectory=False)
    try:
        names = node.model.joint_names
        n = 8
        for k in range(n):
            node.receiver.on_joint_state(serialized_state(names, 3.0 + 0.001 * k, [0.1 * k] * 6,
                                                          str(k)))
        assert node.receiver.work(0.0) is True
        assert node.receiver.work(0.0) is False          # nothing left to do
        c = node.online.counters
        assert [m.header.frame_id for m in states] == [str(n - 1)]
        assert c['predictions'] == 1 and c['joint_states'] == 1, c
        np.testing.assert_allclose(states[0].position, 0.1 * (n - 1), atol=0.05)
        status = diagnostics_values(node)
        assert status['dropped_joint_states'] == str(n - 1), status
        assert status['predictions'] == '1', status
        # the next round: one more state, predicted; the drops stay
        node.receiver.on_joint_state(serialized_state(names, 3.0 + 0.001 * n, [0.0] * 6, 'x'))
        node.receiver.work(0.0)
        assert [m.header.frame_id for m in states] == [str(n - 1), 'x']
        assert diagnostics_values(node)['dropped_joint_states'] == str(n - 1)
    finally:
        node.destroy_node()


def test_service_and_feedforward_processes_solve_with_the_configured_model(ros_context):
    """The service's and the feed-forward's processes get the model as configured.

    The springs of the parameters are applied to the model before the processes take it (it
    is pickled to each process when that starts): a ``~/predict`` answer and a feed-forward
    are computed with the springs the predictions use.
    """
    import pickle

    import rclpy
    from dynamic_predictor.ros.node import DynamicPredictorNode
    node = DynamicPredictorNode(threads=False, context=ros_context, parameter_overrides=[
        rclpy.parameter.Parameter('robot', value='ur5'),
        rclpy.parameter.Parameter('springs.stiffness', value=[50.0])])
    try:
        assert node.online.predictor.model is node.model
        iv = [j.idx_v for j in node.model.joints]
        np.testing.assert_array_equal(node.model.stiffness[iv], 50.0)
        for proc in (node.service.process, node.receiver.ff_process):
            sent = pickle.loads(pickle.dumps(proc.model))      # what the process receives
            for attr in ('kp', 'kd', 'stiffness', 'damping', 'rest_position'):
                np.testing.assert_array_equal(getattr(sent, attr), getattr(node.model, attr))
    finally:
        node.destroy_node()


def diagnostics_values(node):
    """The key/values of the node's next /diagnostics status (built, not published)."""
    status, _, _ = node.diagnostics.status()
    return {kv.key: kv.value for kv in status.values}


def test_receiver_publishes_every_state_while_the_horizon_lags(ros_context):
    """The horizon step by step between inputs: a state per input, the trajectory when it can.

    A 0.5 s horizon at 1 ms steps (500 steps). Driven round by round: the first input's
    trajectory starts; two inputs arrive while it is computed, each gets its predicted state
    at once; the second overwrites the first's place in the queue (its trajectory is skipped
    and counted); when the first trajectory is done, the newest input's is computed.
    """
    node, states, trajs = receiver_node(ros_context, horizon=0.5, output_step=0.001,
                                        method__step=0.001)
    receiver = node.receiver
    try:
        names = node.model.joint_names

        def feed(k):
            receiver.on_joint_state(serialized_state(names, 3.0 + 0.002 * k, [0.1] * 6, str(k)))
            assert receiver.work(0.0)
        feed(0)                       # state 0 published, its horizon queued
        assert receiver.work(0.0)     # trajectory 0 starts
        for _ in range(3):
            assert receiver.work(0.0)     # three of its steps
        feed(1)                       # state 1 between two steps: published at once
        feed(2)                       # state 2: its horizon replaces state 1's in the queue
        rounds = 0
        while receiver.work(0.0):
            rounds += 1
        c = node.online.counters
        assert c['failed_predictions'] == 0, node.online.last_error
        assert [m.header.frame_id for m in states] == ['0', '1', '2']
        assert c['predictions'] == 3 and c['joint_states'] == 3, c
        assert [t.header.frame_id for t in trajs] == ['0', '2']
        assert receiver.skipped_trajectories == 1
        assert diagnostics_values(node)['skipped_trajectories'] == '1'
        assert diagnostics_values(node)['dropped_joint_states'] == '0'
        # each trajectory: 500 points, one step per round, plus its start and its end
        assert all(len(t.points) == 500 for t in trajs)
        assert rounds == (499 - 3) + 1 + 1 + 499 + 1, rounds
        # each trajectory starts with the state published for its input
        by_id = {m.header.frame_id: m for m in states}
        for tr in trajs:
            np.testing.assert_array_equal(tr.points[0].positions,
                                          by_id[tr.header.frame_id].position)
    finally:
        node.destroy_node()


def test_unreadable_joint_state_bytes_are_counted(ros_context):
    """Serialized joint states that do not decode: counted invalid, nothing published."""
    node, states, _ = receiver_node(ros_context)
    try:
        for data in (b'', b'\x00\x01\x00\x00\x01', b'\x00\x01\x00\x00' + bytes(7)):
            node.receiver.predict(data)
        c = node.online.counters
        assert c['invalid_joint_states'] == 3 and c['predictions'] == 0, c
        assert 'joint_states' in node.online.last_error
        assert not states
    finally:
        node.destroy_node()


@pytest.mark.parametrize('robot', ['ur5', 'solo12'])
def test_sigint_right_after_start_up_exits_cleanly(ros_domain_id, robot):
    """SIGINT as soon as the node says it listens: exit status 0, no abort.

    The receiver thread sits in rcl_wait then; before its threads ended with the context,
    a SIGINT that arrived before the constructor returned to main() left them running and
    the interpreter's exit aborted the process ("terminate called without an active
    exception", status -6) in about half of the runs.
    """
    import signal
    for _ in range(3):
        proc = subprocess.Popen(
            [PYTHON, '-m', 'dynamic_predictor.ros.node', '--ros-args', '-p', f'robot:={robot}'],
            cwd=ROOT, env=child_env(ros_domain_id), stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        lines = []
        try:
            deadline = time.monotonic() + STARTUP_TIMEOUT
            while time.monotonic() < deadline:
                line = proc.stdout.readline()
                if not line:
                    break
                lines.append(line)
                if 'listening on' in line:
                    break
            proc.send_signal(signal.SIGINT)
            out, _ = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, ''.join(lines) + out
