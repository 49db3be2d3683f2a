// SPDX-License-Identifier: Apache-2.0
//
// The chart -> Pinocchio map of dynamic_predictor/model/chart.py and
// RobotModel.chart_to_pin (dynamic_predictor/model/robot_model.py), for the engine's outputs
// and chart moves (engine.cpp, engine_estimate.cpp).
//
// Conventions (chart.py):
//   revolute / prismatic joints: q = q0 + x;
//   continuous joints, stored (cos, sin): angle = atan2(sin0, cos0) + x, q = (cos, sin);
//   free-flyer base, q = [p, qx, qy, qz, qw]: p = p0 + R0 x[0:3],
//     R = R0 Rx(x3) Ry(x4) Rz(x5) as a unit quaternion (Eigen's Quaternion(Matrix3) branches,
//     which pin.Quaternion uses), v_lin = Rrel^T xd[0:3], omega = Jr(x) xd[3:6],
//     a_lin = Rrel^T xdd[0:3] - omega x v_lin, alpha = Jr xdd[3:6] + Jr_dot(x, xd) xd[3:6].
// The products are written out in the order of the Python expressions; a 3x3 product there
// is numpy's (BLAS), so the results agree to rounding (test/test_fast_step.py), not bitwise.
#pragma once

#include <vector>

namespace dp_kernel {

/// Where each chart coordinate lives in Pinocchio's q (RobotModel._lin_q, ... index arrays).
struct ChartLayout {
  bool set = false;
  int nq = 0, nv = 0;
  bool floating = false;                 ///< q[0:7], v[0:6] are a free-flyer base
  std::vector<int> lin_q, lin_v;         ///< revolute / prismatic joints
  std::vector<int> cont_q, cont_v;       ///< continuous joints (cos at cont_q, sin after it)
  std::vector<int> act;                  ///< velocity index of each actuated joint
};

/// Free-flyer base: (q0[0:7], x[0:6], xd[0:6], xdd[0:6]) -> (q[0:7], v[0:6], a[0:6]).
void base_chart_to_pin(const double* q0, const double* x, const double* xd, const double* xdd,
                       double* q, double* v, double* a);

/// A first-order perturbation (dx, dxd) of the base chart state (x, xd) (6 each) expressed in
/// the chart centred on the point x itself (chart.py conventions): out_dx = (Rrel^T dx_lin,
/// Jr dx_ang), out_dxd = (Rrel^T dxd_lin, Jr dxd_ang + Jr'(x; dx_ang) xd_ang
/// - Jr'(0; Jr dx_ang) Jr xd_ang), the derivative of the chart transition map and of its
/// velocity map. Used to carry an error vector across a re-centring of the chart.
void base_perturbation_to_centre(const double* x, const double* xd, const double* dx,
                                 const double* dxd, double* out_dx, double* out_dxd);

/// A chart perturbation (dx, dxd) at the centre (x = 0) of a free-flyer base chart with
/// velocity v (6) as the difference of Pinocchio base velocities (base frame):
/// dv_lin = dxd_lin + v_lin x dx_ang, domega = dxd_ang + Jr'(0; dx_ang) omega (the chart
/// velocity of a point off the centre is not its body velocity). dv: 6 values.
void chart_error_to_pin(const double* v, const double* dx, const double* dxd, double* dv);

/// Whole chart map: q (nq), v, a (nv) from q0 (nq) and the chart state x, xd, xdd (nv).
void chart_to_pin(const ChartLayout& layout, const double* q0, const double* x,
                  const double* xd, const double* xdd, double* q, double* v, double* a);

}  // namespace dp_kernel
