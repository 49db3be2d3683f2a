// SPDX-License-Identifier: Apache-2.0
//
// pybind11 bindings of the compiled HOP stepper (hop_stepper.hpp), registered into the
// kernel module dynamic_predictor.model._kernel from its PYBIND11_MODULE.
#pragma once

#include <pybind11/pybind11.h>

namespace dp_kernel {

/// Add the class HopStepper to the module `m`.
void register_stepper(pybind11::module_& m);

}  // namespace dp_kernel
