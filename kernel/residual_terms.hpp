// SPDX-License-Identifier: Apache-2.0
//
// The state-linear and applied-torque terms of the robot residual, shared by the Python
// bindings (bindings.cpp) and the engine (engine.cpp):
//
//   E[k] = RNEA[k] + stiffness * (theta0 * [k == 0] + X[k]) + damping * V[k] - B[k]
//
// (stiffness = k + kp, damping = d + kd per chart coordinate; B collects every
// state-independent applied torque coefficient: feed-forward, gains times set-points, spring
// rest torques, external torques), and the matching diagonals of the leading partials
// dE/dx[0] += stiffness, dE/dv[0] += damping.
#pragma once

namespace dp_kernel {

/// Add the linear terms to the residual series E[L * nv] (row-major by order).
///
/// x[nx * nv], v[nvc * nv], b[nb * nv]: coefficient rows (missing rows are zero).
inline void add_linear_terms(int L, int nv, int nx, int nvc, int nb, const double* th0,
                             const double* x, const double* v, const double* ks,
                             const double* ds, const double* b, double* E) {
  for (int k = 0; k < L; ++k) {
    double* e = E + k * nv;
    for (int i = 0; i < nv; ++i) {
      double q = (k < nx) ? x[k * nv + i] : 0.0;
      if (k == 0) q += th0[i];
      double val = ks[i] * q;
      if (k < nvc) val += ds[i] * v[k * nv + i];
      if (k < nb) val -= b[k * nv + i];
      e[i] += val;
    }
  }
}

/// Add the linear terms' partials to the leading (t = 0) blocks dq[nv * nv], dv[nv * nv].
inline void add_linear_partials(int nv, const double* ks, const double* ds, double* dq,
                                double* dv) {
  for (int i = 0; i < nv; ++i) {
    dq[i * nv + i] += ks[i];
    dv[i * nv + i] += ds[i];
  }
}

}  // namespace dp_kernel
