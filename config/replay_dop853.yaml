# Offline replay with the SciPy baseline (solve_ivp DOP853 on pin.aba): what a user would
# compare the HOP predictor against (slow on stiff robots: a horizon at every 20th sample).
robot: ur5
method: {name: dop853, rtol: 1.0e-10, atol: 1.0e-10}
topics: {joint_states: /joint_states, command: /dynamic_predictor/command, odom: /odom}
torque_source: command
trajectory: {mode: hold, allow_nonzero_velocity_at_trajectory_end: true}   # as the bundled bags
horizon: 0.05
checkpoints: [0.001, 0.005, 0.01, 0.02, 0.05]
every: 1
horizon_every: 20
