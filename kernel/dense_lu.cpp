// SPDX-License-Identifier: Apache-2.0
//
// Dense LU with partial pivoting (see dense_lu.hpp).
#include "dense_lu.hpp"

#include <cmath>
#include <utility>

namespace dp_kernel {

// Right-looking Gaussian elimination.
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

}  // namespace dp_kernel
