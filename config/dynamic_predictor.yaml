# Parameters of dynamic_predictor_node (all nodes of the process: /**).
# Run: dynamic_predictor_node --ros-args --params-file config/dynamic_predictor.yaml
/**:
  ros__parameters:
    robot: ur5                  # bundled config (config/robots/ur5.yaml), a robot YAML, or a URDF path
    robot_description: ""       # URDF XML; when non-empty it is used instead of `robot`
    floating_base: false        # add a free-flyer base to a URDF given directly
    diagnostics_period: 1.0     # s, in [0.1, 1.0]
