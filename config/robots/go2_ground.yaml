# Unitree Go2 on flat ground: go2.yaml + PD actuators + compliant foot contact.
# Walking or standing is decided by the commanded set points (dynamic_predictor.reference.
# contact_cases), not here.
#
# Contact points: the bottom of each foot sphere in the standing pose. A least-squares sphere
# fit to the foot collision hull (foot_convex.stl) gives centre c = (-0.0023, 0, -0.0003) m in
# the foot frame and radius r = 0.023 m (the hull deviates from it by <= 3 mm). In the standing
# pose (hip 0, thigh 0.9, calf -1.8 rad, base level) the foot frame is the base frame pitched
# by thigh + calf = -0.9 rad, so the offset c + R_foot^T (0, 0, -r) = (c_x - r sin 0.9, 0,
# c_z - r cos 0.9) puts the point at the sphere's lowest point, with the ground at height 0.
# (The point is fixed in the foot: a shank pitch a away from the standing pose raises it off
# the true sphere bottom by r (1 - cos a).)
# Law (see dynamic_predictor/model/contact.py): k = 1e5 N/m gives a static penetration of
# m g / (4 k) = 16.1 kg * 9.81 / 4e5 = 0.39 mm = 4 smoothing lengths; c = 200 N s/m is about
# critical for the calf (effective mass ~0.1 kg at the foot) and light for the body mode.
name: go2_ground
example_robot_data: go2_description/urdf/go2.urdf
floating_base: true
actuators:
  # effort limits from the URDF (23.7 N m hip/thigh, 45.43 N m calf); PD gains typical of
  # Go2 low-level joint control
  default: {kp: 40.0, kd: 1.0}
contact:
  ground: {height: 0.0, normal: [0.0, 0.0, 1.0]}
  law: {stiffness: 1.0e5, damping: 200.0, smoothing: 1.0e-4, friction: 0.8, slip_velocity: 0.02}
  points:
    - {frame: FL_foot, offset: [-0.020316519, 0.0, -0.014597029]}
    - {frame: FR_foot, offset: [-0.020316519, 0.0, -0.014597029]}
    - {frame: RL_foot, offset: [-0.020316519, 0.0, -0.014597029]}
    - {frame: RR_foot, offset: [-0.020316519, 0.0, -0.014597029]}
