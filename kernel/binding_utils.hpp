// SPDX-License-Identifier: Apache-2.0
//
// Helpers shared by the pybind11 bindings of the kernel (bindings.cpp) and of the engine
// (engine_bindings.cpp).
#pragma once

#include <pybind11/numpy.h>

#include <stdexcept>
#include <string>
#include <vector>

namespace dp_kernel {

/// A C-contiguous float64 array argument (converted if needed).
using Arr = pybind11::array_t<double, pybind11::array::c_style | pybind11::array::forcecast>;

/// Check the shape of an array argument; -1 in ``shape`` matches any extent.
inline void check_shape(const Arr& a, const std::vector<pybind11::ssize_t>& shape,
                        const char* name) {
  if (a.ndim() != static_cast<pybind11::ssize_t>(shape.size()))
    throw std::invalid_argument(std::string(name) + ": wrong number of dimensions");
  for (std::size_t i = 0; i < shape.size(); ++i)
    if (shape[i] >= 0 && a.shape(i) != shape[i])
      throw std::invalid_argument(std::string(name) + ": wrong shape");
}

}  // namespace dp_kernel
