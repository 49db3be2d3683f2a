# SPDX-License-Identifier: Apache-2.0
"""The two references agree with each other over 1 s trajectories (and DOP853 with Radau).

Tolerances follow each reference's accuracy: DOP853 at rtol = atol = 1e-12 has a global error
of ~1e-12..1e-10 depending on the trajectory's sensitivity; MuJoCo RK4 at dt = 1e-4 has an
O(dt^4) error that is negligible for non-stiff motion but large for stiff springs (there the
Richardson estimate bounds it).
"""

import dataclasses

import numpy as np

from dynamic_predictor.reference import get_case


def _max_abs(a, b):
    return float(np.max(np.abs(a - b)))


def test_ur5_nonstiff_mujoco_matches_dop853():
    case = get_case('ur5_free')  # gravity, smooth torques up to 3 N m, |v| up to 26 rad/s
    t = case.t_eval(11)
    dop = case.run_aba(t)
    mj = case.run_mujoco(t, dt=1e-4)
    assert dop.success and mj.success
    # measured 2.1e-12 rad and 3.4e-11 rad/s (the DOP853 global error; RK4 at dt = 1e-4 is
    # ~1e-13 here); 50x margins
    assert _max_abs(mj.q, dop.q) < 1e-10
    assert _max_abs(mj.v, dop.v) < 2e-9
    # accelerations (|a| up to 130 rad/s^2), measured 2.2e-10
    assert _max_abs(mj.a, dop.a) < 1e-8
    # the force law is evaluated the same way on both trajectories
    assert _max_abs(mj.tau, dop.tau) < 1e-9  # |tau| ~ 3 N m, from states equal to ~1e-11


def test_ur5_stiff_springs_mujoco_matches_dop853_within_rk4_error():
    case = get_case('ur5_k1e4')  # k = 1e4 N m/rad: joint frequencies up to ~800 rad/s
    t = case.t_eval(11)
    dop = case.run_aba(t)
    mj = case.run_mujoco(t, dt=1e-4, richardson=True)
    assert dop.success and mj.success
    est = float(np.max(mj.error_estimate))
    # RK4 at h w ~ 0.08 is step-limited: its own error estimate (plain dt run) is ~3e-7 and
    # the Richardson value is far better (measured 2.3e-11 rad, 1.8e-8 rad/s against DOP853);
    # the bound is the estimate itself, which must also be small in absolute terms
    assert est < 1e-6
    assert _max_abs(mj.q, dop.q) < est
    assert _max_abs(mj.v, dop.v) < est


def test_solo12_free_floating_pd_mujoco_matches_dop853():
    case = get_case('solo12_pd')  # free fall, PD actuators tracking sinusoids
    t = case.t_eval(11)
    dop = case.run_aba(t)
    mj = case.run_mujoco(t, dt=1e-4, richardson=True)
    assert dop.success and mj.success
    assert dop.quat_norm_error < 1e-10  # integration error only; measured 6.7e-16
    # kd / I ~ 1e3 1/s for the lightest leg links: Richardson at dt = 1e-4 measured
    # 8e-13 (q) and 3.4e-10 (v); bounds ~10-30x above
    assert _max_abs(mj.q, dop.q) < 1e-11
    assert _max_abs(mj.v, dop.v) < 1e-8
    # base pose: MuJoCo's world-frame base velocity converted back to the body frame
    assert _max_abs(mj.v[:, :6], dop.v[:, :6]) < 1e-8


def test_dop853_matches_radau():
    case = get_case('ur5_free')
    t = case.t_eval(11)
    dop = case.run_aba(t)
    rad = case.run_aba(t, method='Radau')
    assert dop.success and rad.success
    # two unrelated methods (explicit order 8, implicit order 5) at rtol = atol = 1e-12:
    # measured 2.4e-12 rad, 2.5e-11 rad/s; bounds 40x above
    assert _max_abs(rad.q, dop.q) < 1e-10
    assert _max_abs(rad.v, dop.v) < 1e-9


def test_dop853_matches_radau_stiff():
    case = get_case('ur5_k1e4')
    case.duration = 0.2  # Radau at rtol 1e-12 is slow (accuracy-limited, ~3 s here)
    t = case.t_eval(6)
    dop = case.run_aba(t)
    rad = case.run_aba(t, method='Radau')
    assert dop.success and rad.success
    # stiff spring modes up to ~800 rad/s; measured 2.2e-14 rad and 1.7e-11 rad/s
    # (|v| ~ 0.5 rad/s, stiff-mode velocity amplitude ~0.5 rad/s); bounds ~50x above
    assert _max_abs(rad.q, dop.q) < 1e-12
    assert _max_abs(rad.v, dop.v) < 1e-9


def test_dop853_matches_radau_free_floating():
    # the quaternion kinematics under an implicit method too (Radau's Newton iterations see
    # the raw, unnormalized quaternion state)
    case = get_case('solo12_free')
    case.duration = 0.3  # Radau ~2 s here
    t = case.t_eval(4)
    dop = case.run_aba(t)
    rad = case.run_aba(t, method='Radau')
    assert dop.success and rad.success
    assert rad.quat_norm_error < 1e-11  # measured 4.4e-16
    # measured 4.8e-13 (q) and 2.0e-12 (v); bounds ~50x above
    assert _max_abs(rad.q, dop.q) < 2e-11
    assert _max_abs(rad.v, dop.v) < 1e-10


def test_armature_case_mujoco_matches_dop853():
    case = dataclasses.replace(get_case('rr_pd'), armature=[1.0, 0.5], duration=0.3)
    model = case.pinocchio_model()
    assert list(model.armature) == [1.0, 0.5]
    t = case.t_eval(4)
    dop = case.run_aba(t)
    mj = case.run_mujoco(t, dt=1e-4)
    plain = get_case('rr_pd').run_aba(t)
    assert dop.success and mj.success
    dq, dv = _max_abs(mj.q, dop.q), _max_abs(mj.v, dop.v)
    # RK4 dt = 1e-4 on a non-stiff PD case: measured 5.5e-13 rad, 5.4e-12 rad/s; 100x margin
    assert dq < 5e-11 and dv < 5e-10, (dq, dv)
    assert _max_abs(plain.q, dop.q) > 1e-3  # the armature changes the motion (measured 0.023)
