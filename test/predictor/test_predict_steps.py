# SPDX-License-Identifier: Apache-2.0
"""Predictor.predict_steps: a batch of one-step predictions equals predict_step row by row."""
import numpy as np
import pinocchio as pin
import pytest

from dynamic_predictor import Predictor, PredictorConfig
from dynamic_predictor.inputs import CommandSchedule, TorqueSchedule
from dynamic_predictor.model import chart
from dynamic_predictor.predictor import StepBatch
from predictor_cases import sprung_actuated_model

STEP = 0.001
N_ROWS = 40


_model = sprung_actuated_model


def _rows(model, rng):
    """Start states along a smooth path (as a replay's samples are), plus small noise."""
    q_base, v_base, _ = model.random_state(rng, scale_v=0.3)
    Q, V = [], []
    for i in range(N_ROWS):
        dq = 0.02 * np.sin(0.3 * i + np.arange(model.nv)) + 1e-4 * rng.standard_normal(model.nv)
        Q.append(pin.integrate(model.pin_model, q_base, dq))
        V.append(v_base + 0.1 * np.cos(0.2 * i + np.arange(model.nv)))
    return np.array(Q), np.array(V), 1.0 + STEP * np.arange(N_ROWS)


def _commands(model, rng, every):
    n = len(model.joint_names)
    ts = 1.0 + every * STEP * np.arange(N_ROWS // every + 2)
    m = ts.size
    return CommandSchedule(ts, 0.2 * rng.standard_normal((m, n)),
                           0.1 * rng.standard_normal((m, n)), rng.standard_normal((m, n)),
                           np.full((m, n), 50.0) + rng.random((m, n)), np.full((m, n), 1.0))


def _assert_rows_equal(pred, batch, Q, V, T, dt=STEP, **inputs):
    m = pred.model
    dt = np.broadcast_to(dt, T.shape)
    for i in range(len(T)):
        out = pred.predict_step(Q[i], V[i], dt[i], t0=T[i], **inputs)
        assert out.success
        # the same engine, start data, guess and Newton plan, and (two fresh predictors fed
        # the same rows in the same order) the same factorisation-cache history; the inputs
        # are re-expanded from another piece start (the batch's pieces span all rows):
        # measured equal to the last bits, bounds a factor ~10 above
        scale = lambda x: max(1.0, np.abs(x).max())  # noqa: E731
        np.testing.assert_allclose(pin.difference(m.pin_model, out.q, batch.q[i]), 0,
                                   atol=1e-14)
        np.testing.assert_allclose(batch.v[i], out.v, rtol=0, atol=1e-14 * scale(out.v))
        np.testing.assert_allclose(batch.a[i], out.a, rtol=0, atol=1e-13 * scale(out.a))
        np.testing.assert_allclose(batch.tau[i], out.tau, rtol=0, atol=1e-14 * scale(out.tau))
        assert batch.error_q[i] == pytest.approx(out.error_q, rel=1e-6, abs=1e-20)
        assert batch.t[i] == pytest.approx(T[i] + dt[i], abs=1e-15)


@pytest.mark.parametrize('robot', ['ur5', 'solo12', 'double_pendulum_continuous'])
def test_batch_equals_rows(robot):
    rng = np.random.default_rng(5)
    model = _model(robot)
    Q, V, T = _rows(model, rng)
    cmd = _commands(model, rng, every=2)
    T = T.copy()
    T[7] += 0.5 * STEP           # a command sample inside this row's step: two steps
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=STEP)
    batch = Predictor(model, cfg).predict_steps(Q, V, STEP, T, command=cmd)
    assert isinstance(batch, StepBatch) and len(batch) == N_ROWS
    assert batch.success.all(), batch.message
    assert np.all(batch.info['steps'] >= 1) and batch.info['steps'][7] >= 2
    assert batch.info['restarts'][7] == 1 and batch.info['restarts'].sum() == 1
    assert np.all(batch.info['newton_iterations'] >= 1)
    assert np.all(batch.info['solve_time'] > 0)
    _assert_rows_equal(Predictor(model, cfg), batch, Q, V, T, command=cmd)


def test_batch_with_a_step_per_row():
    # recorded samples are not evenly spaced: each row has its own step (<= config.step)
    rng = np.random.default_rng(11)
    model = _model('solo12')
    Q, V, T = _rows(model, rng)
    dt = STEP * (1.0 - 0.2 * rng.random(N_ROWS))
    cmd = _commands(model, rng, every=3)
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=STEP)
    batch = Predictor(model, cfg).predict_steps(Q, V, dt, T, command=cmd)
    assert batch.success.all()
    np.testing.assert_array_equal(batch.t, T + dt)
    _assert_rows_equal(Predictor(model, cfg), batch, Q, V, T, dt=dt, command=cmd)


def test_batch_with_torque_schedule_and_no_command():
    rng = np.random.default_rng(6)
    model = _model('ur5')
    Q, V, T = _rows(model, rng)
    ts = 1.0 + 3 * STEP * np.arange(N_ROWS)
    torque = TorqueSchedule(ts, rng.standard_normal((ts.size, model.nv)))
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=STEP)
    batch = Predictor(model, cfg).predict_steps(Q, V, STEP, T, torque=torque)
    assert batch.success.all()
    _assert_rows_equal(Predictor(model, cfg), batch, Q, V, T, torque=torque)


def test_multi_derivative_rows():
    # g < p: start derivatives by the inverse procedure at every row, in the same batch call
    rng = np.random.default_rng(7)
    model = _model('ur5')
    Q, V, T = _rows(model, rng)
    cmd = _commands(model, rng, every=4)
    cfg = PredictorConfig(p=2, q=3, integrals=0, step=STEP)
    batch = Predictor(model, cfg).predict_steps(Q[:5], V[:5], STEP, T[:5], command=cmd)
    assert batch.success.all()
    _assert_rows_equal(Predictor(model, cfg), batch, Q[:5], V[:5], T[:5], command=cmd)


def test_a_failing_row_is_reported_and_the_others_are_not_affected():
    rng = np.random.default_rng(8)
    model = _model('ur5')
    Q, V, T = _rows(model, rng)
    V = V.copy()
    V[3] = 1e200                  # non-finite residual in every attempt
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=STEP))
    batch = pred.predict_steps(Q, V, STEP, T)
    assert not batch.success[3] and batch.message[3]
    assert np.all(np.isnan(batch.q[3])) and np.all(np.isnan(batch.tau[3]))
    assert batch.info['failed_solves'][3] > 0
    ok = np.arange(N_ROWS) != 3
    assert batch.success[ok].all() and np.all(np.isfinite(batch.q[ok]))


def test_invalid_batches_are_refused():
    rng = np.random.default_rng(9)
    model = _model('solo12')
    Q, V, T = _rows(model, rng)
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=STEP))
    with pytest.raises(ValueError, match='must be'):
        pred.predict_steps(Q[:3], V[:2], STEP, T[:3])
    bad = V.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        pred.predict_steps(Q, bad, STEP, T)
    badq = Q.copy()
    badq[4, 3:7] *= 2.0
    with pytest.raises(ValueError, match='row 4'):
        pred.predict_steps(badq, V, STEP, T)
    with pytest.raises(ValueError, match='positive'):
        pred.predict_steps(Q, V, 0.0, T)


def test_chart_batch_equals_single_rows():
    # every branch of the quaternion extraction (trace > 0 and each largest diagonal)
    rng = np.random.default_rng(10)
    rows = []
    for axis in (None, 0, 1, 2):
        for _ in range(25):
            q0 = np.concatenate([rng.standard_normal(3), pin.Quaternion(
                pin.exp3(rng.standard_normal(3) * (0.3 if axis is None else 0.05)
                         + (np.pi * 0.97 * np.eye(3)[axis] if axis is not None else 0.0))
            ).coeffs()])
            rows.append((q0, 0.3 * rng.standard_normal(6), rng.standard_normal(6),
                         rng.standard_normal(6)))
    Q0, X, XD, XDD = (np.array(c) for c in zip(*rows))
    q, v, a = chart.base_chart_to_pin_batch(Q0, X, XD, XDD)
    for i in range(len(rows)):
        q1, v1, a1 = chart.base_chart_to_pin(Q0[i], X[i], XD[i], XDD[i])
        np.testing.assert_allclose(q[i], q1, rtol=0, atol=2e-15)   # same formulas and signs
        np.testing.assert_allclose(v[i], v1, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a[i], a1, rtol=0, atol=1e-14)
