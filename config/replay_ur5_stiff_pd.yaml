# Replay of the bundled bag bags/ur5_stiff_pd/ (made by scripts/make_bags.py; see bags/ur5_stiff_pd.json):
#   dynamic-predictor replay bags/ur5_stiff_pd --config config/replay_ur5_stiff_pd.yaml --out OUT
# The plant had joint springs and a PD actuator: they are added to the robot config here.
# The bag's commands are samples (500 Hz) of smooth set points, and the simulated plant held
# each one until the next (zero-order hold) -- what the replay does: the errors are the
# predictor's own.
robot: ur5
method: {name: hop, p: 2, q: 3, integrals: 2, step: 0.001}   # multi-integral (g = p)
model:
  springs:
    shoulder_pan_joint: {stiffness: 10000.0, damping: 2.0, rest_position: 0.0}
    shoulder_lift_joint: {stiffness: 10000.0, damping: 2.0, rest_position: -1.2}
    elbow_joint: {stiffness: 10000.0, damping: 2.0, rest_position: 1.0}
    wrist_1_joint: {stiffness: 10000.0, damping: 2.0, rest_position: -0.8}
    wrist_2_joint: {stiffness: 10000.0, damping: 2.0, rest_position: -1.4}
    wrist_3_joint: {stiffness: 10000.0, damping: 2.0, rest_position: 0.3}
  actuators:
    default: {kp: 1000.0, kd: 20.0}
topics: {joint_states: /joint_states, command: /dynamic_predictor/command, odom: /odom}
torque_source: command
# the plant held each one-point JointTrajectory (positions, velocities, effort) until the next:
# the points held, whose velocities need not be 0
trajectory: {mode: hold, allow_nonzero_velocity_at_trajectory_end: true}
horizon: 0.02
checkpoints: [0.001, 0.002, 0.005, 0.01, 0.02]
every: 1                         # one-step prediction at every sample
horizon_every: 10                # horizon prediction at every 10th sample
