# Parameters of dynamic_predictor_node (all nodes of the process: /**).
# Run: dynamic_predictor_node --ros-args --params-file config/dynamic_predictor.yaml
# Every parameter is declared with a description (and its range where it has one); invalid
# values are refused with a reason at start-up (the node exits non-zero) and on change (the
# node keeps its previous values). Semantics: README.md and docs/node.md.
/**:
  ros__parameters:
    model_source: robot         # robot | robot_description (the parameter) | topic (/robot_description)
    robot: ur5                  # bundled config (config/robots/ur5.yaml), a robot YAML, or a URDF path
    robot_description: ""       # URDF XML (model_source: robot_description)
    floating_base: false        # add a free-flyer base to a URDF (a robot config says it itself)
    method:
      p: 2                      # Hermite/Pade order
      q: 3                      # free parameters (q = p+1 or p+2: A- and L-stable)
      integrals: 2              # 0: multi-derivative, p: multi-integral (robust on stiff joints)
      step: 0.005               # s
      recompute_rate: 0.01      # simplified Newton: re-evaluate the matrix after slower solves
    horizon: 0.05               # s predicted ahead on ~/predicted_trajectory
    horizon_steps: 0            # > 0: horizon = horizon_steps * method.step instead
    output_step: 0.005          # s between trajectory points; ~/predicted_joint_states is the first
    torque_source: auto         # auto | command | effort | zero (see README)
    max_error: 0.001            # rad or m: predictions whose estimated position error exceeds this are not published
    command_timeout: 0.1        # s: older JointCommands are stale
    trajectory:                 # ~/command as joint_trajectory_controller executes it
      mode: interpolate         # interpolate (the controller's splines) | hold (each point held)
      timeout: .inf             # s after the last point: stale (.inf: held until the next one)
      allow_partial_joints_goal: false
      allow_nonzero_velocity_at_trajectory_end: false
    command_tolerance: 0.001    # s: a command stamped up to this after a joint state applies to it
    max_future: 1.0             # s: joint states stamped further ahead of the node clock are rejected
    max_stamp_jump: 0.5         # s: a larger stamp jump waits for the next state to confirm it
    odom_timeout: 0.1           # s: largest distance of the odometry stamp from the joint state's
    limits:                     # plausibility of measured states (topic and service alike)
      position_margin: 0.2      # rad or m beyond the URDF joint limits
      velocity_scale: 2.0       # times the URDF velocity limit
      max_velocity: 100.0       # rad/s or m/s where the URDF has no limit, and for the base twist
    springs:                    # joint springs/dampers: [] keeps the robot config's; one value or one per joint
      stiffness: []             # N m/rad
      damping: []               # N m s/rad
      rest_position: []         # rad
    gains:                      # PD gains for ~/command (JointTrajectory): [] the robot config's
      kp: []
      kd: []
    feedforward:
      mode: tau_ff              # tau_ff (on top of the PD command) | total (for an effort controller)
      joints: []                # joint order of ~/feedforward (a controller's `joints`); []: the model's
    publish:
      predicted_joint_states: true
      predicted_trajectory: true
      feedforward: true
      predicted_odometry: true  # floating base only
    topics:
      joint_states: joint_states
      command: ~/command
      joint_command: ~/joint_command
      odom: odom
      robot_description: /robot_description
    qos:
      depth: 10                 # history depth of the output publishers
      reliable_outputs: true
    service:
      max_horizon: 2.0          # s: longer ~/predict requests are refused
      max_points: 2000
    executor: single            # single | events: the node's own executor (the receiver spins an events executor)
    diagnostics_period: 1.0     # s, in [0.1, 1.0]
    diagnostics_window: 5.0     # s: the level says what happened in this window
    diagnostics_warn_ratio: 0.05  # WARN above this share of dropped/invalid/stale/failed joint states
