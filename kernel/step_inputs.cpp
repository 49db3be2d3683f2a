// SPDX-License-Identifier: Apache-2.0
//
// Inputs of one fixed step (see step_inputs.hpp).
#include "step_inputs.hpp"

#include <cmath>
#include <cstddef>

namespace dp_kernel {

void step_rows(int nv, const std::vector<int>& act, const ModelGains& g, const CommandRow* cmd,
               const double* tau_ext, double* B, double* stiffness, double* damping) {
  // RobotModel.applied_torque_rows on the gains of the piece: B = 0, += tau_ff,
  // += kp q_des, += kd v_des, += tau_ext, += k q_rest (the command's rows expanded with
  // zeros outside the actuated joints); then k + kp, d + kd
  std::vector<double> kp(g.kp, g.kp + nv), kd(g.kd, g.kd + nv);
  for (int c = 0; c < nv; ++c) B[c] = 0.0;
  if (cmd != nullptr) {
    std::vector<double> tff(nv, 0.0), qd(nv, 0.0), vd(nv, 0.0);
    for (std::size_t j = 0; j < act.size(); ++j) {
      const int c = act[j];
      kp[c] = cmd->kp[j];
      kd[c] = cmd->kd[j];
      tff[c] = cmd->tau_ff[j];
      qd[c] = cmd->q_des[j];
      vd[c] = cmd->v_des[j];
    }
    for (int c = 0; c < nv; ++c) {
      B[c] += tff[c];
      B[c] += kp[c] * qd[c];
      B[c] += kd[c] * vd[c];
    }
  }
  for (int c = 0; c < nv; ++c) {
    if (tau_ext != nullptr) B[c] += tau_ext[c];
    B[c] += g.stiffness[c] * g.rest_position[c];
    stiffness[c] = g.stiffness[c] + kp[c];
    damping[c] = g.damping[c] + kd[c];
  }
}

void end_torque(const ChartLayout& layout, const ModelGains& g, const CommandRow* cmd,
                const double* tau_ext, const double* q, const double* v, double* tau) {
  const int nv = layout.nv;
  // RobotModel._joint_angles: the coordinate of each joint (0 on the base rows)
  std::vector<double> th(nv, 0.0);
  for (std::size_t j = 0; j < layout.lin_q.size(); ++j) th[layout.lin_v[j]] = q[layout.lin_q[j]];
  for (std::size_t j = 0; j < layout.cont_q.size(); ++j) {
    const int c = layout.cont_q[j];
    th[layout.cont_v[j]] = std::atan2(q[c + 1], q[c]);
  }
  for (int c = 0; c < nv; ++c) tau[c] = 0.0;
  if (cmd != nullptr) {
    // CommandSchedule.torque: tau_ff + kp (q_des - q) + kd (v_des - v)
    for (std::size_t j = 0; j < layout.act.size(); ++j) {
      const int c = layout.act[j];
      tau[c] = cmd->tau_ff[j] + cmd->kp[j] * (cmd->q_des[j] - th[c]) +
               cmd->kd[j] * (cmd->v_des[j] - v[c]);
    }
  } else {
    // RobotModel.actuator_torque without set-points: -kd v if any kd, -kp theta if any kp
    bool any_kd = false, any_kp = false;
    for (int c = 0; c < nv; ++c) {
      any_kd = any_kd || g.kd[c] != 0.0;
      any_kp = any_kp || g.kp[c] != 0.0;
    }
    if (any_kd)
      for (int c = 0; c < nv; ++c) tau[c] -= g.kd[c] * v[c];
    if (any_kp)
      for (int c = 0; c < nv; ++c) tau[c] -= g.kp[c] * th[c];
  }
  if (tau_ext != nullptr)
    for (int c = 0; c < nv; ++c) tau[c] += tau_ext[c];
}

}  // namespace dp_kernel
