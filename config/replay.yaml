# Offline bag replay (dynamic-predictor replay BAG [--config config/replay.yaml]): the default.
# Schema: dynamic_predictor/replay/config.py. Command-line options override these values.
# Fast and informative: a one-step prediction at every sample, a 50 ms horizon at every 250th
# (a 2 s bag at 1 kHz: 8 horizons, each compared at all of its 50 recorded samples).
robot: auto                      # from the bag: /robot_description, else the bundled robot
                                 # config whose joints the joint states name (or a name/path)
floating_base: auto              # for /robot_description or a URDF: floating when the bag has
                                 # the base pose (odometry, or /tf odom -> root link)
method: {name: hop, p: 2, q: 3, integrals: 2, step: 0.001}   # HOP, multi-integral (g = p)
topics:
  joint_states: /joint_states    # sensor_msgs/JointState
  command: /dynamic_predictor/command   # JointTrajectory, JointCommand or Float64MultiArray
  odom: /odom                    # nav_msgs/Odometry (floating base)
  tf: /tf                        # tf2_msgs/TFMessage (floating base, when there is no odom)
  robot_description: /robot_description   # std_msgs/String (robot: auto)
torque_source: command           # command | effort | zero  (recorded inputs)
command_joints: null             # joint order of Float64MultiArray commands ('model': the
                                 # model's); or controllers: <ros2_control parameters YAML>
base_pose: auto                  # auto | odom | tf
tf_frames: {parent: odom, child: null}   # null: the model's root link
hold: zero                       # zero | first_order (continuous set points sampled)
trajectory:                      # JointTrajectory commands, as joint_trajectory_controller
  mode: interpolate              # interpolate (its splines from the state at receipt) | hold
  allow_partial_joints_goal: false                  # the controller's parameters (defaults)
  allow_nonzero_velocity_at_trajectory_end: false
reorder_window: 5                # joint-state samples a message may be logged late
horizon: 0.05                    # s
checkpoints: [0.002, 0.005, 0.01, 0.02, 0.05]   # s, centres of the lead bins
every: 1                         # one-step prediction at every sample
horizon_every: 250               # horizon prediction at every 250th sample
min_bin_samples: 20              # lead bins with fewer comparisons are flagged
calibration_floor:               # actual errors at or below these do not judge the error
  position: 1.0e-12              # estimate (rounding decides there); for a real robot's bag,
  velocity: 1.0e-10              # its sensors' resolution and noise (rad or m, rad/s or m/s)
time_source: header              # header stamps (0 -> bag log time) | log
odom_max_gap: 0.02               # s, longest base-pose gap interpolated over
trace_samples: 2000              # one-step predictions kept for the --plot traces
overlap: true                    # predictions in a worker thread while the bag is read
