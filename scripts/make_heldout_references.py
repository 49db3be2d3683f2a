#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Produce the references of the held-out cases committed as test/data/heldout_<name>.npz.

The cases are dynamic_predictor.reference.heldout_cases (a stiff undamped double pendulum, a
TIAGo arm with a 4e-6 kg m^2 wrist link). Each twin model (continuous joints made revolute) is
integrated by SciPy solve_ivp on pin.aba twice -- DOP853 and Radau, both at rtol = atol =
1e-12 -- over the case's duration, 21 samples. Runtime ~12 min on 2 cores (Radau).

Usage: python scripts/make_heldout_references.py [name ...] [--out test/data]
Each file holds t, dop_q, dop_v, radau_q, radau_v (joint angles of the twin, rad) and a JSON
string 'meta' (timings, agreement, versions).
"""

import argparse
import json
import pathlib
import platform
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.reference.aba import simulate_aba  # noqa: E402
from dynamic_predictor.reference.heldout_cases import (HELDOUT_CASES, angles,  # noqa: E402
                                                       heldout_case)

N_SAMPLES = 21
RTOL = ATOL = 1e-12


def make(name, out_dir):
    import pinocchio
    import scipy

    case = heldout_case(name)
    t = np.linspace(0.0, case.duration, N_SAMPLES)
    th0 = angles(case.model, case.q0)
    runs = {method: simulate_aba(case.twin, th0, case.v0, t, torque=case.torque,
                                 springs=case.springs, method=method, rtol=RTOL, atol=ATOL)
            for method in ('DOP853', 'Radau')}
    dop, rad = runs['DOP853'], runs['Radau']
    gap_q = np.abs(dop.q - rad.q).max(axis=1)
    meta = dict(case=name, duration=case.duration, rtol=RTOL, atol=ATOL,
                wall_time={m: r.wall_time for m, r in runs.items()},
                nfev={m: int(r.nfev) for m, r in runs.items()},
                success={m: bool(r.success) for m, r in runs.items()},
                max_gap_q=float(gap_q.max()), max_speed=float(np.abs(dop.v).max()),
                versions=dict(pinocchio=pinocchio.__version__, scipy=scipy.__version__,
                              numpy=np.__version__, python=platform.python_version()))
    path = pathlib.Path(out_dir) / f'heldout_{name}.npz'
    np.savez_compressed(path, t=t, dop_q=dop.q, dop_v=dop.v, radau_q=rad.q, radau_v=rad.v,
                        meta=json.dumps(meta))
    print(f'{name:24s} dop {dop.wall_time:6.1f}s radau {rad.wall_time:6.1f}s '
          f'|dq| {meta["max_gap_q"]:.1e} max speed {meta["max_speed"]:.3g}', flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('cases', nargs='*', default=list(HELDOUT_CASES))
    parser.add_argument('--out', default=str(ROOT / 'test' / 'data'))
    args = parser.parse_args()
    pathlib.Path(args.out).mkdir(parents=True, exist_ok=True)
    for name in args.cases:
        make(name, args.out)


if __name__ == '__main__':
    main()
