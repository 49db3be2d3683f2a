#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Produce the slow reference trajectories committed under test/data/reference_<case>.npz.

For each case of dynamic_predictor.reference.cases (1 s, 51 samples every 20 ms):
  * MuJoCo RK4 at DT = 1e-5 s with Richardson extrapolation against 2 DT (stage-time torques),
  * SciPy solve_ivp DOP853 at rtol = atol = 1e-12 on pin.aba,
and store both, the MuJoCo error estimate and their agreement. Runtime ~5 min on 2 cores.

Usage: python scripts/make_reference_data.py [case ...] [--out test/data]
Each file holds arrays t, mj_q, mj_v, mj_a, mj_tau, mj_err (per-sample error estimate of the
plain DT run), dop_q, dop_v, dop_a and a JSON string 'meta' (case, parameters, timings,
agreement, versions).
"""

import argparse
import json
import pathlib
import platform
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.reference import case_names, get_case  # noqa: E402

DT = 1e-5            # MuJoCo RK4 step (s); Richardson against 2 * DT
N_SAMPLES = 51       # samples over [0, duration]
RTOL = ATOL = 1e-12  # solve_ivp tolerances


def make(name, out_dir):
    import mujoco
    import pinocchio
    import scipy

    case = get_case(name)
    t = case.t_eval(N_SAMPLES)
    mj = case.run_mujoco(t, dt=DT, richardson=True)
    dop = case.run_aba(t, method='DOP853', rtol=RTOL, atol=ATOL)
    nb = 7 if case.floating else 0
    dq = np.abs(mj.q - dop.q)
    dv = np.abs(mj.v - dop.v)
    meta = dict(
        case=name, robot=case.robot, floating=case.floating, duration=case.duration,
        gravity=list(case.gravity), joint_names=mj.joint_names,
        springs=None if case.springs is None else {
            k: np.asarray(v).tolist() for k, v in case.springs.items()},
        actuator_gains=None if case.actuator is None else {
            k: np.asarray(case.actuator[k]).tolist() for k in ('kp', 'kd')},
        mujoco=dict(dt=DT, richardson=True, success=mj.success, wall_time=mj.wall_time,
                    nfev=mj.nfev, max_error_estimate=float(np.nanmax(mj.error_estimate))),
        dop853=dict(rtol=RTOL, atol=ATOL, success=dop.success, wall_time=dop.wall_time,
                    nfev=dop.nfev, quat_norm_error=dop.quat_norm_error),
        agreement=dict(max_abs_q=float(np.nanmax(dq)), max_abs_v=float(np.nanmax(dv)),
                       max_abs_joint_q=float(np.nanmax(dq[:, nb:]))),
        versions=dict(mujoco=mujoco.__version__, pinocchio=pinocchio.__version__,
                      scipy=scipy.__version__, numpy=np.__version__,
                      python=platform.python_version()),
    )
    path = pathlib.Path(out_dir) / f'reference_{name}.npz'
    np.savez_compressed(path, t=t, mj_q=mj.q, mj_v=mj.v, mj_a=mj.a, mj_tau=mj.tau,
                        mj_err=mj.error_estimate, dop_q=dop.q, dop_v=dop.v, dop_a=dop.a,
                        meta=json.dumps(meta))
    agree = meta['agreement']
    print(f'{name:24s} mj {mj.wall_time:6.1f}s est {meta["mujoco"]["max_error_estimate"]:.1e} '
          f'| dop {dop.wall_time:6.1f}s nfev {dop.nfev:7d} | |dq| {agree["max_abs_q"]:.1e}'
          f' |dv| {agree["max_abs_v"]:.1e}', flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('cases', nargs='*', default=case_names())
    parser.add_argument('--out', default=str(ROOT / 'test' / 'data'))
    args = parser.parse_args()
    pathlib.Path(args.out).mkdir(parents=True, exist_ok=True)
    for name in args.cases:
        make(name, args.out)


if __name__ == '__main__':
    main()
