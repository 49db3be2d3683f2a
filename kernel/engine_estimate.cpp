// SPDX-License-Identifier: Apache-2.0
//
// The engine's error estimate (see engine.hpp): start-state sensitivities, the companion
// solve, propagation of the global error through each step's linearised map, re-centring.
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

// The base step's sensitivities to its start state (x0, v0) for the global error:
//   T = dphi/d(x0, v0) (q nv, 2 nv) and Ex = d(y_end)/d(x0, v0) through the start rows
//   (2 nv, 2 nv), the free parameters held.
// The start rows 0..p-g are the state and, for p - g >= 1, its Taylor coefficients from the
// inverse procedure (inverse_start), linearised with the same partial series:
//   dA[k] = -Ma[0]^{-1} dE[k],  dE[k] = sum_j Dq[k-j] dX[j] + (Dv[k-j] + j Ma[k-j+1]) dV[j],
//   dV[k+1] = dA[k] / (k+1),  dX[k+1] = dV[k] / (k+1)   (unscaled, j <= k).
// Continued start rows (Eq. 18) are treated the same way: to first order they are the
// state's derivatives.
void Engine::assemble_start_sensitivities(Factors& f) {
  const EngineMethod& m = base_.m;
  const int n = n_, K = m.K, q = m.q, pp = m.pp, n2 = 2 * n;
  const std::size_t nn = static_cast<std::size_t>(n) * n;
  // dX[j], dV[j] (n, 2n), unscaled, j = 0..pp
  std::vector<double> dX(static_cast<std::size_t>(pp + 1) * n * n2, 0.0), dV(dX.size(), 0.0);
  for (int i = 0; i < n; ++i) {
    dX[i * n2 + i] = 1.0;
    dV[i * n2 + n + i] = 1.0;
  }
  if (pp > 0) {
    DenseLu mass;
    lu_factor(n, Ma_.data(), mass);
    for (int k = 0; k < pp; ++k) {
      std::vector<double> dE(static_cast<std::size_t>(n) * n2, 0.0);
      for (int j = 0; j <= k; ++j) {
        const double* dq = Dq_.data() + (k - j) * nn;
        const double* dv = Dv_.data() + (k - j) * nn;
        const double* ma = (k - j + 1 < K) ? Ma_.data() + (k - j + 1) * nn : nullptr;
        const double* xj = dX.data() + static_cast<std::size_t>(j) * n * n2;
        const double* vj = dV.data() + static_cast<std::size_t>(j) * n * n2;
        for (int r = 0; r < n; ++r)
          for (int c = 0; c < n; ++c) {
            const double a = dq[r * n + c], b = dv[r * n + c] + (ma ? j * ma[r * n + c] : 0.0);
            if (a == 0.0 && b == 0.0) continue;
            for (int col = 0; col < n2; ++col)
              dE[r * n2 + col] += a * xj[c * n2 + col] + b * vj[c * n2 + col];
          }
      }
      std::vector<double> col(n);
      for (int cc = 0; cc < n2; ++cc) {
        for (int r = 0; r < n; ++r) col[r] = dE[r * n2 + cc];
        lu_solve(mass, col.data());
        for (int r = 0; r < n; ++r) {
          dV[((k + 1) * n + r) * n2 + cc] = -col[r] / (k + 1);
          dX[((k + 1) * n + r) * n2 + cc] = dV[(k * n + r) * n2 + cc] / (k + 1);
        }
      }
    }
  }
  // scaled start rows: dYs[j] = dX[j] h^j, dVs[j] = dV[j] h^j; the pairing's start column
  // adds h M[i, 0] dVs[pp] to row pp + 1 + i
  const int rows = m.D + 1;
  std::vector<double> dYs(static_cast<std::size_t>(rows) * n * n2, 0.0), dVs(dYs.size(), 0.0);
  for (int j = 0; j <= pp; ++j)
    for (std::size_t t = 0; t < static_cast<std::size_t>(n) * n2; ++t) {
      dYs[j * n * n2 + t] = dX[j * n * n2 + t] * hp_[j];
      dVs[j * n * n2 + t] = dV[j * n * n2 + t] * hp_[j];
    }
  for (int i = 0; i < q; ++i)
    for (std::size_t t = 0; t < static_cast<std::size_t>(n) * n2; ++t)
      dYs[(pp + 1 + i) * n * n2 + t] = h_ * m.M[i * (q + 1)] * dVs[pp * n * n2 + t];
  // T = sum_m L[:, m] (sum_j G0[m-j] dYs[j] + (G1[m-j] + j G2[m-j+1] / h) dVs[j])
  f.T.assign(static_cast<std::size_t>(q) * n * n2, 0.0);
  std::vector<double> dEs(static_cast<std::size_t>(K) * n * n2, 0.0);
  // (the acceleration term reaches one row further: E[mm] depends on V[mm + 1] through
  // Ma[0], the residual being linear in a(t) = dv/dt)
  for (int mm = 0; mm < K; ++mm)
    for (int j = 0; j <= std::min(mm + 1, rows - 1); ++j) {
      const int r = mm - j;
      const bool vrow = j <= pp;
      const double* g0 = r >= 0 ? Dq_.data() + r * nn : nullptr;
      const double* g1 = (r >= 0 && vrow) ? Dv_.data() + r * nn : nullptr;
      const double* g2 = (vrow && j > 0 && r + 1 < K) ? Ma_.data() + (r + 1) * nn : nullptr;
      if (!g0 && !g1 && !g2) continue;
      const double w0 = r >= 0 ? hp_[r] : 0.0, w2 = g2 ? j * hp_[r + 1] / h_ : 0.0;
      const double* yj = dYs.data() + static_cast<std::size_t>(j) * n * n2;
      const double* vj = dVs.data() + static_cast<std::size_t>(j) * n * n2;
      for (int a = 0; a < n; ++a)
        for (int b = 0; b < n; ++b) {
          const double c0 = g0 ? w0 * g0[a * n + b] : 0.0;
          const double c1 = (g1 ? w0 * g1[a * n + b] : 0.0) + (g2 ? w2 * g2[a * n + b] : 0.0);
          if (c0 == 0.0 && c1 == 0.0) continue;
          double* out = dEs.data() + (static_cast<std::size_t>(mm) * n + a) * n2;
          for (int col = 0; col < n2; ++col)
            out[col] += c0 * yj[b * n2 + col] + c1 * vj[b * n2 + col];
        }
    }
  for (int k = 0; k < q; ++k)
    for (int mm = 0; mm < K; ++mm) {
      const double l = m.L[k * K + mm];
      if (l == 0.0) continue;
      for (std::size_t t = 0; t < static_cast<std::size_t>(n) * n2; ++t)
        f.T[k * n * n2 + t] += l * dEs[mm * n * n2 + t];
    }
  // Ex: the end state's dependence through the start rows (and the pairing's start column)
  f.Ex.assign(static_cast<std::size_t>(n2) * n2, 0.0);
  for (int j = 0; j < rows; ++j)
    for (int a = 0; a < n; ++a)
      for (int col = 0; col < n2; ++col) {
        f.Ex[a * n2 + col] += dYs[(j * n + a) * n2 + col];
        if (j <= pp) f.Ex[(n + a) * n2 + col] += dVs[(j * n + a) * n2 + col];
      }
}

// Local error of the accepted base polynomial: one simplified-Newton iteration of the
// companion method from it; the difference of end states and of the polynomials.
void Engine::estimate(const PredictRequest& req, Attempt& at, EngineCounters& w) {
  const int n = n_, D = base_.m.D, Dc = comp_.m.D;
  std::fill(comp_.x.begin(), comp_.x.end(), 0.0);
  std::copy(base_.x.begin(), base_.x.end(), comp_.x.begin());
  evaluate(comp_, comp_.x.data(), false, w);
  std::copy(comp_.phi.begin(), comp_.phi.end(), comp_.dx.begin());
  lu_solve(cur_->comp, comp_.dx.data());
  for (int i = 0; i < comp_.nu; ++i) comp_.x[i] -= comp_.dx[i];
  build(comp_, comp_.x.data());
  // base end state and local error (end and polynomial difference)
  at.y_end.assign(2 * n, 0.0);
  at.l_end.assign(2 * n, 0.0);
  lpoly_.assign(static_cast<std::size_t>(Dc + 1) * 2 * n, 0.0);
  for (int r = 0; r <= Dc; ++r)
    for (int c = 0; c < n; ++c) {
      const double yb = r <= D ? base_.Y[r * n + c] : 0.0;
      const double vb = r <= D ? base_.V[r * n + c] : 0.0;
      lpoly_[(r * 2) * n + c] = yb - comp_.Y[r * n + c];
      lpoly_[(r * 2 + 1) * n + c] = vb - comp_.V[r * n + c];
      at.y_end[c] += yb;
      at.y_end[n + c] += vb;
      at.l_end[c] += yb - comp_.Y[r * n + c];
      at.l_end[n + c] += vb - comp_.V[r * n + c];
    }
  // error norm: the end (and with req.dense the mid-point: dense output) of the step, scaled by
  // atol + rtol max(|state at the start|, |at the end|) (positions: joint coordinates)
  double worst = 0.0;
  std::vector<double> r(2 * n), mid(2 * n, 0.0);
  for (int rr = Dc; rr >= 0; --rr)
    for (int c = 0; c < 2 * n; ++c) mid[c] = mid[c] * 0.5 + lpoly_[rr * 2 * n + c];
  for (const std::vector<double>* l : {&at.l_end, &mid}) {
    if (l == &mid && !req.dense) break;
    for (int c = 0; c < n; ++c) {
      const double th0 = theta0_[c];
      const double sq = req.atol + req.rtol * std::max(std::fabs(th0),
                                                       std::fabs(th0 + at.y_end[c]));
      const double sv = req.atol + req.rtol * std::max(std::fabs(Vf_[c]),
                                                       std::fabs(at.y_end[n + c]));
      r[c] = (*l)[c] / sq;
      r[n + c] = (*l)[n + c] / sv;
    }
    worst = std::max(worst, rms(r.data(), 2 * n));
  }
  at.err_norm = std::isfinite(worst) ? worst : std::numeric_limits<double>::infinity();
  // Tail test: the companion reads the residual series two orders past the base; its last
  // two (scaled) coefficients must shrink geometrically, else the series does not converge
  // over the step (e.g. a contact law's poles within reach) and neither method's end
  // conditions, nor their difference, can be trusted: the step is rejected.
  {
    const int Kc = comp_.m.K;
    double last = 0.0, before = 0.0, top = 0.0;
    for (int c = 0; c < n; ++c) {
      last = std::max(last, std::fabs(comp_.E[(Kc - 1) * n + c]));
      before = std::max(before, std::fabs(comp_.E[(Kc - 2) * n + c]));
      for (int k = 0; k < Kc; ++k) top = std::max(top, std::fabs(comp_.E[k * n + c]));
    }
    if (last > c_.tail_ratio * before && last > c_.tail_floor * top) {
      at.tail = true;
      at.err_norm = std::max(at.err_norm, 2.0);
    }
  }
}

// e <- Phi e for the step just solved (cur_'s factorisation and start sensitivities):
// dx = -J^{-1} T e, then e = Ex e + d(y_end)/dx dx.
void Engine::propagate(std::vector<double>& e) {
  const EngineMethod& m = base_.m;
  const int n = n_, q = m.q, nu = base_.nu, n2 = 2 * n;
  std::vector<double> rhs(nu, 0.0), out(n2, 0.0);
  for (int r = 0; r < nu; ++r) {
    double acc = 0.0;
    const double* t = cur_->T.data() + static_cast<std::size_t>(r) * n2;
    for (int j = 0; j < n2; ++j) acc += t[j] * e[j];
    rhs[r] = acc;
  }
  lu_solve(cur_->base, rhs.data());  // dx = -rhs
  for (int a = 0; a < n2; ++a) {
    double acc = 0.0;
    const double* ex = cur_->Ex.data() + static_cast<std::size_t>(a) * n2;
    for (int j = 0; j < n2; ++j) acc += ex[j] * e[j];
    out[a] = acc;
  }
  std::vector<double> colsum(q + 1, 0.0);
  for (int i = 0; i < q; ++i)
    for (int j = 0; j <= q; ++j) colsum[j] += m.M[i * (q + 1) + j];
  for (int c = 0; c < n; ++c)
    for (int f = 0; f < q; ++f) {
      const double dxf = -rhs[f * n + c];
      out[c] += h_ * colsum[f + 1] * dxf;
      out[n + c] += dxf;
    }
  e = out;
}

// Move the chart centre to the end of the accepted step (x_end, v_end in the old chart) and
// express the global error there.
void Engine::recentre(const double* x_end, const double* v_end, std::vector<double>& e) {
  const int n = n_;
  std::vector<double> q(nq_), v(n), a(n), zero(n, 0.0);
  chart_to_pin(layout_, qc_.data(), x_end, v_end, zero.data(), q.data(), v.data(), a.data());
  if (layout_.floating) {
    double dx[6], dv[6];
    base_perturbation_to_centre(x_end, v_end, e.data(), e.data() + n, dx, dv);
    for (int i = 0; i < 6; ++i) {
      e[i] = dx[i];
      e[n + i] = dv[i];
    }
  }
  qc_ = q;
  vc_ = v;
  core_->centre_chart(qc_.data(), theta0_.data());
}

std::vector<double> Engine::step_map(TaylorRnea& core, const PredictRequest& req) {
  core_ = &core;
  const int n = n_, n2 = 2 * n;
  std::copy(req.q0, req.q0 + nq_, qc_.begin());
  std::copy(req.v0, req.v0 + n, vc_.begin());
  core.centre_chart(qc_.data(), theta0_.data());
  reset_prediction();
  EngineCounters w;
  Attempt at = attempt(req, 0, req.t0, req.h, false, w);
  std::vector<double> phi;
  if (at.solved) {
    phi.assign(static_cast<std::size_t>(n2) * n2, 0.0);
    for (int j = 0; j < n2; ++j) {
      std::vector<double> e(n2, 0.0);
      e[j] = 1.0;
      propagate(e);
      if (layout_.floating) {  // into the chart centred on the end (as the prediction does)
        double dx[6], dv[6];
        base_perturbation_to_centre(at.y_end.data(), at.y_end.data() + n, e.data(),
                                    e.data() + n, dx, dv);
        for (int i = 0; i < 6; ++i) {
          e[i] = dx[i];
          e[n + i] = dv[i];
        }
      }
      for (int i = 0; i < n2; ++i) phi[i * n2 + j] = e[i];
    }
  }
  core_ = nullptr;
  stale_.clear();
  return phi;
}

}  // namespace dp_kernel
