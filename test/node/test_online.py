# SPDX-License-Identifier: Apache-2.0
"""OnlinePredictor without ROS: the split prepare/run/finish equals step(), counters move.

Stamps are integer nanoseconds (``S`` = one second).
"""

import dataclasses

import numpy as np
import pytest

from dynamic_predictor.model import RobotModel
from dynamic_predictor.online import OnlineConfig, OnlinePredictor, PredictionJob
from dynamic_predictor.predictor import PredictorConfig
from dynamic_predictor.trajectory_command import trajectory_command, TrajectoryPoint as Point

PCFG = PredictorConfig(p=2, q=3, step=0.005)
S = 1_000_000_000      # ns
MS = 1_000_000


@pytest.fixture(scope='module')
def ur5():
    model = RobotModel.from_config('ur5')
    for name in model.joint_names:
        model.set_actuator(name, kp=200.0, kd=5.0)
    return model


def _state(model, rng):
    n = len(model.joint_names)
    return rng.uniform(-1.0, 1.0, n), rng.uniform(-0.5, 0.5, n)


def test_split_calls_equal_step(ur5):
    rng = np.random.default_rng(3)
    qj, vj = _state(ur5, rng)
    n = len(qj)
    cmd = (qj + 0.01, np.zeros(n), np.zeros(n), np.full(n, 200.0), np.full(n, 5.0))
    a = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.02))
    b = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.02))
    for op in (a, b):
        assert op.set_command(0, *cmd)
    ra = a.step(1 * MS, qj, vj)
    job = b.prepare(1 * MS, qj, vj)
    assert isinstance(job, PredictionJob) and job.source == 'command'
    rb = b.finish(job, b.run(job))
    ffb = b.finish_feedforward(b.feedforward(job))
    # same inputs, same deterministic computation: bit-identical up to LU-cache history
    # (both predictors start with empty caches), so only rounding may differ
    np.testing.assert_allclose(rb.q, ra.q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ffb, ra.feedforward, rtol=1e-12, atol=1e-12)
    assert a.counters == b.counters
    assert b.counters['predictions'] == 1 and b.counters['joint_states'] == 1


def test_run_reports_failure_as_counter(ur5):
    rng = np.random.default_rng(4)
    qj, vj = _state(ur5, rng)
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.02))
    job = op.prepare(0, qj, vj)
    bad = dataclasses.replace(job, v=np.full_like(job.v, np.nan))
    outcome = op.run(bad)
    assert isinstance(outcome, tuple) and outcome[0] == 'failed_predictions'
    assert op.finish(bad, outcome) is None
    assert op.counters['failed_predictions'] == 1 and op.counters['predictions'] == 0
    assert 'NaN' in op.last_error


def test_prepare_rejects_bad_inputs(ur5):
    rng = np.random.default_rng(5)
    qj, vj = _state(ur5, rng)
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.02))
    bad = qj.copy()
    bad[2] = np.inf
    assert op.prepare(1 * S, bad, vj) is None
    assert op.counters['invalid_joint_states'] == 1
    assert op.prepare(1 * S, qj, vj) is not None
    assert op.prepare(S - 100 * MS, qj, vj) is None
    assert op.counters['stamp_backwards'] == 1
    assert op.prepare(10 * S, qj, vj, now_ns=1 * S) is None
    assert op.counters['stamp_future'] == 1
    with pytest.raises(ValueError, match='command'):
        op.feedforward(op.prepare(S + 200 * MS, qj, vj))


def test_state_only_predicts_one_output_step(ur5):
    rng = np.random.default_rng(6)
    qj, vj = _state(ur5, rng)
    full = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.05, output_step=0.005))
    short = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.05, output_step=0.005,
                                                    trajectory=False))
    rf, rs = full.step(0, qj, vj), short.step(0, qj, vj)
    assert rf.times.shape == (10,) and rs.times.shape == (1,)
    assert rs.info['steps'] < rf.info['steps']
    # the first output point is the same one-step prediction in both (fixed 5 ms steps)
    np.testing.assert_allclose(rs.q[0], rf.q[0], rtol=0, atol=1e-13)
    assert rs.error_q.shape == (1,) and rf.error_q.shape == (10,) and rs.error_q[0] > 0


def test_held_trajectory_points_take_effect_at_their_times(ur5):
    """A trajectory held point by point applies each point from its time on."""
    from dynamic_predictor.inputs import CommandSchedule
    from dynamic_predictor.predictor import Predictor
    rng = np.random.default_rng(7)
    qj, vj = _state(ur5, rng)
    n = len(qj)
    names = ur5.joint_names
    q_des = qj + np.array([[0.0], [0.05], [-0.05]])
    offsets = np.array([0, 4 * MS, 12 * MS])
    tc = trajectory_command(names, [Point(int(o), q) for o, q in zip(offsets, q_des)], 1 * S,
                            1 * S, names, qj, vj, 200.0, 5.0, mode='hold')
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.02, trajectory_timeout=0.01))
    assert op.set_trajectory(tc)
    res = op.step(S + 1 * MS, qj, vj)
    assert res.source == 'command'
    # the predictor's time axis: seconds after the trajectory's start (its stamp)
    np.testing.assert_array_equal(res.stamps_ns, S + 1 * MS + 5 * MS * np.arange(1, 5))
    np.testing.assert_allclose(res.times, 0.001 + 0.005 * np.arange(1, 5), rtol=0, atol=1e-15)
    # the zero-order hold of the points, built here independently
    gains = (np.full((3, n), 200.0), np.full((3, n), 5.0))
    sched = CommandSchedule(offsets / S, q_des, np.zeros((3, n)), np.zeros((3, n)), *gains)
    q, v = res.q[0], res.v[0]
    ref = Predictor(ur5, PCFG).predict(*op.configuration(S + MS, qj, vj)[:2], 0.02, t0=0.001,
                                       command=sched)
    # same set points, same solver: equal to rounding
    np.testing.assert_allclose(ref.at(res.times)[0], res.q, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
    # valid until the timeout after its last point (1.012 + 0.01), stale afterwards
    assert op.step(S + 20 * MS, qj, vj).source == 'command'
    assert op.step(S + 30 * MS, qj, vj).source == 'zero'
    assert op.counters['stale_commands'] == 1


def test_the_newest_command_stamped_at_or_before_the_state_applies(ur5):
    """Commands newer than the state (a controller's next one) do not make it stale.

    With one command per joint state, a command stamped after the state it is predicted
    with is not counted as stale (the prediction would then fall back to the measured
    effort): the newest command stamped at or before ``stamp + command_tolerance`` applies;
    commands only stamped later leave the state without one (``commands_ahead``).
    """
    rng = np.random.default_rng(21)
    qj, vj = _state(ur5, rng)
    n = len(qj)
    gains = (np.full(n, 200.0), np.full(n, 5.0))
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.005, command_tolerance=0.0005,
                                                 trajectory=False))
    z = np.zeros(n)
    for k, offset in enumerate((0.01, 0.02, 0.03)):       # three set points, 1 ms apart
        assert op.set_command(10 * S + k * MS, qj + offset, z, z, *gains)
    effort = np.full(n, 1.0)
    job = op.prepare(10 * S + 1 * MS + 200_000, qj, vj, effort)   # between the 2nd and 3rd
    assert job.source == 'command'
    np.testing.assert_array_equal(job.command.q_des[0], qj + 0.02)
    assert abs(job.t0 - 0.0002) < 1e-15
    job = op.prepare(10 * S + 2 * MS - 300_000, qj, vj, effort)  # 3rd within the tolerance
    np.testing.assert_array_equal(job.command.q_des[0], qj + 0.03)
    assert op.counters['stale_commands'] == op.counters['commands_ahead'] == 0
    # a command stamped later than every state so far, beyond the tolerance
    op2 = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.005, command_tolerance=0.0005))
    assert op2.set_command(10 * S + 5 * MS, qj, z, z, *gains)
    assert op2.prepare(10 * S, qj, vj, effort).source == 'effort'
    assert op2.counters['commands_ahead'] == 1
    assert op2.prepare(10 * S + 5 * MS, qj, vj, effort).source == 'command'


def test_isolated_stamp_jumps_are_outliers_and_confirmed_ones_reset(ur5):
    """The time line: a jump is taken when the next state confirms it, else it is an outlier.

    Stamps are not checked against the largest ever seen (then one stamp 0.9 s ahead would
    blank the following ones and a jump 10 s back, a bag loop, would reject everything after
    it): the stamp 0.9 s ahead is an outlier the stream goes past, and the jump 10 s back,
    confirmed by the next state, resets the time line.
    """
    rng = np.random.default_rng(22)
    qj, vj = _state(ur5, rng)
    n = len(qj)
    z = np.zeros(n)
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.005, max_stamp_jump=0.5,
                                                 max_future=10.0, trajectory=False))
    t = 100 * S
    now = 200 * S
    assert op.prepare(t, qj, vj, now_ns=now) is not None
    assert op.prepare(t + 900 * MS, qj, vj, now_ns=now) is None          # an outlier
    assert op.counters['stamp_jumps'] == 1
    for k in range(1, 4):          # the stream goes on: predicted, the outlier counted
        assert op.prepare(t + k * MS, qj, vj, now_ns=now) is not None
    assert op.counters['stamp_outliers'] == 1 and op.counters['time_resets'] == 0
    # a command of the old line, then a jump 10 s back confirmed by the next state (a loop)
    assert op.set_command(t + 3 * MS, qj, z, z, z, z)
    assert op.prepare(t - 10 * S, qj, vj, now_ns=now) is None
    assert op.prepare(t - 10 * S + MS, qj, vj, now_ns=now) is not None
    assert op.counters['time_resets'] == 1 and op.counters['stamp_jumps'] == 2
    assert len(op._commands) == 0       # the old line's command is gone
    for k in range(2, 5):
        assert op.prepare(t - 10 * S + k * MS, qj, vj, now_ns=now) is not None
    # states going back a little (out of order) stay rejected
    assert op.prepare(t - 10 * S + 2 * MS, qj, vj, now_ns=now) is None
    assert op.counters['stamp_backwards'] == 1
    # a clock jump (the front end's callback) starts a new line at once
    op.reset_time('clock_jumps')
    assert op.prepare(t - 50 * S, qj, vj, now_ns=now) is not None
    assert op.counters['clock_jumps'] == 1


def test_plausibility_of_states_requests_and_predictions(ur5):
    """URDF limits with a margin and a velocity bound, on states, requests and predictions."""
    from dynamic_predictor.online import PLAUSIBLE_POSITION
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.005, trajectory=False,
                                                 position_margin=0.2, velocity_scale=2.0))
    n = 6
    q = np.array([0.2, -1.2, 1.0, -0.4, 0.3, 0.1])
    for bad_q, bad_v, reason in (
            (np.r_[1e300, q[1:]], np.zeros(n), 'position of shoulder_pan_joint'),
            (np.r_[q[:2], np.pi + 0.21, q[3:]], np.zeros(n), 'elbow_joint'),
            (q, np.r_[0.0, 6.31, np.zeros(4)], 'velocity of shoulder_lift_joint')):
        assert op.prepare(0, bad_q, bad_v) is None and reason in op.last_error, op.last_error
        job, why = op.request_job(0, bad_q, bad_v)
        assert job is None and reason in why
    assert op.counters['implausible_joint_states'] == 3
    assert op.prepare(0, np.r_[q[:2], np.pi + 0.19, q[3:]], np.zeros(n)) is not None
    assert op.limits.upper.max() < PLAUSIBLE_POSITION
    # a prediction beyond the limits (with the margin) is never returned
    assert op.limits.check_predicted(np.array([q, np.r_[10.0, q[1:]]])).startswith(
        'predicted position of shoulder_pan_joint 10 (point 2)')


def test_contact_robot_config_through_the_online_predictor():
    """The robot config's contact section reaches the node's numerics: solo12_ground standing,
    predicted 10 ms ahead from the reference state, against the MuJoCo/SciPy reference."""
    import pathlib
    from dynamic_predictor.reference.contact_cases import get_contact_case
    case = get_contact_case('solo12_stand')
    model = RobotModel.from_config('solo12_ground')
    assert model.contact is not None and len(model.contact.points) == 4
    data = pathlib.Path(__file__).parents[1] / 'data'
    ref = np.load(data / 'contact_reference_solo12_stand.npz')
    i = 100                                     # t = 1 s: standing on four feet
    t0, q0, v0 = float(ref['t'][i]), ref['dop_q'][i], ref['dop_v'][i]
    op = OnlinePredictor(model, PredictorConfig(p=3, q=4, integrals=3, step=2.5e-4),
                         OnlineConfig(horizon=0.01, output_step=0.01))
    q_des, v_des, tau_ff, kp, kd = case.command(t0)   # constant over the stand case
    stamp = int(round(t0 * S))
    assert op.set_command(stamp, q_des, v_des, tau_ff, kp, kd)
    assert op.set_odometry(stamp, q0[:7], v0[:6])
    iq = [j.idx_q for j in model.joints]
    iv = [j.idx_v for j in model.joints]
    res = op.step(stamp, q0[iq], v0[iv])
    assert res is not None and res.source == 'command', op.last_error
    err = np.max(np.abs(res.q[0] - ref['dop_q'][i + 1]))
    # settled stance, no touch-down in the window: measured 1.1e-15 (1.8e-14 vs MuJoCo); bound
    # 1e-10, far above rounding and far below any contact-force error (the
    # references agree to ~1e-13, quaternion components compared directly)
    assert err < 1e-10, err


def test_first_point_then_the_rest_equals_one_solve_over_the_horizon(ur5):
    """run_first (one step, published at once) + run_rest == predict over the horizon."""
    from dynamic_predictor.predictor import Predictor
    rng = np.random.default_rng(8)
    qj, vj = _state(ur5, rng)
    effort = rng.uniform(-2.0, 2.0, len(qj))
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.05, output_step=0.005))
    job = op.prepare(2 * S, qj, vj, effort)
    assert job.source == 'effort' and job.t0 == 0.0     # the time axis starts at the state
    first = op.run_first(job)
    assert not first.complete and first.times.shape == (1,)
    assert op.finish(job, first) is first
    full = op.finish_rest(first, op.run_rest(job, first))
    assert full.complete and full.times.shape == (10,)
    np.testing.assert_array_equal(full.q[0], first.q[0])      # the published state
    ref = Predictor(ur5, PCFG).predict(job.q, job.v, 0.05, torque=job.torque)
    q_ref, v_ref = ref.at(full.times)
    # the same 5 ms output steps, each restarted at the previous step's end (a one-step
    # prediction, its error estimate carried on): the two solves meet the same tolerance
    # and differ by less than their estimated errors
    assert np.all(np.abs(full.q - q_ref).max(axis=1) <= 2 * (full.error_q + ref.error_at(
        full.times)[0]) + 1e-15)

    # accelerations: the dynamics at each predicted state, against a DOP853 solution at
    # rtol 1e-13 on pin.aba (independent of the HOP code): measured <= 0.61 rad/s^2 with
    # |a| up to 970 rad/s^2 (the state error ~1e-5 rad through the PD gains), as accurate as
    # the end of the step polynomial (0.60) where the start of the next step, which
    # Trajectory.at gives at a step boundary, is 18 rad/s^2 off
    import pinocchio as pin
    from scipy.integrate import solve_ivp
    n = len(qj)
    data = ur5.pin_model.createData()
    tau_ext = np.asarray(job.torque(0.0), dtype=float)

    def f(t, y):
        q, v = y[:n], y[n:]
        tau = ur5.actuator_torque(q, v) + tau_ext + ur5.passive_torque(q, v)
        return np.concatenate([v, pin.aba(ur5.pin_model, data, q, v, tau)])
    sol = solve_ivp(f, (0.0, 0.05), np.concatenate([job.q, job.v]), method='DOP853',
                    rtol=1e-13, atol=1e-13, dense_output=True)
    a_ref = np.array([f(t, sol.sol(t))[n:] for t in full.times])
    # the chained error estimate against the DOP853 solution (calibration bounds of
    # dynamic_predictor.reference.calibration: at most 10x too small, not vacuous)
    actual = np.abs(full.q - np.array([sol.sol(t)[:n] for t in full.times])).max(axis=1)
    judged = actual > 1e-12
    assert np.all(actual[judged] <= 10 * full.error_q[judged]), (actual, full.error_q)
    assert np.median(full.error_q[judged] / actual[judged]) < 100
    np.testing.assert_allclose(full.a, a_ref, rtol=0, atol=1.0)
    q_end, v_end, a_end = ref.at(full.times - 1e-12, acceleration=True)
    assert np.abs(full.a - a_end).max() < 0.05      # measured 0.02
    np.testing.assert_allclose(full.joint_tau, full.tau[:, op.iv], rtol=0, atol=0)
    # the counters saw one prediction with the work of both solves
    assert op.counters['predictions'] == 1
    assert op.statistics()['newton_iterations'] == full.info['newton_iterations']
    # run() does the same in one call
    op2 = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.05, output_step=0.005))
    both = op2.run(op2.prepare(2 * S, qj, vj, effort))
    assert both.complete
    np.testing.assert_allclose(both.q, full.q, rtol=0, atol=1e-13)


def test_horizon_is_one_solve_when_it_cannot_continue_the_first_step(ur5):
    rng = np.random.default_rng(9)
    qj, vj = _state(ur5, rng)
    # output step shorter than the method step: the first step is not the horizon's first
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.02, output_step=0.0025))
    res = op.run_first(op.prepare(1 * S, qj, vj))
    assert res.complete and res.times.shape == (8,)
    # a command sample inside the first step: the horizon restarts there
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.02))
    names = ur5.joint_names
    assert op.set_trajectory(trajectory_command(
        names, [Point(0, qj), Point(2 * MS, qj + 0.01)], 1 * S, 1 * S, names, qj, vj, 200.0,
        5.0, mode='hold'))
    res = op.run_first(op.prepare(S + MS, qj, vj))
    assert res.source == 'command' and res.complete and res.times.shape == (4,)
    # without the trajectory: always the one step
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.02, output_step=0.0025,
                                                 trajectory=False))
    res = op.run_first(op.prepare(1 * S, qj, vj))
    assert res.complete and res.times.shape == (1,)


def test_model_process_equals_the_in_process_solve(ur5):
    """ModelProcess: the same feed-forward and request, computed in a process of its own.

    The model travels to the process by pickling: equal parameters, so the solve is the same
    deterministic computation (bit-identical). A request that fails there comes back as the
    counted failure; a process that ended is replaced at the next request.
    """
    from dynamic_predictor.online import ModelProcess
    rng = np.random.default_rng(7)
    qj, vj = _state(ur5, rng)
    n = len(qj)
    cmd = (qj + 0.01, np.zeros(n), np.zeros(n), np.full(n, 300.0), np.full(n, 6.0))
    cfg = OnlineConfig(horizon=0.02)
    op = OnlinePredictor(ur5, PCFG, cfg)
    assert op.set_command(0, *cmd)
    job = op.prepare(1 * MS, qj, vj)
    want = op.feedforward(job)
    request, why = op.request_job(5 * S, qj, vj)
    assert why == ''
    want_request = op.predict_request(request)
    proc = ModelProcess(ur5)
    try:
        np.testing.assert_array_equal(proc.solve('feedforward', PCFG, cfg, job), want)
        got = proc.solve('predict_request', PCFG, cfg, request)
        np.testing.assert_array_equal(got.joint_q, want_request.joint_q)
        np.testing.assert_array_equal(got.stamps_ns, 5 * S + 5 * MS * np.arange(1, 5))
        bad = dataclasses.replace(job, source='effort', command=None)
        counter, reason = proc.solve('feedforward', PCFG, cfg, bad)
        assert counter == 'feedforward_failures' and 'needs a job with a command' in reason
        proc._proc.terminate()          # an ended process is replaced at the next request
        proc._proc.join()
        np.testing.assert_array_equal(proc.solve('feedforward', PCFG, cfg, job), want)
    finally:
        proc.close()
    assert proc._proc is None


def test_model_process_that_dies_is_reported(ur5, monkeypatch):
    """A worker process that ends before answering: a counted failure, no hang."""
    import multiprocessing
    import os
    from dynamic_predictor.online import ModelProcess
    proc = ModelProcess(ur5, failure='failed_requests')

    def start_dying():      # a process that exits at once instead of serving
        ctx = multiprocessing.get_context('spawn')
        proc._conn, child = ctx.Pipe()
        proc._proc = ctx.Process(target=os._exit, args=(3,), daemon=True)
        proc._proc.start()
        child.close()
    monkeypatch.setattr(proc, '_start', start_dying)
    counter, reason = proc.solve('predict_request', PCFG, OnlineConfig(), None)
    # (the request meets a closed pipe or a process that ended: either is reported)
    assert counter == 'failed_requests' and 'predict_request process' in reason, reason
    assert proc._proc is None


def test_stamps_are_exact_integers_and_the_time_axis_is_relative(ur5, monkeypatch):
    """Predicted stamps are input + k output_step exactly; the solver sees small times.

    Stamps stay integer nanoseconds and the solver's time axis starts at the input: through
    float epoch seconds (~1.8e9 s) predicted stamps would be off the exact input + 5 ms by
    up to 119 ns, and the grid's steps would carry 2.4e-7 s of rounding. Each
    rest-of-horizon step is a one-step prediction on an exact 5 ms grid.
    """
    from dynamic_predictor.predictor import Predictor
    rng = np.random.default_rng(12)
    qj, vj = _state(ur5, rng)
    op = OnlinePredictor(ur5, PCFG, OnlineConfig(horizon=0.05, output_step=0.005))
    stamp = 1_797_000_000 * S + 123_456_789
    job = op.prepare(stamp, qj, vj, now_ns=stamp)
    assert job.t0 == 0.0
    first = op.finish(job, op.run_first(job))
    calls = []
    predict = Predictor.predict
    monkeypatch.setattr(Predictor, 'predict', lambda self, *a, **k: calls.append(1) or
                        predict(self, *a, **k))
    full = op.finish_rest(first, op.run_rest(job, first))
    assert not calls and full.times.shape == (10,)
    assert full.stamps_ns.dtype == np.int64
    assert list(full.stamps_ns - stamp) == [5 * MS * k for k in range(1, 11)]
    np.testing.assert_allclose(np.diff(full.times), 0.005, rtol=0, atol=1e-15)


def test_diagnostics_levels_over_the_window():
    """OK, WARN on rates, ERROR when nothing is predicted, STALE without input; recovers."""
    from dynamic_predictor.online import COUNTERS, DiagnosticsWindow, ERROR, OK, STALE, WARN
    w = DiagnosticsWindow(window=1.0, warn_ratio=0.05)
    c = dict.fromkeys(COUNTERS, 0)
    assert w.update(0.0, c)[0] == OK            # the first snapshot: nothing to compare
    assert w.update(0.5, c)[:2] == (STALE, 'no joint state in the last 0.5 s')
    c['joint_states'] = c['predictions'] = 100
    assert w.update(1.0, c)[0] == OK
    c['joint_states'] += 100
    c['predictions'] += 90
    c['dropped_joint_states'] = 20              # since t = 0.5: 20 of 220 arriving, > 5 %
    level, message, _ = w.update(1.5, c)
    assert level == WARN and 'dropped 20/220' in message, message
    c['joint_states'] += 50
    c['invalid_joint_states'] = 50              # arriving, none predicted
    level, message, _ = w.update(2.6, c)
    assert level == ERROR and 'none predicted' in message and 'invalid_joint_states 50' in \
        message, message
    for t in (3.0, 3.7):                         # no input any more: STALE, not ERROR
        level, message, _ = w.update(t, c)
    assert level == STALE, message
    c['joint_states'] += 100
    c['predictions'] += 100
    assert w.update(4.8, c)[0] == OK             # recovers: the window forgets


def test_max_error_withholds_states_and_trajectories_on_their_own_points(ur5):
    """A prediction whose estimate passes max_error at any of its points is withheld, counted.

    The predicted state is judged on its own point, the trajectory on all of its points;
    the rest of the horizon stops at the first point beyond the limit. A 20 ms step at
    2 rad/s: estimates ~1e-9 rad, growing along the horizon.
    """
    cfg = PredictorConfig(p=2, q=3, step=0.02)
    qj, vj = np.array([0.2, -1.2, 1.0, -0.4, 0.3, 0.1]), np.full(6, 2.0)

    def predictor(max_error):
        return OnlinePredictor(ur5, cfg, OnlineConfig(horizon=0.08, output_step=0.02,
                                                      torque_source='zero',
                                                      max_error=max_error))
    op = predictor(float('inf'))
    full = op.step(S, qj, vj)
    eq = full.error_q
    assert full.times.shape == (4,) and np.all(np.diff(eq) > 0) and eq[0] > 1e-12, eq
    assert op.statistics()['position_error_max'] == eq[0]      # the published state's
    # between the state's estimate and the trajectory's largest: the state is published
    op = predictor(float(np.sqrt(eq[0] * eq[-1])))
    job = op.prepare(S, qj, vj)
    first = op.finish(job, op.run_first(job))
    assert first is not None and not first.complete
    rest = op.rest_of_horizon(job, first)
    steps = 0
    while not rest.done:
        rest.step()
        steps += 1
    k = int(np.flatnonzero(eq > op.config.max_error)[0])      # the first point beyond it
    assert steps == k, (steps, k)                  # stopped there, the rest not solved
    assert op.finish_rest(first, rest.result()) is None
    assert op.counters['inaccurate_predictions'] == 1 and op.counters['predictions'] == 1
    assert f'at point {k + 1} exceeds max_error' in op.last_error, op.last_error
    # the same in one call (step): the whole prediction withheld
    assert op.step(S + 20 * MS, qj, vj) is None
    assert op.counters['inaccurate_predictions'] == 2
    # below the state's own estimate: nothing published
    op = predictor(0.5 * float(eq[0]))
    job = op.prepare(S, qj, vj)
    assert op.finish(job, op.run_first(job)) is None
    assert op.counters['inaccurate_predictions'] == 1 and op.counters['predictions'] == 0
    assert 'predicted state: estimated position error' in op.last_error
    # a complete result from one solve (output step shorter than the method's step)
    def one_solve(max_error):
        op = OnlinePredictor(ur5, cfg, OnlineConfig(horizon=0.08, output_step=0.01,
                                                    torque_source='zero', max_error=max_error))
        job = op.prepare(S, qj, vj)
        res = op.run_first(job)
        assert res.complete and op.finish(job, res) is res
        return op, res
    op, res = one_solve(float('inf'))
    assert op.accept_trajectory(res) is res
    op, res = one_solve(float(np.sqrt(res.error_q[0] * res.error_q.max())))
    assert res.error_q[0] < op.config.max_error < res.error_q.max(), res.error_q
    assert op.accept_trajectory(res) is None
    with pytest.raises(ValueError, match='max_error'):
        OnlineConfig(max_error=0.0)


def test_request_estimate_is_the_engines_against_a_reference():
    """``predict_request``'s estimate: the engine's, calibrated against DOP853.

    The request's estimate is the engine's, within 10x of the error against the reference,
    not the difference between the prediction at the method's step and at half of it (on
    solo12 with 1e4 N m/rad joint springs that gives ~1e-12 rad where the prediction is
    ~1e-6 rad off, and exactly 0 with adaptive steps).
    """
    import math
    import pinocchio as pin
    from dynamic_predictor.predictor import Predictor
    from dynamic_predictor.reference import simulate_aba
    model = RobotModel.from_config('solo12')
    for j in model.joints:
        model.set_joint_spring(j.name, stiffness=1e4, damping=0.0, rest_position=0.0)
    cfg = PredictorConfig(p=2, q=3, integrals=2, step=0.005, recompute_rate=1e-2)
    op = OnlinePredictor(model, cfg, OnlineConfig(horizon=0.01, max_error=math.inf))
    rng = np.random.default_rng(3)
    qj, vj = rng.uniform(-0.3, 0.3, 12), rng.uniform(-1.0, 1.0, 12)
    job, reason = op.request_job(0, qj, vj, (0, 0, 0.5, 0, 0, 0, 1), (0.1, 0, 0, 0, 0.2, 0))
    res = op.predict_request(job)
    assert res.error_q.shape == res.error_v.shape == (2,), res
    traj = Predictor(model, cfg).predict(job.q, job.v, 0.01)
    eq, ev = traj.error_at([0.005, 0.01])
    np.testing.assert_allclose(res.error_q, eq, rtol=1e-9)
    np.testing.assert_allclose(res.error_v, ev, rtol=1e-9)
    ref = simulate_aba(model.pin_model, job.q, job.v, [0.0, 0.005, 0.01],
                       springs=dict(k=[1e4] * 12, d=[0.0] * 12, q_rest=[0.0] * 12),
                       rtol=1e-10, atol=1e-10)    # 1e-10 against errors of ~1e-6
    actual = np.array([np.abs(pin.difference(model.pin_model, a, b)).max()
                       for a, b in zip(ref.q[1:], res.q)])
    # the calibration's bounds (at most 10x too small) and not vacuous (measured 0.98-1.04)
    assert np.all(actual <= 10 * res.error_q) and np.all(res.error_q <= 10 * actual), (
        actual, res.error_q)
    assert 'estimated position error at most' in res.message
    # a limit below the estimate fails the request
    op = OnlinePredictor(model, cfg, OnlineConfig(horizon=0.01, max_error=0.5 * eq.max()))
    assert op.predict_request(job)[0] == 'inaccurate_predictions'
