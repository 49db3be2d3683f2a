// SPDX-License-Identifier: Apache-2.0
//
// Implementation of the Taylor-mode RNEA (see taylor_rnea.hpp for conventions).
#include "taylor_rnea.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <utility>

#include "series.hpp"

namespace dp_kernel {

using namespace series;  // NOLINT(build/namespaces): the primitives of series.hpp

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

}  // namespace dp_kernel
