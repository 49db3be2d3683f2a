// SPDX-License-Identifier: Apache-2.0
//
// The Python-bound kernel object (dynamic_predictor.model._kernel.TaylorRnea): the Taylor
// RNEA core plus Pinocchio's nq and the lock that serialises calls sharing its work arrays.
// Declared here (not in bindings.cpp) so that the engine's bindings (engine_bindings.cpp)
// can take the same object as an argument.
#pragma once

#include <memory>
#include <mutex>
#include <vector>

#include "taylor_rnea.hpp"

namespace dp_kernel {

struct BoundKernel {
  std::unique_ptr<TaylorRnea> core;
  int nq;
  std::vector<double> theta0;
  // the GIL is released while computing: serialise calls that share the work arrays
  std::unique_ptr<std::mutex> lock = std::make_unique<std::mutex>();
};

}  // namespace dp_kernel
