# SPDX-License-Identifier: Apache-2.0
"""Predictions that can go wrong: each comes out right (within its estimate) or fails loudly.

The failure modes of a robot predictor that says ``success`` for a wrong state: the
multi-derivative end conditions on a floating base (no impulse-momentum balance over the
step), a Taylor series of the residual cut too short for adaptive steps, fixed steps too long
for a stiff mode or a light link, a Newton tolerance that does not follow the accuracy asked
for. References: the committed SciPy DOP853 / MuJoCo trajectories of the calibration cases
(``test/data/reference_*.npz``) and of two held-out cases
(``test/data/heldout_*.npz``, ``python scripts/make_heldout_references.py``, DOP853 and Radau
at 1e-12 on ``pin.aba``).
"""

import pathlib
import warnings

import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor.predictor import Predictor, PredictorConfig
from dynamic_predictor.reference import get_case, load_reference_data
from dynamic_predictor.reference.calibration import calibrate
from dynamic_predictor.reference.heldout_cases import angles, heldout_case
from predictor_cases import model_from_case

DATA = pathlib.Path(__file__).parents[1] / 'data'


def _reference_gap(model, ref):
    return np.array([np.abs(pin.difference(model.pin_model, a, b)).max()
                     for a, b in zip(ref['dop_q'], ref['mj_q'])])


def _calibrated(model, traj, ref, until=None):
    """Calibration of ``traj`` on the reference samples it covers (``until``: also <= it)."""
    keep = ref['t'] <= traj.t_end + 1e-12
    if until is not None:
        keep &= ref['t'] <= until + 1e-12
    cal = calibrate(model, traj, ref['t'][keep], ref['dop_q'][keep],
                    _reference_gap(model, ref)[keep])
    return cal


def test_multi_derivative_on_a_floating_base_is_warned_and_checked():
    """solo12 with k = 1e4 springs (damping ratio 0.7), p = 2, q = 3, g = 0 at 5 ms.

    With g = 0 the end conditions do not contain the residual's integral: during the spring
    transient the base rows break the impulse-momentum balance and a 5 ms step has no root
    Newton can reach from the step's start. The configuration is warned about; with sub-steps
    the prediction is right and its estimate calibrated, without them it fails loudly.
    """
    case = get_case('solo12_k1e4')
    ref = load_reference_data('solo12_k1e4')
    model, torque, command = model_from_case(case)
    with pytest.warns(UserWarning, match='integrals=0 on a floating base'):
        pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=0, step=0.005))
    traj = pred.predict(case.q0, case.v0, 0.3, torque=torque, command=command)
    assert traj.success, traj.message
    assert traj.info['split_steps'] > 0
    cal = _calibrated(model, traj, ref)
    ok, why = cal.within_bounds()
    assert ok, why
    # measured 2.8e-8 rad over the full second (tolerance rtol 1e-6)
    assert cal.actual.max() < 1e-6
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        pure = Predictor(model, PredictorConfig(p=2, q=3, integrals=0, step=0.005,
                                                max_sub_levels=0))
    failed = pure.predict(case.q0, case.v0, 0.3, torque=torque, command=command)
    assert not failed.success and 'Newton' in failed.message
    assert failed.t.size == 1           # nothing published beyond the start


@pytest.mark.parametrize('name', ['ur5_free', 'rr_free'])
def test_adaptive_high_order_steps_meet_their_tolerance(name):
    """p = 4, q = 5, g = 0 adaptive at rtol 1e-6: within 10x the tolerance over 0.5 s.

    (With the residual's series cut at N = p + q + 1 these runs ended 6.4e-4 (ur5) and 1.3e-3
    (RR) off: the dropped tail dominated the local error.)
    """
    case = get_case(name)
    ref = load_reference_data(name)
    model, torque, command = model_from_case(case)
    cfg = PredictorConfig(p=4, q=5, integrals=0, step=None, rtol=1e-6, atol=1e-8)
    traj = Predictor(model, cfg).predict(case.q0, case.v0, 0.5, torque=torque, command=command)
    assert traj.success, traj.message
    cal = _calibrated(model, traj, ref)
    tol = cfg.atol + cfg.rtol * max(1.0, float(np.abs(ref['dop_q']).max()))
    assert cal.actual.max() <= 10 * tol, (cal.actual.max(), tol)
    ok, why = cal.within_bounds()
    assert ok, why


def _heldout(name):
    path = DATA / f'heldout_{name}.npz'
    assert path.exists(), f'{path} missing: run python scripts/make_heldout_references.py'
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def _heldout_errors(case, traj, ref):
    """Actual (max-norm of the angle difference, wrapped) and estimated errors."""
    keep = ref['t'] <= traj.t_end + 1e-12
    t = ref['t'][keep]
    q, _ = traj.at(t)
    d = np.array([angles(case.model, qi) for qi in q]) - ref['dop_q'][keep]
    d = (d + np.pi) % (2 * np.pi) - np.pi
    gap = np.maximum.accumulate(np.abs(ref['dop_q'] - ref['radau_q']).max(axis=1))[keep]
    return np.abs(d).max(axis=1), traj.error_at(t)[0], gap


@pytest.mark.parametrize('config', ['default_1ms', 'default_5ms', 'p3q4_1ms', 'adaptive'])
def test_stiff_double_pendulum(config):
    """Undamped joint springs with a 4.2e3 rad/s fast mode, released 0.05 rad from rest.

    At 1-5 ms the fast mode is far from resolved (h omega = 4-21): fixed steps are cut into
    sub-steps where the local estimate needs it, and every configuration ends within its
    estimate (measured: errors 2e-6 .. 2e-5 rad, actual/estimated <= 3.6).
    """
    case = heldout_case('stiff_double_pendulum')
    ref = _heldout('stiff_double_pendulum')
    cfg = {'default_1ms': PredictorConfig(step=0.001), 'default_5ms': PredictorConfig(),
           'p3q4_1ms': PredictorConfig(p=3, q=4, step=0.001),
           'adaptive': PredictorConfig(step=None)}[config]
    traj = Predictor(case.model, cfg).predict(case.q0, case.v0, case.duration)
    assert traj.success, traj.message
    actual, est, gap = _heldout_errors(case, traj, ref)
    judged = (actual > 1e-12) & (actual > 10 * gap)
    assert judged.sum() >= 10
    # the bounds of the calibration matrix (reference.calibration.BOUNDS) on 20 samples: the
    # 95th percentile and the maximum coincide, so the maximum gets the looser bound
    ratio = actual[judged] / est[judged]
    assert ratio.max() <= 10 and np.median(est[judged] / actual[judged]) <= 100, ratio
    assert actual.max() < 1e-4


def test_stiff_double_pendulum_without_sub_steps_fails_loudly():
    case = heldout_case('stiff_double_pendulum')
    traj = Predictor(case.model, PredictorConfig(step=0.001, max_sub_levels=0)).predict(
        case.q0, case.v0, case.duration)
    assert not traj.success
    assert 'Newton' in traj.message or 'accuracy not reached' in traj.message
    assert traj.t_end < case.duration


def test_light_wrist_link():
    """TIAGo's 4e-6 kg m^2 wrist under a smooth torque: spins up to 1.4e4 rad/s in 0.4 s.

    Fixed 5 ms steps (the default) follow it only by cutting steps into sub-steps (measured:
    80 of the 200 steps split, 3082 sub-steps, down to h/1024); the error stays within its
    estimate (measured: 0.065 rad at most, estimated 0.11) and below ``max_error``. Adaptive
    steps follow it too.
    """
    case = heldout_case('tiago_light_wrist')
    ref = _heldout('tiago_light_wrist')
    assert np.abs(ref['dop_v']).max() > 1e4
    fixed = Predictor(case.model).predict(case.q0, case.v0, case.duration,
                                          torque=case.torque_nv())
    assert fixed.success, fixed.message
    assert fixed.info['split_steps'] > 0 and fixed.info['steps'] > 10 * 200
    assert np.all(fixed.error_q <= 1.0)
    actual, est, gap = _heldout_errors(case, fixed, ref)
    judged = (actual > 1e-12) & (actual > 10 * gap)
    assert np.all(actual[judged] <= 3 * est[judged]), (actual, est)
    adaptive = Predictor(case.model, PredictorConfig(step=None)).predict(
        case.q0, case.v0, case.duration, torque=case.torque_nv())
    assert adaptive.success, adaptive.message
    actual, est, gap = _heldout_errors(case, adaptive, ref)
    judged = (actual > 1e-12) & (actual > 10 * gap)
    assert judged.any() and np.all(actual[judged] <= 3 * est[judged]), (actual, est)


@pytest.mark.parametrize('name', ['rr_free', 'ur5_free'])
def test_newton_tolerance_does_not_floor_fixed_steps(name):
    """p = 3, q = 4 at 1 ms with the default tolerances: errors far below 1e-8 (0.5 s).

    Newton stops at a fraction of the error control's scale and of the steps' own local
    error, so a step far more accurate than the tolerance is not left at Newton's floor (a
    fixed fraction of rtol alone left ~1e-8 on every fixed-step prediction). Measured: 3.5e-11
    (RR) and 1.1e-10 (ur5), each within 1 % of its estimate.
    """
    case = get_case(name)
    ref = load_reference_data(name)
    model, torque, command = model_from_case(case)
    traj = Predictor(model, PredictorConfig(p=3, q=4, step=1e-3)).predict(
        case.q0, case.v0, 0.5, torque=torque, command=command)
    assert traj.success, traj.message
    cal = _calibrated(model, traj, ref)
    assert cal.actual.max() < 1e-9, cal.actual.max()
    ok, why = cal.within_bounds()
    assert ok, why


def test_one_stiff_multi_derivative_step():
    """ur5 with k = 1e6 springs, p = 3, q = 4, g = 0, one 5 ms ``predict_step``.

    Without sub-steps Newton has no root within reach (reported, NaN state); with them the
    step is right to its estimate.
    """
    case = get_case('ur5_k1e6')
    model, torque, command = model_from_case(case)
    ref = case.run_aba(np.array([0.0, 0.005]))
    pure = Predictor(model, PredictorConfig(p=3, q=4, integrals=0, step=0.005,
                                            max_sub_levels=0))
    r = pure.predict_step(case.q0, case.v0, 0.005, torque=torque, command=command)
    assert not r.success and np.all(np.isnan(r.q)) and 'Newton' in r.message
    sub = Predictor(model, PredictorConfig(p=3, q=4, integrals=0, step=0.005))
    r = sub.predict_step(case.q0, case.v0, 0.005, torque=torque, command=command)
    assert r.success, r.message
    actual = np.abs(pin.difference(model.pin_model, ref.q[-1], r.q)).max()
    # measured 1.5e-10 against an estimate of 1.5e-10
    assert actual <= 3 * r.error_q and actual < 1e-8, (actual, r.error_q)


def test_sub_step_limit_reached_fails_loudly():
    """A step still above tolerance at the finest sub-step ends the prediction, unpublished."""
    case = heldout_case('stiff_double_pendulum')
    traj = Predictor(case.model, PredictorConfig(step=0.005, max_sub_levels=2)).predict(
        case.q0, case.v0, case.duration)
    assert not traj.success
    assert 'accuracy not reached' in traj.message or 'Newton' in traj.message, traj.message
    assert 'h/4' in traj.message
