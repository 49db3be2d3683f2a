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


def test_recompute_rate_keeps_the_factorisation_of_commanded_one_steps():
    """PredictorConfig.recompute_rate: SciPy's 1e-3 re-factors every commanded one step.

    From a zero guess each one-step prediction needs ~5 simplified-Newton iterations at a
    rate above 1e-3 whatever the matrix, so the rule drops the factorisation every time;
    with 1e-2 it is kept, the iterations stay the same and the results agree to Newton's
    tolerance (measured 0 rad; bound from rtol 1e-8 on states of order 1).
    """
    from dynamic_predictor.inputs import CommandSchedule
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.predictor import Predictor, PredictorConfig
    with pytest.raises(ValueError, match='recompute_rate'):
        PredictorConfig(recompute_rate=0.0)
    model = RobotModel.from_config('solo12')
    import pinocchio as pin
    q0 = pin.neutral(model.pin_model)
    q0[2], q0[7:] = 0.5, 0.1           # the node benchmark's state and command
    v0 = np.zeros(model.nv)
    n = len(model.joint_names)
    work, out = {}, {}
    for rate in (1e-3, 1e-2):
        pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=0.005,
                                                recompute_rate=rate))
        jac, its = 0, 0
        for k in range(20):
            t0 = 1.0 + 0.002 * k
            cmd = CommandSchedule.hold(q0[7:] + 0.02, np.zeros(n), np.zeros(n),
                                       np.full(n, 50.0), np.full(n, 1.0), t0=t0)
            res = pred.predict_step(q0, v0, 0.005, t0=t0, command=cmd)
            assert isinstance(res, tuple)
            jac += res[5]['jacobian_evaluations']
            its += res[5]['newton_iterations']
        work[rate], out[rate] = (jac, its), res[1]
    assert work[1e-3][0] >= 19 and work[1e-2][0] <= 1, work     # measured 20 and 1
    assert work[1e-2][1] <= work[1e-3][1], work
    np.testing.assert_allclose(out[1e-2], out[1e-3], rtol=0, atol=1e-8)
