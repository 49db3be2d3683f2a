#!/usr/bin/env bash
# SPDX-License-Identifier: Apache-2.0
#
# Build the compiled Taylor-mode dynamics kernel (dynamic_predictor.model._kernel) for one
# Python interpreter and copy it into a directory (by default in place, into
# dynamic_predictor/model/, e.g. _kernel.cpython-311-x86_64-linux-gnu.so).
#
# Usage: scripts/build_kernel.sh [PYTHON [BUILD_DIR [INSTALL_DIR]]]
#   PYTHON       default .venv/bin/python; the module is built for its version and ABI
#   BUILD_DIR    CMake build directory, default build/kernel
#   INSTALL_DIR  where the module is copied, default dynamic_predictor/model
# setup.py's build_ext runs this script too (pip, colcon): one build of the kernel.
#
# Incremental: the CMake build directory is kept; a second run with unchanged sources only
# re-checks timestamps. Needs cmake >= 3.18, a C++17 compiler and pybind11 (PyPI's, whose
# CMake directory PYTHON reports, or a system one CMake finds, e.g. Debian's pybind11-dev).
# Uses at most 2 parallel compile jobs.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${1:-${ROOT}/.venv/bin/python}"
BUILD_DIR="${2:-${ROOT}/build/kernel}"
INSTALL_DIR="${3:-${ROOT}/dynamic_predictor/model}"

# CMake: the interpreter environment's (PyPI `cmake`) if it has one, else the one on PATH
CMAKE="$(dirname "${PY}")/cmake"
[ -x "${CMAKE}" ] || CMAKE="$(command -v cmake || true)"
if [ -z "${CMAKE}" ]; then
  echo "build_kernel.sh: cmake not found (install it, or 'pip install cmake' into the venv)" >&2
  exit 1
fi
PY_EXE="$("${PY}" -c 'import sys; print(sys.executable)')"
PYBIND11_ARGS=()
if PYBIND11_DIR="$("${PY}" -c 'import pybind11; print(pybind11.get_cmake_dir())' 2>/dev/null)"; then
  PYBIND11_ARGS=(-Dpybind11_DIR="${PYBIND11_DIR}")
fi

mkdir -p "${BUILD_DIR}" "${INSTALL_DIR}"
# reconfigure from scratch when the interpreter changed (e.g. trial venv -> project venv)
if [ -f "${BUILD_DIR}/CMakeCache.txt" ] && \
   [ "$(cat "${BUILD_DIR}/.python" 2>/dev/null)" != "${PY_EXE}" ]; then
  rm -rf "${BUILD_DIR}"
  mkdir -p "${BUILD_DIR}"
fi
if [ ! -f "${BUILD_DIR}/CMakeCache.txt" ]; then
  "${CMAKE}" -S "${ROOT}/kernel" -B "${BUILD_DIR}" \
    -DCMAKE_BUILD_TYPE=Release \
    "${PYBIND11_ARGS[@]}" \
    -DPython3_EXECUTABLE="${PY_EXE}" >/dev/null
  echo "${PY_EXE}" >"${BUILD_DIR}/.python"
fi
"${CMAKE}" --build "${BUILD_DIR}" --parallel 2
SO="$(find "${BUILD_DIR}" -maxdepth 1 -name '_kernel*.so' | head -n 1)"
cmp -s "${SO}" "${INSTALL_DIR}/$(basename "${SO}")" || cp "${SO}" "${INSTALL_DIR}/"
# the build is up to date here: mark the installed module as such (test_kernel_residual checks)
touch "${INSTALL_DIR}/$(basename "${SO}")"
echo "kernel: ${INSTALL_DIR}/$(basename "${SO}")"
