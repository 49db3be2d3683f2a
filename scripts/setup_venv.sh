#!/usr/bin/env bash
# SPDX-License-Identifier: Apache-2.0
# Create the project's virtual environment (Python 3.11: the ROS 2 Jazzy wheels are cp311)
# and install the pinned dependencies of requirements.txt. Idempotent: pip skips what is there.
# Usage: scripts/setup_venv.sh VENV_DIR
set -euo pipefail
venv=${1:-.venv}

find_python() {
  for cand in "${PYTHON:-}" python3.11 python3; do
    [ -n "$cand" ] || continue
    if command -v "$cand" >/dev/null 2>&1 &&
       "$cand" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)' 2>/dev/null; then
      echo "$cand"; return 0
    fi
  done
  return 1
}

if [ ! -x "$venv/bin/python" ]; then
  py=$(find_python) || {
    echo "error: Python 3.11 is required (the ROS 2 Jazzy wheels are cp311); set PYTHON=/path/to/python3.11" >&2
    exit 1
  }
  echo "creating $venv with $py"
  "$py" -m venv "$venv"
fi
if ! "$venv/bin/python" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)'; then
  echo "error: $venv is not a Python 3.11 environment; remove it and run again" >&2
  exit 1
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade 'pip==26.3'
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r requirements.txt
