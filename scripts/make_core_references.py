#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Precompute SciPy Radau references (rtol = atol = 1e-12) for the HOP core's stiff tests.

Writes test/data/core_stiff_refs.npz: for each problem the final state and the state at
a few interior times (dense output), plus the Radau work counters.  Run:

    python scripts/make_core_references.py
"""
import pathlib
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.core.testproblems import PROBLEMS, as_array_fun  # noqa: E402

TOL = 1e-12  # reference tolerance (rtol and atol, atol scaled per problem)
N_INTERIOR = 5  # interior comparison times per problem


def main():
    out = {}
    for pr in PROBLEMS():
        atol = TOL * (pr.atol_scale if pr.atol_scale is not None else 1.0)
        t_check = np.linspace(*pr.t_span, N_INTERIOR + 2)[1:]
        t0 = time.process_time()
        sol = solve_ivp(as_array_fun(pr.fun), pr.t_span, pr.y0, method='Radau', rtol=TOL,
                        atol=atol, dense_output=True)
        cpu = time.process_time() - t0
        assert sol.success, sol.message
        y_check = sol.sol(t_check)
        y_check[:, -1] = sol.y[:, -1]
        out[f'{pr.name}_t'] = t_check
        out[f'{pr.name}_y'] = y_check
        out[f'{pr.name}_work'] = np.array([sol.t.size - 1, sol.nfev, sol.nlu])
        print(f'{pr.name}: {sol.t.size - 1} steps, nfev {sol.nfev}, nlu {sol.nlu}, '
              f'{cpu:.1f} s CPU')
    path = ROOT / 'test' / 'data' / 'core_stiff_refs.npz'
    np.savez(path, **out)
    print('wrote', path)


if __name__ == '__main__':
    main()
