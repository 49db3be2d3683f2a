// SPDX-License-Identifier: Apache-2.0
//
// Implementation of the compiled fixed-step HOP stepper (see hop_stepper.hpp). Each block
// names the Python function whose algorithm it runs; the two are kept numerically identical
// up to rounding (test/test_compiled_stepper.py compares them).
#include "hop_stepper.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <stdexcept>

#include "residual_terms.hpp"

namespace dp_kernel {

namespace {

bool all_finite(const std::vector<double>& v, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) return false;
  return true;
}

// rms_norm of core/newton.py: |v|_2 / sqrt(size).
double rms(const std::vector<double>& v, int n) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) s += v[i] * v[i];
  return std::sqrt(s) / std::sqrt(static_cast<double>(std::max(n, 1)));
}

std::string format_g(const char* fmt, double x) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), fmt, x);
  return buf;
}

}  // namespace

// ------------------------------------------------------------------------- dense LU
// Right-looking Gaussian elimination with partial pivoting (Golub & Van Loan, Matrix
// Computations, 4th ed., Alg. 3.4.1), the factorisation LAPACK getrf computes. A zero pivot
// column is left as it is (as getrf does); the solve then produces Inf/NaN, which the Newton
// iteration reports as a singular matrix.
void lu_factor(int n, const double* a, DenseLu& lu) {
  lu.n = n;
  lu.a.assign(a, a + static_cast<std::size_t>(n) * n);
  lu.piv.resize(n);
  double* A = lu.a.data();
  for (int j = 0; j < n; ++j) {
    int p = j;
    double best = std::fabs(A[j * n + j]);
    for (int i = j + 1; i < n; ++i) {
      const double v = std::fabs(A[i * n + j]);
      if (v > best) {
        best = v;
        p = i;
      }
    }
    lu.piv[j] = p;
    if (best == 0.0) continue;
    if (p != j)
      for (int c = 0; c < n; ++c) std::swap(A[j * n + c], A[p * n + c]);
    const double inv = 1.0 / A[j * n + j];
    const double* rj = A + j * n;
    for (int i = j + 1; i < n; ++i) {
      double* ri = A + i * n;
      const double l = (ri[j] *= inv);
      if (l == 0.0) continue;
      for (int c = j + 1; c < n; ++c) ri[c] -= l * rj[c];
    }
  }
}

void lu_solve(const DenseLu& lu, double* b) {
  const int n = lu.n;
  const double* A = lu.a.data();
  for (int i = 0; i < n; ++i)
    if (lu.piv[i] != i) std::swap(b[i], b[lu.piv[i]]);
  for (int i = 1; i < n; ++i) {
    double s = b[i];
    for (int c = 0; c < i; ++c) s -= A[i * n + c] * b[c];
    b[i] = s;
  }
  for (int i = n - 1; i >= 0; --i) {
    double s = b[i];
    for (int c = i + 1; c < n; ++c) s -= A[i * n + c] * b[c];
    b[i] = s / A[i * n + i];
  }
}

// ------------------------------------------------------------------------- set-up
HopStepper::HopStepper(int nv, HopMethodData method, HopConstants constants)
    : n_(nv), m_(std::move(method)), c_(std::move(constants)) {
  p_ = m_.p;
  q_ = m_.q;
  g_ = m_.g;
  if (n_ < 1 || q_ < 1 || p_ < 0 || g_ < 0 || g_ > p_)
    throw std::invalid_argument("HopStepper: need nv >= 1, q >= 1, 0 <= g <= p");
  pp_ = m_.pp;
  D_ = m_.D;
  K_ = m_.K;
  if (pp_ != p_ - g_ || D_ != pp_ + q_)
    throw std::invalid_argument("HopStepper: need pp = p - g and D = p - g + q");
  nu_ = q_ * n_;
  const std::size_t Kqq = static_cast<std::size_t>(K_) * q_ * q_;
  if (K_ < D_ + 1 || m_.L.size() != static_cast<std::size_t>(q_) * K_ ||
      m_.M.size() != static_cast<std::size_t>(q_) * (q_ + 1) || m_.Cy.size() != Kqq ||
      m_.Csel.size() != Kqq || m_.Ca.size() != Kqq ||
      m_.binom.size() != static_cast<std::size_t>(D_ + 1) * (D_ + 1))
    throw std::invalid_argument("HopStepper: method arrays of inconsistent shapes");
  if (c_.max_iter < 1 || c_.full_iter_factor < 1)
    throw std::invalid_argument("HopStepper: iteration limits must be >= 1");
  const std::size_t Kn = static_cast<std::size_t>(K_) * n_;
  const std::size_t Knn = Kn * n_;
  hp_.resize(K_);
  inv_hp_.resize(K_);
  inv_k_.resize(std::max(K_ - 1, 1));
  for (int k = 1; k < K_; ++k) inv_k_[k - 1] = 1.0 / k;  // 1 / arange(1, K)
  Yf_.resize(static_cast<std::size_t>(pp_ + 1) * n_);
  Vf_.resize(Yf_.size());
  guess_.resize(nu_);
  for (auto* v : {&Y_, &V_, &A_, &X_, &Vs_, &E_}) v->resize(Kn);
  for (auto* v : {&Dq_, &Dv_, &Ma_}) v->resize(Knn);
  phi_.resize(nu_);
  J_.resize(static_cast<std::size_t>(nu_) * nu_);
  x_.resize(nu_);
  dx_.resize(nu_);
  w_.resize(nu_);
  theta0_.resize(n_);
}

void HopStepper::set_step(double h) {
  // _RobotResidual._powers: hp = h ** arange(K), 1 / hp
  h_ = h;
  for (int k = 0; k < K_; ++k) {
    hp_[k] = std::pow(h, static_cast<double>(k));
    inv_hp_[k] = 1.0 / hp_[k];
  }
}

// ------------------------------------------------------------------------- one evaluation
// HOPSolver._build (second order, pairing): full scaled polynomials from the start data and x.
void HopStepper::build(const double* x) {
  const int n = n_;
  std::fill(Y_.begin(), Y_.end(), 0.0);
  std::fill(V_.begin(), V_.end(), 0.0);
  std::fill(A_.begin(), A_.end(), 0.0);
  std::copy(Yf_.begin(), Yf_.end(), Y_.begin());
  std::copy(Vf_.begin(), Vf_.end(), V_.begin());
  std::copy(x, x + nu_, V_.begin() + static_cast<std::ptrdiff_t>(pp_ + 1) * n);
  const double* M = m_.M.data();
  for (int i = 0; i < q_; ++i)  // Y[pp+1+i] = h * sum_j M[i, j] V[pp+j]
    for (int c = 0; c < n; ++c) {
      double s = 0.0;
      for (int j = 0; j <= q_; ++j) s += M[i * (q_ + 1) + j] * V_[(pp_ + j) * n + c];
      Y_[(pp_ + 1 + i) * n + c] = h_ * s;
    }
  for (int m = 0; m < D_; ++m)  // A[m] = (m+1) V[m+1] / h
    for (int c = 0; c < n; ++c) A_[m * n + c] = (m + 1) * V_[(m + 1) * n + c] / h_;
}

// HOPSolver._system (second order, pairing) with _RobotResidual.evaluate: phi = L @ (E h^k)
// into phi_, and with `jac` the exact Jacobian into J_.
bool HopStepper::evaluate(const double* x, bool jac, HopCounters& work) {
  const int n = n_, K = K_, q = q_;
  build(x);
  // unscaled series: X = Yhat / h^k; the velocity series whose derivative is A
  for (int k = 0; k < K; ++k)
    for (int c = 0; c < n; ++c) X_[k * n + c] = Y_[k * n + c] * inv_hp_[k];
  for (int c = 0; c < n; ++c) Vs_[c] = V_[c];
  for (int k = 1; k < K; ++k)
    for (int c = 0; c < n; ++c)
      Vs_[k * n + c] = (A_[(k - 1) * n + c] * inv_hp_[k - 1]) * inv_k_[k - 1];
  const HopRunInput& in = *in_;
  const auto t_start = std::chrono::steady_clock::now();
  if (jac)
    core_->residual_and_partials(theta0_.data(), X_.data(), K, Vs_.data(), K, K - 1,
                                 E_.data(), Dq_.data(), Dv_.data(), Ma_.data());
  else
    core_->residual(theta0_.data(), X_.data(), K, Vs_.data(), K, K - 1, E_.data());
  const std::chrono::duration<double> t_kernel = std::chrono::steady_clock::now() - t_start;
  (jac ? work.t_partials : work.t_residual) += t_kernel.count();
  add_linear_terms(K, n, K, K, in.nb, theta0_.data(), X_.data(), Vs_.data(), in.stiffness,
                   in.damping, in.B, E_.data());
  ++work.nfev;
  if (jac) {
    add_linear_partials(n, in.stiffness, in.damping, Dq_.data(), Dv_.data());
    ++work.njev;
  }
  for (int k = 0; k < K; ++k)
    for (int c = 0; c < n; ++c) E_[k * n + c] *= hp_[k];
  const double* L = m_.L.data();
  for (int k = 0; k < q; ++k)
    for (int c = 0; c < n; ++c) {
      double s = 0.0;
      for (int m = 0; m < K; ++m) s += L[k * K + m] * E_[m * n + c];
      phi_[k * n + c] = s;
    }
  if (!jac) return true;
  // J[(k, i), (f, j)] = sum_r h C_y[r,k,f] G0[r,i,j] + C_sel[r,k,f] G1[r,i,j]
  //                          + C_a[r,k,f] G2[r,i,j] / h,        G_r = partials[r] h^r
  std::fill(J_.begin(), J_.end(), 0.0);
  const std::size_t nn = static_cast<std::size_t>(n) * n;
  for (int r = 0; r < K; ++r)
    for (int k = 0; k < q; ++k)
      for (int f = 0; f < q; ++f) {
        const std::size_t ci = (static_cast<std::size_t>(r) * q + k) * q + f;
        const double w0 = h_ * m_.Cy[ci] * hp_[r];
        const double w1 = m_.Csel[ci] * hp_[r];
        const double w2 = m_.Ca[ci] * hp_[r] / h_;
        if (w0 == 0.0 && w1 == 0.0 && w2 == 0.0) continue;
        const double* dq = Dq_.data() + r * nn;
        const double* dv = Dv_.data() + r * nn;
        const double* da = Ma_.data() + r * nn;
        for (int i = 0; i < n; ++i) {
          double* row = J_.data() + static_cast<std::size_t>(k * n + i) * nu_ + f * n;
          for (int j = 0; j < n; ++j)
            row[j] += w0 * dq[i * n + j] + w1 * dv[i * n + j] + w2 * da[i * n + j];
        }
      }
  return true;
}

// ------------------------------------------------------------------------- Newton
// core/newton.py newton_solve, line by line (the final iterate is left in x_).
HopStepper::Newton HopStepper::newton(const double* x0, const double* scale, double tol,
                                      std::shared_ptr<const DenseLu> lu, bool full,
                                      int max_iter, double rel_scale, HopCounters& work) {
  Newton res;
  std::copy(x0, x0 + nu_, x_.begin());
  bool have_old = false, have_rate = false;
  double dx_norm_old = 0.0, rate = 0.0;
  res.message = "iteration limit reached";
  int iters = 0;
  for (int k = 0; k < max_iter; ++k) {
    iters = k + 1;
    const bool want_jac = full || !lu;
    evaluate(x_.data(), want_jac, work);
    if (!all_finite(phi_, nu_)) {
      res.message = "non-finite residual";
      break;
    }
    if (want_jac) {
      if (!all_finite(J_, J_.size())) {
        res.message = "non-finite Jacobian";
        break;
      }
      auto fresh = std::make_shared<DenseLu>();
      lu_factor(nu_, J_.data(), *fresh);
      lu = std::move(fresh);
      ++work.nlu;
    }
    std::copy(phi_.begin(), phi_.end(), dx_.begin());
    lu_solve(*lu, dx_.data());
    for (int i = 0; i < nu_; ++i) dx_[i] = -dx_[i];
    if (!all_finite(dx_, nu_)) {
      res.message = "singular Newton matrix";
      break;
    }
    for (int i = 0; i < nu_; ++i) {
      x_[i] += dx_[i];
      w_[i] = dx_[i] / (scale[i] + rel_scale * std::fabs(x_[i]));
    }
    const double dx_norm = rms(w_, nu_);
    if (dx_norm == 0.0) {
      res.converged = true;
      break;
    }
    if (have_old) {
      rate = dx_norm / dx_norm_old;
      have_rate = true;
    }
    if (!full && have_rate &&
        (rate >= c_.max_rate ||
         std::pow(rate, static_cast<double>(max_iter - k)) / (1 - rate) * dx_norm > tol)) {
      res.message = "slow or divergent convergence (rate " + format_g("%.3g", rate) + ")";
      break;
    }
    if (have_rate && rate < 1 && rate / (1 - rate) * dx_norm < tol) {
      res.converged = true;
      break;
    }
    if (!have_rate && dx_norm < tol * c_.first_update_factor) {
      res.converged = true;
      break;
    }
    dx_norm_old = dx_norm;
    have_old = true;
  }
  if (res.converged) res.message = "converged";
  res.n_iter = iters;
  res.rate = have_rate ? rate : std::numeric_limits<double>::quiet_NaN();
  res.lu = std::move(lu);
  work.nnewton += iters;
  return res;
}

// core/hop.py lu_key: h rounded to `digits` significant digits, through the same decimal
// formatting Python's f'{h:.{digits}g}' uses (correctly rounded both ways).
static double lu_key(double h, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*g", digits, h);
  return std::strtod(buf, nullptr);
}

// HOPSolver._solve: attempts cached LU -> fresh LU -> exact Newton; LU cache update; the
// step polynomial is left in Y_, V_ (rows 0..D) and the step-end state in X_[0 .. 2n).
bool HopStepper::solve(double h, const HopRunInput& in, const double* y_ref,
                       HopCounters& work, std::string& message) {
  set_step(h);
  const int n = n_;
  std::vector<double> scale(nu_);  // _unknown_scale: tile(atol + rtol |y|)[n:], q)
  for (int f = 0; f < q_; ++f)
    for (int i = 0; i < n; ++i)
      scale[f * n + i] = in.atol[n + i] + in.rtol * std::fabs(y_ref[n + i]);
  std::shared_ptr<const DenseLu> cached;
  const double key = lu_key(h, c_.lu_key_digits);
  if (!in.full_newton)
    for (auto& e : lu_cache_)
      if (e.first == key) cached = e.second;
  Newton res;
  bool done = false;
  if (!in.full_newton) {
    std::vector<std::shared_ptr<const DenseLu>> plan;
    if (cached) plan.push_back(cached);
    plan.push_back(nullptr);
    for (auto& lu_try : plan) {
      res = newton(guess_.data(), scale.data(), in.newton_tol, lu_try, false, c_.max_iter,
                   in.rtol, work);
      if (res.converged) {
        done = true;
        break;
      }
      ++work.nfailed;
    }
  }
  if (!done) {
    res = newton(guess_.data(), scale.data(), in.newton_tol, nullptr, true,
                 c_.full_iter_factor * c_.max_iter, in.rtol, work);
    if (!res.converged) {
      ++work.nfailed;
      message = res.message;
      return false;
    }
  }
  if (!in.full_newton) {
    if (res.n_iter > 2 && std::isfinite(res.rate) && res.rate > c_.recompute_rate) {
      lu_cache_.erase(std::remove_if(lu_cache_.begin(), lu_cache_.end(),
                                     [key](const auto& e) { return e.first == key; }),
                      lu_cache_.end());
    } else {
      lu_cache_.erase(std::remove_if(lu_cache_.begin(), lu_cache_.end(),
                                     [&](const auto& e) {
                                       for (double f : c_.lu_keep)
                                         if (e.first == lu_key(f * h, c_.lu_key_digits))
                                           return false;
                                       return true;
                                     }),
                      lu_cache_.end());
      bool stored = false;
      for (auto& e : lu_cache_)
        if (e.first == key) {
          e.second = res.lu;
          stored = true;
        }
      if (!stored) lu_cache_.emplace_back(key, res.lu);
    }
  }
  build(x_.data());
  // y_end = [Y.sum(0), V.sum(0)] over rows 0..D (kept in X_, free after the last evaluation)
  for (int c = 0; c < n; ++c) {
    double sy = 0.0, sv = 0.0;
    for (int r = 0; r <= D_; ++r) {
      sy += Y_[r * n + c];
      sv += V_[r * n + c];
    }
    X_[c] = sy;
    X_[n + c] = sv;
  }
  for (int c = 0; c < 2 * n; ++c)
    if (!std::isfinite(X_[c])) {
      message = "non-finite state";
      return false;
    }
  return true;
}

// HOPSolver._next_start (pairing): start data and guess for a step of h_new from the step
// polynomial in Y_, V_ (Eq. 18: re-expansion about the old step end, S[j, k] = rho^j C(k, j)).
void HopStepper::next_start(double h_old, double h_new) {
  const int n = n_, Dp1 = D_ + 1;
  const double rho = h_new / h_old;
  std::vector<double> Vs(static_cast<std::size_t>(Dp1) * n, 0.0);
  for (int j = 0; j < Dp1; ++j) {
    const double rj = std::pow(rho, static_cast<double>(j));
    for (int c = 0; c < n; ++c) {
      double s = 0.0;
      for (int k = 0; k < Dp1; ++k) s += (rj * m_.binom[j * Dp1 + k]) * V_[k * n + c];
      Vs[j * n + c] = s;
    }
  }
  for (int c = 0; c < n; ++c) {
    double sy = 0.0;
    for (int r = 0; r <= D_; ++r) sy += Y_[r * n + c];
    Yf_[c] = sy;
  }
  for (int j = 1; j <= pp_; ++j)
    for (int c = 0; c < n; ++c) Yf_[j * n + c] = h_new * Vs[(j - 1) * n + c] / j;
  std::copy(Vs.begin(), Vs.begin() + static_cast<std::ptrdiff_t>(pp_ + 1) * n, Vf_.begin());
  std::copy(Vs.begin() + static_cast<std::ptrdiff_t>(pp_ + 1) * n, Vs.end(), guess_.begin());
}

// ------------------------------------------------------------------------- the loop
// HOPSolver.step / _step_fixed / _accept, with Predictor._run_segments' early stop for the
// free-flyer chart.
HopRunResult HopStepper::run(TaylorRnea& core, const HopRunInput& in) {
  if (core.nv() != n_) throw std::invalid_argument("HopStepper.run: kernel nv mismatch");
  core_ = &core;
  in_ = &in;
  core.centre_chart(in.q_centre, theta0_.data());
  const int n = n_, Dp1 = D_ + 1;
  HopRunResult out;
  out.y.assign(in.y, in.y + 2 * n);
  std::copy(in.Yf, in.Yf + Yf_.size(), Yf_.begin());
  std::copy(in.Vf, in.Vf + Vf_.size(), Vf_.begin());
  std::copy(in.guess, in.guess + nu_, guess_.begin());
  double t = in.t, h = in.h_first;
  out.status = HopRunResult::kStepLimit;
  for (int step = 0; step < in.max_steps; ++step) {
    std::string msg;
    if (!solve(h, in, out.y.data(), out.work, msg)) {
      out.status = HopRunResult::kFailed;
      out.message = "Newton solve failed at t=" + format_g("%.6g", t) + " (h=" +
                    format_g("%.3g", h) + "): " + msg;
      break;
    }
    out.t0.push_back(t);
    out.h.push_back(h);
    for (int r = 0; r < Dp1; ++r) {
      out.coeffs.insert(out.coeffs.end(), Y_.begin() + r * n, Y_.begin() + (r + 1) * n);
      out.coeffs.insert(out.coeffs.end(), V_.begin() + r * n, V_.begin() + (r + 1) * n);
    }
    const bool lands = (h == in.t_bound - t);
    t = t + h;
    if (lands) t = in.t_bound;
    std::copy(X_.begin(), X_.begin() + 2 * n, out.y.begin());
    ++out.n_steps;
    if (in.t_bound - t <= c_.t_bound_tol * std::max(1.0, std::fabs(in.t_bound))) {
      out.status = HopRunResult::kFinished;
      break;
    }
    if (in.check_chart && n >= 6) {
      double amax = 0.0;
      for (int c = 3; c < 6; ++c) amax = std::max(amax, std::fabs(out.y[c]));
      if (amax > in.max_chart_angle) {
        out.status = HopRunResult::kRecentre;
        break;
      }
    }
    double h_new = in.h_fixed;
    if (in.t_bound - t - h_new <= c_.last_step_tol * h_new) h_new = in.t_bound - t;
    next_start(h, h_new);
    h = h_new;
  }
  out.t = t;
  totals_.add(out.work);
  core_ = nullptr;
  in_ = nullptr;
  return out;
}

}  // namespace dp_kernel
