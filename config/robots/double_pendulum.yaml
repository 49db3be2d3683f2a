# Double pendulum of example-robot-data (two revolute joints about x).
name: double_pendulum
example_robot_data: double_pendulum_description/urdf/double_pendulum.urdf
floating_base: false
