# SPDX-License-Identifier: Apache-2.0
"""The replay's one-step fast path (``Predictor.predict_step``) gives what ``predict`` gives.

The bundled Solo-12 bag (floating base, odometry, 500 Hz JointTrajectory commands) is replayed
twice with the same HOP configuration: once with the predictor itself (one-step predictions
through ``predict_step``, no Trajectory) and once through a wrapper that exposes only
``predict`` (the generic path: ``predict`` + ``Trajectory.at``).
"""

from pathlib import Path

import numpy as np
import pytest

from dynamic_predictor.replay import load_config, load_robot, make_predictor, replay

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / 'bags' / 'solo12_float_pd'
CONFIG = ROOT / 'config' / 'replay_solo12_float_pd.yaml'


class PredictOnly:
    """The same predictor without ``predict_step``."""

    def __init__(self, pred):
        self.model = pred.model
        self.predict = pred.predict


@pytest.mark.parametrize('horizon, checkpoints', [(0.001, [0.001]), (0.005, [0.002, 0.005])])
def test_predict_step_path_equals_predict_path(horizon, checkpoints):
    cfg = load_config(CONFIG, every=1, horizon=horizon, checkpoints=checkpoints,
                      max_samples=120, trace_samples=50)
    model = load_robot(cfg)
    records = {'fast': [], 'generic': []}
    fast_pred = make_predictor(model, cfg.method)
    step, kinds = fast_pred.predict_step, []

    def spy(*args, **kw):
        out = step(*args, **kw)
        kinds.append(type(out).__name__)
        return out

    fast_pred.predict_step = spy
    fast = replay(BAG, cfg, predictor=fast_pred, sink=records['fast'].append)
    generic = replay(BAG, cfg, predictor=PredictOnly(make_predictor(model, cfg.method)),
                     sink=records['generic'].append)
    assert kinds == ['tuple'] * 119  # every one step took the fast path
    assert fast.counts == generic.counts
    assert fast.counts['predictions_one_step'] == 119 and not fast.warnings
    # the Newton work counters are the same solves
    assert fast.work == generic.work
    assert fast.solve_time['one_step']['count'] == generic.solve_time['one_step']['count']
    # predict_step and predict + Trajectory.at sum the final conversions in another order
    # (test_predict_step: 1e-13 rad, 1e-11 relative in v); errors are ~1e-5 here
    for key, atol in (('position', 1e-13), ('velocity', 1e-10)):
        for stat in ('max_abs', 'rmse', 'mean_abs', 'bias'):
            np.testing.assert_allclose(fast.one_step[key][stat], generic.one_step[key][stat],
                                       rtol=0, atol=atol)
            for hf, hg in zip(fast.horizon, generic.horizon):
                np.testing.assert_allclose(hf[key][stat], hg[key][stat], rtol=0, atol=atol)
    for k in ('t', 'q_rec', 'q_pred', 'v_pred', 't_h', 'qh_pred'):
        np.testing.assert_allclose(fast.traces[k], generic.traces[k], rtol=0, atol=1e-10)
    assert len(records['fast']) == len(records['generic']) == 119  # none at the last
    for a, b in zip(records['fast'], records['generic']):
        assert a.t0 == b.t0 and a.log_ns == b.log_ns
        if b.one_step is None:
            assert a.one_step is None
            continue
        assert a.one_step[0] == b.one_step[0]
        for x, y, tol in zip(a.one_step[1:], b.one_step[1:], (1e-13, 1e-10, 1e-9)):
            np.testing.assert_allclose(x, y, rtol=0, atol=tol)
        assert (a.horizon is None) == (b.horizon is None)
        if a.horizon is not None:
            np.testing.assert_array_equal(a.horizon[0], b.horizon[0])
            np.testing.assert_allclose(a.horizon[1], b.horizon[1], rtol=0, atol=1e-13)
            np.testing.assert_allclose(a.horizon[2], b.horizon[2], rtol=0, atol=1e-10)


def test_trajectory_returned_by_predict_step_is_used_like_predict():
    # predict_step returns predict()'s Trajectory when the step is not one fixed compiled
    # step (an input breakpoint inside it, a failed Newton solve): the replay takes it as is
    cfg = load_config(CONFIG, every=1, horizon=0.001, checkpoints=[], max_samples=40)
    model = load_robot(cfg)
    pred = make_predictor(model, cfg.method)
    pred.predict_step = (lambda q0, v0, dt, t0=0.0, torque=None, command=None:
                         pred.predict(q0, v0, dt, t0=t0, torque=torque, command=command))
    via_traj = replay(BAG, cfg, predictor=pred)
    fast = replay(BAG, cfg, predictor=make_predictor(model, cfg.method))
    assert via_traj.counts == fast.counts and via_traj.work == fast.work
    for key, atol in (('position', 1e-13), ('velocity', 1e-10)):
        np.testing.assert_allclose(via_traj.one_step[key]['max_abs'],
                                   fast.one_step[key]['max_abs'], rtol=0, atol=atol)
        np.testing.assert_allclose(via_traj.horizon[0][key]['rmse'],
                                   fast.horizon[0][key]['rmse'], rtol=0, atol=atol)
