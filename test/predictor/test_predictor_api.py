# SPDX-License-Identifier: Apache-2.0
"""Predictor API: feed-forward checked in an independent simulation, failures, bad input."""

import numpy as np
import pytest

from dynamic_predictor.inputs import CommandSchedule, TorqueSchedule
from dynamic_predictor.predictor import Predictor, PredictorConfig
from dynamic_predictor.reference import get_case, simulate_aba
from predictor_cases import model_from_case


@pytest.mark.parametrize('name', ['rr_free', 'ur5_k1e4', 'solo12_free'])
def test_feedforward_reaches_target_in_independent_simulation(name):
    case = get_case(name)
    model, torque, _ = model_from_case(case)
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=5e-4))
    act = np.array([j.idx_v for j in model.joints])
    theta0 = np.array([case.q0[j.idx_q] for j in model.joints])
    dt = 5e-3
    q_target = theta0 + 0.002
    v_target = case.v0[act] + 0.05
    ff = pred.feedforward(case.q0, case.v0, q_target, v_target, dt, torque=torque)
    assert ff.success, ff.message
    # The predictor's own end state matches the target to Newton's tolerance.
    assert np.abs(ff.mismatch_q).max() < 1e-10 and np.abs(ff.mismatch_v).max() < 1e-8

    def total(t):
        out = ff(t)
        return out + case.torque(t) if case.torque is not None else out

    sim = simulate_aba(case.pinocchio_model(), case.q0, case.v0, [0.0, dt], torque=total,
                       springs=case.springs)
    q_end = np.array([sim.q[-1][j.idx_q] for j in model.joints])
    # DOP853 at 1e-12 applying the computed torque arrives at the target to the predictor's
    # accuracy at h = 0.5 ms for this fast manoeuvre (torques of 1e2..1e3 N m): measured
    # 1e-14..2e-9 rad and 3e-11..1e-6 rad/s (stiff k = 1e4 ur5 the largest).
    assert np.abs(q_end - q_target).max() < 2e-8
    assert np.abs(sim.v[-1][act] - v_target).max() < 1e-5


def test_failed_solve_is_reported_and_truncated():
    # Multi-derivative p = 3, q = 4 at h = 5 ms on k = 1e6 springs: Newton diverges (the
    # multi-integral variant exists for exactly this; patent Sec. 2.2); without sub-steps
    # (max_sub_levels=0) the failure ends the prediction.
    case = get_case('rr_k1e6')
    model, torque, _ = model_from_case(case)
    traj = Predictor(model, PredictorConfig(p=3, q=4, integrals=0, step=5e-3,
                                            max_sub_levels=0)).predict(
        case.q0, case.v0, 0.5, torque=torque)
    assert not traj.success
    assert 'Newton' in traj.message
    assert traj.t[-1] < 0.5
    assert np.all(np.isfinite(traj.q)) and np.all(np.isfinite(traj.v))
    with pytest.raises(ValueError, match='outside the predicted span'):
        traj.at([0.5])


def test_invalid_inputs_raise_clear_errors():
    case = get_case('ur5_free')
    model, _, _ = model_from_case(case)
    pred = Predictor(model)
    with pytest.raises(ValueError, match='NaN'):
        pred.predict(np.full(6, np.nan), case.v0, 0.1)
    with pytest.raises(ValueError, match='entries'):
        pred.predict(case.q0[:5], case.v0, 0.1)
    with pytest.raises(ValueError, match='horizon'):
        pred.predict(case.q0, case.v0, -1.0)
    with pytest.raises(ValueError, match='joints'):
        pred.predict(case.q0, case.v0, 0.1, command=CommandSchedule.hold(
            np.zeros(3), np.zeros(3), np.zeros(3), np.ones(3), np.ones(3)))
    with pytest.raises(ValueError):
        PredictorConfig(p=2, q=3, integrals=3)
    solo = get_case('solo12_free')
    model, _, _ = model_from_case(solo)
    q0 = solo.q0.copy()
    q0[3:7] *= 2.0
    with pytest.raises(ValueError, match='quaternion'):
        Predictor(model).predict(q0, solo.v0, 0.1)


def test_zero_order_hold_inputs_split_the_steps():
    """A schedule's sample times are never straddled: the prediction equals step-by-step."""
    case = get_case('ur5_pd')
    model, _, _ = model_from_case(case)
    times = np.arange(0.0, 0.02, 1e-3)
    rng = np.random.default_rng(0)
    q_des = case.q0 + 0.01 * rng.standard_normal((times.size, 6))
    cmd = CommandSchedule(times, q_des, np.zeros((times.size, 6)), np.zeros((times.size, 6)),
                          np.full((times.size, 6), 200.0), np.full((times.size, 6), 10.0))
    pred = Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=5e-3))
    traj = pred.predict(case.q0, case.v0, 0.02, command=cmd)
    assert traj.success, traj.message
    # outputs on the 5 ms grid; every sample time inside the horizon restarted a step
    np.testing.assert_allclose(traj.t, np.arange(5) * 5e-3, atol=1e-15)
    assert traj.info['restarts'] == times.size - 1
    # Independent: DOP853 integrating sample interval by sample interval with held inputs.
    q, v = case.q0.copy(), case.v0.copy()
    for i, t in enumerate(times):
        t_next = times[i + 1] if i + 1 < times.size else 0.02
        sim = simulate_aba(model.pin_model, q, v, [t, t_next], actuator=dict(
            kp=200.0, kd=10.0, q_des=q_des[i], v_des=np.zeros(6), tau_ff=np.zeros(6)))
        q, v = sim.q[-1], sim.v[-1]
    # order-5 steps of <= 1 ms on a PD-driven arm: measured ~1e-12.
    assert np.abs(traj.q[-1] - q).max() < 1e-9


def test_torque_schedule_breakpoints():
    tau = TorqueSchedule([0.0, 0.1, 0.2], np.zeros((3, 2)))
    assert list(tau.breakpoints(0.0, 0.2)) == [0.1]
    assert list(tau.breakpoints(0.05, 1.0)) == [0.1, 0.2]
    assert TorqueSchedule.constant(np.zeros(2)).breakpoints(0.0, 1.0).size == 0


@pytest.mark.parametrize('name', ['ur5_k1e4', 'solo12_free'])
def test_full_and_simplified_newton_give_the_same_trajectory(name):
    """Newton's matrix only changes the iteration, not the solution (to Newton's tolerance)."""
    case = get_case(name)
    model, torque, _ = model_from_case(case)
    runs = [Predictor(model, PredictorConfig(p=2, q=3, integrals=2, step=2e-3, rtol=1e-8,
                                             atol=1e-10, newton=newton)).predict(
        case.q0, case.v0, 0.1, torque=torque)
            for newton in ('simplified', 'full')]
    assert all(r.success for r in runs), [r.message for r in runs]
    # both converge to a small fraction of the error control's scale (rtol 1e-8, atol 1e-10
    # on states of size ~1) at every step; each run's own error estimate is below 1e-9
    assert max(r.error_q.max() for r in runs) < 1e-9
    assert np.abs(runs[0].q - runs[1].q).max() < 1e-9


def test_one_model_serves_threads_unchanged():
    """Predictions read the model and never write it: one model, four threads, no copies.

    Each thread predicts with its own command gains and set points (held schedules) and
    its own feed-forward; the results equal the same predictions run one after another, and
    the model's gains, springs and inertial data are what they were.
    """
    from concurrent.futures import ThreadPoolExecutor

    from dynamic_predictor import RobotModel

    model = RobotModel.from_config('ur5')
    model.set_joint_spring('elbow_joint', stiffness=1e4, damping=2.0, rest_position=0.1)
    before = {k: np.copy(getattr(model, k)) for k in
              ('kp', 'kd', 'stiffness', 'damping', 'rest_position', 'effort_limit')}
    version = model.inertial_version
    q0, v0 = np.full(6, 0.1), np.zeros(6)

    def job(i):
        command = CommandSchedule([0.0, 0.05], q_des=np.full((2, 6), 0.05 * i),
                                  v_des=np.zeros((2, 6)), tau_ff=np.zeros((2, 6)),
                                  kp=np.full((2, 6), 50.0 * (i + 1)),
                                  kd=np.full((2, 6), 2.0 + i))
        pred = Predictor(model, PredictorConfig(step=0.005))
        traj = pred.predict(q0, v0, 0.1, command=command)
        ff = pred.feedforward(q0, v0, np.full(6, 0.1 + 0.001 * i), np.zeros(6), 0.005)
        return traj.q.copy(), traj.error_q.copy(), ff.tau0.copy()

    sequential = [job(i) for i in range(4)]
    with ThreadPoolExecutor(4) as pool:
        parallel = list(pool.map(job, range(4)))
    for a, b in zip(sequential, parallel):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)    # same arithmetic: bitwise equal
    assert not np.array_equal(sequential[0][0], sequential[1][0])   # the gains took effect
    for k, v in before.items():
        assert np.array_equal(getattr(model, k), v), k
    assert model.inertial_version == version
