# Universal Robots UR5 (example-robot-data); effort limits from the URDF (150 / 28 N m).
name: ur5
example_robot_data: ur_description/urdf/ur5_robot.urdf
floating_base: false
