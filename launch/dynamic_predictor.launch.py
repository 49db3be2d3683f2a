# SPDX-License-Identifier: Apache-2.0
"""Launch dynamic_predictor_node with a parameters file (a full ROS 2 install: launch_ros).

    ros2 launch dynamic_predictor dynamic_predictor.launch.py \
        params_file:=/path/to/params.yaml [managed:=true] [namespace:=robot1] [use_sim_time:=true]

``params_file`` defaults to the installed ``config/dynamic_predictor.yaml``. ``managed:=true``
starts the lifecycle variant (``dynamic_predictor_managed_node``: configure and activate it
through its lifecycle services, e.g. ``ros2 lifecycle set /dynamic_predictor configure``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node


def generate_launch_description():
    """Return the launch description: the node with the parameters file and arguments."""
    default_params = os.path.join(get_package_share_directory('dynamic_predictor'), 'config',
                                  'dynamic_predictor.yaml')
    params_file = LaunchConfiguration('params_file')
    namespace = LaunchConfiguration('namespace')
    use_sim_time = LaunchConfiguration('use_sim_time')
    managed = LaunchConfiguration('managed')
    parameters = [params_file, {'use_sim_time': use_sim_time}]
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='parameters file of dynamic_predictor_node'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='follow /clock (simulation, bag replay)'),
        DeclareLaunchArgument('managed', default_value='false',
                              description='start the lifecycle (managed) variant'),
        Node(package='dynamic_predictor', executable='dynamic_predictor_node',
             name='dynamic_predictor', namespace=namespace, parameters=parameters,
             output='screen', condition=UnlessCondition(managed)),
        LifecycleNode(package='dynamic_predictor',
                      executable='dynamic_predictor_managed_node',
                      name='dynamic_predictor', namespace=namespace, parameters=parameters,
                      output='screen', condition=IfCondition(managed)),
    ])
