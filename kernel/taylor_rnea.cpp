// SPDX-License-Identifier: Apache-2.0
//
// Implementation of the Taylor-mode RNEA (see taylor_rnea.hpp for conventions).
#include "taylor_rnea.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <utility>

namespace dp_kernel {

namespace {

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

int aligned_axis(const std::array<double, 3>& u) {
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

}  // namespace

// ---------------------------------------------------------------------------------------

TaylorRnea::TaylorRnea(std::vector<Body> bodies, std::array<double, 3> gravity)
    : bodies_(std::move(bodies)), gravity_(gravity) {
  const int nb = nbodies();
  int maxv = -1;
  for (int b = 0; b < nb; ++b) {
    if (bodies_[b].parent >= b) throw std::invalid_argument("bodies must be parent-first");
    if (bodies_[b].vidx > maxv) maxv = bodies_[b].vidx;
  }
  nv_ = maxv + 1;
  if (nv_ != nb) throw std::invalid_argument("each body must own exactly one chart coordinate");
  subtree_.assign(nb, {});
  ancestors_.assign(nb, {});
  for (int b = 0; b < nb; ++b) {
    for (int a = bodies_[b].parent; a >= 0; a = bodies_[a].parent) {
      ancestors_[b].push_back(a);
      subtree_[a].push_back(b);
    }
  }
  // subtree: root first, then the descendants, already in increasing (parent-first) order
  for (int b = 0; b < nb; ++b) subtree_[b].insert(subtree_[b].begin(), b);
  // A prismatic joint all of whose ancestors are prismatic translates its subtree rigidly in
  // the world: with uniform gravity the dynamics are invariant, its x-tangent is zero.
  skip_x_.assign(nb, 0);
  for (int b = 0; b < nb; ++b) {
    bool all_prismatic = bodies_[b].type == kPrismatic;
    for (int a : ancestors_[b]) all_prismatic = all_prismatic && bodies_[a].type == kPrismatic;
    skip_x_[b] = all_prismatic ? 1 : 0;
  }
}

void TaylorRnea::set_placement(int b, const double* R, const double* p) {
  if (b < 0 || b >= nbodies()) throw std::out_of_range("body index");
  for (int i = 0; i < 9; ++i) bodies_[b].Rp[i] = R[i];
  for (int i = 0; i < 3; ++i) bodies_[b].pp[i] = p[i];
}

void TaylorRnea::set_freeflyer(const double* R, const double* p) {
  ff_ = true;
  for (int i = 0; i < 9; ++i) ffR_[i] = R[i];
  for (int i = 0; i < 3; ++i) ffp_[i] = p[i];
}

void TaylorRnea::centre_chart(const double* q0, double* theta0) {
  const int nb = nbodies();
  for (int b = 0; b < nb; ++b) {
    const Body& B = bodies_[b];
    double th = 0.0;
    if (B.qkind == kQScalar) th = q0[B.qidx];
    if (B.qkind == kQContinuous) th = std::atan2(q0[B.qidx + 1], q0[B.qidx]);
    theta0[B.vidx] = th;
  }
  if (!ff_) return;
  // rotation of the unit quaternion (x, y, z, w) = q0[3:7]
  double x = q0[3], y = q0[4], z = q0[5], w = q0[6];
  const double nrm = std::sqrt(x * x + y * y + z * z + w * w);
  x /= nrm;
  y /= nrm;
  z /= nrm;
  w /= nrm;
  const double Rq[9] = {1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)};
  double R[9], p[3];
  for (int r = 0; r < 3; ++r) {
    p[r] = ffp_[r];
    for (int c = 0; c < 3; ++c) {
      double acc = 0.0;
      for (int m = 0; m < 3; ++m) acc += ffR_[r * 3 + m] * Rq[m * 3 + c];
      R[r * 3 + c] = acc;
      p[r] += ffR_[r * 3 + c] * q0[c];
    }
  }
  set_placement(0, R, p);
}

void TaylorRnea::resize(int L) {
  if (L == L_) return;
  L_ = L;
  const std::size_t nb = bodies_.size();
  for (auto* v : {&th_, &thd_, &thdd_, &s_, &c_}) v->assign(nb * L, 0.0);
  for (auto* v : {&om_, &vl_, &al_, &acl_, &fh_, &nh_, &f_, &n_, &dom_, &dvl_, &dal_, &dacl_,
                  &df_, &dn_})
    v->assign(nb * 3 * L, 0.0);
  Scratch& w = ws_;
  for (auto* v : {&w.zero, &w.grav, &w.yo, &w.yv, &w.ya, &w.yac, &w.tmp, &w.t2, &w.dyo, &w.dyv,
                  &w.dya, &w.dyac, &w.dfh, &w.dnh, &w.z, &w.zn, &w.F, &w.rot.perp, &w.rot.cr})
    v->assign(3 * L, 0.0);
  w.unit.assign(L, 0.0);
  w.unit[0] = 1.0;
  w.tau.assign(L, 0.0);
  w.rot.w.assign(L, 0.0);
  for (int r = 0; r < 3; ++r) w.grav[r * L] = -gravity_[r];
  const std::size_t nc = contacts_.size();
  if (nc > 0) {
    Rw_.assign(nb * 9 * L, 0.0);
    pw_.assign(nb * 3 * L, 0.0);
    for (auto* v : {&cp_, &cpd_, &cf_, &cvt_}) v->assign(nc * 3 * L, 0.0);
    for (auto* v : {&cw_, &cg_, &cA_, &ccw_, &ciw_, &cg3_}) v->assign(nc * L, 0.0);
    cs_L_.assign(static_cast<std::size_t>(kContactScalarScratch) * L, 0.0);
    cs_3L_.assign(static_cast<std::size_t>(kContactVectorScratch) * 3 * L, 0.0);
  }
}

void TaylorRnea::load_joint_series(const double* theta0, const double* X, int nx,
                                   const double* V, int nvc) {
  const int L = L_;
  const int nb = nbodies();
  for (int b = 0; b < nb; ++b) {
    const int i = bodies_[b].vidx;
    double* th = &th_[b * L];
    double* thd = &thd_[b * L];
    double* thdd = &thdd_[b * L];
    for (int k = 0; k < L; ++k) {
      th[k] = (k < nx) ? X[k * nv_ + i] : 0.0;
      thd[k] = (k < nvc) ? V[k * nv_ + i] : 0.0;
      thdd[k] = (k + 1 < nvc) ? (k + 1) * V[(k + 1) * nv_ + i] : 0.0;
    }
    th[0] += theta0[i];
    if (bodies_[b].type == kRevolute) {
      // sin/cos recurrences: s' = c th', c' = -s th'  =>  k s_k = sum_j j th_j c_{k-j}
      double* s = &s_[b * L];
      double* c = &c_[b * L];
      s[0] = std::sin(th[0]);
      c[0] = std::cos(th[0]);
      for (int k = 1; k < L; ++k) {
        double as = 0.0, ac = 0.0;
        for (int j = 1; j <= k; ++j) {
          as += j * th[j] * c[k - j];
          ac += j * th[j] * s[k - j];
        }
        s[k] = as / k;
        c[k] = -ac / k;
      }
    }
  }
}

void TaylorRnea::forward_pass() {
  const int L = L_;
  const int nb = nbodies();
  const std::vector<double>& zero = ws_.zero;
  const std::vector<double>& grav = ws_.grav;
  std::vector<double>&yo = ws_.yo, &yv = ws_.yv, &ya = ws_.ya, &yac = ws_.yac, &tmp = ws_.tmp;
  RotScratch& sc = ws_.rot;

  for (int b = 0; b < nb; ++b) {
    const Body& B = bodies_[b];
    const int P = B.parent;
    const double* oP = P < 0 ? zero.data() : &om_[P * 3 * L];
    const double* vP = P < 0 ? zero.data() : &vl_[P * 3 * L];
    const double* aP = P < 0 ? zero.data() : &al_[P * 3 * L];
    const double* acP = P < 0 ? grav.data() : &acl_[P * 3 * L];
    // y = placement^{-1} acting on the parent motion
    to_body(B.Rp.data(), B.pp.data(), oP, vP, aP, acP, yo.data(), yv.data(), ya.data(),
            yac.data(), tmp.data(), L);

    double* om = &om_[b * 3 * L];
    double* vl = &vl_[b * 3 * L];
    double* al = &al_[b * 3 * L];
    double* acl = &acl_[b * 3 * L];
    const double* u = B.u.data();
    const int ax = aligned_axis(B.u);
    const double* th = &th_[b * L];
    const double* thd = &thd_[b * L];
    const double* thdd = &thdd_[b * L];
    zero3(om, L);
    zero3(vl, L);
    zero3(al, L);
    zero3(acl, L);
    if (B.type == kRevolute) {
      const double* s = &s_[b * L];
      const double* c = &c_[b * L];
      rot_gen(om, yo.data(), u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
      usc_add(om, u, thd, L, 1.0);
      rot_gen(vl, yv.data(), u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
      if (inertia_off_) {  // contact terms only: no accelerations, no body forces
        zero3(&f_[b * 3 * L], L);
        zero3(&n_[b * 3 * L], L);
        continue;
      }
      rot_gen(al, ya.data(), u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
      usc_add(al, u, thdd, L, 1.0);
      // + omega x (u thd) = (omega x u) * thd
      zero3(tmp.data(), L);
      crossc_add(tmp.data(), om, u, L, 1.0);
      svec_add(al, thd, tmp.data(), L, 1.0, ax);
      rot_gen(acl, yac.data(), u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
      zero3(tmp.data(), L);
      crossc_add(tmp.data(), vl, u, L, 1.0);
      svec_add(acl, thd, tmp.data(), L, 1.0, ax);
    } else {
      copy3(om, yo.data(), L);
      copy3(vl, yv.data(), L);
      zero3(tmp.data(), L);
      ccross_add(tmp.data(), u, om, L, 1.0);
      svec_add(vl, th, tmp.data(), L, -1.0, ax);
      usc_add(vl, u, thd, L, 1.0);
      if (inertia_off_) {
        zero3(&f_[b * 3 * L], L);
        zero3(&n_[b * 3 * L], L);
        continue;
      }
      copy3(al, ya.data(), L);
      copy3(acl, yac.data(), L);
      zero3(tmp.data(), L);
      ccross_add(tmp.data(), u, al, L, 1.0);
      svec_add(acl, th, tmp.data(), L, -1.0, ax);
      usc_add(acl, u, thdd, L, 1.0);
      zero3(tmp.data(), L);
      crossc_add(tmp.data(), om, u, L, 1.0);
      svec_add(acl, thd, tmp.data(), L, 1.0, ax);
    }
    double* fh = &fh_[b * 3 * L];
    double* nh = &nh_[b * 3 * L];
    double* f = &f_[b * 3 * L];
    double* n = &n_[b * 3 * L];
    if (B.massless || inertia_off_) {
      zero3(f, L);
      zero3(n, L);
      continue;
    }
    const double m = B.mass;
    const double* cm = B.com.data();
    // momentum h = I v: fh = m (v - c x om), nh = Ic om + c x fh
    copy3(fh, vl, L);
    ccross_add(fh, cm, om, L, -1.0);
    for (int k = 0; k < 3 * L; ++k) fh[k] *= m;
    i_mul(nh, B.Ic.data(), om, L);
    ccross_add(nh, cm, fh, L, 1.0);
    // I a
    copy3(f, acl, L);
    ccross_add(f, cm, al, L, -1.0);
    for (int k = 0; k < 3 * L; ++k) f[k] *= m;
    i_mul(n, B.Ic.data(), al, L);
    ccross_add(n, cm, f, L, 1.0);
    // + v x* h = (om x fh, om x nh + v x fh)
    cross_add(f, om, fh, L, 1.0);
    cross_add(n, om, nh, L, 1.0);
    cross_add(n, vl, fh, L, 1.0);
  }
}

void TaylorRnea::backward_pass(double* out) {
  const int L = L_;
  const int nb = nbodies();
  std::vector<double>&z = ws_.z, &zn = ws_.zn, &F = ws_.F, &tau = ws_.tau;
  RotScratch& sc = ws_.rot;
  for (int b = nb - 1; b >= 0; --b) {
    const Body& B = bodies_[b];
    const double* u = B.u.data();
    const int ax = aligned_axis(B.u);
    double* f = &f_[b * 3 * L];
    double* n = &n_[b * 3 * L];
    udot(tau.data(), u, B.type == kRevolute ? n : f, L);
    const double* thdd = &thdd_[b * L];
    const double arm = inertia_off_ ? 0.0 : B.armature;
    for (int k = 0; k < L; ++k) out[k * nv_ + B.vidx] = tau[k] + arm * thdd[k];
    const int P = B.parent;
    if (P < 0) continue;
    double* fP = &f_[P * 3 * L];
    double* nP = &n_[P * 3 * L];
    zero3(F.data(), L);
    if (B.type == kRevolute) {
      const double* s = &s_[b * L];
      const double* c = &c_[b * L];
      zero3(z.data(), L);
      rot_gen(z.data(), f, u, ax, 1.0, c, 1.0, s, 1.0, L, sc);
      zero3(zn.data(), L);
      rot_gen(zn.data(), n, u, ax, 1.0, c, 1.0, s, 1.0, L, sc);
      r_mul_add(F.data(), B.Rp.data(), z.data(), L);
      r_mul_add(nP, B.Rp.data(), zn.data(), L);
    } else {
      const double* th = &th_[b * L];
      r_mul_add(F.data(), B.Rp.data(), f, L);
      copy3(zn.data(), n, L);
      zero3(z.data(), L);
      ccross_add(z.data(), u, f, L, 1.0);
      svec_add(zn.data(), th, z.data(), L, 1.0, ax);
      r_mul_add(nP, B.Rp.data(), zn.data(), L);
    }
    for (int k = 0; k < 3 * L; ++k) fP[k] += F[k];
    ccross_add(nP, B.pp.data(), F.data(), L, 1.0);
  }
}

void TaylorRnea::residual(const double* theta0, const double* X, int nx, const double* V,
                          int nvc, int K, double* out) {
  if (K < 0) throw std::invalid_argument("order K must be >= 0");
  resize(K + 1);
  load_joint_series(theta0, X, nx, V, nvc);
  forward_pass();
  if (!contacts_.empty()) contact_pass(false);
  backward_pass(out);
  ++n_res_;
}

void TaylorRnea::tangent_sweep(int dir, int j, double* D) {
  const int L = L_;
  const bool dx = dir == kDirX, dv = dir == kDirV, da = dir == kDirA;
  const std::vector<double>& zero = ws_.zero;
  const std::vector<double>& grav = ws_.grav;
  const std::vector<double>& unit = ws_.unit;
  std::vector<double>&yo = ws_.yo, &yv = ws_.yv, &ya = ws_.ya, &yac = ws_.yac, &tmp = ws_.tmp,
      &t2 = ws_.t2;
  std::vector<double>&dyo = ws_.dyo, &dyv = ws_.dyv, &dya = ws_.dya, &dyac = ws_.dyac;
  std::vector<double>&dfh = ws_.dfh, &dnh = ws_.dnh;
  RotScratch& sc = ws_.rot;

  // rigid translation of the whole robot (prismatic joint with prismatic ancestors only):
  // every body motion and inertial force is unchanged, only the contact forces vary
  const bool rigid = dx && skip_x_[j];
  // accelerations and inertial forces (off in the contact-only mode of contact_partials)
  const bool acc = !inertia_off_;
  const std::vector<int>& sub = subtree_[j];
  for (int b : sub) {
    const Body& B = bodies_[b];
    const int P = B.parent;
    const bool root = (b == j);
    if (rigid) {
      for (auto* v : {&dom_, &dvl_, &dal_, &dacl_, &df_, &dn_}) zero3(&(*v)[b * 3 * L], L);
      continue;
    }
    const double* u = B.u.data();
    const int ax = aligned_axis(B.u);
    double* dom = &dom_[b * 3 * L];
    double* dvl = &dvl_[b * 3 * L];
    double* dal = &dal_[b * 3 * L];
    double* dacl = &dacl_[b * 3 * L];
    zero3(dom, L);
    zero3(dvl, L);
    zero3(dal, L);
    zero3(dacl, L);
    const double* om = &om_[b * 3 * L];
    const double* vl = &vl_[b * 3 * L];
    const double* al = &al_[b * 3 * L];
    const double* thd = &thd_[b * L];
    const double* th = &th_[b * L];
    if (!root) {
      // tangents of y = placement^{-1} parent motion (parent lies in the subtree)
      const double* doP = &dom_[P * 3 * L];
      const double* dvP = &dvl_[P * 3 * L];
      const double* daP = &dal_[P * 3 * L];
      const double* dacP = &dacl_[P * 3 * L];
      to_body(B.Rp.data(), B.pp.data(), doP, dvP, daP, dacP, dyo.data(), dyv.data(),
              dya.data(), dyac.data(), tmp.data(), L);
    } else if (dx) {
      // y of the base pass, needed for the derivative of the joint motion
      const double* oP = P < 0 ? zero.data() : &om_[P * 3 * L];
      const double* vP = P < 0 ? zero.data() : &vl_[P * 3 * L];
      const double* aP = P < 0 ? zero.data() : &al_[P * 3 * L];
      const double* acP = P < 0 ? grav.data() : &acl_[P * 3 * L];
      to_body(B.Rp.data(), B.pp.data(), oP, vP, aP, acP, yo.data(), yv.data(), ya.data(),
              yac.data(), tmp.data(), L);
    }
    if (B.type == kRevolute) {
      const double* s = &s_[b * L];
      const double* c = &c_[b * L];
      if (!root) {
        if (!da) {
          rot_gen(dom, dyo.data(), u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
          rot_gen(dvl, dyv.data(), u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
        }
        if (acc) {
          rot_gen(dal, dya.data(), u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
          rot_gen(dacl, dyac.data(), u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
        }
      } else if (dx) {
        rot_gen(dom, yo.data(), u, ax, 0.0, s, -1.0, c, -1.0, L, sc);
        rot_gen(dvl, yv.data(), u, ax, 0.0, s, -1.0, c, -1.0, L, sc);
        if (acc) {
          rot_gen(dal, ya.data(), u, ax, 0.0, s, -1.0, c, -1.0, L, sc);
          rot_gen(dacl, yac.data(), u, ax, 0.0, s, -1.0, c, -1.0, L, sc);
        }
      }
      if (root && dv) usc_add(dom, u, unit.data(), L, 1.0);
      if (root && da) usc_add(dal, u, unit.data(), L, 1.0);
      if (!da && acc) {
        // d(omega x u thd) = (domega x u) thd + [root, v-dir] omega x u
        zero3(tmp.data(), L);
        crossc_add(tmp.data(), dom, u, L, 1.0);
        svec_add(dal, thd, tmp.data(), L, 1.0, ax);
        zero3(tmp.data(), L);
        crossc_add(tmp.data(), dvl, u, L, 1.0);
        svec_add(dacl, thd, tmp.data(), L, 1.0, ax);
        if (root && dv) {
          crossc_add(dal, om, u, L, 1.0);
          crossc_add(dacl, vl, u, L, 1.0);
        }
      }
    } else {
      if (!root) {
        if (!da) {
          copy3(dom, dyo.data(), L);
          copy3(dvl, dyv.data(), L);
          zero3(tmp.data(), L);
          ccross_add(tmp.data(), u, dom, L, 1.0);
          svec_add(dvl, th, tmp.data(), L, -1.0, ax);
        }
        if (acc) {
          copy3(dal, dya.data(), L);
          copy3(dacl, dyac.data(), L);
          zero3(tmp.data(), L);
          ccross_add(tmp.data(), u, dal, L, 1.0);
          svec_add(dacl, th, tmp.data(), L, -1.0, ax);
        }
      } else if (dx) {
        // d/dd of (-d u x omega) and (-d u x alpha)
        ccross_add(dvl, u, om, L, -1.0);
        if (acc) ccross_add(dacl, u, al, L, -1.0);
      }
      if (root && dv) usc_add(dvl, u, unit.data(), L, 1.0);
      if (root && da) usc_add(dacl, u, unit.data(), L, 1.0);
      if (!da && acc) {
        zero3(tmp.data(), L);
        crossc_add(tmp.data(), dom, u, L, 1.0);
        svec_add(dacl, thd, tmp.data(), L, 1.0, ax);
        if (root && dv) crossc_add(dacl, om, u, L, 1.0);
      }
    }
    double* df = &df_[b * 3 * L];
    double* dn = &dn_[b * 3 * L];
    zero3(df, L);
    zero3(dn, L);
    if (B.massless || inertia_off_) continue;
    const double m = B.mass;
    const double* cm = B.com.data();
    // I da
    copy3(df, dacl, L);
    ccross_add(df, cm, dal, L, -1.0);
    for (int k = 0; k < 3 * L; ++k) df[k] *= m;
    i_mul(dn, B.Ic.data(), dal, L);
    ccross_add(dn, cm, df, L, 1.0);
    if (!da) {
      const double* fh = &fh_[b * 3 * L];
      const double* nh = &nh_[b * 3 * L];
      copy3(dfh.data(), dvl, L);
      ccross_add(dfh.data(), cm, dom, L, -1.0);
      for (int k = 0; k < 3 * L; ++k) dfh[k] *= m;
      i_mul(dnh.data(), B.Ic.data(), dom, L);
      ccross_add(dnh.data(), cm, dfh.data(), L, 1.0);
      cross_add(df, dom, fh, L, 1.0);
      cross_add(df, om, dfh.data(), L, 1.0);
      cross_add(dn, dom, nh, L, 1.0);
      cross_add(dn, om, dnh.data(), L, 1.0);
      cross_add(dn, dvl, fh, L, 1.0);
      cross_add(dn, vl, dfh.data(), L, 1.0);
    }
  }
  for (int a : ancestors_[j]) {
    zero3(&df_[a * 3 * L], L);
    zero3(&dn_[a * 3 * L], L);
  }
  if (!da && !contacts_.empty() && in_chain_[j]) contact_tangents(dir, j, rigid);

  // backward: subtree in reverse, then the ancestors (nearest first)
  const int col = bodies_[j].vidx;
  auto emit_and_push = [&](int b) {
    const Body& B = bodies_[b];
    const bool root = (b == j);
    const double* u = B.u.data();
    const int ax = aligned_axis(B.u);
    double* df = &df_[b * 3 * L];
    double* dn = &dn_[b * 3 * L];
    double* tau = t2.data();
    udot(tau, u, B.type == kRevolute ? dn : df, L);
    const int row = B.vidx;
    for (int k = 0; k < L; ++k) D[(k * nv_ + row) * nv_ + col] += tau[k];
    if (root && da) D[row * nv_ + col] += B.armature;
    const int P = B.parent;
    if (P < 0) return;
    double* fP = &df_[P * 3 * L];
    double* nP = &dn_[P * 3 * L];
    std::vector<double>& z = yo;  // reuse scratch
    std::vector<double>& zn = yv;
    std::vector<double>& F = ya;
    zero3(F.data(), L);
    if (B.type == kRevolute) {
      const double* s = &s_[b * L];
      const double* c = &c_[b * L];
      zero3(z.data(), L);
      rot_gen(z.data(), df, u, ax, 1.0, c, 1.0, s, 1.0, L, sc);
      zero3(zn.data(), L);
      rot_gen(zn.data(), dn, u, ax, 1.0, c, 1.0, s, 1.0, L, sc);
      if (root && dx) {
        const double* f = &f_[b * 3 * L];
        const double* n = &n_[b * 3 * L];
        rot_gen(z.data(), f, u, ax, 0.0, s, -1.0, c, 1.0, L, sc);
        rot_gen(zn.data(), n, u, ax, 0.0, s, -1.0, c, 1.0, L, sc);
      }
      r_mul_add(F.data(), B.Rp.data(), z.data(), L);
      r_mul_add(nP, B.Rp.data(), zn.data(), L);
    } else {
      const double* th = &th_[b * L];
      r_mul_add(F.data(), B.Rp.data(), df, L);
      copy3(zn.data(), dn, L);
      zero3(z.data(), L);
      ccross_add(z.data(), u, df, L, 1.0);
      svec_add(zn.data(), th, z.data(), L, 1.0, ax);
      if (root && dx) ccross_add(zn.data(), u, &f_[b * 3 * L], L, 1.0);
      r_mul_add(nP, B.Rp.data(), zn.data(), L);
    }
    for (int k = 0; k < 3 * L; ++k) fP[k] += F[k];
    ccross_add(nP, B.pp.data(), F.data(), L, 1.0);
  };
  for (auto it = sub.rbegin(); it != sub.rend(); ++it) emit_and_push(*it);
  for (int a : ancestors_[j]) emit_and_push(a);
  ++n_tan_;
}

void TaylorRnea::residual_and_partials(const double* theta0, const double* X, int nx,
                                       const double* V, int nvc, int K, double* out,
                                       double* Dq, double* Dv, double* Ma) {
  if (K < 0) throw std::invalid_argument("order K must be >= 0");
  resize(K + 1);
  load_joint_series(theta0, X, nx, V, nvc);
  forward_pass();
  if (!contacts_.empty()) contact_pass(true);
  backward_pass(out);
  ++n_res_;
  const std::size_t sz = static_cast<std::size_t>(L_) * nv_ * nv_;
  std::memset(Dq, 0, sizeof(double) * sz);
  std::memset(Dv, 0, sizeof(double) * sz);
  std::memset(Ma, 0, sizeof(double) * sz);
  run_sweeps(Dq, Dv, Ma);
}

void TaylorRnea::residual_and_mass(const double* theta0, const double* X, const double* V,
                                   double* out, double* Ma) {
  resize(1);
  load_joint_series(theta0, X, 1, V, 1);
  forward_pass();
  if (!contacts_.empty()) contact_pass(false);  // the contact force does not depend on a
  backward_pass(out);
  ++n_res_;
  std::memset(Ma, 0, sizeof(double) * nv_ * nv_);
  for (int j = 0; j < nbodies(); ++j) tangent_sweep(kDirA, j, Ma);
}

void TaylorRnea::run_sweeps(double* Dq, double* Dv, double* Ma) {
  const int nb = nbodies();
  const bool has_contact = !contacts_.empty();
  for (int j = 0; j < nb; ++j) {
    const bool c = has_contact && in_chain_[j];
    if (inertia_off_ && !c) continue;  // contact terms only, none below joint j
    // rigid translations (skip_x_) change only the contact forces
    if (!skip_x_[j] || c) tangent_sweep(kDirX, j, Dq);
    tangent_sweep(kDirV, j, Dv);
    if (Ma != nullptr) tangent_sweep(kDirA, j, Ma);
  }
}

// ---------------------------------------------------------------------------------------
// Contact (see taylor_rnea.hpp and dynamic_predictor/model/contact.py for the law)
// ---------------------------------------------------------------------------------------

void TaylorRnea::set_contacts(std::vector<ContactPoint> points, const double* normal,
                              double height, const ContactLaw& law) {
  const int nb = nbodies();
  for (const ContactPoint& c : points)
    if (c.body < 0 || c.body >= nb) throw std::out_of_range("contact body index");
  if (!(law.stiffness > 0.0 && law.smoothing > 0.0 && law.slip_velocity > 0.0 &&
        law.damping >= 0.0 && law.friction >= 0.0 && std::isfinite(height)))
    throw std::invalid_argument("contact law: need k, eps, v_eps > 0 and c, mu >= 0");
  const double nn = std::sqrt(normal[0] * normal[0] + normal[1] * normal[1] +
                              normal[2] * normal[2]);
  if (!(nn > 0.0) || !std::isfinite(nn)) throw std::invalid_argument("contact normal");
  for (int r = 0; r < 3; ++r) cn_[r] = normal[r] / nn;
  contacts_ = std::move(points);
  ch_ = height;
  law_ = law;
  body_contacts_.assign(nb, {});
  in_chain_.assign(nb, 0);
  for (int i = 0; i < ncontacts(); ++i) {
    const int b = contacts_[i].body;
    body_contacts_[b].push_back(i);
    in_chain_[b] = 1;
    for (int a : ancestors_[b]) in_chain_[a] = 1;
  }
  chain_.clear();
  for (int b = 0; b < nb; ++b)
    if (in_chain_[b]) chain_.push_back(b);
  L_ = 0;  // re-allocate the series storage (contact arrays) at the next call
}

void TaylorRnea::contact_pass(bool tangents) {
  const int L = L_;
  RotScratch& sc = ws_.rot;
  auto S = [&](int slot) { return &cs_L_[slot * L]; };
  auto V3 = [&](int slot) { return &cs_3L_[slot * 3 * L]; };
  double* M = V3(kVM);  // 9 L: kVM, kVM2, kVM3 are consecutive

  // World placement series of the bodies supporting a contact point, chained from the root:
  //   R_b = R_P Rp Rot(u, th),  p_b = p_P + R_P pp (+ R_P Rp u th for a prismatic joint).
  // For a free-flyer, body 0's placement is the chart's step-start base placement.
  for (int b : chain_) {
    const Body& B = bodies_[b];
    const int P = B.parent;
    double* R = &Rw_[b * 9 * L];
    double* p = &pw_[b * 3 * L];
    if (P < 0) {
      std::memset(M, 0, sizeof(double) * 9 * L);
      for (int rc = 0; rc < 9; ++rc) M[rc * L] = B.Rp[rc];
      zero3(p, L);
      for (int r = 0; r < 3; ++r) p[r * L] = B.pp[r];
    } else {
      const double* RP = &Rw_[P * 9 * L];
      const double* pP = &pw_[P * 3 * L];
      for (int r = 0; r < 3; ++r) {
        const double* r0 = RP + (r * 3 + 0) * L;
        const double* r1 = RP + (r * 3 + 1) * L;
        const double* r2 = RP + (r * 3 + 2) * L;
        for (int c = 0; c < 3; ++c) {
          double* m = M + (r * 3 + c) * L;
          const double a0 = B.Rp[0 * 3 + c], a1 = B.Rp[1 * 3 + c], a2 = B.Rp[2 * 3 + c];
          for (int k = 0; k < L; ++k) m[k] = r0[k] * a0 + r1[k] * a1 + r2[k] * a2;
        }
        double* pr = p + r * L;
        const double* ppr = pP + r * L;
        const double b0 = B.pp[0], b1 = B.pp[1], b2 = B.pp[2];
        for (int k = 0; k < L; ++k) pr[k] = ppr[k] + r0[k] * b0 + r1[k] * b1 + r2[k] * b2;
      }
    }
    const double* u = B.u.data();
    if (B.type == kRevolute) {
      // row r of R_b = (Rot^T (row r of M))^T
      std::memset(R, 0, sizeof(double) * 9 * L);
      const int ax = aligned_axis(B.u);
      const double* s = &s_[b * L];
      const double* c = &c_[b * L];
      for (int r = 0; r < 3; ++r)
        rot_gen(R + r * 3 * L, M + r * 3 * L, u, ax, 1.0, c, 1.0, s, -1.0, L, sc);
    } else {
      std::memcpy(R, M, sizeof(double) * 9 * L);
      double* Mu = V3(kVaxis);
      for (int r = 0; r < 3; ++r)
        for (int k = 0; k < L; ++k)
          Mu[r * L + k] = M[(r * 3) * L + k] * u[0] + M[(r * 3 + 1) * L + k] * u[1] +
                          M[(r * 3 + 2) * L + k] * u[2];
      svec_add(p, &th_[b * L], Mu, L, 1.0, -1);
    }
  }

  const double* n = cn_.data();
  const double kc = law_.stiffness, cd = law_.damping, eps = law_.smoothing;
  const double muk = law_.friction * law_.stiffness, ve = law_.slip_velocity;
  double* x = S(kSx);
  double* z = S(kSz);
  double* den = S(kSden);
  double* num = S(kSnum);
  double* sp = S(kSsp);
  double* omw = S(kSomw);
  double* dd = S(kSdd);
  double* slip = S(kSslip);
  double* inv = S(kSinv);
  double* q2 = S(kSq2);
  double* t1 = S(kSt1);
  double* t2 = S(kSt2);
  double* fn = S(kSdfn);
  const double* unit = ws_.unit.data();
  for (int i = 0; i < ncontacts(); ++i) {
    const ContactPoint& C = contacts_[i];
    const int b = C.body;
    const double* R = &Rw_[b * 9 * L];
    const double* pb = &pw_[b * 3 * L];
    const double* rr = C.r.data();
    double* pc = &cp_[i * 3 * L];
    double* pd = &cpd_[i * 3 * L];
    double* f = &cf_[i * 3 * L];
    double* vt = &cvt_[i * 3 * L];
    double* w = &cw_[i * L];
    double* g = &cg_[i * L];
    // point position p = p_b + R_b r and velocity pdot = R_b (v_b + omega_b x r)
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < L; ++k)
        pc[r * L + k] = pb[r * L + k] + R[(r * 3) * L + k] * rr[0] +
                        R[(r * 3 + 1) * L + k] * rr[1] + R[(r * 3 + 2) * L + k] * rr[2];
    double* wb = V3(kVwb);
    copy3(wb, &vl_[b * 3 * L], L);
    crossc_add(wb, &om_[b * 3 * L], rr, L, 1.0);
    zero3(pd, L);
    mat_vec_add(pd, R, wb, L);
    // x = delta / eps with delta = height - n.p;  ddelta = -n.pdot
    ndot(x, n, pc, L);
    ndot(dd, n, pd, L);
    for (int k = 0; k < L; ++k) {
      x[k] = ((k == 0 ? ch_ : 0.0) - x[k]) / eps;
      dd[k] = -dd[k];
    }
    // v_t = pdot - (n.pdot) n = pdot + ddelta n
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < L; ++k) vt[r * L + k] = pd[r * L + k] + dd[k] * n[r];
    // z = exp(-|x|) (the sign of the order-0 value picks the branch; no overflow),
    // w = sigmoid(x) = 1 / (1 + z) (x0 >= 0) or z / (1 + z) (x0 < 0), 1 - w likewise
    const double x0 = x[0];
    const bool pos = x0 >= 0.0;
    const double sigma = pos ? 1.0 : -1.0;
    const double z0 = std::exp(-std::fabs(x0));
    series_exp(z, x, -sigma, z0, L);
    std::memcpy(den, z, sizeof(double) * L);
    den[0] += 1.0;
    series_div(w, pos ? unit : z, den, L);
    // s = eps softplus(x): s_0 = eps (max(x0, 0) + log1p(z0)) and ds/dt = eps w dx/dt
    // (softplus' = sigmoid), i.e. k s_k = eps sum_j j x_j w_{k-j}
    sp[0] = eps * (std::max(x0, 0.0) + std::log1p(z0));
    for (int k = 1; k < L; ++k) {
      double acc = 0.0;
      for (int j = 1; j <= k; ++j) acc += j * x[j] * w[k - j];
      sp[k] = eps * acc / k;
    }
    // f_n = k s + c w ddelta
    conv_set(fn, w, dd, L);
    for (int k = 0; k < L; ++k) fn[k] = kc * sp[k] + cd * fn[k];
    // slip = sqrt(v_t . v_t + v_eps^2), g = s / slip, f_t = -mu k g v_t
    std::memset(q2, 0, sizeof(double) * L);
    for (int r = 0; r < 3; ++r) conv_add(q2, vt + r * L, vt + r * L, L, 1.0);
    q2[0] += ve * ve;
    series_sqrt(slip, q2, L);
    series_div(inv, unit, slip, L);
    conv_set(g, sp, inv, L);
    zero3(f, L);
    usc_add(f, n, fn, L, 1.0);
    svec_add(f, g, vt, L, -muk, -1);
    // body-frame wrench at the body origin: (R^T f, r x R^T f), subtracted (E = RNEA - J^T f)
    double* fb = V3(kVdfb);
    zero3(fb, L);
    matT_vec_add(fb, R, f, L);
    double* fB = &f_[b * 3 * L];
    for (int m = 0; m < 3 * L; ++m) fB[m] -= fb[m];
    ccross_add(&n_[b * 3 * L], rr, fb, L, -1.0);
    if (!tangents) continue;
    // series kept for the tangents: A = df_n/ddelta = k w + (c / eps) w (1 - w) ddelta,
    // c w, w / slip, g / slip^2
    std::memcpy(num, pos ? z : unit, sizeof(double) * L);
    series_div(omw, num, den, L);  // 1 - w = sigmoid(-x), without cancellation
    conv_set(t1, w, omw, L);
    conv_set(t2, t1, dd, L);
    double* A = &cA_[i * L];
    double* cw = &ccw_[i * L];
    for (int k = 0; k < L; ++k) {
      A[k] = kc * w[k] + (cd / eps) * t2[k];
      cw[k] = cd * w[k];
    }
    conv_set(&ciw_[i * L], w, inv, L);
    conv_set(t1, g, inv, L);
    conv_set(&cg3_[i * L], t1, inv, L);
  }
}

// Tangents of the contact wrenches of the points below joint j for a sweep in direction dir
// (x or v of joint j), added to df_/dn_ before the backward emission. x-direction: the
// subtree turns about the world axis a = R_j u through p_j (revolute) or moves along a
// (prismatic): dp = a x (p - p_j) or a, dpdot = a x pdot + R dw (dw = dv + domega x r),
// d(R^T f) = R^T (df - a x f) (revolute). v-direction: dp = 0, dpdot = R dw.
void TaylorRnea::contact_tangents(int dir, int j, bool rigid) {
  const int L = L_;
  const bool dx = dir == kDirX;
  auto S = [&](int slot) { return &cs_L_[slot * L]; };
  auto V3 = [&](int slot) { return &cs_3L_[slot * 3 * L]; };
  const Body& J = bodies_[j];
  const bool jrev = J.type == kRevolute;
  const double* n = cn_.data();
  const double muk = law_.friction * law_.stiffness;
  double* a = V3(kVaxis);
  if (dx) {
    const double* Rj = &Rw_[j * 9 * L];
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < L; ++k)
        a[r * L + k] = Rj[(r * 3) * L + k] * J.u[0] + Rj[(r * 3 + 1) * L + k] * J.u[1] +
                       Rj[(r * 3 + 2) * L + k] * J.u[2];
  }
  const double* pj = &pw_[j * 3 * L];
  double* dp = V3(kVdp);
  double* dpd = V3(kVdpd);
  double* df = V3(kVdf);
  double* dfb = V3(kVdfb);
  double* dvt = V3(kVdvt);
  double* rel = V3(kVrel);
  double* dw = V3(kVwb);
  double* dd = S(kSt1);
  double* nd = S(kSnd);
  double* dfn = S(kSdfn);
  double* dg = S(kSdg);
  double* vtdvt = S(kSt2);
  for (int b : subtree_[j]) {
    for (int i : body_contacts_[b]) {
      const ContactPoint& C = contacts_[i];
      const double* R = &Rw_[b * 9 * L];
      const double* rr = C.r.data();
      const double* pc = &cp_[i * 3 * L];
      const double* pd = &cpd_[i * 3 * L];
      const double* f = &cf_[i * 3 * L];
      const double* vt = &cvt_[i * 3 * L];
      zero3(dpd, L);
      if (!rigid) {
        copy3(dw, &dvl_[b * 3 * L], L);
        crossc_add(dw, &dom_[b * 3 * L], rr, L, 1.0);
        mat_vec_add(dpd, R, dw, L);
      }
      if (dx) {
        if (jrev) {
          for (int m = 0; m < 3 * L; ++m) rel[m] = pc[m] - pj[m];
          zero3(dp, L);
          cross_add(dp, a, rel, L, 1.0);
          cross_add(dpd, a, pd, L, 1.0);
        } else {
          copy3(dp, a, L);
        }
        ndot(dd, n, dp, L);
        for (int k = 0; k < L; ++k) dd[k] = -dd[k];  // d delta
      }
      ndot(nd, n, dpd, L);  // n . dpdot = -d ddelta
      for (int r = 0; r < 3; ++r)
        for (int k = 0; k < L; ++k) dvt[r * L + k] = dpd[r * L + k] - nd[k] * n[r];
      // d f_n = A d delta + c w d ddelta
      if (dx) {
        conv_set(dfn, &cA_[i * L], dd, L);
      } else {
        std::memset(dfn, 0, sizeof(double) * L);
      }
      conv_add(dfn, &ccw_[i * L], nd, L, -1.0);
      // d g = (w / slip) d delta - (g / slip^2) (v_t . d v_t)
      std::memset(vtdvt, 0, sizeof(double) * L);
      for (int r = 0; r < 3; ++r) conv_add(vtdvt, vt + r * L, dvt + r * L, L, 1.0);
      std::memset(dg, 0, sizeof(double) * L);
      conv_add(dg, &cg3_[i * L], vtdvt, L, -1.0);
      if (dx) conv_add(dg, &ciw_[i * L], dd, L, 1.0);
      // d f = d f_n n - mu k (d g v_t + g d v_t)
      zero3(df, L);
      usc_add(df, n, dfn, L, 1.0);
      svec_add(df, dg, vt, L, -muk, -1);
      svec_add(df, &cg_[i * L], dvt, L, -muk, -1);
      if (dx && jrev) cross_add(df, a, f, L, -1.0);
      zero3(dfb, L);
      matT_vec_add(dfb, R, df, L);
      double* dfB = &df_[b * 3 * L];
      for (int m = 0; m < 3 * L; ++m) dfB[m] -= dfb[m];
      ccross_add(&dn_[b * 3 * L], rr, dfb, L, -1.0);
    }
  }
}

void TaylorRnea::contact_partials(const double* theta0, const double* X, int nx,
                                  const double* V, int nvc, int K, double* out, double* Dq,
                                  double* Dv) {
  if (K < 0) throw std::invalid_argument("order K must be >= 0");
  struct Restore {
    bool& flag;
    ~Restore() { flag = false; }
  } restore{inertia_off_};
  inertia_off_ = true;
  resize(K + 1);
  load_joint_series(theta0, X, nx, V, nvc);
  forward_pass();
  if (!contacts_.empty()) contact_pass(true);
  backward_pass(out);
  const std::size_t sz = static_cast<std::size_t>(L_) * nv_ * nv_;
  std::memset(Dq, 0, sizeof(double) * sz);
  std::memset(Dv, 0, sizeof(double) * sz);
  if (!contacts_.empty()) run_sweeps(Dq, Dv, nullptr);
}

}  // namespace dp_kernel
