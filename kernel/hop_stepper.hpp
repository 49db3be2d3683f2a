// SPDX-License-Identifier: Apache-2.0
//
// Compiled fixed-step Hermite-Obreshkov-Pade (HOP) stepper for the second-order robot
// residual with integral-derivative pairing: the algorithm of the Python fixed-step path
// (dynamic_predictor.core.hop.HOPSolver._step_fixed / _solve / _next_start with
// dynamic_predictor.core.newton.newton_solve and predictor._RobotResidual), run for many
// steps without returning to Python.
//
// Per step of size h from fixed start data (Yf, Vf) (scaled coefficients 0..p-g) and the free
// velocity coefficients x (q rows of nv):
//   V[p-g+1..D] = x,  Y[p-g+1..D] = h * M @ V[p-g..D]     (pairing, patent Eqs. 36/39),
//   A[m] = (m+1) V[m+1] / h,
//   E = RNEA + stiffness * q + damping * v - B             (unscaled Taylor coefficients),
//   phi = L @ (E * h^k)                                     (end conditions, Eq. 41),
//   J = h C_y_pair . G0 + C_sel . G1 + C_a . G2 / h,  G_r = partials[r] * h^r
// and simplified Newton (Hairer & Wanner II, Sec. IV.8) with a factorisation reused across
// steps and calls of equal h: cached LU -> fresh LU -> exact Newton with a larger iteration
// limit. The next step's start data and guess are the shifted Hermite polynomial (Eq. 18).
//
// Every constant of the method (L, M, C tensors, binomial table of the shift matrix, p, q, g)
// and of Newton's method (iteration limits, rate bounds, factors) is taken from Python at
// construction, where it is computed (exactly, with fractions) in core/hermite.py and
// core/hop.py; nothing numerical is re-derived here.
//
// References:
//   P. Milenkovic, US patent 9,260,147 (2016), Eqs. 18, 36, 39, 41, 42.
//   E. Hairer, G. Wanner, Solving Ordinary Differential Equations II, 2nd ed., Springer 1996,
//   Sec. IV.8 (simplified Newton, convergence-rate monitoring).
#pragma once

#include <array>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "taylor_rnea.hpp"

namespace dp_kernel {

/// Constant algebra of one HOP configuration (copied from the Python HOPMethod).
struct HopMethodData {
  int p = 0, q = 1, g = 0;
  int pp = 0;                 ///< p - g: highest fixed coefficient (HOPMethod.pp)
  int D = 1;                  ///< p - g + q: polynomial degree (HOPMethod.D)
  std::vector<double> L;      ///< (q, K) end-condition matrix, K = N + 1
  std::vector<double> M;      ///< (q, q + 1) pairing matrix
  std::vector<double> Cy;     ///< (K, q, q) C_y_pair
  std::vector<double> Csel;   ///< (K, q, q) C_sel
  std::vector<double> Ca;     ///< (K, q, q) C_a
  std::vector<double> binom;  ///< (D + 1, D + 1) shift matrix at rho = 1: binom[j, k] = C(k, j)
  int K = 0;                  ///< number of residual series coefficients
};

/// Newton and step-control constants (copied from core/newton.py and core/hop.py).
struct HopConstants {
  int max_iter = 0;                  ///< NEWTON_MAXITER
  double max_rate = 0.0;             ///< NEWTON_MAX_RATE
  double first_update_factor = 0.0;  ///< NEWTON_FIRST_UPDATE_FACTOR
  int full_iter_factor = 0;          ///< FULL_NEWTON_ITER_FACTOR
  double recompute_rate = 0.0;       ///< RECOMPUTE_RATE
  std::vector<double> lu_keep;       ///< LU_CACHE_KEEP_FACTORS
  int lu_key_digits = 17;            ///< LU_KEY_DIGITS (cache key: h to this many digits)
  double last_step_tol = 0.0;        ///< FIXED_LAST_STEP_TOL
  double t_bound_tol = 0.0;          ///< T_BOUND_TOL
};

/// Dense LU factorisation with partial pivoting (row-major, LAPACK getrf convention).
struct DenseLu {
  int n = 0;
  std::vector<double> a;  ///< L (unit, below the diagonal) and U
  std::vector<int> piv;   ///< row interchanged with row i at step i
};

/// Factor the row-major (n, n) matrix `a` in place into `lu`.
void lu_factor(int n, const double* a, DenseLu& lu);
/// Solve A x = b in place (b overwritten by x).
void lu_solve(const DenseLu& lu, double* b);

/// Work counters (same meaning as HOPSolver's nfev, njev, nlu, nnewton, nfailed), and the
/// (steady-clock) time spent inside the kernel's residual / residual-and-partials calls.
struct HopCounters {
  long nfev = 0, njev = 0, nlu = 0, nnewton = 0, nfailed = 0;
  double t_residual = 0.0, t_partials = 0.0;  // seconds
  void add(const HopCounters& o) {
    nfev += o.nfev;
    njev += o.njev;
    nlu += o.nlu;
    nnewton += o.nnewton;
    nfailed += o.nfailed;
    t_residual += o.t_residual;
    t_partials += o.t_partials;
  }
};

/// One segment of fixed steps with constant applied torque B.
struct HopRunInput {
  const double* q_centre = nullptr;  ///< Pinocchio configuration of the chart centre (nq)
  const double* stiffness = nullptr;  ///< (nv) k + kp
  const double* damping = nullptr;    ///< (nv) d + kd
  const double* B = nullptr;          ///< (nb, nv) applied-torque coefficients
  int nb = 0;
  double t = 0.0, t_bound = 0.0, h_fixed = 0.0, h_first = 0.0;
  const double* Yf = nullptr;     ///< (p-g+1, nv) first step's start data, scaled with h_first
  const double* Vf = nullptr;     ///< (p-g+1, nv)
  const double* guess = nullptr;  ///< (q * nv) first step's free velocity coefficients
  const double* y = nullptr;      ///< (2 nv) chart state at t (scale of Newton's test)
  double rtol = 0.0;              ///< min(rtol) of the solver
  const double* atol = nullptr;   ///< (2 nv)
  double newton_tol = 0.0;
  bool full_newton = false;
  bool check_chart = false;       ///< stop when max|y[3:6]| > max_chart_angle (free-flyer)
  double max_chart_angle = 0.0;
  int max_steps = 0;
};

/// Outcome of HopStepper::run.
struct HopRunResult {
  enum Status : int { kFinished = 0, kRecentre = 1, kFailed = 2, kStepLimit = 3 };
  int status = kStepLimit;
  std::string message;
  int n_steps = 0;
  double t = 0.0;                 ///< time reached
  std::vector<double> t0, h;      ///< per accepted step
  std::vector<double> coeffs;     ///< (n_steps, D + 1, 2 nv): [Y | V] scaled coefficients
  std::vector<double> y;          ///< (2 nv) state at t
  HopCounters work;
};

/// The compiled fixed-step stepper (see the file comment). Not thread-safe: one caller at a
/// time (the bindings serialise calls); it keeps factorisations by step size across runs.
class HopStepper {
 public:
  HopStepper(int nv, HopMethodData method, HopConstants constants);

  /// Run fixed steps from `in` with the kernel `core` (its chart is re-centred on q_centre).
  HopRunResult run(TaylorRnea& core, const HopRunInput& in);

  int nv() const { return n_; }
  int n_unknowns() const { return q_ * n_; }
  int n_start_rows() const { return pp_ + 1; }  ///< rows of the start data Yf, Vf
  int n_coeff_rows() const { return D_ + 1; }   ///< rows of a step polynomial
  const HopCounters& totals() const { return totals_; }
  int lu_cache_size() const { return static_cast<int>(lu_cache_.size()); }
  void clear_lu_cache() { lu_cache_.clear(); }

 private:
  struct Newton {
    bool converged = false;
    int n_iter = 0;
    double rate = 0.0;  // NaN when no rate was measured
    std::shared_ptr<const DenseLu> lu;
    std::string message;
  };

  void set_step(double h);
  void build(const double* x);
  bool evaluate(const double* x, bool jac, HopCounters& work);
  Newton newton(const double* x0, const double* scale, double tol,
                std::shared_ptr<const DenseLu> lu, bool full, int max_iter, double rel_scale,
                HopCounters& work);
  bool solve(double h, const HopRunInput& in, const double* y_ref, HopCounters& work,
             std::string& message);
  void next_start(double h_old, double h_new);

  int n_, p_, q_, g_, pp_, D_, K_, nu_;
  HopMethodData m_;
  HopConstants c_;
  HopCounters totals_;
  std::vector<std::pair<double, std::shared_ptr<const DenseLu>>> lu_cache_;

  // per-run data
  TaylorRnea* core_ = nullptr;
  const HopRunInput* in_ = nullptr;
  std::vector<double> theta0_;
  // per-step data
  double h_ = 0.0;
  std::vector<double> hp_, inv_hp_, inv_k_;
  std::vector<double> Yf_, Vf_, guess_;        // start data and guess of the current step
  // scratch
  std::vector<double> Y_, V_, A_, X_, Vs_, E_, Dq_, Dv_, Ma_, phi_, J_, x_, dx_, w_;
};

}  // namespace dp_kernel
