# PAL TALOS humanoid, reduced model (example-robot-data), free-flyer base; used by the
# kernel benchmark. Effort limits from the URDF.
name: talos
example_robot_data: talos_data/robots/talos_reduced.urdf
floating_base: true
