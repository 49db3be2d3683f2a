// SPDX-License-Identifier: Apache-2.0
//
// The engine's feed-forward (see engine.hpp): the torque whose predicted state reaches a target.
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

// F(z) and (with `jacobian`) its Jacobian J (row-major, nz x nz) of the feed-forward system,
// z = [x_1 .. x_S (q nv each), c0 (na), c1 (na)]: every sub-step's end conditions (Eq. 41)
// and the target. The sub-steps share the chart centred on q0; a sub-step's start is the
// previous one's end, so its end conditions depend on the earlier unknowns through the
// start-state sensitivities T (assemble_start_sensitivities) and the end-state map.
void Engine::feedforward_system(const FeedforwardRequest& req, const std::vector<double>& z,
                                bool jacobian, std::vector<double>& F, std::vector<double>& J,
                                std::vector<double>& y_end, EngineCounters& w) {
  const EngineMethod& m = base_.m;
  const int n = n_, q = m.q, K = m.K, nf = base_.nu, n2 = 2 * n;
  const int na = static_cast<int>(layout_.act.size());
  const int S = req.n_sub, nz = S * nf + 2 * na, ic = S * nf;
  const double h = req.dt / S;
  F.assign(nz, 0.0);
  if (jacobian) J.assign(static_cast<std::size_t>(nz) * nz, 0.0);
  std::vector<double> Y0(n, 0.0), V0(vc_);
  std::vector<double> dY0(static_cast<std::size_t>(n) * nz, 0.0), dV0(dY0.size(), 0.0);
  const double* c0 = z.data() + ic;
  const double* c1 = c0 + na;
  std::vector<double> colsum(q + 1, 0.0);
  for (int i = 0; i < q; ++i)
    for (int j = 0; j <= q; ++j) colsum[j] += m.M[i * (q + 1) + j];
  int piece = 0;
  for (int s = 0; s < S; ++s) {
    const double ts = req.t0 + s * h;
    while (piece + 1 < req.in.m && req.in.breaks[piece + 1] <= ts) ++piece;
    set_step(h);
    PredictRequest pr;
    pr.in = req.in;
    step_inputs(pr, piece, ts, h, comp_.m.K);
    if (req.extra) {
      std::vector<double> extra(static_cast<std::size_t>(K) * n, 0.0);
      std::string msg;
      if (!req.extra(ts, h, K - 1, extra.data(), msg))
        throw std::runtime_error("input callable failed at t=" + fmt("%.6g", ts) + ": " + msg);
      for (std::size_t i = 0; i < extra.size(); ++i) Bk_[i] += extra[i];
    }
    for (int a = 0; a < na; ++a) {
      const int i = layout_.act[a];
      Bk_[i] += c0[a] + c1[a] * (ts - req.t0);
      if (K > 1) Bk_[n + i] += c1[a];
    }
    std::copy(Y0.begin(), Y0.end(), Yf_.begin());
    std::copy(V0.begin(), V0.end(), Vf_.begin());
    evaluate(base_, z.data() + s * nf, jacobian, w, K);
    std::copy(base_.phi.begin(), base_.phi.end(), F.begin() + s * nf);
    if (jacobian) {
      assemble_jacobian(base_);
      Factors f;
      assemble_start_sensitivities(f);
      for (int r = 0; r < nf; ++r) {
        double* row = J.data() + static_cast<std::size_t>(s * nf + r) * nz;
        const double* jr = base_.J.data() + static_cast<std::size_t>(r) * nf;
        for (int col = 0; col < nf; ++col) row[s * nf + col] += jr[col];
        const double* tr = f.T.data() + static_cast<std::size_t>(r) * n2;
        for (int j = 0; j < n; ++j) {
          const double tx = tr[j], tv = tr[n + j];
          if (tx == 0.0 && tv == 0.0) continue;
          const double* dy = dY0.data() + static_cast<std::size_t>(j) * nz;
          const double* dv = dV0.data() + static_cast<std::size_t>(j) * nz;
          for (int col = 0; col < nz; ++col) row[col] += tx * dy[col] + tv * dv[col];
        }
      }
      // the torque: E_s[0] -= c0 + c1 (ts - t0), E_s[1] -= c1 h (scaled coefficients)
      for (int k = 0; k < q; ++k)
        for (int a = 0; a < na; ++a) {
          const int i = layout_.act[a];
          double* row = J.data() + static_cast<std::size_t>(s * nf + k * n + i) * nz;
          row[ic + a] -= m.L[k * K];
          row[ic + na + a] -= m.L[k * K] * (ts - req.t0) + (K > 1 ? m.L[k * K + 1] * h : 0.0);
        }
      // the end state and its sensitivities (pairing, g = p: start rows x0, v0 only)
      std::vector<double> nY(dY0.size()), nV(dV0.size());
      for (int i = 0; i < n; ++i)
        for (int col = 0; col < nz; ++col) {
          const std::size_t e = static_cast<std::size_t>(i) * nz + col;
          nY[e] = dY0[e] + h * colsum[0] * dV0[e];
          nV[e] = dV0[e];
        }
      for (int fidx = 0; fidx < q; ++fidx)
        for (int i = 0; i < n; ++i) {
          const int col = s * nf + fidx * n + i;
          nY[static_cast<std::size_t>(i) * nz + col] += h * colsum[fidx + 1];
          nV[static_cast<std::size_t>(i) * nz + col] += 1.0;
        }
      dY0.swap(nY);
      dV0.swap(nV);
    }
    for (int i = 0; i < n; ++i) {
      double sy = 0.0, sv = 0.0;
      for (int r = 0; r <= m.D; ++r) {
        sy += base_.Y[r * n + i];
        sv += base_.V[r * n + i];
      }
      Y0[i] = sy;
      V0[i] = sv;
    }
  }
  for (int a = 0; a < na; ++a) {
    const int i = layout_.act[a];
    F[ic + a] = Y0[i] - (req.q_target[a] - theta0_[i]);
    F[ic + na + a] = V0[i] - req.v_target[a];
    if (jacobian) {
      std::copy(dY0.begin() + static_cast<std::ptrdiff_t>(i) * nz,
                dY0.begin() + static_cast<std::ptrdiff_t>(i + 1) * nz,
                J.begin() + static_cast<std::ptrdiff_t>(ic + a) * nz);
      std::copy(dV0.begin() + static_cast<std::ptrdiff_t>(i) * nz,
                dV0.begin() + static_cast<std::ptrdiff_t>(i + 1) * nz,
                J.begin() + static_cast<std::ptrdiff_t>(ic + na + a) * nz);
    }
  }
  y_end.assign(2 * n, 0.0);
  std::copy(Y0.begin(), Y0.end(), y_end.begin());
  std::copy(V0.begin(), V0.end(), y_end.begin() + n);
}

FeedforwardResult Engine::feedforward(TaylorRnea& core, const FeedforwardRequest& req) {
  if (base_.m.pp != 0) throw std::invalid_argument("feedforward: needs g = p");
  if (!(req.dt > 0.0) || req.n_sub < 1 || req.in.m < 1)
    throw std::invalid_argument("feedforward: need dt > 0, n_sub >= 1 and input pieces");
  core_ = &core;
  const int n = n_, na = static_cast<int>(layout_.act.size());
  const int nz = req.n_sub * base_.nu + 2 * na;
  // the kept partial series belong to the predictions: work on buffers of our own
  std::vector<double> dq(Dq_.size()), dv(Dv_.size()), ma(Ma_.size());
  Dq_.swap(dq);
  Dv_.swap(dv);
  Ma_.swap(ma);
  std::copy(req.q0, req.q0 + nq_, qc_.begin());
  std::copy(req.v0, req.v0 + n, vc_.begin());
  core.centre_chart(qc_.data(), theta0_.data());
  FeedforwardResult out;
  EngineCounters& w = out.work;
  std::vector<double> z(nz, 0.0), F, J, y_end, dz(nz);
  DenseLu lu;
  bool have_lu = false;
  double prev = std::numeric_limits<double>::infinity();
  out.message = "iteration limit reached";
  try {
    for (int it = 0; it < req.max_iter; ++it) {
      out.iterations = it + 1;
      feedforward_system(req, z, !have_lu, F, J, y_end, w);
      if (!all_finite(F.data(), F.size()) || (!have_lu && !all_finite(J.data(), J.size()))) {
        out.message = "non-finite residual or Jacobian";
        break;
      }
      if (!have_lu) {
        lu_factor(nz, J.data(), lu);
        ++w.nlu;
        have_lu = true;
      }
      std::copy(F.begin(), F.end(), dz.begin());
      lu_solve(lu, dz.data());
      if (!all_finite(dz.data(), dz.size())) {
        out.message = "singular feed-forward system";
        break;
      }
      double size = 0.0;
      for (int i = 0; i < nz; ++i) {
        z[i] -= dz[i];
        size = std::max(size, std::fabs(dz[i]) / (1.0 + std::fabs(z[i])));
      }
      ++w.nnewton;
      if (size < req.tol) {
        out.ok = true;
        out.message = "ok";
        break;
      }
      if (size > req.divergence * prev) {
        out.message = "diverging Newton iteration";
        break;
      }
      if (size > req.refresh_rate * prev) have_lu = false;  // slow: a fresh Jacobian
      prev = size;
    }
    feedforward_system(req, z, false, F, J, y_end, w);
  } catch (...) {
    Dq_.swap(dq);
    Dv_.swap(dv);
    Ma_.swap(ma);
    core_ = nullptr;
    throw;
  }
  Dq_.swap(dq);
  Dv_.swap(dv);
  Ma_.swap(ma);
  core_ = nullptr;
  const int ic = nz - 2 * na;
  out.c.assign(z.begin() + ic, z.end());
  out.mismatch_q.resize(na);
  out.mismatch_v.resize(na);
  for (int a = 0; a < na; ++a) {
    out.mismatch_q[a] = F[ic + a];
    out.mismatch_v[a] = F[ic + na + a];
  }
  totals_.add(w);
  return out;
}

}  // namespace dp_kernel
