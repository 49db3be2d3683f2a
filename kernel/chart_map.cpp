// SPDX-License-Identifier: Apache-2.0
//
// Chart -> Pinocchio map (see chart_map.hpp; Python: dynamic_predictor/model/chart.py).
#include "chart_map.hpp"

#include <cmath>
#include <cstddef>

namespace dp_kernel {

namespace {

// y = A x (A row-major 3x3), summed in index order
void matvec3(const double* A, const double* x, double* y) {
  for (int i = 0; i < 3; ++i) y[i] = A[3 * i] * x[0] + A[3 * i + 1] * x[1] + A[3 * i + 2] * x[2];
}

// y = A^T x
void matvec3_t(const double* A, const double* x, double* y) {
  for (int i = 0; i < 3; ++i) y[i] = A[i] * x[0] + A[3 + i] * x[1] + A[6 + i] * x[2];
}

// chart.se3_from_freeflyer: rotation of the normalised quaternion q[3:7] = (x, y, z, w)
void rotation_of_quaternion(const double* q, double* R) {
  double x = q[3], y = q[4], z = q[5], w = q[6];
  const double n = std::sqrt(x * x + y * y + z * z + w * w);
  x /= n;
  y /= n;
  z /= n;
  w /= n;
  R[0] = 1.0 - 2.0 * (y * y + z * z);
  R[1] = 2.0 * (x * y - z * w);
  R[2] = 2.0 * (x * z + y * w);
  R[3] = 2.0 * (x * y + z * w);
  R[4] = 1.0 - 2.0 * (x * x + z * z);
  R[5] = 2.0 * (y * z - x * w);
  R[6] = 2.0 * (x * z - y * w);
  R[7] = 2.0 * (y * z + x * w);
  R[8] = 1.0 - 2.0 * (x * x + y * y);
}

// Unit quaternion (x, y, z, w) of a rotation matrix: the branches of Eigen's
// Quaternion(Matrix3) (chart.freeflyer_from_se3 via pin.Quaternion), then normalised.
void quaternion_of_rotation(const double* R, double* out) {
  auto m = [R](int i, int j) { return R[3 * i + j]; };
  double qv[4];  // x, y, z, w
  double t = m(0, 0) + m(1, 1) + m(2, 2);
  if (t > 0.0) {
    t = std::sqrt(t + 1.0);
    qv[3] = 0.5 * t;
    t = 0.5 / t;
    qv[0] = (m(2, 1) - m(1, 2)) * t;
    qv[1] = (m(0, 2) - m(2, 0)) * t;
    qv[2] = (m(1, 0) - m(0, 1)) * t;
  } else {
    int i = 0;
    if (m(1, 1) > m(0, 0)) i = 1;
    if (m(2, 2) > m(i, i)) i = 2;
    const int j = (i + 1) % 3, k = (j + 1) % 3;
    t = std::sqrt(m(i, i) - m(j, j) - m(k, k) + 1.0);
    qv[i] = 0.5 * t;
    t = 0.5 / t;
    qv[3] = (m(k, j) - m(j, k)) * t;
    qv[j] = (m(j, i) + m(i, j)) * t;
    qv[k] = (m(k, i) + m(i, k)) * t;
  }
  const double n2 = (qv[0] * qv[0] + qv[2] * qv[2]) + (qv[1] * qv[1] + qv[3] * qv[3]);
  const double n = std::sqrt(n2);
  for (int c = 0; c < 4; ++c) out[c] = qv[c] / n;
}

}  // namespace

void base_chart_to_pin(const double* q0, const double* x, const double* xd, const double* xdd,
                       double* q, double* v, double* a) {
  double R0[9];
  rotation_of_quaternion(q0, R0);
  // chart.euler_xyz: Rrel = Rx(x3) Ry(x4) Rz(x5)
  const double ca = std::cos(x[3]), sa = std::sin(x[3]), cb = std::cos(x[4]),
               sb = std::sin(x[4]), cc = std::cos(x[5]), sc = std::sin(x[5]);
  const double Rrel[9] = {cb * cc, -cb * sc, sb,
                          ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb,
                          sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb};
  double R[9];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c)
      R[3 * r + c] = R0[3 * r] * Rrel[c] + R0[3 * r + 1] * Rrel[3 + c] + R0[3 * r + 2] * Rrel[6 + c];
  double dp[3];
  matvec3(R0, x, dp);
  for (int i = 0; i < 3; ++i) q[i] = q0[i] + dp[i];
  quaternion_of_rotation(R, q + 3);
  // chart.angular_jacobian and angular_jacobian_dot
  const double Jr[9] = {cb * cc, sc, 0.0, -cb * sc, cc, 0.0, sb, 0.0, 1.0};
  const double bd = xd[4], cd = xd[5];
  const double Jd[9] = {-sb * bd * cc - cb * sc * cd, cc * cd, 0.0,
                        sb * bd * sc - cb * cc * cd, -sc * cd, 0.0,
                        cb * bd, 0.0, 0.0};
  double vlin[3], omega[3];
  matvec3_t(Rrel, xd, vlin);
  matvec3(Jr, xd + 3, omega);
  for (int i = 0; i < 3; ++i) {
    v[i] = vlin[i];
    v[3 + i] = omega[i];
  }
  double al[3], j1[3], j2[3];
  matvec3_t(Rrel, xdd, al);
  const double cr[3] = {omega[1] * vlin[2] - omega[2] * vlin[1],
                        omega[2] * vlin[0] - omega[0] * vlin[2],
                        omega[0] * vlin[1] - omega[1] * vlin[0]};
  matvec3(Jr, xdd + 3, j1);
  matvec3(Jd, xd + 3, j2);
  for (int i = 0; i < 3; ++i) {
    a[i] = al[i] - cr[i];
    a[3 + i] = j1[i] + j2[i];
  }
}

void base_perturbation_to_centre(const double* x, const double* xd, const double* dx,
                                 const double* dxd, double* out_dx, double* out_dxd) {
  // chart transition x -> x' of the chart centred on x: x'_lin = Rrel^T (x_lin - x_end_lin)
  // (linear), Rxyz(x'_ang) = Rrel^T Rxyz(x_ang); velocities x'_dot = Jr(x')^{-1} Jr(x) x_dot
  const double ca = std::cos(x[3]), sa = std::sin(x[3]), cb = std::cos(x[4]),
               sb = std::sin(x[4]), cc = std::cos(x[5]), sc = std::sin(x[5]);
  const double Rrel[9] = {cb * cc, -cb * sc, sb,
                          ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb,
                          sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb};
  const double Jr[9] = {cb * cc, sc, 0.0, -cb * sc, cc, 0.0, sb, 0.0, 1.0};
  // Jr'(x; dx_ang): chart.angular_jacobian_dot with the perturbation as the rates
  const double bd = dx[4], cd = dx[5];
  const double Jd[9] = {-sb * bd * cc - cb * sc * cd, cc * cd, 0.0,
                        sb * bd * sc - cb * cc * cd, -sc * cd, 0.0,
                        cb * bd, 0.0, 0.0};
  double dth[3], om[3], t1[3], t2[3];
  matvec3_t(Rrel, dx, out_dx);
  matvec3(Jr, dx + 3, dth);
  for (int i = 0; i < 3; ++i) out_dx[3 + i] = dth[i];
  matvec3_t(Rrel, dxd, out_dxd);
  matvec3(Jr, xd + 3, om);
  matvec3(Jr, dxd + 3, t1);
  matvec3(Jd, xd + 3, t2);
  // - Jr'(0; dth) omega, with Jr'(0; r) = [[0, r2, 0], [-r2, 0, 0], [r1, 0, 0]]
  const double t3[3] = {dth[2] * om[1], -dth[2] * om[0], dth[1] * om[0]};
  for (int i = 0; i < 3; ++i) out_dxd[3 + i] = t1[i] + t2[i] - t3[i];
}

void chart_error_to_pin(const double* v, const double* dx, const double* dxd, double* dv) {
  const double* th = dx + 3;
  dv[0] = dxd[0] + v[1] * th[2] - v[2] * th[1];
  dv[1] = dxd[1] + v[2] * th[0] - v[0] * th[2];
  dv[2] = dxd[2] + v[0] * th[1] - v[1] * th[0];
  // Jr'(0; th) omega = (th2 w1, -th2 w0, th1 w0)
  dv[3] = dxd[3] + th[2] * v[4];
  dv[4] = dxd[4] - th[2] * v[3];
  dv[5] = dxd[5] + th[1] * v[3];
}

void chart_to_pin(const ChartLayout& layout, const double* q0, const double* x,
                  const double* xd, const double* xdd, double* q, double* v, double* a) {
  for (int i = 0; i < layout.nq; ++i) q[i] = q0[i];
  for (int i = 0; i < layout.nv; ++i) {
    v[i] = xd[i];
    a[i] = xdd[i];
  }
  for (std::size_t j = 0; j < layout.lin_q.size(); ++j)
    q[layout.lin_q[j]] = q0[layout.lin_q[j]] + x[layout.lin_v[j]];
  for (std::size_t j = 0; j < layout.cont_q.size(); ++j) {
    const int c = layout.cont_q[j];
    const double th = std::atan2(q0[c + 1], q0[c]) + x[layout.cont_v[j]];
    q[c] = std::cos(th);
    q[c + 1] = std::sin(th);
  }
  if (layout.floating) base_chart_to_pin(q0, x, xd, xdd, q, v, a);
}

}  // namespace dp_kernel
