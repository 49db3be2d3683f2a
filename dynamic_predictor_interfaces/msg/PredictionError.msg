# The error estimate of one prediction of dynamic_predictor: for each predicted point, the
# estimated error of the positions and of the velocities, as the prediction engine estimates
# it (the method's local errors, base method minus an embedded companion, carried through the
# linearised dynamics of every later step). The estimate is calibrated against reference
# solutions (actual / estimated <= 3 at the 95th percentile, <= 10 at most), not a bound.
# Each message belongs to the prediction whose header it repeats (same stamp and frame_id):
# an ExactTime synchroniser pairs them.
std_msgs/Header header
# Each point's time after header.stamp (a predicted state: one point at 0; a trajectory:
# its points' time_from_start).
builtin_interfaces/Duration[] time_from_start
# Max-norm over the pinocchio.difference coordinates of the configuration (rad or m; a
# floating base's pose included).
float64[] position_error
# Max-norm over the velocities (rad/s or m/s; a floating base's twist included).
float64[] velocity_error
