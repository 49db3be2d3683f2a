// SPDX-License-Identifier: Apache-2.0
//
// Truncated power-series primitives of the Taylor-mode RNEA and its contact law. A scalar
// series is L doubles (orders 0..L-1); a 3-vector series is three consecutive scalar series
// (component-major). Internal to the kernel's sources (taylor_rnea.cpp, contact.cpp).
#pragma once

#include <array>
#include <cmath>
#include <cstring>

#include "taylor_rnea.hpp"

namespace dp_kernel {
namespace series {

// ---------------------------------------------------------------------------------------
// Series primitives. A scalar series is L doubles (orders 0..L-1); a 3-vector series is
// three consecutive scalar series (component-major). All products are truncated Cauchy
// products (Griewank & Walther 2008, Table 13.1).
// ---------------------------------------------------------------------------------------

// Fixed-length kernels: LT > 0 is the compile-time length (loops unrolled completely),
// LT = 0 the runtime length Lrt. One build serves every order: DP_DISPATCH picks LT = Lrt
// for Lrt <= 16 and the runtime loop beyond.
template <int LT>
inline void conv_add_t(int Lrt, double* __restrict out, const double* __restrict a,
                       const double* __restrict b, double sign) {
  const int L = LT > 0 ? LT : Lrt;
  for (int k = 0; k < L; ++k) {
    double acc = 0.0;
    for (int i = 0; i <= k; ++i) acc += a[i] * b[k - i];
    out[k] += sign * acc;
  }
}

// out += sign * s * w for a scalar series s and a 3-vector series w: the three component
// reductions run interleaved (independent dependency chains).
template <int LT>
inline void svec_add_t(int Lrt, double* __restrict out, const double* __restrict s,
                       const double* __restrict w, double sign) {
  const int L = LT > 0 ? LT : Lrt;
  const double* w0 = w;
  const double* w1 = w + L;
  const double* w2 = w + 2 * L;
  for (int k = 0; k < L; ++k) {
    double a0 = 0.0, a1 = 0.0, a2 = 0.0;
    for (int i = 0; i <= k; ++i) {
      const double si = s[i];
      a0 += si * w0[k - i];
      a1 += si * w1[k - i];
      a2 += si * w2[k - i];
    }
    out[k] += sign * a0;
    out[L + k] += sign * a1;
    out[2 * L + k] += sign * a2;
  }
}

// out += sign * (a x b) for 3-vector series, the three components interleaved.
template <int LT>
inline void cross_add_t(int Lrt, double* __restrict out, const double* __restrict a,
                        const double* __restrict b, double sign) {
  const int L = LT > 0 ? LT : Lrt;
  const double* a0 = a;
  const double* a1 = a + L;
  const double* a2 = a + 2 * L;
  const double* b0 = b;
  const double* b1 = b + L;
  const double* b2 = b + 2 * L;
  for (int k = 0; k < L; ++k) {
    double c0 = 0.0, c1 = 0.0, c2 = 0.0;
    for (int i = 0; i <= k; ++i) {
      const int j = k - i;
      c0 += a1[i] * b2[j] - a2[i] * b1[j];
      c1 += a2[i] * b0[j] - a0[i] * b2[j];
      c2 += a0[i] * b1[j] - a1[i] * b0[j];
    }
    out[k] += sign * c0;
    out[L + k] += sign * c1;
    out[2 * L + k] += sign * c2;
  }
}

constexpr int kMaxUnrolled = 16;

#define DP_DISPATCH(FN, L, ...)                      \
  switch (L) {                                       \
    case 1: FN<1>(L, __VA_ARGS__); break;            \
    case 2: FN<2>(L, __VA_ARGS__); break;            \
    case 3: FN<3>(L, __VA_ARGS__); break;            \
    case 4: FN<4>(L, __VA_ARGS__); break;            \
    case 5: FN<5>(L, __VA_ARGS__); break;            \
    case 6: FN<6>(L, __VA_ARGS__); break;            \
    case 7: FN<7>(L, __VA_ARGS__); break;            \
    case 8: FN<8>(L, __VA_ARGS__); break;            \
    case 9: FN<9>(L, __VA_ARGS__); break;            \
    case 10: FN<10>(L, __VA_ARGS__); break;          \
    case 11: FN<11>(L, __VA_ARGS__); break;          \
    case 12: FN<12>(L, __VA_ARGS__); break;          \
    case 13: FN<13>(L, __VA_ARGS__); break;          \
    case 14: FN<14>(L, __VA_ARGS__); break;          \
    case 15: FN<15>(L, __VA_ARGS__); break;          \
    case kMaxUnrolled: FN<kMaxUnrolled>(L, __VA_ARGS__); break; \
    default: FN<0>(L, __VA_ARGS__);                  \
  }

// Truncated Cauchy product out += sign * a * b (Griewank & Walther 2008, Table 13.1).
inline void conv_add(double* out, const double* a, const double* b, int L, double sign) {
  DP_DISPATCH(conv_add_t, L, out, a, b, sign)
}

inline void zero3(double* x, int L) { std::memset(x, 0, sizeof(double) * 3 * L); }

inline void copy3(double* dst, const double* src, int L) {
  std::memcpy(dst, src, sizeof(double) * 3 * L);
}

// out = R^T x (R row-major constant)
inline void rt_mul(double* out, const double* R, const double* x, int L) {
  for (int r = 0; r < 3; ++r) {
    double* o = out + r * L;
    const double a = R[0 * 3 + r], b = R[1 * 3 + r], c = R[2 * 3 + r];
    for (int k = 0; k < L; ++k) o[k] = a * x[k] + b * x[L + k] + c * x[2 * L + k];
  }
}

// out += R x
inline void r_mul_add(double* out, const double* R, const double* x, int L) {
  for (int r = 0; r < 3; ++r) {
    double* o = out + r * L;
    const double a = R[r * 3 + 0], b = R[r * 3 + 1], c = R[r * 3 + 2];
    for (int k = 0; k < L; ++k) o[k] += a * x[k] + b * x[L + k] + c * x[2 * L + k];
  }
}

// out += sign * (p x X) with p a constant vector
inline void ccross_add(double* out, const double* p, const double* x, int L, double sign) {
  const double* x0 = x;
  const double* x1 = x + L;
  const double* x2 = x + 2 * L;
  for (int k = 0; k < L; ++k) {
    out[k] += sign * (p[1] * x2[k] - p[2] * x1[k]);
    out[L + k] += sign * (p[2] * x0[k] - p[0] * x2[k]);
    out[2 * L + k] += sign * (p[0] * x1[k] - p[1] * x0[k]);
  }
}

// out += sign * (x X p) with p a constant vector
inline void crossc_add(double* out, const double* x, const double* p, int L, double sign) {
  ccross_add(out, p, x, L, -sign);
}

// out += sign * (a X b), both series
inline void cross_add(double* out, const double* a, const double* b, int L, double sign) {
  DP_DISPATCH(cross_add_t, L, out, a, b, sign)
}

// out += sign * s * w (scalar series times 3-vector series). `skip` names a component of w
// known to be exactly zero (kept for the callers' documentation; the fused loop computes all
// three components, which costs nothing extra and adds exact zeros).
inline void svec_add(double* out, const double* s, const double* w, int L, double sign,
                     int /*skip*/) {
  DP_DISPATCH(svec_add_t, L, out, s, w, sign)
}

// out += sign * u * s (constant vector times scalar series)
inline void usc_add(double* out, const double* u, const double* s, int L, double sign) {
  for (int r = 0; r < 3; ++r) {
    const double ur = sign * u[r];
    if (ur == 0.0) continue;
    for (int k = 0; k < L; ++k) out[r * L + k] += ur * s[k];
  }
}

// out = I x (I row-major constant 3x3), i.e. overwrite
inline void i_mul(double* out, const double* I, const double* x, int L) {
  for (int r = 0; r < 3; ++r) {
    double* o = out + r * L;
    const double a = I[r * 3 + 0], b = I[r * 3 + 1], c = I[r * 3 + 2];
    for (int k = 0; k < L; ++k) o[k] = a * x[k] + b * x[L + k] + c * x[2 * L + k];
  }
}

// u . x (constant u) -> scalar series
inline void udot(double* out, const double* u, const double* x, int L) {
  for (int k = 0; k < L; ++k) out[k] = u[0] * x[k] + u[1] * x[L + k] + u[2] * x[2 * L + k];
}

// Rotation about axis u by the series angle theta(t), applied to y, in the general form
//   out += a0 * (u.y) u + sA * A (*) perp + sB * B (*) (u x y),    perp = y - (u.y) u,
// where (A, B) are (cos, sin) series or (sin, cos) series. The four uses are
//   Rot^T y      : a0 = 1, A = c, sA = +1, B = s, sB = -1
//   Rot y        : a0 = 1, A = c, sA = +1, B = s, sB = +1
//   dRot^T/dth y : a0 = 0, A = s, sA = -1, B = c, sB = -1
//   dRot/dth y   : a0 = 0, A = s, sA = -1, B = c, sB = +1
// (Rodrigues: Rot y = (u.y)u + cos(th) perp + sin(th) u x y). `aligned` is the index of the
// coordinate axis u is aligned with (-1 if none): perp and u x y vanish in that component.
// Fast path of rot_gen for u = sigma e_ax: with (i, j) the other two axes in cyclic order,
// perp = (y_i, y_j), u x y = (-sigma y_j, sigma y_i), (u.y) u = y_ax e_ax.
template <int LT>
inline void rot_axis_t(int Lrt, double* __restrict out, const double* __restrict y, int ax,
                       double sigma, double a0, const double* __restrict A, double sA,
                       const double* __restrict B, double sB) {
  const int L = LT > 0 ? LT : Lrt;
  const int i = (ax + 1) % 3, j = (ax + 2) % 3;
  const double* yi = y + i * L;
  const double* yj = y + j * L;
  const double* ya = y + ax * L;
  double* oi = out + i * L;
  double* oj = out + j * L;
  double* oa = out + ax * L;
  const double sb = sB * sigma;
  for (int k = 0; k < L; ++k) {
    double ci = 0.0, cj = 0.0;
    for (int m = 0; m <= k; ++m) {
      const double am = sA * A[m], bm = sb * B[m];
      ci += am * yi[k - m] - bm * yj[k - m];
      cj += am * yj[k - m] + bm * yi[k - m];
    }
    oi[k] += ci;
    oj[k] += cj;
    oa[k] += a0 * ya[k];
  }
}

inline void rot_gen(double* out, const double* y, const double* u, int aligned, double a0,
                    const double* A, double sA, const double* B, double sB, int L,
                    RotScratch& sc) {
  if (aligned >= 0) {
    const double sigma = u[aligned] > 0.0 ? 1.0 : -1.0;
    DP_DISPATCH(rot_axis_t, L, out, y, aligned, sigma, a0, A, sA, B, sB)
    return;
  }
  double* w = sc.w.data();
  double* perp = sc.perp.data();
  double* cr = sc.cr.data();
  udot(w, u, y, L);
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < L; ++k) perp[r * L + k] = y[r * L + k] - w[k] * u[r];
  zero3(cr, L);
  ccross_add(cr, u, y, L, 1.0);
  if (a0 != 0.0) usc_add(out, u, w, L, a0);
  svec_add(out, A, perp, L, sA, aligned);
  svec_add(out, B, cr, L, sB, aligned);
}

inline int aligned_axis(const std::array<double, 3>& u) {
  for (int a = 0; a < 3; ++a) {
    const int b = (a + 1) % 3, c = (a + 2) % 3;
    if (u[b] == 0.0 && u[c] == 0.0 && std::fabs(u[a]) == 1.0) return a;
  }
  return -1;
}

// y = placement^{-1} acting on a parent motion series: angular o, linear v, and their
// accelerations a (angular) and ac (linear, gravity included at the root). tmp: 3 L scratch.
inline void to_body(const double* R, const double* p, const double* oP, const double* vP,
                    const double* aP, const double* acP, double* yo, double* yv, double* ya,
                    double* yac, double* tmp, int L) {
  rt_mul(yo, R, oP, L);
  copy3(tmp, vP, L);
  ccross_add(tmp, p, oP, L, -1.0);
  rt_mul(yv, R, tmp, L);
  rt_mul(ya, R, aP, L);
  copy3(tmp, acP, L);
  ccross_add(tmp, p, aP, L, -1.0);
  rt_mul(yac, R, tmp, L);
}

// ---------------------------------------------------------------------------------------
// Scalar series functions for the contact law (Griewank & Walther 2008, Table 13.2).
// ---------------------------------------------------------------------------------------

// out = a * b (truncated product, overwrite); out must not alias a or b
inline void conv_set(double* out, const double* a, const double* b, int L) {
  std::memset(out, 0, sizeof(double) * L);
  conv_add(out, a, b, L, 1.0);
}

// q = a / b:  q_k = (a_k - sum_{j=1..k} b_j q_{k-j}) / b_0
inline void series_div(double* q, const double* a, const double* b, int L) {
  const double inv0 = 1.0 / b[0];
  for (int k = 0; k < L; ++k) {
    double acc = a[k];
    for (int j = 1; j <= k; ++j) acc -= b[j] * q[k - j];
    q[k] = acc * inv0;
  }
}

// y = sqrt(a), a_0 > 0:  y_k = (a_k - sum_{j=1..k-1} y_j y_{k-j}) / (2 y_0)
inline void series_sqrt(double* y, const double* a, int L) {
  y[0] = std::sqrt(a[0]);
  const double inv = 0.5 / y[0];
  for (int k = 1; k < L; ++k) {
    double acc = a[k];
    for (int j = 1; j < k; ++j) acc -= y[j] * y[k - j];
    y[k] = acc * inv;
  }
}

// y = exp(sigma * a) given y_0 = exp(sigma * a_0):  k y_k = sigma sum_{j=1..k} j a_j y_{k-j}
inline void series_exp(double* y, const double* a, double sigma, double y0, int L) {
  y[0] = y0;
  for (int k = 1; k < L; ++k) {
    double acc = 0.0;
    for (int j = 1; j <= k; ++j) acc += j * a[j] * y[k - j];
    y[k] = sigma * acc / k;
  }
}

// out[r] += sum_c M[r][c] * w[c]: 3x3 matrix series (row-major, 9 blocks of L) times a
// 3-vector series
inline void mat_vec_add(double* out, const double* M, const double* w, int L) {
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) conv_add(out + r * L, M + (r * 3 + c) * L, w + c * L, L, 1.0);
}

// out[c] += sum_r M[r][c] * w[r]  (transpose)
inline void matT_vec_add(double* out, const double* M, const double* w, int L) {
  for (int c = 0; c < 3; ++c)
    for (int r = 0; r < 3; ++r) conv_add(out + c * L, M + (r * 3 + c) * L, w + r * L, L, 1.0);
}

// out = n . x for a constant vector n (scalar series)
inline void ndot(double* out, const double* n, const double* x, int L) { udot(out, n, x, L); }

// Scratch slots of the contact computation (indices into TaylorRnea::cs_L_ / cs_3L_).
enum ContactScalarSlot : int {
  kSx = 0, kSz, kSden, kSnum, kSsp, kSomw, kSdd, kSslip, kSinv, kSq2, kSt1, kSt2, kSdfn,
  kSdg, kSnd, kContactScalarScratch
};
enum ContactVectorSlot : int {
  kVwb = 0, kVdp, kVdpd, kVdf, kVdfb, kVaxis, kVrel, kVdvt, kVM, kVM2, kVM3,
  kContactVectorScratch
};

}  // namespace series
}  // namespace dp_kernel
