# SPDX-License-Identifier: Apache-2.0
"""The replay's one-step fast paths give what ``predict`` gives.

The bundled Solo-12 bag (floating base, odometry, 500 Hz JointTrajectory commands) is replayed
with the same HOP configuration through each path the harness has for one-step predictions:

* ``batch`` -- the Predictor itself: the one steps of up to ``STEP_BATCH`` samples in one
  ``predict_steps`` call (one compiled call), the rows' inputs concatenated into one schedule;
* ``step`` -- a wrapper exposing ``predict_step`` (one compiled step per sample) and
  ``predict``;
* ``generic`` -- a wrapper exposing only ``predict`` (``predict`` + ``Trajectory.at``).
"""

from pathlib import Path

import numpy as np
import pytest

from dynamic_predictor.replay import load_config, load_robot, make_predictor, replay
from dynamic_predictor.replay.batches import STEP_BATCH

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / 'bags' / 'solo12_float_pd'
CONFIG = ROOT / 'config' / 'replay_solo12_float_pd.yaml'
# the counters predict_steps reports per row (predict / predict_step report more, all 0 here)
BATCH_WORK = ('newton_iterations', 'residual_evaluations', 'jacobian_evaluations',
              'lu_decompositions', 'failed_solves', 'steps')


class PredictOnly:
    """The same predictor without ``predict_step`` / ``predict_steps``."""

    def __init__(self, pred):
        self.model = pred.model
        self.predict = pred.predict


class StepOnly(PredictOnly):
    """The same predictor without ``predict_steps``; counts what ``predict_step`` returned."""

    def __init__(self, pred):
        super().__init__(pred)
        self.kinds = []
        self._step = pred.predict_step

    def predict_step(self, *args, **kw):
        out = self._step(*args, **kw)
        self.kinds.append(type(out).__name__)
        return out


def _work(res, keys=BATCH_WORK):
    return {k: res.work['one_step'][k] for k in keys}


def _assert_same_results(a, b, records_a=None, records_b=None):
    assert a.counts == b.counts
    # The paths run the same engine, but which predictions came before decides the kept
    # partial series and factorisations, hence the iterate where Newton stops (a simplified
    # solve may stop after one update on the rate its factorisation last showed): the
    # statistics agree to what Newton leaves of the states (measured: up to 1.2e-11 rad on
    # the position statistics, 3.6e-9 rad/s on the velocity ones)
    for key, atol in (('position', 1e-10), ('velocity', 1e-8)):
        for stat in ('max_abs', 'rmse', 'mean_abs', 'bias'):
            np.testing.assert_allclose(a.one_step[key][stat], b.one_step[key][stat],
                                       rtol=1e-6, atol=atol)
            for ha, hb in zip(a.horizon, b.horizon):
                np.testing.assert_allclose(ha[key][stat], hb[key][stat], rtol=1e-6, atol=atol)
    # the traces likewise, to Newton's tolerance on the states: NEWTON_TOL (0.03) of the
    # scale atol + rtol |x| (rtol 1e-6; |q| up to ~1 rad), 3e-8 (measured up to 1.1e-8)
    for k in ('t', 'q_rec', 'q_pred', 'v_pred', 't_h', 'qh_pred'):
        np.testing.assert_allclose(a.traces[k], b.traces[k], rtol=0, atol=3e-8)
    if records_a is None:
        return
    assert len(records_a) == len(records_b)
    for x, y in zip(records_a, records_b):
        assert x.t0 == y.t0 and x.log_ns == y.log_ns
        assert (x.one_step is None) == (y.one_step is None)
        if y.one_step is not None:
            assert x.one_step[0] == y.one_step[0]
            # (states: Newton's tolerance on the paths' different iterates, see above)
            for u, w, tol in zip(x.one_step[1:], y.one_step[1:], (1e-8, 1e-6, 1e-5)):
                np.testing.assert_allclose(u, w, rtol=0, atol=tol)
        assert (x.horizon is None) == (y.horizon is None)
        if x.horizon is not None:
            np.testing.assert_array_equal(x.horizon[0], y.horizon[0])
            np.testing.assert_allclose(x.horizon[1], y.horizon[1], rtol=0, atol=1e-8)
            np.testing.assert_allclose(x.horizon[2], y.horizon[2], rtol=0, atol=1e-6)


@pytest.mark.parametrize('horizon, checkpoints', [(0.001, [0.001]), (0.005, [0.002, 0.005])])
def test_batch_and_step_paths_equal_the_predict_path(horizon, checkpoints):
    # two full batches and a partial one
    n = 2 * STEP_BATCH + 44
    cfg = load_config(CONFIG, every=1, horizon_every=1, horizon=horizon, checkpoints=checkpoints,
                      max_samples=n, trace_samples=50)
    model = load_robot(cfg)
    rec = {'batch': [], 'step': [], 'generic': []}
    batch = replay(BAG, cfg, predictor=make_predictor(model, cfg.method),
                   sink=rec['batch'].append)
    stepper = StepOnly(make_predictor(model, cfg.method))
    step = replay(BAG, cfg, predictor=stepper, sink=rec['step'].append)
    generic = replay(BAG, cfg, predictor=PredictOnly(make_predictor(model, cfg.method)),
                     sink=rec['generic'].append)
    assert stepper.kinds == ['StepResult'] * (n - 1)  # every one step: one result type
    assert batch.counts['predictions_one_step'] == n - 1 and not batch.warnings
    assert len(rec['generic']) == n - 1  # none at the last sample
    _assert_same_results(batch, generic, rec['batch'], rec['generic'])
    _assert_same_results(step, generic, rec['step'], rec['generic'])
    # the same solves: the same Newton work (all counters for predict_step)
    assert step.work == generic.work
    if horizon == 0.001:
        assert _work(batch) == _work(generic)
    else:
        # the batch's one steps run after the horizons of their samples, not alternating
        # with them: the predictor's factorisation cache sees another order, so Jacobian
        # reuse and the Newton iterations differ (measured 4.5 vs 4.0 per step), and so may
        # the simplified-Newton attempts that fail and are retried with a fresh LU
        # (failed_solves: 1 vs 0 over 556 samples); the steps and the failed predictions
        # (counts, compared above) do not
        wb, wg = _work(batch), _work(generic)
        assert wb['steps'] == wg['steps']
        assert abs(wb['newton_iterations']['mean'] / wg['newton_iterations']['mean'] - 1) < 0.3
        assert batch.work['horizon']['steps'] == generic.work['horizon']['steps']
    for r in (batch, step):
        assert r.solve_time['one_step']['count'] == generic.solve_time['one_step']['count']


class FailingRows:
    """predict_steps of a Predictor with chosen rows reported failed, or raising."""

    def __init__(self, pred, fail_every=None, raise_error=False):
        self.model, self.predict, self.predict_step = pred.model, pred.predict, pred.predict_step
        self._steps = pred.predict_steps
        self.fail_every, self.raise_error = fail_every, raise_error
        self.failed = 0
        self.failed_t0, self.last_t0 = set(), -np.inf

    def predict_steps(self, q0, v0, dt, t0, torque=None, command=None):
        if self.raise_error:
            raise ValueError('a bad row')
        out = self._steps(q0, v0, dt, t0, torque=torque, command=command)
        self.last_t0 = max(self.last_t0, float(np.max(t0)))
        for i in range(0, len(out), self.fail_every):
            self.failed_t0.add(float(t0[i]))
            out.success[i] = False
            out.message[i] = 'forced failure'
            out.q[i] = out.v[i] = out.tau[i] = np.nan
            self.failed += 1
        return out


def test_failed_batch_rows_are_counted_and_the_horizon_is_predicted_alone():
    cfg = load_config(CONFIG, every=1, horizon_every=1, horizon=0.001, checkpoints=[],
                      max_samples=200)
    model = load_robot(cfg)
    ref = replay(BAG, cfg, predictor=make_predictor(model, cfg.method))
    pred = FailingRows(make_predictor(model, cfg.method), fail_every=7)
    res = replay(BAG, cfg, predictor=pred)
    assert pred.failed > 20
    c, r = res.counts, ref.counts
    assert c['failed_one_step'] == pred.failed and c['failed_horizon'] == 0
    assert c['predictions_one_step'] == r['predictions_one_step'] - pred.failed
    # a failed one step that was the horizon: the horizon is predicted on its own (predict)
    assert c['predictions_horizon'] == r['predictions_horizon']
    assert res.failures[0]['message'] == 'forced failure'
    # (none for the last row: its horizon reaches past the end of the bag)
    at_end = int(pred.last_t0 in pred.failed_t0)
    assert res.solve_time['horizon']['count'] == pred.failed - at_end
    np.testing.assert_allclose(res.horizon[0]['position']['max_abs'],
                               ref.horizon[0]['position']['max_abs'], rtol=1e-5, atol=1e-13)


def test_a_raising_batch_falls_back_to_one_step_at_a_time():
    # (H = one sample: no horizon predictions, so the predictor sees the same sequence of
    # solves as one step at a time)
    cfg = load_config(CONFIG, every=1, horizon_every=1, horizon=0.001, checkpoints=[],
                      max_samples=150)
    model = load_robot(cfg)
    res = replay(BAG, cfg, predictor=FailingRows(make_predictor(model, cfg.method),
                                                 raise_error=True))
    ref = replay(BAG, cfg, predictor=StepOnly(make_predictor(model, cfg.method)))
    assert res.work == ref.work  # every row through predict_step
    _assert_same_results(res, ref)


def _late_command_bag(path, n=60, late=(20, 41)):
    """UR5 joint states at 1 kHz and 6-point JointTrajectory commands every 4 samples (each
    replacing the last 2 points of the previous one); the commands stamped ``late[0]`` and
    ``late[1]`` ms are logged 4 samples late, after rows that used the points they replace
    were predicted. Smooth made-up motion: the two paths are compared, not the errors."""
    from dynamic_predictor.replay.writer import BagWriter, joint_state_msg, joint_trajectory_msg

    names = load_robot(load_config(ROOT / 'config' / 'replay_ur5_stiff_pd.yaml')).joint_names
    ph = np.arange(6)
    t0_ns = 1_767_225_600 * 10 ** 9
    delayed = {}
    with BagWriter(path, {'/joint_states': 'sensor_msgs/msg/JointState',
                          '/dynamic_predictor/command': 'trajectory_msgs/msg/JointTrajectory'}
                   ) as w:
        for k in range(n):
            ns = t0_ns + k * 1_000_000
            t = k * 1e-3
            w.write('/joint_states', ns, joint_state_msg(
                w.store, ns, names, 0.3 * np.sin(2 * t + ph), 0.6 * np.cos(2 * t + ph)))
            for msg in delayed.pop(k, []):
                w.write('/dynamic_predictor/command', ns, msg)
            if k % 4 == 0:
                pts = [(j * 1e-3, 0.3 * np.sin(2 * (t + j * 1e-3) + ph) + 0.01 * (k % 8),
                        (), (), np.full(6, 0.1 * j)) for j in range(6)]
                msg = joint_trajectory_msg(w.store, ns, names, pts)
                if k in late:
                    delayed[k + 4] = delayed.get(k + 4, []) + [msg]
                else:
                    w.write('/dynamic_predictor/command', ns, msg)
    return path


def test_batch_rows_whose_inputs_were_replaced_see_their_own_inputs(tmp_path):
    bag = _late_command_bag(tmp_path / 'late')
    # (no reorder window: the late commands arrive after the rows that used the points they
    # replace were queued -- the case tested here)
    cfg = load_config(ROOT / 'config' / 'replay_ur5_stiff_pd.yaml', every=1, horizon_every=1,
                      horizon=0.001, checkpoints=[], reorder_window=0)
    model = load_robot(cfg)
    rec = {'batch': [], 'step': []}
    batch = replay(bag, cfg, predictor=make_predictor(model, cfg.method),
                   sink=rec['batch'].append)
    step = replay(bag, cfg, predictor=StepOnly(make_predictor(model, cfg.method)),
                  sink=rec['step'].append)
    assert batch.counts['commands'] == 15 and batch.warnings == ['late_commands: 1']
    assert _work(batch) == _work(step)
    # (rows 22 -> 23 and 42 -> 43 meet at an input replaced in between: without the second
    # stretch of the time axis, rows 22 and 42 would see the replacing command at their end)
    _assert_same_results(batch, step, rec['batch'], rec['step'])


@pytest.mark.parametrize('horizon, checkpoints, fail_every',
                         [(0.001, [0.001], None), (0.005, [0.002, 0.005], None),
                          (0.001, [], 9)])
def test_overlap_gives_the_same_results(horizon, checkpoints, fail_every):
    # the batches computed in a worker thread while the next samples are read (overlap):
    # the predictor is called in the same order as without the thread (horizon predictions
    # and the re-predictions of failed rows wait for the batch in flight), so every number
    # is the same -- bit for bit
    # two batches (STEP_BATCH = 256), a horizon at every 3rd sample when it is not the one step
    base = load_config(CONFIG, every=1, horizon_every=1 if horizon == 0.001 else 3,
                       horizon=horizon, checkpoints=checkpoints, max_samples=300,
                       trace_samples=50)
    model = load_robot(base)
    out = {}
    for overlap in (False, True):
        cfg = base.replace(overlap=overlap)
        pred = make_predictor(model, cfg.method)
        if fail_every:
            pred = FailingRows(pred, fail_every=fail_every)
        records = []
        res = replay(BAG, cfg, predictor=pred, sink=records.append)
        out[overlap] = (res, records)
    (a, ra), (b, rb) = out[False], out[True]
    assert a.counts == b.counts and a.work == b.work and a.failures == b.failures
    assert a.one_step == b.one_step and a.horizon == b.horizon
    for k in a.traces:
        np.testing.assert_array_equal(a.traces[k], b.traces[k])
    assert len(ra) == len(rb) == a.counts['samples'] - 1
    for x, y in zip(ra, rb):
        assert x.t0 == y.t0
        for u, w in ((x.one_step, y.one_step), (x.horizon, y.horizon)):
            assert (u is None) == (w is None)
            for p, r in zip(u or (), w or ()):
                np.testing.assert_array_equal(p, r)
    if fail_every:
        assert a.counts['failed_one_step'] > 25  # (every 9th of 299 rows, per batch)


def test_overlap_must_be_a_boolean():
    with pytest.raises(ValueError, match='overlap'):
        load_config(CONFIG, overlap='no')


class StepResultOnly(PredictOnly):
    """``predict_step`` whose result carries a made-up constant error estimate (the
    calibration statistics must carry exactly what the prediction says)."""

    def __init__(self, pred):
        super().__init__(pred)
        self._step = pred.predict_step

    def predict_step(self, *args, **kw):
        import dataclasses

        out = self._step(*args, **kw)
        return dataclasses.replace(out, error_q=1e-3, error_v=1e-1)


def test_the_step_result_estimate_reaches_the_calibration():
    cfg = load_config(CONFIG, every=1, horizon_every=1, horizon=0.001, checkpoints=[],
                      max_samples=60)
    model = load_robot(cfg)
    a = replay(BAG, cfg, predictor=StepResultOnly(make_predictor(model, cfg.method)))
    b = replay(BAG, cfg, predictor=StepOnly(make_predictor(model, cfg.method)))
    assert a.work == b.work
    _assert_same_results(a, b)
    cal = a.one_step['calibration']['position']
    assert cal['count'] == a.counts['predictions_one_step'] == 59
    assert cal['ratio_max'] == pytest.approx(max(a.one_step['position']['max_abs']) / 1e-3)
    assert b.calibrated and a.calibrated
