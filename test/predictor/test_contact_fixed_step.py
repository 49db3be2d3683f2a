# SPDX-License-Identifier: Apache-2.0
"""Fixed-step predictions through foot touch-down and lift-off, with their error estimates.

The contact law's Taylor series in time has a small radius near a touch-down (softplus and
sigmoid poles at ``x = delta/eps = +-i pi``, regularised friction at ``|v_t| = +-i v_eps``,
:mod:`dynamic_predictor.model.contact`): a 1 ms step there is inaccurate whether or not Newton
converges. The engine's error test sees it (the companion method reads two more orders of the
series, and the tail test rejects a series that does not converge over the step) and takes
such steps as sub-steps; elsewhere the steps stay whole. References: the MuJoCo/SciPy contact
references of test/predictor/test_contact_predictor.py (test/data; they agree to ~1e-11).

Measured on the code as it is (fixed 1 ms output steps, default tolerances rtol 1e-6, atol
1e-8), max-norm of ``pin.difference`` at the 100 Hz reference samples:

==============  ==========  ===============  ===========
case            error       sub-stepped      CPU (s)
==============  ==========  ===============  ===========
solo12 stand    4.1e-10     11 of 2000       0.5
solo12 trot     6.4e-9      797 of 1100      1.6
go2 stand       1.8e-10     15 of 1000       0.3
go2 trot        4.3e-8      785 of 1100      1.7
==============  ==========  ===============  ===========

A sub-step still above tolerance at the finest level would end the prediction unpublished
(``PredictorConfig.max_sub_levels``); none is here.
"""

import pathlib

import numpy as np
import pytest

from dynamic_predictor import Predictor, PredictorConfig
from dynamic_predictor.reference.calibration import calibrate
from dynamic_predictor.reference.contact_cases import get_contact_case
from predictor_cases import max_position_error


DATA = pathlib.Path(__file__).parents[1] / 'data'
STEP = 1e-3     # s: the ROS node's / bag replay's fixed step and the command sample time
# case -> position tolerance: measured (module docstring) x ~10
ACCURACY = {'solo12_stand': 4e-9, 'solo12_trot': 6e-8, 'go2_stand': 2e-9,
            'go2_trot': 4e-7}


def _reference(name):
    return np.load(DATA / f'contact_reference_{name}.npz')


@pytest.mark.parametrize('name', sorted(ACCURACY))
def test_fixed_1ms_steps_through_contact_transitions(name):
    case = get_contact_case(name)
    ref = _reference(name)
    model = case.robot_model()
    traj = Predictor(model, PredictorConfig(step=STEP)).predict(case.q0, case.v0,
                                                                case.duration,
                                                                command=case.command)
    assert traj.success, traj.message
    qq, _ = traj.at(ref['t'])
    err_q = max_position_error(model, ref['dop_q'], qq)
    info = traj.info
    print(f"{name}: q {err_q:.2e}, {info['split_steps']} of {round(case.duration / STEP)} "
          f"output steps sub-stepped, {info['tail_rejections']} tail rejections, "
          f"{info['solve_time']:.2f} s")
    assert err_q < ACCURACY[name]
    # the output grid: every fixed step end is an output, nothing else
    n_grid = round(case.duration / STEP)
    np.testing.assert_allclose(traj.t, np.arange(n_grid + 1) * STEP, atol=1e-12)
    # sub-steps only where needed: some steps whole
    assert 0 < info['split_steps'] < n_grid
    # the error estimate against the references (judged where they can tell, their running
    # disagreement x 10)
    gap = np.array([np.abs(__import__('pinocchio').difference(model.pin_model, a, b)).max()
                    for a, b in zip(ref['dop_q'], ref['mj_q'])])
    ok, why = calibrate(model, traj, ref['t'], ref['dop_q'], gap).within_bounds()
    assert ok, why


def test_one_step_from_a_touch_down_is_split():
    """A single 1 ms step whose foot reaches the ground inside it is sub-stepped."""
    case = get_contact_case('solo12_trot')
    ref = _reference('solo12_trot')
    model = case.robot_model()
    pred = Predictor(model, PredictorConfig(step=STEP))
    # the steps that the trot's full prediction sub-stepped include every touch-down; take
    # each reference sample as a start and look for split one-step predictions
    split = 0
    for i in range(0, len(ref['t']) - 1):
        r = pred.predict_step(ref['dop_q'][i], ref['dop_v'][i], STEP, t0=float(ref['t'][i]),
                              command=case.command)
        assert r.success, r.message
        split += r.info['split_steps']
    assert split > 0
