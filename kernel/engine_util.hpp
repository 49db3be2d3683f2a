// SPDX-License-Identifier: Apache-2.0
//
// Small helpers shared by the engine's sources (engine.cpp, engine_estimate.cpp,
// engine_feedforward.cpp). Internal to the kernel.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

namespace dp_kernel {
namespace engine_util {

inline bool all_finite(const double* v, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) return false;
  return true;
}

// root-mean-square norm (core/newton.py rms_norm)
inline double rms(const double* v, int n) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) s += v[i] * v[i];
  return std::sqrt(s / std::max(n, 1));
}

inline std::string fmt(const char* f, double x) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, x);
  return buf;
}

// core/hop.py lu_key: h rounded to `digits` significant digits (Python's f'{h:.{d}g}').
inline double lu_key(double h, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*g", digits, h);
  return std::strtod(buf, nullptr);
}

inline double binomial(int n, int k) {
  double r = 1.0;
  for (int i = 1; i <= k; ++i) r = r * (n - k + i) / i;
  return r;
}

}  // namespace engine_util
}  // namespace dp_kernel
