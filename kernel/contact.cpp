// SPDX-License-Identifier: Apache-2.0
//
// Foot-ground contact inside the Taylor-mode RNEA: the law's series along the step and its
// exact tangents (see taylor_rnea.hpp and dynamic_predictor/model/contact.py for the law).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <utility>

#include "series.hpp"
#include "taylor_rnea.hpp"

namespace dp_kernel {

using namespace series;  // NOLINT(build/namespaces): the primitives of series.hpp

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
