# Replay of the contact bags bags/solo12_stand_pd/ and bags/solo12_trot_pd/ (made by
# scripts/make_bags.py, parameters in bags/<name>.json):
#   dynamic-predictor replay bags/solo12_stand_pd --config config/replay_solo12_contact.yaml --out OUT
#   dynamic-predictor replay bags/solo12_trot_pd --config config/replay_solo12_contact.yaml --out OUT
# The robot config solo12_ground carries the plant: PD gains (kp 8, kd 0.2) and the foot-ground
# contact law (config/robots/solo12_ground.yaml), which the compiled kernel applies with exact
# Taylor coefficients.
# Commands: 1 kHz, and the plant held each one until the next (zero-order hold) -- exactly
# what the replay does, so the inputs are the same.
robot: solo12_ground
method: {name: hop, p: 3, q: 4, integrals: 3, step: 0.00025}   # 4 steps per command sample
topics: {joint_states: /joint_states, command: /dynamic_predictor/command, odom: /odom}
torque_source: command
# the plant held each one-point JointTrajectory (positions, velocities, effort) until the next:
# the points held, whose velocities need not be 0
trajectory: {mode: hold, allow_nonzero_velocity_at_trajectory_end: true}
horizon: 0.02
checkpoints: [0.001, 0.002, 0.005, 0.01, 0.02]
every: 10                        # one-step prediction at every 10th sample
horizon_every: 10                # and the horizon there
