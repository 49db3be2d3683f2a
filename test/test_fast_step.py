# SPDX-License-Identifier: Apache-2.0
"""predict_step's compiled one-step path (HopStepper.run_step, kernel/chart_map.cpp).

The C++ end-of-step sums and chart -> Pinocchio map against the Python ones they replace
(RobotModel.chart_to_pin, chart.base_chart_to_pin), the one-row inputs against
_StepInputs, the whole step against the path of before (``_reference_step``) and against
predict(), and the refusal of bad states.
"""
import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor import Predictor, PredictorConfig
from dynamic_predictor.compiled_stepper import STEP_LIMIT_MARGIN, _fresh_impl
from dynamic_predictor.inputs import CommandSchedule, FunctionCommand, TorqueSchedule
from dynamic_predictor.model import chart
from dynamic_predictor.model import kernel as kernel_module
from dynamic_predictor.predictor import Trajectory, _one_piece, _StepInputs
from dynamic_predictor.reference.contact_cases import SOLO12_STAND
from predictor_cases import sprung_actuated_model

STEP = 0.001
T0 = 1.0
ROBOTS = ['ur5', 'solo12', 'double_pendulum_continuous']
INPUTS = ['none', 'torque', 'command', 'both']
COUNTERS = ('newton_iterations', 'residual_evaluations', 'jacobian_evaluations',
            'lu_decompositions', 'failed_solves', 'steps')


_model = sprung_actuated_model


def _state(model, rng):
    """A start state; on solo12 a tilted, turning, moving base (every free-flyer term)."""
    q, v, _ = model.random_state(rng, scale_v=0.3)
    if model.floating_base:
        q[:3] = (0.1, -0.2, 0.3)
        quat = np.array([0.3, -0.2, 0.4, 0.8]) + 0.05 * rng.standard_normal(4)
        q[3:7] = quat / np.linalg.norm(quat)
        q[7:] = np.asarray(SOLO12_STAND) + 0.05 * rng.standard_normal(12)
        v[:6] = (0.3, -0.2, 0.1, 0.5, -0.4, 0.3)
    return q, v


def _inputs(model, kind, rng):
    """Inputs over [T0, T0 + STEP]: samples before T0 and one exactly at T0 + STEP (not
    inside the step: it is still one fast step, and the end torque is the new sample's)."""
    n = len(model.joint_names)
    times = [T0 - 0.3 * STEP, T0 + STEP]
    out = {}
    if kind in ('torque', 'both'):
        tau = rng.standard_normal((2, model.nv))
        if model.floating_base:
            tau[:, :6] = 0.0
        out['torque'] = TorqueSchedule(times, tau)
    if kind in ('command', 'both'):
        out['command'] = CommandSchedule(times, 0.2 * rng.standard_normal((2, n)),
                                         0.1 * rng.standard_normal((2, n)),
                                         rng.standard_normal((2, n)),
                                         40.0 + rng.random((2, n)), 0.5 + rng.random((2, n)))
    return out


def _reference_step(pred, q0, v0, dt, t0, torque=None, command=None):
    """predict_step as it was before run_step: ``HopStepper.run`` and the conversions in
    Python (_StepInputs.constant_rows, the end-of-step sums, RobotModel.chart_to_pin,
    _StepInputs.applied_torque)."""
    m, cfg, n = pred.model, pred.config, pred.model.nv
    inputs = _StepInputs(m, torque, command)
    stepper = pred._compiled_stepper(inputs)
    rtol, tol = pred._newton_tolerances()
    B, stiff, damp = inputs.constant_rows((t0 + 0.5 * dt,))
    out = stepper._impl.run(
        _fresh_impl(pred.kernel), q0, stiff[0], damp[0], B, float(t0), float(t0 + dt),
        float(dt), float(dt), np.zeros((1, n)), v0[None, :], np.zeros(stepper.method.q * n),
        np.concatenate([np.zeros(n), v0]), rtol, np.full(2 * n, float(cfg.atol)), tol,
        cfg.newton == 'full', None, 1 + STEP_LIMIT_MARGIN)
    assert out['status'] == 'finished' and out['steps'] == 1
    coeffs = out['coeffs'][0]
    k = np.arange(coeffs.shape[0], dtype=float)
    yv = coeffs.sum(axis=0)
    dyv = (k @ coeffs) / dt
    q, v, a = m.chart_to_pin(q0, yv[:n], yv[n:], dyv[n:])
    t1 = float(t0 + dt)
    return t1, q, v, a, inputs.applied_torque(t1, q, v), {key: out[key] for key in COUNTERS}


def _rel(x, ref):
    return np.max(np.abs(np.asarray(x) - ref)) / max(1.0, np.abs(ref).max())


# ---------------------------------------------------------------------- the C++ chart map
def test_base_chart_map_matches_python():
    rng = np.random.default_rng(11)
    branches = set()
    worst = 0.0
    for i in range(3000):
        q0 = np.r_[rng.normal(size=3), rng.normal(size=4)]
        q0[3:] /= np.linalg.norm(q0[3:])
        # small chart angles (a step) and large ones (up to 3 pi: every quaternion branch)
        x = rng.normal(size=6) * (0.01, 0.3, 3.0)[i % 3]
        x[3:] = np.clip(x[3:], -3 * np.pi, 3 * np.pi)
        xd, xdd = 2.0 * rng.normal(size=6), 5.0 * rng.normal(size=6)
        got = kernel_module._kernel.base_chart_to_pin(q0, x, xd, xdd)
        ref = chart.base_chart_to_pin(q0, x, xd, xdd)
        worst = max(worst, *(_rel(g, r) for g, r in zip(got, ref)))
        R = chart.se3_from_freeflyer(q0)[0] @ chart.euler_xyz(x[3:6])
        branches.add('trace' if np.trace(R) > 0 else int(np.argmax(np.diag(R))))
    assert branches == {'trace', 0, 1, 2}
    # the same formulas in the same order; only the 3x3 products differ (numpy's BLAS vs
    # sums in index order): measured 4e-16, a few ulps
    assert worst < 1e-15


@pytest.mark.parametrize('robot', ROBOTS)
def test_chart_map_matches_model(robot):
    model = _model(robot)
    pred = Predictor(model, PredictorConfig(step=STEP))
    impl = pred._compiled_stepper(None)._impl
    rng = np.random.default_rng(12)
    for i in range(200):
        q0, _ = _state(model, rng)
        x = rng.normal(size=model.nv) * (0.01 if i % 2 else 2.0)
        xd, xdd = rng.normal(size=model.nv), 10.0 * rng.normal(size=model.nv)
        got = impl.chart_to_pin(q0, x, xd, xdd)
        ref = model.chart_to_pin(q0, x, xd, xdd)
        for g, r in zip(got, ref):
            # joints: the same operations (bitwise on these models); the base: as above
            assert _rel(g, r) < 1e-15
        if not model.floating_base:
            for g, r in zip(got, ref):
                np.testing.assert_array_equal(g, r)


def test_run_step_needs_a_chart_layout():
    model = _model('ur5')
    pred = Predictor(model, PredictorConfig(step=STEP))
    stepper = pred._compiled_stepper(None)
    bare = type(stepper)(stepper.method, model.nv)
    n = model.nv
    with pytest.raises(ValueError, match='chart layout'):
        bare._impl.run_step(_fresh_impl(pred.kernel), np.zeros(model.nq), np.zeros(n),
                            model.kp, model.kd, model.stiffness, model.damping,
                            model.rest_position, None, None, 0.0, STEP, STEP, 1e-8,
                            np.full(2 * n, 1e-10), 1e-3, False, 3)


# ---------------------------------------------------------------------- one-row inputs
def _schedule_args(torque, command, i_mid, i_end):
    """run_step's torque and command arguments for the samples i_mid and i_end."""
    cmd = None if command is None else (command.q_des, command.v_des, command.tau_ff,
                                        command.kp, command.kd, i_mid, i_end)
    trq = None if torque is None else (torque.values, i_mid, i_end)
    return cmd, trq


@pytest.mark.parametrize('robot', ROBOTS)
def test_step_inputs_equal_step_inputs_of_python(robot):
    model = _model(robot)
    pred = Predictor(model, PredictorConfig(step=STEP))
    impl = pred._compiled_stepper(None)._impl
    rng = np.random.default_rng(13)
    for kind in INPUTS:
        kw = _inputs(model, kind, rng)
        torque, command = kw.get('torque'), kw.get('command')
        inputs = _StepInputs(model, torque, command)
        for i, t in ((0, T0 + 0.5 * STEP), (1, T0 + STEP)):   # the two samples
            cmd, trq = _schedule_args(torque, command, i, i)
            rows = impl.input_rows(model.kp, model.kd, model.stiffness, model.damping,
                                   model.rest_position, cmd, trq)
            # the same element-wise operations in the same order: bitwise
            for got, ref in zip(rows, inputs.constant_rows((t,))):
                np.testing.assert_array_equal(got, ref[0])
            q, v = _state(model, rng)
            np.testing.assert_array_equal(impl.end_torque(q, v, model.kp, model.kd, cmd, trq),
                                          inputs.applied_torque(t, q, v))
    with pytest.raises(ValueError, match='out of range'):
        impl.end_torque(q, v, model.kp, model.kd, *_schedule_args(None, command, 0, 2))


def test_one_piece_refuses_what_predict_step_did():
    model = _model('ur5')
    n = len(model.joint_names)
    inside = TorqueSchedule([T0, T0 + 0.5 * STEP], np.zeros((2, model.nv)))
    assert _one_piece(T0, STEP, inside, None) is None
    assert _one_piece(T0, STEP, lambda t: np.zeros(model.nv), None) is None
    assert _one_piece(T0, STEP, None, FunctionCommand(kp=1.0, n=n)) is None
    edges = TorqueSchedule([T0, T0 + STEP], np.zeros((2, model.nv)))
    assert _one_piece(T0, STEP, edges, None) == [0, -1]
    assert _one_piece(T0, STEP, None, None) == [-1, -1]


# ---------------------------------------------------------------------- the whole step
@pytest.mark.parametrize('kind', INPUTS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_fast_step_equals_the_path_of_before(robot, kind):
    model = _model(robot)
    rng = np.random.default_rng(14)
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=STEP)
    # two predictors fed the same steps: the same factorisation-cache history
    pred, ref = Predictor(model, cfg), Predictor(model, cfg)
    for _ in range(5):
        q0, v0 = _state(model, rng)
        kw = _inputs(model, kind, rng)
        out = pred.predict_step(q0, v0, STEP, t0=T0, **kw)
        assert isinstance(out, tuple)
        t1, q, v, a, tau, info = out
        t_r, q_r, v_r, a_r, tau_r, info_r = _reference_step(ref, q0, v0, STEP, T0, **kw)
        assert t1 == t_r
        assert {key: info[key] for key in COUNTERS} == info_r
        # the same step (same C++ run, same inputs bitwise); q and v: the same sums, joint
        # maps bitwise, the base map's 3x3 products to a few ulps (measured 5e-17); a: the
        # k-weighted sum in index order instead of numpy's BLAS, with cancellation (measured
        # 2.4e-15 relative to max(1, |a|))
        assert _rel(q, q_r) < 1e-15
        assert _rel(v, v_r) < 1e-15
        assert _rel(a, a_r) < 2e-14
        assert _rel(tau, tau_r) < 1e-15
        if robot == 'ur5':   # revolute joints only: nothing but the same sums, bitwise
            np.testing.assert_array_equal(q, q_r)
            np.testing.assert_array_equal(v, v_r)
            np.testing.assert_array_equal(tau, tau_r)


@pytest.mark.parametrize('kind', INPUTS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_fast_step_equals_predict(robot, kind):
    model = _model(robot)
    rng = np.random.default_rng(15)
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=STEP)
    for _ in range(3):
        q0, v0 = _state(model, rng)
        kw = _inputs(model, kind, rng)
        out = Predictor(model, cfg).predict_step(q0, v0, STEP, t0=T0, **kw)
        assert isinstance(out, tuple)
        t1, q, v, a, tau, info = out
        tr = Predictor(model, cfg).predict(q0, v0, STEP, t0=T0, **kw)
        assert tr.success and t1 == tr.t_end
        (q_r,), (v_r,), (a_r,) = tr.at([T0 + STEP], acceleration=True)
        # predict() reaches the same step through HOPSolver (its own start data and Newton
        # iterates, to Newton's tolerance) and the dense output Trajectory.at: measured up
        # to 5e-14 in q, 2e-12 in v and 8e-12 in a (relative to max(1, |x|)), as before
        # run_step (the old path differs from predict() by the same)
        assert np.abs(pin.difference(model.pin_model, q, q_r)).max() < 1e-12
        assert _rel(v, v_r) < 2e-11
        assert _rel(a, a_r) < 1e-10
        assert _rel(tau, tr.applied_torque(T0 + STEP, q_r, v_r)) < 2e-11
        for key in ('newton_iterations', 'jacobian_evaluations', 'lu_decompositions'):
            assert info[key] == tr.info[key], key


# ---------------------------------------------------------------------- refusals, fallbacks
@pytest.mark.parametrize('robot', ['ur5', 'solo12'])
def test_bad_states_refused_as_before(robot):
    model = _model(robot)
    pred = Predictor(model, PredictorConfig(step=STEP))
    q0, v0 = _state(model, np.random.default_rng(16))
    bad = [(q0[:-1], v0), (q0, np.r_[v0, 0.0]), (np.r_[q0[:3], np.nan, q0[4:]], v0),
           (q0, np.r_[np.inf, v0[1:]]), (np.r_[q0[:-1], -np.inf], v0)]
    if model.floating_base:
        for norm in (0.9, 1.0 + 1.2e-6, 1.0 - 1.2e-6, 0.0):
            q = q0.copy()
            q[3:7] *= norm
            bad.append((q, v0))
    for q, v in bad:
        with pytest.raises(ValueError) as expected:
            pred._check_state(q, v)
        with pytest.raises(ValueError) as got:
            pred.predict_step(q, v, STEP, t0=T0)
        assert str(got.value) == str(expected.value)
        # a bad state is reported before a bad dt, as before
        with pytest.raises(ValueError) as got:
            pred.predict_step(q, v, -STEP, t0=T0)
        assert str(got.value) == str(expected.value)
    with pytest.raises(ValueError, match='dt must be positive'):
        pred.predict_step(q0, v0, -STEP, t0=T0)
    if model.floating_base:
        # outside the compiled step's cheap band, inside _check_state's 1e-6: accepted
        for norm in (1.0 + 0.97e-6, 1.0 - 0.97e-6):
            q = q0.copy()
            q[3:7] *= norm
            out = pred.predict_step(q, v0, STEP, t0=T0)
            assert isinstance(out, tuple)
            ref = _reference_step(Predictor(model, pred.config), q, v0, STEP, T0)
            assert _rel(out[1], ref[1]) < 1e-15


def test_inputs_the_fast_path_cannot_run_go_through_predict():
    model = _model('ur5')
    q0, v0 = _state(model, np.random.default_rng(17))
    n = len(model.joint_names)
    cfg = PredictorConfig(step=STEP)
    smooth = FunctionCommand(q_des=lambda t: np.full(n, 0.1), kp=50.0, kd=1.0)
    for kw in (dict(command=smooth), dict(torque=lambda t: np.full(model.nv, 0.5))):
        out = Predictor(model, cfg).predict_step(q0, v0, STEP, t0=T0, **kw)
        assert isinstance(out, Trajectory)
        ref = Predictor(model, cfg).predict(q0, v0, STEP, t0=T0, **kw)
        np.testing.assert_array_equal(out.q, ref.q)
    fewer = CommandSchedule.hold(*(np.zeros(n - 1),) * 5, t0=T0)
    with pytest.raises(ValueError, match=f'command has {n - 1} joints'):
        Predictor(model, cfg).predict_step(q0, v0, STEP, t0=T0, command=fewer)
    python = PredictorConfig(step=STEP, engine='python')
    assert isinstance(Predictor(model, python).predict_step(q0, v0, STEP, t0=T0), Trajectory)
    pred = Predictor(model, PredictorConfig(step=STEP, engine='compiled'))
    assert isinstance(pred.predict_step(q0, v0, STEP, t0=T0), tuple)
    pred.config.jacobian = 'frozen'     # the compiled stepper exists but cannot run this
    with pytest.raises(ValueError, match="engine='compiled' cannot run"):
        pred.predict_step(q0, v0, STEP, t0=T0)
