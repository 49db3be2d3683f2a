# SPDX-License-Identifier: Apache-2.0
"""Predictor.predict_step: the one-step fast path equals predict() on the same step."""
import numpy as np
import pytest

from dynamic_predictor import Predictor, PredictorConfig, RobotModel
from dynamic_predictor.inputs import CommandSchedule, TorqueSchedule
from dynamic_predictor.predictor import Trajectory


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
def test_fast_step_equals_predict(robot):
    model, q0, v0, cmd = _setup(robot)
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=STEP)
    # two fresh predictors: the same factorisation-cache history, so the same arithmetic
    out = Predictor(model, cfg).predict_step(q0, v0, STEP, t0=1.0, command=cmd)
    assert isinstance(out, tuple)
    t1, q, v, a, tau, info = out
    tr = Predictor(model, cfg).predict(q0, v0, STEP, t0=1.0, command=cmd)
    t_ref, q_ref, v_ref = tr.final_state()
    assert t1 == t_ref
    # same algorithm and data; only the final conversions are summed in another order
    np.testing.assert_allclose(q, q_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-11 * max(1.0, np.abs(v_ref).max()))
    np.testing.assert_allclose(a, tr.a[-1], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tau, tr.tau[-1], rtol=1e-12, atol=1e-12)
    for key in ('newton_iterations', 'jacobian_evaluations', 'lu_decompositions'):
        assert info[key] == tr.info[key], key


def test_falls_back_to_predict_when_not_one_fixed_step():
    model, q0, v0, cmd = _setup('ur5')
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=STEP))
    assert isinstance(pred.predict_step(q0, v0, 2 * STEP, t0=1.0, command=cmd), Trajectory)
    jump = TorqueSchedule([1.0, 1.0 + 0.5 * STEP], np.zeros((2, model.nv)))
    assert isinstance(pred.predict_step(q0, v0, STEP, t0=1.0, torque=jump), Trajectory)
    g0 = Predictor(model, PredictorConfig(p=2, q=3, integrals=0, step=STEP))
    assert isinstance(g0.predict_step(q0, v0, STEP, t0=1.0, command=cmd), Trajectory)


def test_failed_fast_step_goes_through_predict():
    # a failed fast step is retried by predict() in sub-steps; here those fail too, and the
    # failure is reported as a failed Trajectory (never a state)
    model, q0, v0, _ = _setup('ur5')
    for name in model.joint_names:
        model.set_joint_spring(name, stiffness=1e300, damping=0.0, rest_position=0.0)
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=STEP))
    out = pred.predict_step(q0, v0, STEP)
    assert isinstance(out, Trajectory) and not out.success
    assert 'non-finite residual' in out.message
