#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0
"""Produce the contact reference trajectories test/data/contact_reference_<case>.npz.

For each case of dynamic_predictor.reference.contact_cases (samples every 1 / SAMPLE_RATE s):
  * MuJoCo RK4 at DT = 1e-5 s with the contact law in mjcb_passive, Richardson extrapolation
    against 2 DT (error estimate of the plain DT run stored per sample),
  * SciPy solve_ivp DOP853 at rtol = atol = RTOL on pin.aba + contact_generalized_force,
    restarted at every command sample,
  * SciPy Radau at the same tolerance over a RADAU_SPAN window starting at RADAU_START[case]
    from the DOP853 state there (Radau costs ~0.3 s per 1 ms command interval here),
and their agreement. Runtime ~8 min on one core (solo12_stand ~3.5 min, solo12_trot ~2.5,
go2_stand ~2).

Usage: python scripts/make_contact_data.py [case ...] [--out test/data]
Each file holds t, mj_q, mj_v, mj_err, mj_force (world contact forces, N, per point),
mj_tau (actuator torque), dop_q, dop_v, radau_t, radau_q, radau_v, the command in effect at
each sample (cmd_q_des, cmd_v_des, cmd_tau_ff, cmd_kp, cmd_kd) and a JSON string 'meta'
(case, parameters, command checksum, timings, agreement, versions).
"""

import argparse
import hashlib
import json
import pathlib
import platform
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynamic_predictor.reference.contact_cases import (contact_case_names,  # noqa: E402
                                                       get_contact_case)
from dynamic_predictor.reference.contact_reference import held_index  # noqa: E402

DT = 1e-5              # MuJoCo RK4 step (s); Richardson against 2 * DT
SAMPLE_RATE = 100.0    # Hz, stored samples
RTOL = ATOL = 1e-11    # solve_ivp tolerances (DOP853 and Radau)
RADAU_SPAN = 0.05      # s
RADAU_START = {'solo12_stand': 0.0, 'solo12_trot': 0.5, 'go2_stand': 0.0, 'go2_trot': 0.5}  # s


def command_checksum(command):
    """SHA-256 of the command arrays (times, q_des, v_des, tau_ff, kp, kd), float64 bytes."""
    h = hashlib.sha256()
    for arr in (command.times, command.q_des, command.v_des, command.tau_ff, command.kp,
                command.kd):
        h.update(np.ascontiguousarray(arr, dtype='<f8').tobytes())
    return h.hexdigest()


def contact_count(force, threshold):
    """Number of points whose normal force exceeds ``threshold`` (N), per sample."""
    return np.sum(force[:, :, 2] > threshold, axis=1)


def make(name, out_dir):
    import mujoco
    import pinocchio
    import scipy

    case = get_contact_case(name)
    model = case.robot_model()
    t = case.t_eval(SAMPLE_RATE)
    mj = case.run_mujoco(t, dt=DT, richardson=True, model=model)
    assert mj.success, mj.message
    dop = case.run_aba(t, method='DOP853', rtol=RTOL, atol=ATOL, model=model)
    assert dop.success, dop.message
    i0 = int(round(RADAU_START[name] * SAMPLE_RATE))
    t_rad = t[i0:i0 + int(round(RADAU_SPAN * SAMPLE_RATE)) + 1]
    rad = case.run_aba(t_rad, method='Radau', rtol=RTOL, atol=ATOL, model=model,
                       q0=dop.q[i0], v0=dop.v[i0])
    assert rad.success, rad.message
    dq, dv = np.abs(mj.q - dop.q), np.abs(mj.v - dop.v)
    weight = float(pinocchio.computeTotalMass(model.pin_model)
                   * np.linalg.norm(model.gravity))
    n_contact = contact_count(mj.extra['contact_force'], 0.05 * weight / 4)
    meta = dict(
        case=name, robot_config=case.robot_config, description=case.description,
        duration=case.duration, params=case.params, joint_names=model.joint_names,
        command_checksum=command_checksum(case.command), command_samples=len(case.command.times),
        contact=dict(params=vars(model.contact.params), height=model.contact.height,
                     normal=list(model.contact.normal),
                     points=[[p.frame, list(p.offset)] for p in model.contact.points]),
        sample_rate=SAMPLE_RATE,
        mujoco=dict(dt=DT, richardson=True, wall_time=mj.wall_time, nfev=mj.nfev,
                    max_error_estimate=float(np.max(mj.error_estimate))),
        dop853=dict(rtol=RTOL, atol=ATOL, wall_time=dop.wall_time, nfev=dop.nfev,
                    segments=dop.extra['segments'], quat_norm_error=dop.quat_norm_error),
        radau=dict(rtol=RTOL, atol=ATOL, start=float(t_rad[0]), span=RADAU_SPAN,
                   wall_time=rad.wall_time, nfev=rad.nfev),
        agreement=dict(
            max_abs_q=float(dq.max()), max_abs_v=float(dv.max()),
            max_abs_base_position=float(dq[:, :3].max()),
            max_abs_joint_q=float(dq[:, 7:].max()),
            max_abs_force=float(np.abs(mj.extra['contact_force']
                                       - dop.extra['contact_force']).max()),
            radau_vs_dop853_q=float(np.abs(rad.q - dop.q[i0:i0 + len(t_rad)]).max()),
            radau_vs_dop853_v=float(np.abs(rad.v - dop.v[i0:i0 + len(t_rad)]).max())),
        motion=dict(base_z_range=[float(mj.q[:, 2].min()), float(mj.q[:, 2].max())],
                    joint_range=float(np.max(np.ptp(mj.q[:, 7:], axis=0))),
                    max_abs_actuator_torque=float(np.abs(mj.tau_actuator).max()),
                    max_normal_force=float(mj.extra['contact_force'][:, :, 2].max()),
                    contact_count_changes=int(np.count_nonzero(np.diff(n_contact))),
                    weight=weight),
        versions=dict(mujoco=mujoco.__version__, pinocchio=pinocchio.__version__,
                      scipy=scipy.__version__, numpy=np.__version__,
                      python=platform.python_version()),
    )
    path = pathlib.Path(out_dir) / f'contact_reference_{name}.npz'
    # the command in effect at the stored samples (checked with a tolerance by the tests:
    # the checksum above changes with the last bit of e.g. the gravity feed-forward)
    k = [held_index(case.command, ti) for ti in t]
    cmd = case.command
    np.savez_compressed(path, t=t, mj_q=mj.q, mj_v=mj.v, mj_err=mj.error_estimate,
                        cmd_q_des=cmd.q_des[k], cmd_v_des=cmd.v_des[k],
                        cmd_tau_ff=cmd.tau_ff[k], cmd_kp=cmd.kp[k], cmd_kd=cmd.kd[k],
                        mj_force=mj.extra['contact_force'], mj_tau=mj.tau_actuator,
                        dop_q=dop.q, dop_v=dop.v, radau_t=t_rad, radau_q=rad.q,
                        radau_v=rad.v, meta=json.dumps(meta))
    a = meta['agreement']
    print(f'{name:14s} mj {mj.wall_time:6.1f}s est {meta["mujoco"]["max_error_estimate"]:.1e}'
          f' | dop {dop.wall_time:6.1f}s nfev {dop.nfev:7d} | radau {rad.wall_time:5.1f}s'
          f' | mj-dop |dq| {a["max_abs_q"]:.1e} |dv| {a["max_abs_v"]:.1e} |df| '
          f'{a["max_abs_force"]:.1e} | radau-dop |dq| {a["radau_vs_dop853_q"]:.1e} | '
          f'{path.stat().st_size / 1e3:.0f} kB', flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('cases', nargs='*', default=contact_case_names())
    parser.add_argument('--out', default=str(ROOT / 'test' / 'data'))
    args = parser.parse_args()
    pathlib.Path(args.out).mkdir(parents=True, exist_ok=True)
    for name in args.cases:
        make(name, args.out)


if __name__ == '__main__':
    main()
