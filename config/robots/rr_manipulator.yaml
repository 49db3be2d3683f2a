# Machado & Galhano (1994) RR manipulator, Eq. (6); parameters and citation in the URDF.
name: rr_manipulator
urdf: rr_manipulator.urdf
floating_base: false
gravity: [0.0, 0.0, -9.81]
armature:            # rotor inertias J1, J2 of Eq. (6a) [kg m^2]
  joint1: 1.0
  joint2: 1.0
