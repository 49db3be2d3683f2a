// SPDX-License-Identifier: Apache-2.0
//
// The prediction engine (see engine.hpp): set-up, the step, Newton, start data, control loop.
#include "engine.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <stdexcept>

#include "engine_util.hpp"
#include "residual_terms.hpp"

namespace dp_kernel {

using namespace engine_util;  // NOLINT(build/namespaces)

void EngineCounters::add(const EngineCounters& o) {
  steps += o.steps;
  substeps += o.substeps;
  rejected += o.rejected;
  nfev += o.nfev;
  njev += o.njev;
  nlu += o.nlu;
  nnewton += o.nnewton;
  nfailed += o.nfailed;
  restarts += o.restarts;
  tail_rejected += o.tail_rejected;
  t_kernel += o.t_kernel;
  t_estimate += o.t_estimate;
}

void Engine::Stage::resize(int n) {
  nu = m.q * n;
  const std::size_t Kn = static_cast<std::size_t>(m.K) * n;
  for (auto* v : {&Y, &V, &A, &X, &Vs, &E}) v->assign(Kn, 0.0);
  for (auto* v : {&phi, &x, &dx, &w}) v->assign(nu, 0.0);
  J.assign(static_cast<std::size_t>(nu) * nu, 0.0);
}

Engine::Engine(int nv, EngineMethod base, EngineMethod companion, EngineConstants constants,
               ChartLayout layout)
    : n_(nv), layout_(std::move(layout)), c_(constants) {
  base_.m = std::move(base);
  comp_.m = std::move(companion);
  for (const EngineMethod* m : {&base_.m, &comp_.m}) {
    if (m->q < 1 || m->p < 0 || m->g < 0 || m->g > m->p || m->pp != m->p - m->g ||
        m->D != m->pp + m->q || m->K < m->D + 1)
      throw std::invalid_argument("Engine: inconsistent method orders");
    const std::size_t Kqq = static_cast<std::size_t>(m->K) * m->q * m->q;
    if (m->L.size() != static_cast<std::size_t>(m->q) * m->K ||
        m->M.size() != static_cast<std::size_t>(m->q) * (m->q + 1) || m->Cy.size() != Kqq ||
        m->Csel.size() != Kqq || m->Ca.size() != Kqq ||
        m->binom.size() != static_cast<std::size_t>(m->D + 1) * (m->D + 1))
      throw std::invalid_argument("Engine: method arrays of inconsistent shapes");
  }
  if (comp_.m.pp != base_.m.pp || comp_.m.q != base_.m.q + 1 || comp_.m.K < base_.m.K)
    throw std::invalid_argument("Engine: the companion needs the base's p - g, q + 1, K >= K");
  if (n_ < 1 || layout_.nv != n_) throw std::invalid_argument("Engine: chart layout nv");
  nq_ = layout_.nq;
  P_ = base_.m.p + base_.m.q;
  base_.resize(n_);
  comp_.resize(n_);
  const int Kc = comp_.m.K;
  hp_.resize(Kc);
  inv_hp_.resize(Kc);
  inv_k_.resize(Kc);
  for (int k = 1; k < Kc; ++k) inv_k_[k - 1] = 1.0 / k;
  const std::size_t Kn = static_cast<std::size_t>(Kc) * n_;
  Bk_.assign(Kn, 0.0);
  dB_.assign(Kn, 0.0);
  ks_.assign(n_, 0.0);
  ds_.assign(n_, 0.0);
  const std::size_t rows = static_cast<std::size_t>(base_.m.pp + 1) * n_;
  Yf_.assign(rows, 0.0);
  Vf_.assign(rows, 0.0);
  guess_.assign(base_.nu, 0.0);
  sys_.assign(base_.nu, 0.0);
  sys_new_.assign(base_.nu, 0.0);
  Vprev_.assign(static_cast<std::size_t>(base_.m.D + 1) * n_, 0.0);
  Dq_.assign(Kn * n_, 0.0);
  Dv_.assign(Kn * n_, 0.0);
  Ma_.assign(Kn * n_, 0.0);
  scale_.assign(base_.nu, 0.0);
  qc_.assign(nq_, 0.0);
  vc_.assign(n_, 0.0);
  theta0_.assign(n_, 0.0);
  e_.assign(2 * n_, 0.0);
  xend_prev_.assign(n_, 0.0);
}

void Engine::set_step(double h) {
  h_ = h;
  for (std::size_t k = 0; k < hp_.size(); ++k) {
    hp_[k] = std::pow(h, static_cast<double>(k));
    inv_hp_[k] = 1.0 / hp_[k];
  }
}

// B (Kc rows) of the step [t, t + h] in powers of (t' - t): the piece's polynomial
// re-expanded about t, plus what the Python callback adds; stiffness and damping of the piece.
void Engine::step_inputs(const PredictRequest& req, int piece, double t, double h, int rows) {
  const int n = n_;
  const InputPieces& in = req.in;
  std::fill(Bk_.begin(), Bk_.end(), 0.0);
  const double s = t - in.breaks[piece];
  const double* Bp = in.B + static_cast<std::size_t>(piece) * in.rows * n;
  const int r = std::min(in.rows, rows);
  for (int j = 0; j < r; ++j)
    for (int k = j; k < in.rows; ++k) {
      const double w = binomial(k, j) * std::pow(s, k - j);
      for (int i = 0; i < n; ++i) Bk_[j * n + i] += w * Bp[k * n + i];
    }
  std::copy(in.stiffness + piece * n, in.stiffness + (piece + 1) * n, ks_.begin());
  std::copy(in.damping + piece * n, in.damping + (piece + 1) * n, ds_.begin());
  (void)h;
}

// Full scaled polynomials of a stage from the start data and the free parameters x.
void Engine::build(Stage& s, const double* x) {
  const int n = n_, pp = s.m.pp, q = s.m.q, D = s.m.D;
  std::fill(s.Y.begin(), s.Y.end(), 0.0);
  std::fill(s.V.begin(), s.V.end(), 0.0);
  std::fill(s.A.begin(), s.A.end(), 0.0);
  std::copy(Yf_.begin(), Yf_.end(), s.Y.begin());
  std::copy(Vf_.begin(), Vf_.end(), s.V.begin());
  std::copy(x, x + s.nu, s.V.begin() + static_cast<std::ptrdiff_t>(pp + 1) * n);
  const double* M = s.m.M.data();
  for (int i = 0; i < q; ++i)  // Y[pp+1+i] = h sum_j M[i, j] V[pp+j]
    for (int c = 0; c < n; ++c) {
      double acc = 0.0;
      for (int j = 0; j <= q; ++j) acc += M[i * (q + 1) + j] * s.V[(pp + j) * n + c];
      s.Y[(pp + 1 + i) * n + c] = h_ * acc;
    }
  for (int m = 0; m < D; ++m)  // A[m] = (m+1) V[m+1] / h
    for (int c = 0; c < n; ++c) s.A[m * n + c] = (m + 1) * s.V[(m + 1) * n + c] / h_;
}

// phi = L (E h^k) of a stage at x; with `partials` the kernel's partial series (to the
// companion's length) into Dq_, Dv_, Ma_, the linear terms' partials included.
void Engine::evaluate(Stage& s, const double* x, bool partials, EngineCounters& w,
                      int partial_rows) {
  const int n = n_, K = s.m.K, q = s.m.q;
  build(s, x);
  for (int k = 0; k < K; ++k)
    for (int c = 0; c < n; ++c) s.X[k * n + c] = s.Y[k * n + c] * inv_hp_[k];
  for (int c = 0; c < n; ++c) s.Vs[c] = s.V[c];
  for (int k = 1; k < K; ++k)
    for (int c = 0; c < n; ++c)
      s.Vs[k * n + c] = (s.A[(k - 1) * n + c] * inv_hp_[k - 1]) * inv_k_[k - 1];
  const auto t_start = std::chrono::steady_clock::now();
  if (partials) {
    const int Kc = partial_rows > 0 ? partial_rows : comp_.m.K;
    tmp_.resize(static_cast<std::size_t>(Kc) * n);
    core_->residual_and_partials(theta0_.data(), s.X.data(), K, s.Vs.data(), K, Kc - 1,
                                 tmp_.data(), Dq_.data(), Dv_.data(), Ma_.data());
    std::copy(tmp_.begin(), tmp_.begin() + static_cast<std::ptrdiff_t>(K) * n, s.E.begin());
    add_linear_partials(n, ks_.data(), ds_.data(), Dq_.data(), Dv_.data());
    ++w.njev;
  } else {
    core_->residual(theta0_.data(), s.X.data(), K, s.Vs.data(), K, K - 1, s.E.data());
  }
  const std::chrono::duration<double> dt = std::chrono::steady_clock::now() - t_start;
  w.t_kernel += dt.count();
  ++w.nfev;
  add_linear_terms(K, n, K, K, K, theta0_.data(), s.X.data(), s.Vs.data(), ks_.data(),
                   ds_.data(), Bk_.data(), s.E.data());
  for (int k = 0; k < K; ++k)
    for (int c = 0; c < n; ++c) s.E[k * n + c] *= hp_[k];
  const double* L = s.m.L.data();
  for (int k = 0; k < q; ++k)
    for (int c = 0; c < n; ++c) {
      double acc = 0.0;
      for (int m = 0; m < K; ++m) acc += L[k * K + m] * s.E[m * n + c];
      s.phi[k * n + c] = acc;
    }
}

// J[(k, i), (f, j)] = sum_r h C_y[r,k,f] G0[r,i,j] + C_sel[r,k,f] G1[r,i,j]
//                          + C_a[r,k,f] G2[r,i,j] / h,        G_r = partials[r] h^r
void Engine::assemble_jacobian(Stage& s) {
  const int n = n_, K = s.m.K, q = s.m.q, nu = s.nu;
  std::fill(s.J.begin(), s.J.end(), 0.0);
  const std::size_t nn = static_cast<std::size_t>(n) * n;
  for (int r = 0; r < K; ++r)
    for (int k = 0; k < q; ++k)
      for (int f = 0; f < q; ++f) {
        const std::size_t ci = (static_cast<std::size_t>(r) * q + k) * q + f;
        const double w0 = h_ * s.m.Cy[ci] * hp_[r];
        const double w1 = s.m.Csel[ci] * hp_[r];
        const double w2 = s.m.Ca[ci] * hp_[r] / h_;
        if (w0 == 0.0 && w1 == 0.0 && w2 == 0.0) continue;
        const double* dq = Dq_.data() + r * nn;
        const double* dv = Dv_.data() + r * nn;
        const double* da = Ma_.data() + r * nn;
        for (int i = 0; i < n; ++i) {
          double* row = s.J.data() + static_cast<std::size_t>(k * n + i) * nu + f * n;
          for (int j = 0; j < n; ++j)
            row[j] += w0 * dq[i * n + j] + w1 * dv[i * n + j] + w2 * da[i * n + j];
        }
      }
}

Engine::Factors* Engine::find(double key) {
  for (auto& f : cache_)
    if (f->key == key) return f.get();
  return nullptr;
}

// A new factorisation of the current step at the stage buffers' last iterate (the partial
// series are in Dq_, Dv_, Ma_): base and companion Newton matrices and T0, T1.
Engine::Factors* Engine::refresh(double key) {
  Factors* f = find(key);
  if (!f) {
    cache_.push_back(std::make_unique<Factors>());
    f = cache_.back().get();
    f->key = key;
  }
  f->rate_age = -1;
  assemble_jacobian(base_);
  lu_factor(base_.nu, base_.J.data(), f->base);
  const auto t_start = std::chrono::steady_clock::now();
  assemble_jacobian(comp_);
  lu_factor(comp_.nu, comp_.J.data(), f->comp);
  assemble_start_sensitivities(*f);
  t_estimate_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  return f;
}

// core/newton.py newton_solve on the base stage, starting from base_.x. `lu`: a cached
// factorisation (simplified Newton), or nullptr: a fresh one at the first iterate (and, with
// `full`, at every iterate), stored in the cache under the step's key.
Engine::Newton Engine::newton(Stage& s, const DenseLu* lu, bool full, int max_iter, double tol,
                              EngineCounters& w) {
  Newton res;
  const int nu = s.nu;
  const double key = lu_key(h_, c_.lu_key_digits);
  // A simplified solve with a kept factorisation may stop after its first update when the
  // contraction rate last measured with that factorisation says the rest is below tol
  // (RADAU5's carried FACCON = max(rate, eps)^0.8; Hairer & Wanner, Solving ODEs II,
  // Sec. IV.8). A rate serves at most carried_rate_steps solves before one is measured again.
  Factors* kept =
      (!full && !fresh_here_ && lu != nullptr && cur_ != nullptr && lu == &cur_->base) ? cur_
                                                                                        : nullptr;
  double carried = std::numeric_limits<double>::infinity();
  if (kept && kept->rate_age >= 0 && kept->rate_age < c_.carried_rate_steps) {
    const double r =
        std::pow(std::max(kept->rate, std::numeric_limits<double>::epsilon()), 0.8);
    if (r < 1) carried = r / (1 - r);
  }
  bool have_old = false, have_rate = false;
  double dx_old = 0.0, rate = 0.0;
  res.message = "iteration limit reached";
  int iters = 0;
  for (int k = 0; k < max_iter; ++k) {
    iters = k + 1;
    const bool want = full || lu == nullptr;
    evaluate(s, s.x.data(), want, w);
    if (!all_finite(s.phi.data(), nu)) {
      res.message = "non-finite residual";
      break;
    }
    if (want) {
      if (!all_finite(Dq_.data(), Dq_.size()) || !all_finite(Dv_.data(), Dv_.size()) ||
          !all_finite(Ma_.data(), Ma_.size())) {
        res.message = "non-finite Jacobian";
        break;
      }
      if (!partials_fresh_) {
        for (auto& f : cache_) stale_.push_back(std::move(f));
        cache_.clear();
      }
      cur_ = refresh(key);
      lu = &cur_->base;
      w.nlu += 2;
      fresh_here_ = true;
      have_partials_ = true;
      partials_fresh_ = true;
      drift_ = 0.0;
    }
    std::copy(s.phi.begin(), s.phi.end(), s.dx.begin());
    lu_solve(*lu, s.dx.data());
    for (int i = 0; i < nu; ++i) s.dx[i] = -s.dx[i];
    if (!all_finite(s.dx.data(), nu)) {
      res.message = "singular Newton matrix";
      break;
    }
    for (int i = 0; i < nu; ++i) {
      s.x[i] += s.dx[i];
      s.w[i] = s.dx[i] / (scale_[i] + req_rtol_ * std::fabs(s.x[i]));
    }
    const double dxn = rms(s.w.data(), nu);
    if (dxn == 0.0) {
      res.converged = true;
      break;
    }
    if (have_old) {
      rate = dxn / dx_old;
      have_rate = true;
    }
    if (have_rate && (rate >= c_.max_rate ||
                      (!full && std::pow(rate, static_cast<double>(max_iter - k)) /
                                        (1 - rate) * dxn > tol))) {
      res.message = "slow or divergent convergence (rate " + fmt("%.3g", rate) + ")";
      break;
    }
    if (have_rate && rate < 1 && rate / (1 - rate) * dxn < tol) {
      res.converged = true;
      break;
    }
    if (!have_rate && (dxn < tol * c_.first_update_factor || carried * dxn < tol)) {
      res.converged = true;
      break;
    }
    dx_old = dxn;
    have_old = true;
  }
  if (res.converged) res.message = "converged";
  // A rate measured on a kept factorisation serves the next solves on it; one stopped
  // without measuring ages it. (A solve on partials taken in the same attempt -- at its
  // first iterate, or the polish after it -- converges about quadratically: its rate says
  // nothing of the later solves on that factorisation, which sit at other states.)
  if (kept && have_rate) {
    kept->rate = rate;
    kept->rate_age = 0;
  } else if (kept && kept->rate_age >= 0) {
    ++kept->rate_age;
  }
  res.n_iter = iters;
  res.rate = have_rate ? rate : std::numeric_limits<double>::quiet_NaN();
  w.nnewton += iters;
  return res;
}

// The base step from the start data (Yf_, Vf_) and guess_ (HOPSolver._solve's plan, with the
// partial series kept between steps as SciPy's Radau keeps its Jacobian): a cached
// factorisation of this step size -> one assembled from the kept partial series -> fresh
// partials at the first iterate -> exact Newton. A solve that converged too slowly marks the
// kept partials stale: the next step starts from fresh ones.
bool Engine::solve_base(const PredictRequest& req, EngineCounters& w, std::string& msg) {
  const int n = n_, q = base_.m.q;
  for (int f = 0; f < q; ++f)
    for (int i = 0; i < n; ++i)
      scale_[f * n + i] = req.atol + req.rtol * std::fabs(Vf_[i]);
  req_rtol_ = req.rtol;
  // Newton stops well below the local error of the steps (the last accepted one's, in the
  // same scaled units): what it leaves is not in the estimate, and summed over many steps far
  // more accurate than the tolerance (small fixed steps) it would dominate the error. Not
  // below what rounding lets the iteration resolve.
  const double newton_tol =
      have_prev_ ? std::min(req.newton_tol,
                            std::max(c_.newton_local_fraction * last_err_norm_,
                                     c_.newton_rounding / req.rtol))
                 : req.newton_tol;
  newton_tol_used_ = newton_tol;
  const double key = lu_key(h_, c_.lu_key_digits);
  Newton res;
  bool done = false;
  cur_ = nullptr;
  if (!req.full_newton) {
    Factors* f = partials_fresh_ ? find(key) : nullptr;
    if (!f && have_partials_ && partials_fresh_) {
      f = refresh(key);  // this step size from the kept partial series: no kernel call
      w.nlu += 2;
    }
    if (f && jump_) {
      // J dx = -dphi/dB dB = L (dB h^k): the free parameters' response to the input jump
      const EngineMethod& m = base_.m;
      std::vector<double> r(base_.nu, 0.0);
      for (int k = 0; k < m.q; ++k)
        for (int mm = 0; mm < m.K; ++mm) {
          const double l = m.L[k * m.K + mm] * hp_[mm];
          if (l == 0.0) continue;
          for (int i = 0; i < n; ++i) r[k * n + i] += l * dB_[mm * n + i];
        }
      lu_solve(f->base, r.data());
      if (all_finite(r.data(), r.size())) {
        for (int i = 0; i < base_.nu; ++i) guess_[i] += r[i];
        jump_applied_ = true;
      }
    }
    if (f) {
      cur_ = f;
      std::copy(guess_.begin(), guess_.end(), base_.x.begin());
      res = newton(base_, &f->base, false, c_.max_iter, newton_tol, w);
      done = res.converged;
      if (!done) ++w.nfailed;
    }
    if (!done) {
      std::copy(guess_.begin(), guess_.end(), base_.x.begin());
      res = newton(base_, nullptr, false, c_.max_iter, newton_tol, w);
      done = res.converged;
      if (!done) ++w.nfailed;
    }
  }
  if (!done) {
    std::copy(guess_.begin(), guess_.end(), base_.x.begin());
    res = newton(base_, nullptr, true, c_.full_iter_factor * c_.max_iter, newton_tol, w);
    if (!res.converged) {
      ++w.nfailed;
      msg = res.message;
      return false;
    }
  }
  if (!req.full_newton && res.n_iter > 2 && std::isfinite(res.rate) &&
      res.rate > c_.recompute_rate) {
    // too slow with these partials: the next step gets fresh ones (the current factors still
    // serve this step's estimate and error propagation)
    partials_fresh_ = false;
    for (auto& f : cache_) stale_.push_back(std::move(f));
    cache_.clear();
  }
  {
    // (from the explicit prediction: the guess without the extrapolated correction sys_)
    std::vector<double> d(base_.nu);
    for (int i = 0; i < base_.nu; ++i) {
      sys_new_[i] = (sys_added_ ? sys_[i] : 0.0) + (base_.x[i] - guess_[i]);
      d[i] = sys_new_[i] / (scale_[i] + req_rtol_ * std::fabs(base_.x[i]));
    }
    root_distance_ = rms(d.data(), base_.nu);
  }
  build(base_, base_.x.data());
  return true;
}

// Start data for p - g >= 1 at the chart centre: the state's Taylor coefficients that make
// the residual's vanish order by order (patent Sec. 3, the inverse procedure). The residual
// is linear in the acceleration coefficient of its own order, with the mass matrix (order-0
// partial dE/da) as the coefficient: one solve per order.
bool Engine::inverse_start(EngineCounters& w, std::string& msg) {
  const int n = n_, pp = base_.m.pp;
  Stage& s = base_;
  std::vector<double> X(static_cast<std::size_t>(pp + 2) * n, 0.0),
      V(static_cast<std::size_t>(pp + 2) * n, 0.0), E;
  std::copy(vc_.begin(), vc_.end(), V.begin());
  DenseLu mass;
  for (int k = 0; k < pp; ++k) {
    E.assign(static_cast<std::size_t>(k + 1) * n, 0.0);
    const auto t_start = std::chrono::steady_clock::now();
    if (k == 0) {
      std::vector<double> dq(static_cast<std::size_t>(n) * n), dv(dq.size()), ma(dq.size());
      core_->residual_and_partials(theta0_.data(), X.data(), 1, V.data(), 1, 0, E.data(),
                                   dq.data(), dv.data(), ma.data());
      lu_factor(n, ma.data(), mass);
      ++w.njev;
      ++w.nlu;
    } else {
      core_->residual(theta0_.data(), X.data(), k + 1, V.data(), k + 1, k, E.data());
    }
    const std::chrono::duration<double> dt = std::chrono::steady_clock::now() - t_start;
    w.t_kernel += dt.count();
    ++w.nfev;
    add_linear_terms(k + 1, n, k + 1, k + 1, k + 1, theta0_.data(), X.data(), V.data(),
                     ks_.data(), ds_.data(), Bk_.data(), E.data());
    std::vector<double> a(E.begin() + static_cast<std::ptrdiff_t>(k) * n,
                          E.begin() + static_cast<std::ptrdiff_t>(k + 1) * n);
    lu_solve(mass, a.data());
    if (!all_finite(a.data(), n)) {
      msg = "singular mass matrix at the step start";
      return false;
    }
    for (int c = 0; c < n; ++c) {
      V[(k + 1) * n + c] = -a[c] / (k + 1);      // a[k] = (k+1) V[k+1]
      X[(k + 1) * n + c] = V[k * n + c] / (k + 1);  // dx/dt = v
    }
  }
  for (int j = 0; j <= pp; ++j)
    for (int c = 0; c < n; ++c) {
      Yf_[j * n + c] = X[j * n + c] * hp_[j];
      Vf_[j * n + c] = V[j * n + c] * hp_[j];
    }
  (void)s;
  return true;
}

// The first iterate of a step that starts without a previous polynomial (g = p): the
// velocity polynomial v0 + a0 t, a0 from the dynamics at the start (the residual is linear
// in the acceleration: a0 = -Ma^{-1} E(x0, v0, 0), Ma from the kept partial series when
// there is one, else from an order-0 partials call). Fewer Newton iterations, and the
// first fresh Jacobian is taken near the solution.
void Engine::first_guess(EngineCounters& w) {
  const int n = n_;
  std::vector<double> X(n, 0.0), E(n, 0.0);
  const auto t_start = std::chrono::steady_clock::now();
  if (!have_partials_) {
    std::vector<double> dq(static_cast<std::size_t>(n) * n), dv(dq.size());
    core_->residual_and_partials(theta0_.data(), X.data(), 1, vc_.data(), 1, 0, E.data(),
                                 dq.data(), dv.data(), Ma_.data());
    ++w.njev;
  } else {
    core_->residual(theta0_.data(), X.data(), 1, vc_.data(), 1, 0, E.data());
  }
  const std::chrono::duration<double> dt = std::chrono::steady_clock::now() - t_start;
  w.t_kernel += dt.count();
  ++w.nfev;
  add_linear_terms(1, n, 1, 1, 1, theta0_.data(), X.data(), vc_.data(), ks_.data(),
                   ds_.data(), Bk_.data(), E.data());
  DenseLu mass;
  lu_factor(n, Ma_.data(), mass);
  lu_solve(mass, E.data());
  if (!all_finite(E.data(), n)) return;
  for (int c = 0; c < n; ++c) guess_[c] = -h_ * E[c];  // V[1] = h a0 (scaled)
}

// Start data and guess continued from the last accepted polynomial (Eq. 18: re-expansion
// about its end, S[j, k] = rho^j C(k, j)), in the chart re-centred on its end (position 0,
// the velocity there from the chart map).
void Engine::continue_start(double h_old, double h_new) {
  const int n = n_, Dp1 = base_.m.D + 1, pp = base_.m.pp;
  const double rho = h_new / h_old;
  std::vector<double> Vs(static_cast<std::size_t>(Dp1) * n, 0.0);
  for (int j = 0; j < Dp1; ++j) {
    const double rj = std::pow(rho, static_cast<double>(j));
    for (int c = 0; c < n; ++c) {
      double acc = 0.0;
      for (int k = 0; k < Dp1; ++k) acc += (rj * base_.m.binom[j * Dp1 + k]) * Vprev_[k * n + c];
      Vs[j * n + c] = acc;
    }
  }
  if (layout_.floating) {
    // the base rows into the chart centred on the old step's end (chart_map.hpp: the
    // transition's derivative, rotation Rrel^T of the linear and Jr of the angular rows)
    const double zero[6] = {0, 0, 0, 0, 0, 0};
    for (int j = 1; j < Dp1; ++j) {
      double dx[6], lin[6], ang[6];
      for (int i = 0; i < 6; ++i) dx[i] = Vs[j * n + i];
      base_perturbation_to_centre(xend_prev_.data(), zero, zero, dx, lin, ang);
      // with a zero position perturbation the velocity map is (Rrel^T, Jr)
      for (int i = 0; i < 6; ++i) Vs[j * n + i] = ang[i];
      (void)lin;
    }
  }
  std::copy(vc_.begin(), vc_.end(), Vs.begin());
  std::fill(Yf_.begin(), Yf_.end(), 0.0);
  for (int j = 1; j <= pp; ++j)
    for (int c = 0; c < n; ++c) Yf_[j * n + c] = h_new * Vs[(j - 1) * n + c] / j;
  std::copy(Vs.begin(), Vs.begin() + static_cast<std::ptrdiff_t>(pp + 1) * n, Vf_.begin());
  std::copy(Vs.begin() + static_cast<std::ptrdiff_t>(pp + 1) * n, Vs.end(), guess_.begin());
}

Engine::Attempt Engine::attempt(const PredictRequest& req, int piece, double t, double h,
                                bool at_break, EngineCounters& w) {
  Attempt at;
  stale_.clear();  // factorisations dropped earlier served only the steps before this one
  set_step(h);
  step_inputs(req, piece, t, h, comp_.m.K);
  if (req.extra) {
    extra_.assign(static_cast<std::size_t>(comp_.m.K) * n_, 0.0);
    std::string m;
    if (!req.extra(t, h, comp_.m.K - 1, extra_.data(), m)) {
      at.message = "input callable failed at t=" + fmt("%.6g", t) + ": " + m;
      return at;
    }
    for (std::size_t i = 0; i < extra_.size(); ++i) Bk_[i] += extra_[i];
  }
  const int pp = base_.m.pp;
  const bool cont = have_prev_ && pp == 0;
  // the inputs jump here: the continued guess gets the linear response to the jump
  jump_ = have_prev_ && at_break && prev_piece_ >= 0 && prev_piece_ != piece;
  input_jump_ = jump_;
  jump_applied_ = false;
  fresh_here_ = false;
  if (jump_) {
    const std::vector<double> Bnew = Bk_, ks = ks_, ds = ds_;
    step_inputs(req, prev_piece_, t, h, comp_.m.K);
    for (std::size_t i = 0; i < Bk_.size(); ++i) dB_[i] = Bnew[i] - Bk_[i];
    Bk_ = Bnew;
    jump_ = ks == ks_ && ds == ds_;  // a change of gains: no linear correction
    ks_ = ks;
    ds_ = ds;
  }
  cur_piece_ = piece;
  attempt_cont_ = false;
  sys_added_ = false;
  const auto same = [](double a, double b) { return std::fabs(a - b) <= 1e-9 * std::fabs(b); };
  attempt_rho1_ = have_prev_ && same(h_prev_, h);
  if (cont) {
    continue_start(h_prev_, h);
    attempt_cont_ = true;
  } else {
    std::fill(Yf_.begin(), Yf_.end(), 0.0);
    std::fill(Vf_.begin(), Vf_.end(), 0.0);
    std::copy(vc_.begin(), vc_.end(), Vf_.begin());
    std::fill(guess_.begin(), guess_.end(), 0.0);
    if (pp == 0) first_guess(w);
    if (pp > 0) {
      std::string m;
      if (!inverse_start(w, m)) {
        at.message = m;
        return at;
      }
      if (have_prev_) {  // keep the continued guess (a better first iterate than zero)
        std::vector<double> yf = Yf_, vf = Vf_;
        continue_start(h_prev_, h);
        Yf_ = yf;
        Vf_ = vf;
        attempt_cont_ = true;
      }
    }
  }
  // (the same size: a grid step's last sub-step ends on the grid, its size differs from the
  // others' in the last bits)
  if (attempt_cont_ && attempt_rho1_ && same(sys_h_, h)) {
    for (int i = 0; i < base_.nu; ++i) guess_[i] += sys_[i];
    sys_added_ = true;
  }
  std::string m;
  if (!solve_base(req, w, m)) {
    at.message = "Newton solve failed at t=" + fmt("%.6g", t) + " (h=" + fmt("%.3g", h) +
                 "): " + m;
    return at;
  }
  {
    const auto t_start = std::chrono::steady_clock::now();
    estimate(req, at, w);
    t_estimate_ +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  }
  // The first step of a prediction has no local error to set Newton's tolerance by (later
  // steps take the last one's). A prediction that continues an earlier one (e0 given: a
  // chain of one-step predictions) is such a first step every time: where the step's own
  // error turns out far below what Newton was asked for, Newton goes on to a fraction of it
  // and the step is estimated again -- else what Newton leaves would dominate the chain's
  // error. (It is in the estimate either way: the companion starts from the base iterate.)
  const double polish_tol =
      std::max(c_.newton_local_fraction * at.err_norm, c_.newton_rounding / req.rtol);
  if (!have_prev_ && req.e0 != nullptr && cur_ != nullptr && polish_tol < newton_tol_used_) {
    const Newton res = newton(base_, &cur_->base, false, c_.max_iter, polish_tol, w);
    if (res.converged) {
      build(base_, base_.x.data());
      const auto t_start = std::chrono::steady_clock::now();
      estimate(req, at, w);
      t_estimate_ +=
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
    }
  }
  at.root_distance = root_distance_;
  if (!all_finite(at.y_end.data(), at.y_end.size())) {
    at.message = "non-finite state at t=" + fmt("%.6g", t + h);
    return at;
  }
  at.solved = true;
  return at;
}

void Engine::accept(const Attempt& at, double t, double h, PredictResult& out) {
  const int n = n_, D = base_.m.D;
  out.s_t0.push_back(t);
  out.s_h.push_back(h);
  out.s_qc.insert(out.s_qc.end(), qc_.begin(), qc_.end());
  for (int r = 0; r <= D; ++r) {
    out.s_coeffs.insert(out.s_coeffs.end(), base_.Y.begin() + r * n,
                        base_.Y.begin() + (r + 1) * n);
    out.s_coeffs.insert(out.s_coeffs.end(), base_.V.begin() + r * n,
                        base_.V.begin() + (r + 1) * n);
  }
  out.s_err0.insert(out.s_err0.end(), e_.begin(), e_.end());
  out.s_lerr.insert(out.s_lerr.end(), lpoly_.begin(), lpoly_.end());
  {
    const auto t_start = std::chrono::steady_clock::now();
    propagate(e_);
    t_estimate_ +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  }
  for (int c = 0; c < 2 * n; ++c) e_[c] += at.l_end[c];
  std::copy(base_.V.begin(), base_.V.begin() + static_cast<std::ptrdiff_t>(D + 1) * n,
            Vprev_.begin());
  h_prev_ = h;
  have_prev_ = true;
  prev_piece_ = cur_piece_;
  // sys_ is the continuation's error of a same-size step: not of a step whose size changed
  // (another continuation), nor one whose input jump the guess did not anticipate (what
  // Newton added holds that jump's whole response, not repeated at the next step)
  if (attempt_cont_ && attempt_rho1_ && (!input_jump_ || jump_applied_)) {
    sys_ = sys_new_;
    sys_h_ = h;
  } else {
    sys_h_ = 0.0;
  }
  out.max_err_norm = std::max(out.max_err_norm, at.err_norm);
  last_err_norm_ = at.err_norm;
  out.max_root_distance = std::max(out.max_root_distance, at.root_distance);
  std::copy(at.y_end.begin(), at.y_end.begin() + n, xend_prev_.begin());
  // the kept partial series also linearise the error propagation, whose accuracy Newton's
  // convergence does not watch (at small h the mass term dominates the Newton matrix): they
  // are renewed once the configuration has moved by partials_drift since they were taken
  double moved = 0.0;
  for (int c = 0; c < n; ++c) moved = std::max(moved, std::fabs(at.y_end[c]));
  drift_ += moved;
  if (drift_ > c_.partials_drift) partials_fresh_ = false;
  recentre(at.y_end.data(), at.y_end.data() + n, e_);
}

// An output point at the current state (the chart centre): q, v, ABA acceleration, applied
// torque of the piece in effect, error estimates.
void Engine::output(const PredictRequest& req, int piece, double t, PredictResult& out,
                    EngineCounters& w) {
  const int n = n_;
  const InputPieces& in = req.in;
  std::vector<double> ep = e_;
  if (layout_.floating) chart_error_to_pin(vc_.data(), e_.data(), e_.data() + n, ep.data() + n);
  double eq = 0.0, ev = 0.0;
  for (int c = 0; c < n; ++c) {
    eq = std::max(eq, std::fabs(ep[c]));
    ev = std::max(ev, std::fabs(ep[n + c]));
  }
  if (!(eq <= req.max_error)) {  // (NaN included) not an output: the prediction stops here
    lost_eq_ = std::isfinite(eq) ? eq : std::numeric_limits<double>::infinity();
    return;
  }
  std::vector<double> a(n, std::numeric_limits<double>::quiet_NaN());
  if (req.accelerations && (req.start_acceleration || !out.t.empty())) {
    // E(q, v, a) = M a + rest, linear in a: a = -M^{-1} E(q, v, 0)
    std::vector<double> X(n, 0.0), E(n), ma(static_cast<std::size_t>(n) * n);
    set_step(1.0);
    step_inputs(req, piece, t, 0.0, 1);
    if (req.extra && !extra_end_.empty())
      for (int c = 0; c < n; ++c) Bk_[c] += extra_end_[c];
    const auto t_start = std::chrono::steady_clock::now();
    core_->residual_and_mass(theta0_.data(), X.data(), vc_.data(), E.data(), ma.data());
    const std::chrono::duration<double> dt = std::chrono::steady_clock::now() - t_start;
    w.t_kernel += dt.count();
    add_linear_terms(1, n, 1, 1, 1, theta0_.data(), X.data(), vc_.data(), ks_.data(),
                     ds_.data(), Bk_.data(), E.data());
    DenseLu lu;
    lu_factor(n, ma.data(), lu);
    lu_solve(lu, E.data());
    std::vector<double> xdd(n), qq(nq_), vv(n);
    for (int c = 0; c < n; ++c) xdd[c] = -E[c];
    chart_to_pin(layout_, qc_.data(), X.data(), vc_.data(), xdd.data(), qq.data(), vv.data(),
                 a.data());
  }
  // applied torque: A(t) - kp theta - kd v (+ the callable's torque)
  std::vector<double> tau(n, 0.0);
  const double s = t - in.breaks[piece];
  const double* Ap = in.A + static_cast<std::size_t>(piece) * in.rows * n;
  for (int k = in.rows - 1; k >= 0; --k)
    for (int c = 0; c < n; ++c) tau[c] = tau[c] * s + Ap[k * n + c];
  for (int c = 0; c < n; ++c) {
    tau[c] -= in.kp[piece * n + c] * theta0_[c] + in.kd[piece * n + c] * vc_[c];
    if (req.extra && !extra_end_.empty()) tau[c] += extra_end_[c];
  }
  out.t.push_back(t);
  out.q.insert(out.q.end(), qc_.begin(), qc_.end());
  out.v.insert(out.v.end(), vc_.begin(), vc_.end());
  out.a.insert(out.a.end(), a.begin(), a.end());
  out.tau.insert(out.tau.end(), tau.begin(), tau.end());
  // the signed estimate crosses zero near, not at, the actual error's zero crossings: a
  // floor of a fraction of its largest magnitude so far keeps it from vanishing there
  max_eq_ = std::max(max_eq_, eq);
  max_ev_ = std::max(max_ev_, ev);
  out.err_q.push_back(std::max(eq, c_.estimate_floor * max_eq_));
  out.err_v.push_back(std::max(ev, c_.estimate_floor * max_ev_));
}

// What one prediction must not inherit from the last: its continuation, the extrapolated
// Newton correction, the kept factorisations' measured rates (taken at other states).
void Engine::reset_prediction() {
  have_prev_ = false;
  prev_piece_ = -1;
  sys_h_ = 0.0;
  for (auto& f : cache_) f->rate_age = -1;
}

PredictResult Engine::predict(TaylorRnea& core, const PredictRequest& req) {
  if (core.nv() != n_) throw std::invalid_argument("Engine.predict: kernel nv mismatch");
  const InputPieces& in = req.in;
  if (in.m < 1 || in.rows < 1 || !in.breaks)
    throw std::invalid_argument("Engine.predict: no input pieces");
  if (!(req.t_end > req.t0) || !(req.adaptive || req.h > 0.0))
    throw std::invalid_argument("Engine.predict: need t_end > t0 and a positive step");
  core_ = &core;
  const int n = n_;
  PredictResult out;
  out.coeff_rows = base_.m.D + 1;
  out.lerr_rows = comp_.m.D + 1;
  EngineCounters& w = out.work;
  std::copy(req.q0, req.q0 + nq_, qc_.begin());
  std::copy(req.v0, req.v0 + n, vc_.begin());
  core.centre_chart(qc_.data(), theta0_.data());
  if (req.e0)
    std::copy(req.e0, req.e0 + 2 * n, e_.begin());
  else
    std::fill(e_.begin(), e_.end(), 0.0);
  reset_prediction();
  max_eq_ = max_ev_ = 0.0;
  lost_eq_ = 0.0;
  t_estimate_ = 0.0;
  extra_end_.clear();
  stale_.clear();
  const double t_tol = c_.t_end_tol * std::max(1.0, std::fabs(req.t_end));
  auto piece_at = [&](double t, int from) {
    int p = from;
    while (p + 1 < in.m && in.breaks[p + 1] <= t + c_.break_merge * std::max(1.0, std::fabs(t)))
      ++p;
    return p;
  };
  auto piece_end = [&](int p) { return p + 1 < in.m ? in.breaks[p + 1] : req.t_end; };
  // an input break inside the prediction (not its start): the inputs jump at t
  auto is_break = [&](double t, int p) {
    const double tol = c_.break_merge * std::max(1.0, std::fabs(t));
    return p > 0 && t > req.t0 + tol && std::fabs(t - in.breaks[p]) <= tol;
  };
  auto first_extra = [&](double t) {
    if (!req.extra) return true;
    extra_end_.assign(static_cast<std::size_t>(n), 0.0);
    std::string m;
    return req.extra(t, 0.0, 0, extra_end_.data(), m);
  };
  int piece = piece_at(req.t0, 0);
  if (!first_extra(req.t0)) {
    out.message = "input callable failed at the start";
    core_ = nullptr;
    return out;
  }
  output(req, piece, req.t0, out, w);
  double t = req.t0;
  bool ok = true;
  std::string message = "ok";
  // an output refused for its estimate (output() keeps it out of the result)
  auto accuracy_lost = [&](double t_out) {
    if (lost_eq_ == 0.0) return false;
    ok = false;
    message = "estimated position error " + fmt("%.3g", lost_eq_) + " at t=" + fmt("%.6g", t_out) +
              " exceeds max_error " + fmt("%.3g", req.max_error);
    return true;
  };
  accuracy_lost(req.t0);  // (an error0 above max_error: no step is taken)
  auto keep_extra_end = [&]() {
    if (!req.extra) return;
    // the callable's torque at the end of the step just accepted (its series at tau = 1)
    extra_end_.assign(n, 0.0);
    for (int k = comp_.m.K - 1; k >= 0; --k)
      for (int c = 0; c < n; ++c) extra_end_[c] = extra_end_[c] * h_ + extra_[k * n + c];
  };
  if (!req.adaptive) {
    // Fixed output grid t0 + k h. Each grid step (and each input piece inside it) is tiled by
    // sub-steps of 1 / 2**level of it: a sub-step above tolerance is retried at the next level,
    // one well below it lets the level drop again where the finer tiles align with the
    // coarser ones -- the sub-steps stay dyadic (a few step sizes, their factorisations
    // kept) and fine only where the error needs it.
    long k_grid = 0;
    int level = 0;
    const int max_level = c_.max_sub_levels;
    const long finest = 1L << max_level;  // units per grid step
    while (ok && req.t_end - t > t_tol) {
      double t_grid = req.t0 + (k_grid + 1) * req.h;
      if (req.t_end - t_grid <= 1e-9 * req.h) t_grid = req.t_end;
      piece = piece_at(t, piece);
      const bool at_break = is_break(t, piece);
      double t_stop = std::min(t_grid, piece_end(piece));
      if (t_grid - t_stop <= c_.break_merge * std::max(1.0, std::fabs(t_grid))) t_stop = t_grid;
      const double span = t_stop - t;
      // the interval (a grid step, or the part of one inside an input piece) in units of its
      // finest sub-step: every interval is tiled dyadically on its own, so a piece shorter
      // than the grid step is one step at level 0 and its sub-steps coarsen again within it
      const long units = finest;
      const double unit = span / units;
      long pos = 0;
      bool split = false, first = true;
      while (ok && pos < units) {
        if (w.steps >= req.max_steps) {
          ok = false;
          message = "step limit reached at t=" + fmt("%.6g", t);
          break;
        }
        const long size = std::min(units - pos, 1L << (max_level - level));
        const double ts = t + pos * unit;
        const double hs = (pos + size == units) ? t_stop - ts : size * unit;
        Attempt at = attempt(req, piece, ts, hs, at_break && first, w);
        if (at.tail) ++w.tail_rejected;
        const bool bad = !at.solved || (req.control && at.err_norm > 1.0);
        if (bad && level < max_level) {
          // as many levels finer as the local error ~ h^(P+1) says it needs (at least one;
          // one for a failed solve, whose error says nothing)
          int finer = 1;
          if (at.solved && std::isfinite(at.err_norm))
            finer = static_cast<int>(std::ceil(std::log2(at.err_norm / c_.safety) / (P_ + 1)));
          level += std::max(1, std::min(finer, max_level - level));
          ++w.rejected;
          split = true;
          continue;
        }
        if (!at.solved) {
          ok = false;
          message = at.message + " (also in sub-steps of h/" + std::to_string(finest) + ")";
          break;
        }
        if (req.control && at.err_norm > 1.0) {
          // the finest sub-step still misses the tolerance: its error is not known well
          // enough to publish (an estimate from outside its asymptotic range, or a residual
          // series that does not converge over the step)
          ok = false;
          message = "accuracy not reached at t=" + fmt("%.6g", ts) + ": " +
                    (at.tail ? std::string("the residual series does not converge")
                             : "local error " + fmt("%.3g", at.err_norm) + " x tolerance") +
                    " in sub-steps of h/" + std::to_string(finest) +
                    " (raise max_sub_levels or use adaptive steps)";
          break;
        }
        keep_extra_end();
        accept(at, ts, hs, out);
        ++w.steps;
        if (at_break && first) ++w.restarts;
        first = false;
        pos += size;
        if (size < units) split = true;
        // a coarser level where the sub-steps align with it, when half as many would still
        // meet the tolerance (the local error ~ h^(P+1))
        while (level > 0 && at.err_norm * std::pow(2.0, P_ + 1) < c_.safety &&
               pos % (2 * (1L << (max_level - level))) == 0) {
          --level;
          break;
        }
      }
      if (!ok) break;
      if (split) ++w.substeps;
      t = t_stop;
      if (t_stop == t_grid) {
        piece = piece_at(t, piece);
        output(req, piece, t, out, w);
        if (accuracy_lost(t)) break;
        ++k_grid;
      }
    }
  } else {
    double h = req.h > 0.0 ? req.h : std::min(1e-3, req.t_end - req.t0);
    const double e_exp = -1.0 / (P_ + 1);
    while (ok && req.t_end - t > t_tol) {
      if (w.steps >= req.max_steps) {
        ok = false;
        message = "step limit reached at t=" + fmt("%.6g", t);
        break;
      }
      piece = piece_at(t, piece);
      const bool at_break = is_break(t, piece);
      const double t_lim = std::min(piece_end(piece), req.t_end);
      double h_try = req.max_step > 0.0 ? std::min(h, req.max_step) : h;
      bool lands = false;
      if (t + 1.01 * h_try >= t_lim) {
        h_try = t_lim - t;
        lands = true;
      }
      const double min_step = 10.0 * std::fabs(std::nextafter(t, INFINITY) - t);
      if (h_try < min_step) {
        ok = false;
        message = "required step size below the spacing of numbers at t=" + fmt("%.6g", t);
        break;
      }
      Attempt at = attempt(req, piece, t, h_try, at_break, w);
      if (!at.solved) {
        ++w.rejected;
        h = h_try * c_.newton_fail_factor;
        message = at.message;
        continue;
      }
      if (at.err_norm > 1.0) {
        ++w.rejected;
        if (at.tail) ++w.tail_rejected;
        h = h_try * std::max(c_.min_factor, c_.safety * std::pow(at.err_norm, e_exp));
        continue;
      }
      keep_extra_end();
      accept(at, t, h_try, out);
      ++w.steps;
      if (at_break) ++w.restarts;
      t = lands ? t_lim : t + h_try;
      if (lands && piece + 1 < in.m) piece = piece_at(t, piece);
      output(req, piece, t, out, w);
      if (accuracy_lost(t)) break;
      double fac = at.err_norm == 0.0
                       ? c_.max_factor
                       : std::min(c_.max_factor, c_.safety * std::pow(at.err_norm, e_exp));
      if (fac >= 1.0 && fac <= c_.keep_band) fac = 1.0;
      h = h_try * fac;
      message = "ok";
    }
  }
  out.ok = ok;
  out.message = ok ? "ok" : message;
  out.e_end = e_;
  w.t_estimate = t_estimate_;
  totals_.add(w);
  core_ = nullptr;
  stale_.clear();
  return out;
}

}  // namespace dp_kernel
