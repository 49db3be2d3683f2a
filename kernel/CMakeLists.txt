# SPDX-License-Identifier: Apache-2.0
#
# Build of dynamic_predictor.model._kernel, the compiled Taylor-mode RNEA.
# Driven by scripts/build_kernel.sh (which setup.py's build_ext runs for pip and colcon); the
# kernel is self-contained C++17 (no Pinocchio template instantiation on a new scalar type,
# see kernel/README.md), so only pybind11 is required. Plain -O3: -march=native / -mavx2 are deliberately NOT used (they segfaulted
# next to the prebuilt pin wheel's libraries when tried).
cmake_minimum_required(VERSION 3.18)
project(dynamic_predictor_kernel LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")

find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

# every kernel/*.cpp is a source of the module: the one source list is this directory
file(GLOB KERNEL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
pybind11_add_module(_kernel MODULE ${KERNEL_SOURCES})
target_compile_options(_kernel PRIVATE -Wall -Wextra)

