# SPDX-License-Identifier: Apache-2.0
"""Predictor.predict_step: one result type, the same numbers as predict(), chains of steps."""
import numpy as np
import pytest

from dynamic_predictor import Predictor, PredictorConfig, RobotModel
from dynamic_predictor.inputs import CommandSchedule, TorqueSchedule
from dynamic_predictor.predictor import StepResult


STEP = 0.001


def _setup(robot):
    model = RobotModel.from_config(robot)
    for name in model.joint_names:
        model.set_actuator(name, kp=50.0, kd=1.0)
    q0, v0, _ = model.random_state(np.random.default_rng(2), scale_v=0.3)
    n = len(model.joint_names)
    cmd = CommandSchedule.hold(np.full(n, 0.2), np.zeros(n), np.full(n, 0.1),
                               np.full(n, 50.0), np.full(n, 1.0), t0=1.0)
    return model, q0, v0, cmd


@pytest.mark.parametrize('robot', ['ur5', 'solo12'])
def test_step_equals_the_end_of_predict(robot):
    model, q0, v0, cmd = _setup(robot)
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=STEP)
    # two fresh predictors: the same factorisation-cache history, so the same arithmetic
    out = Predictor(model, cfg).predict_step(q0, v0, STEP, t0=1.0, command=cmd)
    assert isinstance(out, StepResult) and out.success
    tr = Predictor(model, cfg).predict(q0, v0, STEP, t0=1.0, command=cmd)
    assert out.t == tr.t[-1]
    for a, b in ((out.q, tr.q[-1]), (out.v, tr.v[-1]), (out.a, tr.a[-1]), (out.tau, tr.tau[-1])):
        np.testing.assert_array_equal(a, b)
    assert (out.error_q, out.error_v) == (tr.error_q[-1], tr.error_v[-1])
    assert 0.0 < out.error_q < 1e-6 and out.error_vector.shape == (2 * model.nv,)
    for key in ('newton_iterations', 'jacobian_evaluations', 'lu_decompositions'):
        assert out.info[key] == tr.info[key], key


def test_input_breaks_inside_the_step_and_longer_steps():
    model, q0, v0, cmd = _setup('ur5')
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=STEP))
    jump = TorqueSchedule([1.0, 1.0 + 0.5 * STEP], np.zeros((2, model.nv)))
    r = pred.predict_step(q0, v0, STEP, t0=1.0, torque=jump)
    assert r.success and r.info['restarts'] == 1 and r.info['steps'] == 2
    long = pred.predict_step(q0, v0, 3 * STEP, t0=1.0, command=cmd)
    tr = pred.predict(q0, v0, 3 * STEP, t0=1.0, command=cmd)
    # one output step of 3 ms (sub-stepped as the error test needs) against three of 1 ms:
    # both meet rtol 1e-8 per step, their difference is within their error estimates
    assert long.success and np.abs(long.q - tr.q[-1]).max() < 10 * (long.error_q + tr.error_q[-1])


def test_failed_step_is_reported_with_nan_state():
    model, q0, v0, _ = _setup('ur5')
    for name in model.joint_names:
        model.set_joint_spring(name, stiffness=1e300, damping=0.0, rest_position=0.0)
    out = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=STEP)).predict_step(
        q0, v0, STEP)
    assert isinstance(out, StepResult) and not out.success
    assert 'non-finite' in out.message
    assert np.all(np.isnan(out.q)) and np.all(np.isnan(out.v)) and np.isnan(out.error_q)


@pytest.mark.parametrize('robot', ['ur5', 'solo12'])
def test_a_chain_of_steps_carries_the_global_error(robot):
    """predict_step(error0=previous.error_vector) continues the estimate of one prediction."""
    model, q0, v0, cmd = _setup(robot)
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=5e-3)
    pred = Predictor(model, cfg)
    tr = pred.predict(q0, v0, 0.05, t0=1.0, command=cmd)
    q, v, e, t = q0, v0, None, 1.0
    for _ in range(10):
        r = pred.predict_step(q, v, 5e-3, t0=t, command=cmd, error0=e)
        assert r.success
        q, v, e, t = r.q, r.v, r.error_vector, r.t
    # the chain restarts Newton at every step (another iterate than the one solve's): both
    # are judged against a solve converged far below their errors (rtol 1e-13)
    ref = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=5e-3, rtol=1e-13,
                                           atol=1e-15)).predict(q0, v0, 0.05, t0=1.0,
                                                                command=cmd)
    import pinocchio as pin
    for q_end, est in ((q, r.error_q), (tr.q[-1], tr.error_q[-1])):
        actual = np.abs(pin.difference(model.pin_model, ref.q[-1], q_end)).max()
        assert ref.error_q[-1] < 0.05 * actual and 0.3 < actual / est < 3, (actual, est)
    with pytest.raises(ValueError, match='error0'):
        pred.predict_step(q0, v0, 5e-3, error0=np.zeros(3))


def test_factorisations_are_kept_across_one_step_predictions():
    """A control loop predicts similar states every cycle (here: held at its set point):
    the engine keeps its partial series and factorisations across calls, and refreshes them
    only when Newton slows or the configuration has moved."""
    model = RobotModel.from_config('solo12')
    import pinocchio as pin
    q0 = pin.neutral(model.pin_model)
    q0[2], q0[7:] = 0.5, 0.1
    v0 = np.zeros(model.nv)
    n = len(model.joint_names)
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=0.005))
    jac = 0
    for k in range(20):
        t0 = 1.0 + 0.002 * k
        cmd = CommandSchedule.hold(q0[7:], np.zeros(n), np.zeros(n),
                                   np.full(n, 50.0), np.full(n, 1.0), t0=t0)
        res = pred.predict_step(q0, v0, 0.005, t0=t0, command=cmd)
        assert res.success
        jac += res.info['jacobian_evaluations']
    assert jac <= 2, jac    # measured 1: the first call's
