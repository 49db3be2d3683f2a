// SPDX-License-Identifier: Apache-2.0
//
// Dense LU factorisation with partial pivoting for the small Newton matrices of the HOP step
// (q nv square, up to a few hundred rows): the factorisation LAPACK getrf computes
// (Golub & Van Loan, Matrix Computations, 4th ed., Alg. 3.4.1).
#pragma once

#include <vector>

namespace dp_kernel {

/// L (unit, below the diagonal) and U of a row-major square matrix, and the row interchanges.
struct DenseLu {
  int n = 0;
  std::vector<double> a;  ///< L and U, row-major
  std::vector<int> piv;   ///< row interchanged with row i at step i
};

/// Factor the row-major (n, n) matrix `a` into `lu`. A zero pivot column is left as it is
/// (as getrf does): a solve then produces Inf/NaN, which callers report as singular.
void lu_factor(int n, const double* a, DenseLu& lu);

/// Solve A x = b in place (b overwritten by x).
void lu_solve(const DenseLu& lu, double* b);

}  // namespace dp_kernel
