# Replay of the bundled bag bags/solo12_float_pd/ (made by scripts/make_bags.py; see bags/solo12_float_pd.json):
#   dynamic-predictor replay bags/solo12_float_pd --config config/replay_solo12_float_pd.yaml --out OUT
# The plant had joint springs and a PD actuator: they are added to the robot config here.
# The bag's commands are samples (500 Hz) of smooth set points, and the simulated plant held
# each one until the next (zero-order hold) -- what the replay does: the errors are the
# predictor's own.
robot: solo12
method: {name: hop, p: 2, q: 3, integrals: 2, step: 0.001}   # multi-integral (g = p)
model:
  springs:
    FL_HAA: {stiffness: 1000.0, damping: 0.02, rest_position: 0.0}
    FL_HFE: {stiffness: 1000.0, damping: 0.02, rest_position: 0.8}
    FL_KFE: {stiffness: 1000.0, damping: 0.02, rest_position: -1.6}
    FR_HAA: {stiffness: 1000.0, damping: 0.02, rest_position: 0.0}
    FR_HFE: {stiffness: 1000.0, damping: 0.02, rest_position: 0.8}
    FR_KFE: {stiffness: 1000.0, damping: 0.02, rest_position: -1.6}
    HL_HAA: {stiffness: 1000.0, damping: 0.02, rest_position: 0.0}
    HL_HFE: {stiffness: 1000.0, damping: 0.02, rest_position: -0.8}
    HL_KFE: {stiffness: 1000.0, damping: 0.02, rest_position: 1.6}
    HR_HAA: {stiffness: 1000.0, damping: 0.02, rest_position: 0.0}
    HR_HFE: {stiffness: 1000.0, damping: 0.02, rest_position: -0.8}
    HR_KFE: {stiffness: 1000.0, damping: 0.02, rest_position: 1.6}
  actuators:
    default: {kp: 50.0, kd: 0.3}
topics: {joint_states: /joint_states, command: /dynamic_predictor/command, odom: /odom}
torque_source: command
# the plant held each one-point JointTrajectory (positions, velocities, effort) until the next:
# the points held, whose velocities need not be 0
trajectory: {mode: hold, allow_nonzero_velocity_at_trajectory_end: true}
horizon: 0.02
checkpoints: [0.001, 0.002, 0.005, 0.01, 0.02]
every: 1                         # one-step prediction at every sample
horizon_every: 10                # horizon prediction at every 10th sample
