#!/usr/bin/env bash
# SPDX-License-Identifier: Apache-2.0
#
# Build the compiled Taylor-mode dynamics kernel and install it in place into
# dynamic_predictor/model/ (e.g. _kernel.cpython-311-x86_64-linux-gnu.so).
#
# Usage: scripts/build_kernel.sh [PYTHON]      (default: .venv/bin/python)
#
# Incremental: the CMake build directory build/kernel is kept; a second run with unchanged
# sources only re-checks timestamps. Needs cmake >= 3.18, a C++17 compiler and pybind11 in
# PYTHON's environment (PyPI). Uses at most 2 parallel compile jobs.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${1:-${ROOT}/.venv/bin/python}"
BUILD_DIR="${ROOT}/build/kernel"
INSTALL_DIR="${ROOT}/dynamic_predictor/model"

# CMake: the interpreter environment's (PyPI `cmake`) if it has one, else the one on PATH
CMAKE="$(dirname "${PY}")/cmake"
[ -x "${CMAKE}" ] || CMAKE="$(command -v cmake || true)"
if [ -z "${CMAKE}" ]; then
  echo "build_kernel.sh: cmake not found (install it, or 'pip install cmake' into the venv)" >&2
  exit 1
fi
PYBIND11_DIR="$("${PY}" -c 'import pybind11; print(pybind11.get_cmake_dir())')"
PY_EXE="$("${PY}" -c 'import sys; print(sys.executable)')"

mkdir -p "${BUILD_DIR}"
# reconfigure from scratch when the interpreter changed (e.g. trial venv -> project venv)
if [ -f "${BUILD_DIR}/CMakeCache.txt" ] && \
   [ "$(cat "${BUILD_DIR}/.python" 2>/dev/null)" != "${PY_EXE}" ]; then
  rm -rf "${BUILD_DIR}"
  mkdir -p "${BUILD_DIR}"
fi
if [ ! -f "${BUILD_DIR}/CMakeCache.txt" ]; then
  "${CMAKE}" -S "${ROOT}/kernel" -B "${BUILD_DIR}" \
    -DCMAKE_BUILD_TYPE=Release \
    -Dpybind11_DIR="${PYBIND11_DIR}" \
    -DPython3_EXECUTABLE="${PY_EXE}" \
    -DKERNEL_INSTALL_DIR="${INSTALL_DIR}" >/dev/null
  echo "${PY_EXE}" >"${BUILD_DIR}/.python"
fi
"${CMAKE}" --build "${BUILD_DIR}" --parallel 2
# the POST_BUILD step copies only after a relink; make sure the module is in place
SO="$(find "${BUILD_DIR}" -maxdepth 1 -name '_kernel*.so' | head -n 1)"
cmp -s "${SO}" "${INSTALL_DIR}/$(basename "${SO}")" || cp "${SO}" "${INSTALL_DIR}/"
# the build is up to date here: mark the installed module as such (test_kernel_residual checks)
touch "${INSTALL_DIR}/$(basename "${SO}")"
echo "kernel: ${INSTALL_DIR}/$(basename "${SO}")"
