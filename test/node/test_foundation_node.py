# SPDX-License-Identifier: Apache-2.0
"""The node is created and destroyed on its own domain, validates inputs, reports diagnostics."""

import time

import pytest


def spin_until(executor, predicate, timeout):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def test_node_lifecycle_inputs_and_diagnostics(ros_context):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from dynamic_predictor.ros.node import DynamicPredictorNode

    node = DynamicPredictorNode(
        context=ros_context,
        parameter_overrides=[rclpy.parameter.Parameter('robot', value='ur5'),
                             rclpy.parameter.Parameter('diagnostics_period', value=0.2)])
    helper = rclpy.create_node('test_peer', context=ros_context)
    executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(helper)
    try:
        joints = list(node.model.joint_names)
        assert len(joints) == node.model.nv == 6
        diagnostics = []
        helper.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
        pub = helper.create_publisher(JointState, 'joint_states', qos_profile_sensor_data)
        # Discovery within one process: well under a second here; 10 s bounds a loaded machine.
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)

        good = JointState(name=list(reversed(joints)) + ['extra_joint'],
                          position=[0.1] * 7, velocity=[0.0] * 7)
        bad = [JointState(name=joints, position=[float('nan')] * 6),          # NaN
               JointState(name=joints, position=[0.0] * 5),                   # lengths differ
               JointState(name=joints[:3], position=[0.0] * 3),               # missing joints
               JointState(name=['a', 'b'], position=[0.0, 0.0]),              # unknown only
               JointState(name=[joints[0]] * 6, position=[0.0] * 6)]          # duplicates
        for msg in [good] + bad:
            pub.publish(msg)
            spin_until(executor, lambda: False, 0.05)   # let each message be delivered
        assert spin_until(
            executor, lambda: node.online.counters['joint_states'] == 1 + len(bad), 10.0)
        assert node.online.counters['invalid_joint_states'] == len(bad)

        # Diagnostics carry the counters (published every 0.2 s).
        def counted():
            for arr in diagnostics:
                values = {kv.key: kv.value for s in arr.status for kv in s.values}
                if values.get('invalid_joint_states') == str(len(bad)):
                    return True
            return False
        assert spin_until(executor, counted, 10.0)

        # An invalid parameter change is refused with a reason; the old value stays.
        result = node.set_parameters([rclpy.parameter.Parameter('diagnostics_period',
                                                                value=50.0)])[0]
        assert not result.successful and 'diagnostics_period' in result.reason
        assert node.get_parameter('diagnostics_period').value == 0.2
    finally:
        executor.shutdown()
        helper.destroy_node()
        node.destroy_node()


def test_node_refuses_unknown_robot(ros_context):
    import rclpy

    from dynamic_predictor.ros.node import DynamicPredictorNode
    with pytest.raises(Exception, match='no_such_robot'):
        DynamicPredictorNode(
            context=ros_context,
            parameter_overrides=[rclpy.parameter.Parameter('robot', value='no_such_robot')])


def test_parameters_file_lists_every_parameter_with_its_default():
    """config/dynamic_predictor.yaml: every declared parameter, at the node's default."""
    import pathlib

    import yaml

    from dynamic_predictor.ros.parameters import PARAMETERS

    root = pathlib.Path(__file__).resolve().parents[2]
    params = yaml.safe_load((root / 'config' / 'dynamic_predictor.yaml').read_text())

    def flat(tree, prefix=''):
        for key, value in tree.items():
            if isinstance(value, dict):
                yield from flat(value, f'{prefix}{key}.')
            else:
                yield prefix + key, value
    listed = dict(flat(params['/**']['ros__parameters']))
    assert sorted(listed) == sorted(spec.name for spec in PARAMETERS)
    for spec in PARAMETERS:
        assert listed[spec.name] == spec.default, (spec.name, listed[spec.name], spec.default)
