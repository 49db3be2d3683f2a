#!/usr/bin/env bash
# SPDX-License-Identifier: Apache-2.0
# Build the dynamic_predictor_interfaces package (ament_cmake + rosidl) with plain CMake and
# install it into the virtual environment: with ROS 2 from PyPI wheels there is no colcon
# workspace to build it in. Incremental: a second run with unchanged .msg/.srv files takes seconds.
# Usage: scripts/build_interfaces.sh VENV_DIR
set -euo pipefail
venv=$(cd "${1:-.venv}" && pwd)
root=$(cd "$(dirname "$0")/.." && pwd)
build="$root/build/interfaces"
mkdir -p "$root/build"
export AMENT_PREFIX_PATH="$venv"
export PATH="$venv/bin:$PATH"
# The wheels' CMake configs live in the venv prefix; -DBUILD_TESTING=OFF skips ament linters.
cmake -S "$root/dynamic_predictor_interfaces" -B "$build" \
  -DCMAKE_PREFIX_PATH="$venv" \
  -DCMAKE_INSTALL_PREFIX="$venv" \
  -DPython3_EXECUTABLE="$venv/bin/python" \
  -DBUILD_TESTING=OFF \
  -DCMAKE_BUILD_TYPE=Release > "$build.configure.log" 2>&1 || {
    cat "$build.configure.log" >&2; exit 1; }
cmake --build "$build" -j 2 > "$build.build.log" 2>&1 || { tail -50 "$build.build.log" >&2; exit 1; }
cmake --install "$build" > "$build.install.log" 2>&1 || { tail -50 "$build.install.log" >&2; exit 1; }
"$venv/bin/python" -c 'from dynamic_predictor_interfaces.srv import Predict; from dynamic_predictor_interfaces.msg import JointCommand' \
  || { echo "error: dynamic_predictor_interfaces installed but does not import" >&2; exit 1; }
echo "dynamic_predictor_interfaces built and installed into $venv"
