# Parameters of dynamic_predictor_node (all nodes of the process: /**).
# Run: dynamic_predictor_node --ros-args --params-file config/dynamic_predictor.yaml
# Every parameter is declared with a description; invalid values are refused with a reason at
# start-up (the node exits non-zero) and on change (the node keeps its previous values).
/**:
  ros__parameters:
    robot: ur5                  # bundled config (config/robots/ur5.yaml), a robot YAML, or a URDF path
    robot_description: ""       # URDF XML; when non-empty it is used instead of `robot`
    floating_base: false        # add a free-flyer base to a URDF given directly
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
    command_timeout: 0.1        # s: older commands are not applied
    max_future: 1.0             # s: joint states stamped further ahead are rejected
    odom_timeout: 0.1           # s: maximum age of the base odometry (floating base)
    springs:                    # joint springs/dampers; one value or one per joint
      stiffness: [-1.0]         # N m/rad; [-1.0]: keep the robot config's
      damping: [-1.0]           # N m s/rad; [-1.0]: keep the robot config's
      rest_position: [-1.0e9]   # rad; [-1e9]: keep the robot config's
    gains:
      kp: [0.0]                 # PD gains for ~/command (JointTrajectory); [0.0]: robot config
      kd: [0.0]
    publish:
      predicted_joint_states: true
      predicted_trajectory: true
      feedforward: true
    topics:
      joint_states: joint_states
      command: ~/command
      joint_command: ~/joint_command
      odom: odom
    qos:
      depth: 10                 # history depth of the output publishers
      reliable_outputs: true
    service:
      max_horizon: 2.0          # s: longer ~/predict requests are refused
      max_points: 2000
    executor: single            # single | events
    prediction_thread: receiver   # receiver (own thread, outside the executor) | inline | worker
    diagnostics_period: 1.0     # s, in [0.1, 1.0]
