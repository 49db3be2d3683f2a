# SPDX-License-Identifier: Apache-2.0
"""The interface package is built, importable, and works between two processes over Fast DDS."""

import subprocess
import textwrap
import time

from conftest import child_env, PYTHON, ROOT

SERVER = textwrap.dedent('''
    import sys
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from dynamic_predictor_interfaces.srv import Predict

    def handle(request, response):
        # Echo the request back in a checkable way: one trajectory point per joint, with the
        # request's positions scaled by 2 and the horizon in the message.
        response.success = True
        response.message = f'horizon={request.horizon}'
        response.trajectory.joint_names = list(request.initial_state.name)
        from trajectory_msgs.msg import JointTrajectoryPoint
        point = JointTrajectoryPoint()
        point.positions = [2.0 * x for x in request.initial_state.position]
        response.trajectory.points = [point]
        response.error_estimate.position_error = [1e-9]
        return response

    rclpy.init()
    node = rclpy.create_node('predict_echo_server')
    node.create_service(Predict, 'predict', handle)
    print('ready', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
''')


def test_message_types_construct_and_serialize():
    from dynamic_predictor_interfaces.msg import JointCommand
    from dynamic_predictor_interfaces.srv import Predict
    from rclpy.serialization import deserialize_message, serialize_message
    cmd = JointCommand(name=['a', 'b'], position=[0.1, 0.2], velocity=[0.0, 0.0],
                       kp=[10.0, 20.0], kd=[1.0, 2.0], effort_ff=[0.5, -0.5])
    back = deserialize_message(serialize_message(cmd), JointCommand)
    assert list(back.name) == ['a', 'b']
    assert list(back.kp) == [10.0, 20.0]
    request = Predict.Request(horizon=0.5, step=0.005)
    back = deserialize_message(serialize_message(request), Predict.Request)
    assert back.horizon == 0.5
    from builtin_interfaces.msg import Duration
    from dynamic_predictor_interfaces.msg import PredictionError
    err = PredictionError(time_from_start=[Duration(nanosec=5_000_000)], position_error=[1e-9],
                          velocity_error=[2e-8])
    back = deserialize_message(serialize_message(err), PredictionError)
    assert back.time_from_start[0].nanosec == 5_000_000 and list(back.velocity_error) == [2e-8]
    assert isinstance(Predict.Response().error_estimate, PredictionError)


def test_service_between_two_processes(ros_context, ros_domain_id):
    import rclpy
    from dynamic_predictor_interfaces.srv import Predict
    server = subprocess.Popen([PYTHON, '-c', SERVER], cwd=ROOT, env=child_env(ros_domain_id),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    node = rclpy.create_node('predict_client', context=ros_context)
    try:
        assert server.stdout.readline().strip() == 'ready'
        client = node.create_client(Predict, 'predict')
        # Discovery here takes 1.5-2.3 s (ros2-wheels.md); 20 s leaves room for a loaded machine.
        assert client.wait_for_service(timeout_sec=20.0), 'service not discovered'
        request = Predict.Request(horizon=0.25)
        request.initial_state.name = ['j1', 'j2']
        request.initial_state.position = [0.5, -1.5]
        future = client.call_async(request)
        executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
        executor.add_node(node)
        deadline = time.monotonic() + 20.0
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert future.done(), 'no response within 20 s'
        response = future.result()
        assert response.success
        assert response.message == 'horizon=0.25'
        assert list(response.trajectory.joint_names) == ['j1', 'j2']
        assert list(response.trajectory.points[0].positions) == [1.0, -3.0]
        assert list(response.error_estimate.position_error) == [1e-9]
    finally:
        node.destroy_node()
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
    assert server.returncode in (0, -15), server.stderr.read()[-2000:]
