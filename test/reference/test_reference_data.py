# SPDX-License-Identifier: Apache-2.0
"""The committed slow references (test/data/reference_<case>.npz) are current and consistent.

They are produced by scripts/make_reference_data.py: MuJoCo RK4 at dt = 1e-5 with Richardson
extrapolation against 2e-5 (stage-time torques), and SciPy DOP853 at rtol = atol = 1e-12 on
pin.aba, over 1 s. Here: the files match the current case definitions, the two stored
references agree within their accuracy, and a live DOP853 run (the cheap cases) agrees with
the stored MuJoCo reference -- this is the dt = 1e-5 check of the stiff k = 1e4 cases.
"""

import pathlib

import numpy as np
import pytest

from dynamic_predictor.reference import case_names, get_case, load_reference_data

DATA = pathlib.Path(__file__).resolve().parents[1] / 'data'

# DOP853 at rtol = atol = 1e-12: global error measured up to 8e-11 rad / 1.2e-9 rad/s (chaotic
# double pendulum under gravity, 1 s); allowances 10x above. The MuJoCo reference's error is
# bounded by its stored estimate (the error estimate of the plain dt run, which the Richardson
# value improves on ~30x when RK4 is in its asymptotic range).
DOP_Q_ALLOWANCE = 1e-9
DOP_V_ALLOWANCE = 1e-8
# live DOP853 is rerun for the cases that take < ~1.5 s here (stored nfev below this)
LIVE_NFEV = 25000


def _load(name):
    return load_reference_data(name, DATA)


def test_every_case_has_committed_reference_data():
    missing = [n for n in case_names() if not (DATA / f'reference_{n}.npz').exists()]
    assert not missing


@pytest.mark.parametrize('name', case_names())
def test_reference_data_matches_case_and_references_agree(name):
    data = _load(name)
    meta = data['meta']
    case = get_case(name)
    assert meta['case'] == name
    assert meta['joint_names'] == case.joint_names()
    np.testing.assert_array_equal(data['t'], case.t_eval(len(data['t'])))
    # initial states equal the current case definition (stale data would differ at O(1));
    # 1e-15: round-off of the quaternion normalization / MuJoCo conversion
    np.testing.assert_allclose(data['dop_q'][0], case.q0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(data['mj_q'][0], case.q0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(data['mj_v'][0], case.v0, rtol=0, atol=1e-14)
    assert meta['mujoco']['success'] and meta['dop853']['success']
    # the force law (torque, springs, actuator) is unchanged: its value at t = 0 and the
    # stored initial state (same doubles, same formula: round-off only)
    nb, nvb = (7, 6) if case.floating else (0, 0)
    tau0 = case.force_law().joint_torque(0.0, data['mj_q'][0, nb:], data['mj_v'][0, nvb:])
    np.testing.assert_allclose(data['mj_tau'][0], tau0, rtol=1e-14, atol=1e-14)
    est = float(np.max(data['mj_err']))
    dq = np.max(np.abs(data['mj_q'] - data['dop_q']))
    dv = np.max(np.abs(data['mj_v'] - data['dop_v']))
    assert dq < DOP_Q_ALLOWANCE + est, (dq, est)
    assert dv < DOP_V_ALLOWANCE + est, (dv, est)


LIVE = [n for n in case_names()
        if (DATA / f'reference_{n}.npz').exists()
        and _load(n)['meta']['dop853']['nfev'] < LIVE_NFEV]


@pytest.mark.parametrize('name', LIVE)
def test_live_dop853_matches_stored_mujoco_reference(name):
    data = _load(name)
    case = get_case(name)
    live = case.run_aba(data['t'])
    assert live.success
    est = float(np.max(data['mj_err']))
    dq = np.max(np.abs(live.q - data['mj_q']))
    dv = np.max(np.abs(live.v - data['mj_v']))
    # same allowances as above: this is SciPy's error plus the MuJoCo reference's error
    assert dq < DOP_Q_ALLOWANCE + est, (dq, est)
    assert dv < DOP_V_ALLOWANCE + est, (dv, est)


def test_stiff_k1e4_cases_are_covered_live():
    # the spec's stiff-spring comparison at dt = 1e-5 must actually run, not be filtered out
    assert {'rr_k1e4', 'ur5_k1e4'} <= set(LIVE)
