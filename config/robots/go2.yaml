# Unitree Go2 quadruped (example-robot-data), free-flyer base; effort limits from the URDF
# (23.7 N m hip/thigh, 45.43 N m calf).
name: go2
example_robot_data: go2_description/urdf/go2.urdf
floating_base: true
