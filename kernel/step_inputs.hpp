// SPDX-License-Identifier: Apache-2.0
//
// The inputs of one fixed step of Predictor.predict_step (HopStepper.run_step), for
// piecewise-constant schedules: the constant applied torque B and the feedback terms of the
// input pieces at the step's mid-time (Python: _StepInputs.constant_rows and
// RobotModel.applied_torque_rows), and the torque the model applies at the step's end
// (_StepInputs.applied_torque, RobotModel.actuator_torque, CommandSchedule.torque).
// Element by element the same operations in the same order as those numpy expressions, so
// the same numbers bitwise (the file is compiled with -ffp-contract=off: no fused
// multiply-adds).
#pragma once

#include <vector>

#include "chart_map.hpp"

namespace dp_kernel {

/// One sample of a CommandSchedule over the actuated joints (na values each).
struct CommandRow {
  const double* q_des = nullptr;
  const double* v_des = nullptr;
  const double* tau_ff = nullptr;
  const double* kp = nullptr;
  const double* kd = nullptr;
};

/// The model's gains and spring parameters (nv each), as read at every prediction.
struct ModelGains {
  const double* kp = nullptr;
  const double* kd = nullptr;
  const double* stiffness = nullptr;
  const double* damping = nullptr;
  const double* rest_position = nullptr;
};

/// B, stiffness and damping (nv each) of a step with the command sample `cmd` (nullptr: no
/// command) and the torque sample `tau_ext` (nullptr: none); `act` = the actuated joints'
/// velocity indices (ChartLayout::act).
void step_rows(int nv, const std::vector<int>& act, const ModelGains& g, const CommandRow* cmd,
               const double* tau_ext, double* B, double* stiffness, double* damping);

/// Torque (nv) applied at the step's end state (q, v): the command sample `cmd` in effect
/// then (else the model's own PD about zero, RobotModel.actuator_torque) plus `tau_ext`.
void end_torque(const ChartLayout& layout, const ModelGains& g, const CommandRow* cmd,
                const double* tau_ext, const double* q, const double* v, double* tau);

}  // namespace dp_kernel
