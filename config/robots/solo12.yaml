# ODRI Solo-12 quadruped (example-robot-data), free-flyer base.
# The URDF's effort limit (1000) is a placeholder; 2.7 N m is the actuator module's peak
# joint torque (Grimminger et al., "An Open Torque-Controlled Modular Robot Architecture for
# Legged Locomotion Research", IEEE RA-L 5(2), 2020).
name: solo12
example_robot_data: solo_description/robots/solo12.urdf
floating_base: true
actuators:
  default: {effort_limit: 2.7}
