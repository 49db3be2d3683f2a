# SPDX-License-Identifier: Apache-2.0
"""The ``dynamic_predictor_node``: the predictor beside a controller.

This is the node's first version (foundation): it loads the robot model from its parameters,
subscribes to ``joint_states`` (sensor-data QoS, event-driven), validates every message against
the model (joints matched by name, finite values) and reports on ``/diagnostics``. Predictions,
commands, feed-forward and the ``~/predict`` service are added on top of this skeleton.

Run: ``dynamic_predictor_node --ros-args --params-file config/dynamic_predictor.yaml``
(or ``python -m dynamic_predictor.ros.node``).
"""

import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState

from dynamic_predictor.model import RobotModel
from dynamic_predictor.ros.conversions import InvalidInput, joint_state_to_arrays

MIN_DIAGNOSTICS_PERIOD = 0.1   # s; /diagnostics at 1-10 Hz
MAX_DIAGNOSTICS_PERIOD = 1.0


def load_robot(robot, robot_description, floating_base):
    """Build the RobotModel named by the node's parameters (URDF string wins over a name)."""
    if robot_description:
        return RobotModel.from_urdf(robot_description, floating_base=floating_base)
    if robot.endswith('.urdf'):
        return RobotModel.from_urdf(robot, floating_base=floating_base)
    return RobotModel.from_config(robot)


class DynamicPredictorNode(Node):
    """Validates joint states against the robot model and publishes diagnostics."""

    def __init__(self, **kwargs):
        super().__init__('dynamic_predictor', **kwargs)
        self.declare_parameter('robot', 'ur5', ParameterDescriptor(
            description='bundled robot config name (config/robots/NAME.yaml), a robot YAML or '
                        'a URDF path', read_only=True))
        self.declare_parameter('robot_description', '', ParameterDescriptor(
            description='URDF XML of the robot; when set it is used instead of `robot`',
            read_only=True))
        self.declare_parameter('floating_base', False, ParameterDescriptor(
            description='add a free-flyer base to a URDF given by robot_description or path',
            read_only=True))
        self.declare_parameter('diagnostics_period', 1.0, ParameterDescriptor(
            description=f'seconds between /diagnostics messages '
                        f'[{MIN_DIAGNOSTICS_PERIOD}, {MAX_DIAGNOSTICS_PERIOD}]'))
        self.add_on_set_parameters_callback(self._validate_parameters)
        period = self.get_parameter('diagnostics_period').value
        check = self._check_period(period)
        if check:
            raise ValueError(f'diagnostics_period: {check}')

        self.model = load_robot(self.get_parameter('robot').value,
                                self.get_parameter('robot_description').value,
                                self.get_parameter('floating_base').value)
        self.counters = {'joint_states_received': 0, 'joint_states_invalid': 0}
        self.last_error = ''
        self._sub = self.create_subscription(
            JointState, 'joint_states', self._on_joint_state, qos_profile_sensor_data)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_timer = self.create_timer(period, self._publish_diagnostics)
        self.get_logger().info(
            f'robot {self.model.name!r}: nq={self.model.nq} nv={self.model.nv}, '
            f'{len(self.model.joint_names)} joints; listening on {self._sub.topic_name}')

    @staticmethod
    def _check_period(value):
        if not isinstance(value, float):
            return 'must be a float'
        if not MIN_DIAGNOSTICS_PERIOD <= value <= MAX_DIAGNOSTICS_PERIOD:
            return f'{value} outside [{MIN_DIAGNOSTICS_PERIOD}, {MAX_DIAGNOSTICS_PERIOD}]'
        return ''

    def _validate_parameters(self, params):
        for p in params:
            if p.name == 'diagnostics_period':
                reason = self._check_period(p.value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
                self._diag_timer.timer_period_ns = int(p.value * 1e9)
                self._diag_timer.reset()
        return SetParametersResult(successful=True)

    def _on_joint_state(self, msg):
        self.counters['joint_states_received'] += 1
        try:
            joint_state_to_arrays(msg.name, msg.position, msg.velocity, msg.effort,
                                  self.model.joint_names)
        except InvalidInput as err:
            self.counters['joint_states_invalid'] += 1
            self.last_error = f'joint_states: {err}'
            self.get_logger().warn(self.last_error, throttle_duration_sec=1.0)

    def _publish_diagnostics(self):
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: inputs'
        status.hardware_id = self.model.name
        invalid = self.counters['joint_states_invalid']
        status.level = DiagnosticStatus.WARN if invalid else DiagnosticStatus.OK
        status.message = self.last_error or 'ok'
        status.values = [KeyValue(key=k, value=str(v)) for k, v in self.counters.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self._diag_pub.publish(msg)


def main(args=None):
    """Entry point of ``dynamic_predictor_node``."""
    rclpy.init(args=args)
    node = None
    try:
        node = DynamicPredictorNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as err:  # start-up errors: clear message, non-zero exit status
        print(f'dynamic_predictor_node: error: {err}', file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
