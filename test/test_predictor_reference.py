# SPDX-License-Identifier: Apache-2.0
"""The robot predictor against references it does not share code with.

References: SciPy DOP853 (rtol = atol = 1e-12) on ``pinocchio.aba`` and MuJoCo RK4 at
dt = 1e-5 with Richardson extrapolation, on the same URDF and joint force law, precomputed by
``python scripts/make_reference_data.py`` into ``test/data/reference_<case>.npz`` (1 s, 51
samples). Radau is run here on short spans.
"""

import pathlib

import numpy as np
import pytest

from dynamic_predictor.predictor import Predictor, PredictorConfig
from dynamic_predictor.reference import get_case
from predictor_cases import max_position_error, model_from_case

DATA = pathlib.Path(__file__).parent / 'data'

# Multi-integral p = 3, q = 4 (order 7, L-stable) at h = 1 ms over 1 s. The references agree
# with each other to <= 1e-11 (1e-8 for solo12_k1e6; see each file's meta). Tolerances are ~10x
# the measured predictor-vs-DOP853 difference, so that losing an order of accuracy fails:
# * smooth cases: the method's truncation error, 1e-14 .. 1e-8 measured;
# * stiff springs with light damping (k = 1e4 on the light double pendulum and solo12 legs,
#   k = 1e6 everywhere): the spring mode (omega ~ 1e3 .. 1e4 rad/s) is not resolved at
#   h = 1 ms; the L-stable step damps it where the references keep it, so the difference is
#   that mode's amplitude (measured 6e-7 .. 3e-5), not a truncation error.
CASES = {
    # case: tolerance on the max-norm of pin.difference (rad or m), measured value / 10
    'rr_free': 1e-9,               # 1.2e-10
    'rr_k1e4': 2e-8,               # 2.0e-9
    'rr_k1e6': 6e-6,               # 5.6e-7 (unresolved spring mode)
    'rr_pd': 1e-12,                # 2.7e-14
    'double_pendulum_free': 1e-7,  # 1.2e-8
    'double_pendulum_k1e4': 3e-4,  # 2.8e-5 (unresolved spring mode)
    'double_pendulum_k1e6': 1e-4,  # 9.4e-6 (unresolved spring mode)
    'double_pendulum_pd': 3e-12,   # 2.5e-13
    'ur5_free': 1e-9,              # 8.2e-11
    'ur5_k1e4': 4e-10,             # 3.4e-11
    'ur5_k1e6': 3e-5,              # 3.1e-6 (unresolved spring mode)
    'ur5_pd': 1e-10,               # 1.1e-11
    'solo12_free': 4e-10,          # 3.8e-11
    'solo12_k1e4': 2e-4,           # 2.1e-5 (unresolved spring mode)
    'solo12_k1e6': 7e-5,           # 7.1e-6 (unresolved spring mode)
    'solo12_pd': 3e-10,            # 2.9e-11
}
CONFIG = PredictorConfig(p=3, q=4, integrals=3, step=1e-3)


def load_reference(name):
    path = DATA / f'reference_{name}.npz'
    assert path.exists(), f'{path} missing: run python scripts/make_reference_data.py {name}'
    return np.load(path)


@pytest.mark.parametrize('name', sorted(CASES))
def test_against_dop853_and_mujoco(name):
    case = get_case(name)
    ref = load_reference(name)
    model, torque, command = model_from_case(case)
    traj = Predictor(model, CONFIG).predict(case.q0, case.v0, case.duration, torque=torque,
                                            command=command)
    assert traj.success, traj.message
    q, v = traj.at(ref['t'])
    tol = CASES[name]
    err_dop = max_position_error(model, ref['dop_q'], q)
    err_mj = max_position_error(model, ref['mj_q'], q)
    ref_gap = max_position_error(model, ref['dop_q'], ref['mj_q'])
    assert err_dop < tol, f'vs DOP853: {err_dop:.2e} (tolerance {tol:.0e})'
    # MuJoCo agrees with DOP853 to ref_gap; the predictor must be as close to it as that allows.
    assert err_mj < tol + 2 * ref_gap, f'vs MuJoCo: {err_mj:.2e} (references differ {ref_gap:.1e})'


@pytest.mark.parametrize('name', ['ur5_k1e4', 'solo12_pd'])
def test_against_radau(name):
    case = get_case(name)
    t = np.linspace(0.0, 0.2, 11)
    radau = case.run_aba(t, method='Radau', rtol=1e-12, atol=1e-12)
    assert radau.success
    model, torque, command = model_from_case(case)
    traj = Predictor(model, CONFIG).predict(case.q0, case.v0, 0.2, torque=torque,
                                            command=command)
    q, _ = traj.at(t)
    # Radau at 1e-12 is accuracy-limited near 1e-10 (reference-checks.md); the predictor's own
    # error here is below 1e-11.
    assert max_position_error(model, radau.q, q) < 1e-8


@pytest.mark.parametrize('name,p,q,g', [('rr_free', 2, 3, 0), ('rr_free', 2, 3, 2),
                                        ('ur5_free', 1, 2, 0), ('ur5_free', 1, 2, 1),
                                        ('solo12_free', 1, 2, 0), ('solo12_free', 1, 2, 1)])
def test_order_of_convergence(name, p, q, g):
    """Global error ~ h**(p+q) for the multi-derivative (g = 0) and multi-integral (g = p)."""
    case = get_case(name)
    model, torque, command = model_from_case(case)
    t = np.linspace(0.0, 0.5, 11)
    ref = case.run_aba(t, rtol=1e-13, atol=1e-13)
    steps = np.array([0.01, 0.005, 0.0025])
    errors = []
    for h in steps:
        traj = Predictor(model, PredictorConfig(p=p, q=q, integrals=g, step=h)).predict(
            case.q0, case.v0, 0.5, torque=torque, command=command)
        assert traj.success, traj.message
        errors.append(max_position_error(model, ref.q, traj.at(t)[0]))
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    # The bound: p + q within +-0.5. The errors (1e-10 .. 1e-4) stay well above the
    # reference's (~1e-12), so the regression sees the method, not the reference.
    assert abs(slope - (p + q)) < 0.5, (errors, slope)


def test_pairing_on_and_off_give_the_same_trajectory():
    case = get_case('ur5_k1e4')
    model, torque, command = model_from_case(case)
    runs = {}
    for pairing in (True, False):
        cfg = PredictorConfig(p=2, q=3, integrals=2, step=2e-3, pairing=pairing)
        runs[pairing] = Predictor(model, cfg).predict(case.q0, case.v0, 0.2, torque=torque)
    assert runs[True].success and runs[False].success
    # Both solve the same polynomial equations; differences are Newton tolerance (rtol 1e-8
    # on a state of size ~1): 1e-9 is an order of margin.
    assert np.abs(runs[True].q - runs[False].q).max() < 1e-9
    assert np.abs(runs[True].v - runs[False].v).max() < 1e-8


@pytest.mark.parametrize('robot', ['rr', 'double_pendulum', 'ur5', 'solo12'])
@pytest.mark.parametrize('g', ['derivative', 'integral'])
def test_both_methods_work_on_every_robot(robot, g):
    case = get_case(f'{robot}_pd' if robot != 'solo12' else 'solo12_free')
    model, torque, command = model_from_case(case)
    cfg = PredictorConfig(p=2, q=3, integrals=0 if g == 'derivative' else 2, step=2e-3)
    traj = Predictor(model, cfg).predict(case.q0, case.v0, 0.2, torque=torque, command=command)
    assert traj.success, traj.message
    ref = case.run_aba(traj.t[::10])
    # order-5 method at h = 2 ms over 0.2 s: errors measured 1e-12..1e-7 (double pendulum).
    assert max_position_error(model, ref.q, traj.q[::10]) < 1e-6


def test_energy_drift_consistent_with_order():
    """Conservative RR manipulator (no torque, no damping): energy drift ~ h**(p+q)."""
    import pinocchio as pin
    case = get_case('rr_free')
    model, _, _ = model_from_case(case)
    pm, data = model.pin_model, model.pin_model.createData()

    def energy(q, v):
        return pin.computeKineticEnergy(pm, data, q, v) + pin.computePotentialEnergy(pm, data, q)

    drifts = []
    steps = np.array([0.01, 0.005])
    for h in steps:
        traj = Predictor(model, PredictorConfig(p=2, q=3, integrals=0, step=h)).predict(
            case.q0, case.v0, 1.0)
        e = np.array([energy(q, v) for q, v in zip(traj.q, traj.v)])
        drifts.append(np.abs(e - e[0]).max())
    ratio = drifts[0] / drifts[1]
    # 2**5 = 32 for an order-5 method; pre-asymptotic spread allowed 2**4..2**6.
    assert 2 ** 4 < ratio < 2 ** 6.5, (drifts, ratio)
