# Offline bag replay (dynamic-predictor replay BAG --config config/replay.yaml).
# Schema: dynamic_predictor/replay/config.py. Command-line options override these values.
robot: ur5                       # bundled robot config, robot YAML or URDF path
method: {name: hop, p: 2, q: 3, integrals: 2, step: 0.001}   # HOP, multi-integral (g = p)
topics:
  joint_states: /joint_states    # sensor_msgs/JointState
  command: /dynamic_predictor/command   # trajectory_msgs/JointTrajectory or JointCommand
  odom: /odom                    # nav_msgs/Odometry (floating base only)
torque_source: command           # command | effort | zero  (recorded inputs, zero-order hold)
horizon: 0.05                    # s
checkpoints: [0.001, 0.005, 0.01, 0.02, 0.05]   # s, leads at which errors are reported
every: 1                         # predict at every k-th sample
time_source: header              # header stamps (0 -> bag log time) | log
odom_max_gap: 0.02               # s, longest odometry gap interpolated over
trace_samples: 2000              # one-step predictions kept for the --plot traces
overlap: true                    # one-step batches in a worker thread while the bag is read
