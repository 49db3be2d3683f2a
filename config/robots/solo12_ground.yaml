# ODRI Solo-12 on flat ground: solo12.yaml + PD actuators + compliant foot contact.
# Walking or standing is decided by the commanded set points (dynamic_predictor.reference.
# contact_cases), not here.
#
# Contact points: the bottom of each foot sphere in the standing pose. The foot mesh
# (solo_foot.stl) is a wheel of radius r = 0.016 m about the FOOT frame origin in the frame's
# x-z plane. In the standing pose (HAA 0, HFE +-0.8, KFE -+1.6 rad, base level) the FOOT frame
# is the base frame pitched by HFE + KFE = -0.8 (front) / +0.8 (hind) rad, so the offset
# R_foot^T (0, 0, -r) = (-+r sin 0.8, 0, -r cos 0.8) puts the point at the lowest point of the
# sphere, 0.016 m below the frame origin in the world, with the ground at height 0.
# (The point is fixed in the foot: when the shank pitches by a from the standing pose the
# point moves off the true sphere bottom, raising it by r (1 - cos a); 0.5 mm at a = 0.25 rad.)
# Law (see dynamic_predictor/model/contact.py): k = 2e4 N/m gives a static penetration of
# m g / (4 k) = 2.5 kg * 9.81 / 8e4 = 0.31 mm = 3 smoothing lengths; c = 30 N s/m is about
# critical for the shank (effective mass ~0.015 kg at the foot) and light for the body mode.
name: solo12_ground
example_robot_data: solo_description/robots/solo12.urdf
floating_base: true
actuators:
  # peak joint torque 2.7 N m (solo12.yaml); kp, kd typical of Solo-12 joint PD control
  default: {kp: 8.0, kd: 0.2, effort_limit: 2.7}
contact:
  ground: {height: 0.0, normal: [0.0, 0.0, 1.0]}
  law: {stiffness: 2.0e4, damping: 30.0, smoothing: 1.0e-4, friction: 0.8, slip_velocity: 0.02}
  points:
    - {frame: FL_FOOT, offset: [-0.011477697, 0.0, -0.011147307]}
    - {frame: FR_FOOT, offset: [-0.011477697, 0.0, -0.011147307]}
    - {frame: HL_FOOT, offset: [0.011477697, 0.0, -0.011147307]}
    - {frame: HR_FOOT, offset: [0.011477697, 0.0, -0.011147307]}
