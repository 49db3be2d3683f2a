#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Produce the references of the calibration matrix: benchmarks/data/calibration_<case>.npz.

For each case of benchmarks/calibration_cases.py (robot x variant; samples of
calibration_cases.sample_times over the case's duration):
  * SciPy solve_ivp DOP853 at rtol = atol = RTOL on pin.aba (the reference),
  * MuJoCo RK4 with stage-time torques, Richardson-extrapolated (dt = MJ_DT, or MJ_DT_STIFF
    for k = 1e6), independent of it,
and store the DOP853 positions and the references' disagreement per sample (max-norm of
pin.difference), which bounds what they can judge. Only positions are stored: the benchmark
judges position errors. The contact cases use the committed test/data/contact_reference_*.npz.

Usage: python scripts/make_calibration_data.py [case ...] [--out benchmarks/data]
Runtime: ~25 min on one core of the shared 2-core machine (solo12/go2 k = 1e6 over 0.5 s:
~1 min each; the MuJoCo runs with a Python force law at every RK4 stage dominate).
"""

import argparse
import json
import pathlib
import platform
import sys
import time
import warnings

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / 'benchmarks')]

from calibration_cases import matrix_case, matrix_case_names, sample_times  # noqa: E402
from common import max_position_error  # noqa: E402

RTOL = ATOL = 1e-12   # DOP853 tolerances
MJ_DT = 2e-5          # s, MuJoCo RK4 step (Richardson against 2 MJ_DT)
MJ_DT_STIFF = 1e-5    # s, the same for k = 1e6 (joint modes up to ~7e4 rad/s)
MJ_DT_MIN = 1e-6      # s: where RK4 is unstable, dt is halved down to this


def make(name, out_dir):
    import mujoco
    import numpy as np
    import pinocchio
    import scipy

    case = matrix_case(name)
    t = sample_times(case.duration)
    start = time.process_time()
    dop = case.run_aba(t, method='DOP853', rtol=RTOL, atol=ATOL)
    dop_cpu = time.process_time() - start
    assert dop.success, dop.message
    dt = MJ_DT_STIFF if 'k1e6' in name else MJ_DT
    start = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')   # MuJoCo's instability warnings: retried below
        mj = case.run_mujoco(t, dt=dt, richardson=True)
        while not mj.success and dt / 2 >= MJ_DT_MIN:
            dt /= 2   # RK4 unstable at this step (strongly damped stiff joints): halve it
            mj = case.run_mujoco(t, dt=dt, richardson=True)
    mj_cpu = time.process_time() - start
    assert mj.success, f'MuJoCo: {mj.message} down to dt = {dt:g}'
    gap = max_position_error(case.pinocchio_model(), dop.q, mj.q)
    springs = None if case.springs is None else {
        k: np.asarray(v).tolist() for k, v in case.springs.items()}
    meta = dict(case=name, robot=case.robot, floating=case.floating, duration=case.duration,
                springs=springs, samples=len(t),
                dop853=dict(rtol=RTOL, atol=ATOL, nfev=dop.nfev, cpu=dop_cpu,
                            quat_norm_error=dop.quat_norm_error),
                mujoco=dict(dt=dt, richardson=True, cpu=mj_cpu,
                            max_error_estimate=float(np.nanmax(mj.error_estimate))),
                max_gap=float(gap.max()),
                versions=dict(mujoco=mujoco.__version__, pinocchio=pinocchio.__version__,
                              scipy=scipy.__version__, numpy=np.__version__,
                              python=platform.python_version()))
    path = pathlib.Path(out_dir) / f'calibration_{name}.npz'
    np.savez_compressed(path, t=t, dop_q=dop.q, gap=gap, meta=json.dumps(meta))
    print(f'{name:24s} {case.duration:.1f} s | dop {dop_cpu:6.1f} s nfev {dop.nfev:7d} | mj '
          f'{mj_cpu:6.1f} s | gap {gap.max():.1e} | {path.stat().st_size / 1e3:.0f} kB',
          flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('cases', nargs='*', default=matrix_case_names())
    parser.add_argument('--out', default=str(ROOT / 'benchmarks' / 'data'))
    args = parser.parse_args()
    pathlib.Path(args.out).mkdir(parents=True, exist_ok=True)
    for name in args.cases:
        make(name, args.out)


if __name__ == '__main__':
    main()
