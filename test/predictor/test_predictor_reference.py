# SPDX-License-Identifier: Apache-2.0
"""The robot predictor and its error estimate against references it does not share code with.

References: SciPy DOP853 (rtol = atol = 1e-12) on ``pinocchio.aba`` and MuJoCo RK4 at
dt = 1e-5 with Richardson extrapolation, on the same URDF and joint force law (smooth
sinusoidal torques and set points), precomputed by ``python scripts/make_reference_data.py``
into ``test/data/reference_<case>.npz`` (1 s, 51 samples; test/data/reference_README.md). Their
disagreement bounds what they can judge: samples are judged only where the prediction's
actual error is 10x the references' running disagreement and above 1e-12
(:mod:`dynamic_predictor.reference.calibration`).

The bounds: actual/estimated <= 3 at 95 % of the judged samples and <= 10 at all of them,
estimated/actual <= 100 at the median; adaptive runs within 10x their tolerance over the first
0.5 s. This is a representative part of the case matrix (every case with the configurations
that run in a few seconds here); ``benchmarks/bench_calibration.py`` runs the whole matrix
(all cases x fixed 5 ms defaults, p3q4g3 at 1 ms, adaptive 1e-6 and 1e-9).
"""

import pathlib

import numpy as np
import pytest

from dynamic_predictor.predictor import Predictor, PredictorConfig
from dynamic_predictor.reference import get_case
from dynamic_predictor.reference.calibration import calibrate
from predictor_cases import max_position_error, model_from_case

DATA = pathlib.Path(__file__).parents[1] / 'data'

CONFIGS = {
    'default_5ms': PredictorConfig(),
    'p3q4g3_1ms': PredictorConfig(p=3, q=4, step=1e-3),
    'adaptive_1e-6': PredictorConfig(step=None, rtol=1e-6, atol=1e-8),
    'adaptive_1e-9': PredictorConfig(step=None, rtol=1e-9, atol=1e-11),
}
FAST = ['rr_free', 'rr_pd', 'double_pendulum_free', 'double_pendulum_pd', 'ur5_free', 'ur5_pd',
        'solo12_free', 'solo12_pd']
MATRIX = ([(name, cfg) for name in FAST for cfg in CONFIGS]
          + [('rr_k1e4', 'adaptive_1e-6'), ('ur5_k1e4', 'adaptive_1e-6'),
             ('ur5_k1e4', 'p3q4g3_1ms'), ('double_pendulum_k1e4', 'adaptive_1e-6'),
             ('solo12_k1e4', 'default_5ms'), ('rr_k1e6', 'default_5ms'),
             ('ur5_k1e6', 'adaptive_1e-6'), ('solo12_k1e6', 'default_5ms')])
ADAPTIVE_SPAN = 0.5    # s: adaptive runs meet their tolerance within 10x over this span
TOLERANCE_FACTOR = 10.0


def load_reference(name):
    path = DATA / f'reference_{name}.npz'
    assert path.exists(), f'{path} missing: run python scripts/make_reference_data.py {name}'
    return np.load(path)


def _gap(model, ref):
    """Max-norm disagreement of the two references at each sample."""
    import pinocchio as pin
    return np.array([np.abs(pin.difference(model.pin_model, a, b)).max()
                     for a, b in zip(ref['dop_q'], ref['mj_q'])])


@pytest.mark.parametrize('name,config', MATRIX, ids=[f'{n}-{c}' for n, c in MATRIX])
def test_error_estimate_is_calibrated(name, config):
    case = get_case(name)
    ref = load_reference(name)
    model, torque, command = model_from_case(case)
    cfg = CONFIGS[config]
    traj = Predictor(model, cfg).predict(case.q0, case.v0, case.duration, torque=torque,
                                         command=command)
    assert traj.success, traj.message
    cal = calibrate(model, traj, ref['t'], ref['dop_q'], _gap(model, ref))
    ok, why = cal.within_bounds()
    s = cal.summary()
    print(f"{name} {config}: max actual {s['max_actual']:.2e}, max estimated "
          f"{s['max_estimated']:.2e}, {s['judged']} judged, actual/estimated median "
          f"{s['median']:.3g} p95 {s['p95']:.3g} max {s['max']:.3g}")
    assert ok, why
    if cfg.step is None:
        early = ref['t'] <= ADAPTIVE_SPAN + 1e-12
        tol = cfg.atol + cfg.rtol * max(1.0, float(np.abs(ref['dop_q'][early]).max()))
        assert cal.actual[early].max() <= TOLERANCE_FACTOR * tol, (cal.actual[early].max(), tol)


@pytest.mark.parametrize('name', ['ur5_k1e4', 'solo12_pd'])
def test_against_radau(name):
    case = get_case(name)
    t = np.linspace(0.0, 0.2, 11)
    radau = case.run_aba(t, method='Radau', rtol=1e-12, atol=1e-12)
    assert radau.success
    model, torque, command = model_from_case(case)
    traj = Predictor(model, PredictorConfig(p=3, q=4, step=1e-3, rtol=1e-9, atol=1e-11)).predict(
        case.q0, case.v0, 0.2, torque=torque, command=command)
    q, _ = traj.at(t)
    # Radau at 1e-12 is accuracy-limited near 1e-10; the predictor's own error (its estimate,
    # checked above) is below 1e-10 here.
    assert traj.error_at(t)[0].max() < 1e-10
    assert max_position_error(model, radau.q, q) < 1e-8


def _pure_steps(p, q, g, h):
    """Fixed steps without sub-steps, Newton to far below the method's error."""
    return PredictorConfig(p=p, q=q, integrals=g, step=h, rtol=1e-12, atol=1e-14,
                           error_control=False)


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
        traj = Predictor(model, _pure_steps(p, q, g, h)).predict(
            case.q0, case.v0, 0.5, torque=torque, command=command)
        assert traj.success, traj.message
        errors.append(max_position_error(model, ref.q, traj.at(t)[0]))
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    # p + q within +-0.5: the errors (1e-10 .. 1e-4) stay well above the reference's
    # (~1e-12), so the regression sees the method, not the reference.
    assert abs(slope - (p + q)) < 0.5, (errors, slope)


@pytest.mark.parametrize('robot', ['rr', 'double_pendulum', 'ur5', 'solo12'])
@pytest.mark.parametrize('g', ['derivative', 'integral'])
def test_both_methods_work_on_every_robot(robot, g):
    case = get_case(f'{robot}_pd' if robot != 'solo12' else 'solo12_free')
    model, torque, command = model_from_case(case)
    cfg = PredictorConfig(p=2, q=3, integrals=0 if g == 'derivative' else 2, step=2e-3)
    traj = Predictor(model, cfg).predict(case.q0, case.v0, 0.2, torque=torque, command=command)
    assert traj.success, traj.message
    ref = case.run_aba(traj.t[::10])
    # order-5 method at h = 2 ms over 0.2 s with rtol 1e-8: errors measured 1e-12..1e-7
    # (double pendulum).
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
        traj = Predictor(model, _pure_steps(2, 3, 0, h)).predict(case.q0, case.v0, 1.0)
        e = np.array([energy(q, v) for q, v in zip(traj.q, traj.v)])
        drifts.append(np.abs(e - e[0]).max())
    ratio = drifts[0] / drifts[1]
    # 2**5 = 32 for an order-5 method; pre-asymptotic spread allowed 2**4..2**6.
    assert 2 ** 4 < ratio < 2 ** 6.5, (drifts, ratio)
