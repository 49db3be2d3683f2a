// SPDX-License-Identifier: Apache-2.0
//
// pybind11 bindings of the prediction engine (engine.hpp), registered into the kernel module
// dynamic_predictor.model._kernel from its PYBIND11_MODULE.
#pragma once

#include <pybind11/pybind11.h>

namespace dp_kernel {

/// Add the class Engine to the module `m`.
void register_engine(pybind11::module_& m);

}  // namespace dp_kernel
