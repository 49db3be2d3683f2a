// SPDX-License-Identifier: Apache-2.0
//
// Taylor-mode (truncated power series) recursive Newton-Euler inverse dynamics on a
// kinematic tree of 1-DOF joints, with exact first-order sensitivities of every series
// coefficient (forward-mode tangents of the series, patent US 9,260,147 Appendix I:
// Y[k] = Y[0,k] + delta Y[1,k]).
//
// The tree is a "chart tree": every Pinocchio joint supported by the package is a 1-DOF
// revolute or prismatic joint, and a free-flyer base is expanded into six 1-DOF chart joints
// (three prismatic along the axes of the step-start base frame, then three revolute
// X, Y, Z), re-centred at every step by the step-start placement of the first chart joint.
// In this chart the time derivative of the coordinates is exactly the chart velocity, and
// every trigonometric function has an exact power series (no small-angle branches).
//
// Conventions follow Pinocchio: spatial motions (linear, angular) at the body origin
// expressed in the body frame; the placement of joint i in its parent is
// liMi = placement_i * joint_motion(theta_i); gravity enters as the root acceleration -g.
//
// References:
//   R. Featherstone, Rigid Body Dynamics Algorithms, Springer 2008, Sec. 5.3 (RNEA).
//   A. Griewank, A. Walther, Evaluating Derivatives, 2nd ed., SIAM 2008, Ch. 13
//   (Taylor arithmetic: products, sin/cos recurrences).
//   P. Milenkovic, US patent 9,260,147 (2016), Appendix I.
//
// Foot-ground contact: optional compliant point contacts with a ground plane, the
// law of dynamic_predictor/model/contact.py evaluated in power-series arithmetic (exp,
// division, square root recurrences of Griewank & Walther 2008, Ch. 13). The contact force
// f (world frame) at a point fixed in a body enters the backward pass as the body-frame
// wrench (R^T f, r x R^T f) at the body origin, so the residual becomes RNEA - J^T f; its
// exact tangents extend the sensitivity sweeps. With no contact points none of this runs.
// Sources: series.hpp (truncated power-series primitives), taylor_rnea.cpp (the RNEA passes
// and tangent sweeps), contact.cpp (the foot-ground contact law and its tangents).
#pragma once

#include <array>
#include <cstddef>
#include <vector>

namespace dp_kernel {

/// Joint kinds of the chart tree.
enum JointType : int { kRevolute = 0, kPrismatic = 1 };

/// How the chart offset theta0 of a body is read from Pinocchio's configuration q0.
enum QKind : int {
  kQNone = 0,        ///< free-flyer chart joint: theta0 = 0 (q0 enters the placement)
  kQScalar = 1,      ///< revolute / prismatic: theta0 = q0[qidx]
  kQContinuous = 2,  ///< unbounded revolute stored as (cos, sin): atan2(q0[qidx+1], q0[qidx])
};

/// One 1-DOF body of the chart tree (constant data).
struct Body {
  int parent = -1;            ///< parent body index, -1 = world
  int type = kRevolute;       ///< JointType
  std::array<double, 3> u{};  ///< joint axis in the joint frame (unit)
  std::array<double, 9> Rp{}; ///< placement rotation (row-major), constant part of liMi
  std::array<double, 3> pp{}; ///< placement translation
  double mass = 0.0;
  std::array<double, 3> com{};  ///< centre of mass in the body frame
  std::array<double, 9> Ic{};   ///< rotational inertia about the centre of mass (row-major)
  bool massless = true;
  int vidx = 0;                 ///< chart coordinate index (column of the residual)
  double armature = 0.0;        ///< rotor inertia added as armature * theta_ddot
  int qidx = -1;                ///< index of the joint's coordinate in Pinocchio's q
  int qkind = kQNone;           ///< how theta0 is read from q0 (QKind)
};



/// Parameters of the smooth compliant contact law (dynamic_predictor/model/contact.py).
struct ContactLaw {
  double stiffness = 0.0;      ///< k [N/m]
  double damping = 0.0;        ///< c [N s/m]
  double smoothing = 1.0;      ///< eps [m]
  double friction = 0.0;       ///< mu [-]
  double slip_velocity = 1.0;  ///< v_eps [m/s]
};

/// A contact point fixed in a body of the chart tree.
struct ContactPoint {
  int body = 0;                ///< kernel body carrying the point
  std::array<double, 3> r{};   ///< position of the point in that body's frame
};

/// Scratch series used by the Rodrigues rotation helper.
struct RotScratch {
  std::vector<double> w, perp, cr;
};

/// Per-call scratch buffers (sized once per series length, reused by every sweep).
struct Scratch {
  std::vector<double> zero, grav, unit;
  std::vector<double> yo, yv, ya, yac, tmp, t2, dyo, dyv, dya, dyac, dfh, dnh, z, zn, F, tau;
  RotScratch rot;
};

/// Taylor-mode RNEA over a chart tree.
///
/// Not thread-safe: one instance owns its work arrays.
class TaylorRnea {
 public:
  TaylorRnea(std::vector<Body> bodies, std::array<double, 3> gravity);

  int nbodies() const { return static_cast<int>(bodies_.size()); }
  int nv() const { return nv_; }

  /// Replace the constant placement of body `b` (used to re-centre the free-flyer chart).
  void set_placement(int b, const double* R, const double* p);

  /// Declare body 0 the first chart joint of a free-flyer whose Pinocchio joint placement is
  /// (R, p) and whose configuration is q0[0:7] = (position, quaternion x y z w).
  void set_freeflyer(const double* R, const double* p);

  /// Centre the chart on Pinocchio configuration q0: fill theta0[nv] and, for a free-flyer,
  /// set body 0's placement to jointPlacement * SE3(q0[0:7]).
  void centre_chart(const double* q0, double* theta0);

  /// Residual series of RNEA(q(t), v(t), dv/dt(t)) + armature terms, orders 0..K.
  ///
  /// theta0[nv]: chart-joint offsets (angle or displacement at x = 0).
  /// X[(N+1) * nv]: position-displacement coefficients, row-major by order.
  /// V[(M+1) * nv]: velocity coefficients.
  /// out[(K+1) * nv]: residual coefficients E[k][i].
  void residual(const double* theta0, const double* X, int nx, const double* V, int nvc,
                int K, double* out);

  /// As residual(), and additionally the series of the partial derivatives of E(t) with
  /// respect to x(t), v(t) and a(t) = dv/dt(t): Dq[(K+1) * nv * nv] with Dq[k][row][col],
  /// likewise Dv and Ma. Then dE[k]/dX[j] = Dq[k-j] and
  /// dE[k]/dV[j] = Dv[k-j] + j * Ma[k-j+1] exactly.
  void residual_and_partials(const double* theta0, const double* X, int nx, const double* V,
                             int nvc, int K, double* out, double* Dq, double* Dv,
                             double* Ma);

  /// Order 0 only: the residual out[nv] at (x = X[0], v = V[0], a = 0) and the mass matrix
  /// Ma[nv * nv] = dE/da (the a-sweeps of residual_and_partials, without the x- and v-sweeps).
  void residual_and_mass(const double* theta0, const double* X, const double* V, double* out,
                         double* Ma);

  /// Set the contact points (none: no contact and no cost), the ground plane
  /// n . x = height (n unit, pointing out of the ground) and the law's parameters.
  void set_contacts(std::vector<ContactPoint> points, const double* normal, double height,
                    const ContactLaw& law);
  int ncontacts() const { return static_cast<int>(contacts_.size()); }

  /// Contact terms alone: out[(K+1) * nv] = series of -J(x(t))^T f(t) (chart rows) and the
  /// exact partial series Dq, Dv of that term (same layouts as residual_and_partials; the
  /// contact force does not depend on accelerations). No inertia, gravity or armature.
  void contact_partials(const double* theta0, const double* X, int nx, const double* V,
                        int nvc, int K, double* out, double* Dq, double* Dv);

  /// Work counters (number of residual and tangent sweeps since construction).
  long n_residual_sweeps() const { return n_res_; }
  long n_tangent_sweeps() const { return n_tan_; }

 private:
  enum DirType { kDirX = 0, kDirV = 1, kDirA = 2 };

  void resize(int L);
  void load_joint_series(const double* theta0, const double* X, int nx, const double* V,
                         int nvc);
  void forward_pass();
  void backward_pass(double* out);
  void tangent_sweep(int dir, int j, double* D);
  void contact_pass(bool tangents);
  void contact_tangents(int dir, int j, bool rigid);
  void run_sweeps(double* Dq, double* Dv, double* Ma);

  std::vector<Body> bodies_;
  std::array<double, 3> gravity_;
  int nv_ = 0;
  int L_ = 0;  // number of series coefficients, K + 1
  long n_res_ = 0;
  long n_tan_ = 0;

  // Per-body series storage: [body][component][order]; vectors of 3 series use 3 * L.
  std::vector<double> th_, thd_, thdd_, s_, c_;          // L per body
  std::vector<double> om_, vl_, al_, acl_;              // 3L per body: omega, v, alpha, a
  std::vector<double> fh_, nh_;                         // momentum I v (f, n)
  std::vector<double> f_, n_;                           // body force (accumulated)
  std::vector<double> dom_, dvl_, dal_, dacl_, df_, dn_;  // tangents
  Scratch ws_;
  bool ff_ = false;
  std::array<double, 9> ffR_{};
  std::array<double, 3> ffp_{};
  std::vector<char> skip_x_;                             // x-sweep identically zero
  std::vector<std::vector<int>> subtree_;                // subtree (incl. root), DFS order
  std::vector<std::vector<int>> ancestors_;              // strict ancestors, nearest first

  // contact (empty contacts_: none)
  std::vector<ContactPoint> contacts_;
  std::array<double, 3> cn_{0.0, 0.0, 1.0};
  double ch_ = 0.0;
  ContactLaw law_;
  bool inertia_off_ = false;                 // contact_partials: contact terms only
  std::vector<int> chain_;                   // bodies carrying or supporting a contact point
  std::vector<char> in_chain_;               // the body's subtree holds a contact point
  std::vector<std::vector<int>> body_contacts_;  // contact points per body
  std::vector<double> Rw_, pw_;              // world rotation (9L, row-major) and origin (3L)
  // per contact point: world position, velocity, force, slip velocity (3L each) and the
  // scalar series kept for the tangents: sigmoid w, g = s / slip, A = df_n/ddelta,
  // c w, w / slip, g / slip^2 (L each)
  std::vector<double> cp_, cpd_, cf_, cvt_, cw_, cg_, cA_, ccw_, ciw_, cg3_;
  std::vector<double> cs_L_;                 // scalar scratch (kContactScalarScratch * L)
  std::vector<double> cs_3L_;                // 3-vector scratch (kContactVectorScratch * 3L)
};

}  // namespace dp_kernel
