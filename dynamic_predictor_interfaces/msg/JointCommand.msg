# Per-joint low-level command as legged-robot controllers send it (e.g. at 500 Hz - 1 kHz).
# The actuator model applied by dynamic_predictor is, for each joint i,
#   tau_i = effort_ff_i + kp_i * (position_i - q_i) + kd_i * (velocity_i - v_i)
# All arrays are either empty (field not used: 0 for effort_ff, kp, kd; no position/velocity
# target) or have the length of `name`. Units: rad or m, rad/s or m/s, N*m or N, N*m/rad, N*m*s/rad.
std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] kp
float64[] kd
float64[] effort_ff
