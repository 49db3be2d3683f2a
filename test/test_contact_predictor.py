# SPDX-License-Identifier: Apache-2.0
"""The HOP predictor with foot-ground contact against the independent contact references.

References (test/data/contact_reference_<case>.npz, ``python scripts/make_contact_data.py``):
MuJoCo RK4 at dt = 1e-5 with Richardson and the law in ``mjcb_passive``, and SciPy DOP853 at
rtol = atol = 1e-11 on ``pin.aba`` + ``contact_generalized_force``; they agree to ~1e-13 m
/ rad (see each file's meta). The predictor gets the case's zero-order-hold
:class:`~dynamic_predictor.inputs.CommandSchedule` -- the very samples the references'
plant applied -- and the robot config ``solo12_ground`` with its ``contact`` section.

NOT RUN before the kernel branch (contact-kernel, issue 8) is merged: until the compiled
kernel implements the contact terms the whole module is skipped (the gate below looks for
contact support in ``dynamic_predictor.model.kernel``). The tolerances are a-priori bounds
with their reasons; tighten them to ~10x the measured errors after the first run.

Method: p = 3, q = 4, g = 3 (order 7, L-stable) at a fixed h = 0.25 ms (4 steps per 1 ms
command sample, so steps never straddle a command). Why 0.25 ms: at touch-down (feet at
~0.37 m/s in solo12_stand) the softplus argument delta / eps sweeps ~0.9 per step; the series
of softplus converges within |x| < pi of its argument, so a step covers ~0.3 of the radius
and the order-7 truncation is ~0.3^8 ~ 7e-5 of the force change over that one step (~1e-2 N
s of impulse), i.e. ~1e-8 m of position -- far below the tolerance. If touch-down limits the
accuracy, halve STEP (8 steps per command). The fast contact modes (shank on the ground
~1e3 rad/s, regularised friction ~1e4 1/s, real and decaying) are damped by the L-stable
step as in the references.

Tolerance 1e-6 (m / rad, max-norm of ``pin.difference`` at the 100 Hz reference samples):
in stance the penetration is the law's static answer m g / (n k) = 0.31 mm (4 feet) / 0.61 mm
(2 feet); a contact force wrong by a fraction r shifts it by r x 0.31 mm, so 1e-6 fails any
contact term off by more than ~0.3 %, while leaving ~10x room above the expected
truncation error.
"""

import inspect
import pathlib

import numpy as np
import pytest

import dynamic_predictor.model.kernel as kernel_module
from dynamic_predictor.reference.contact_cases import get_contact_case
from predictor_cases import max_position_error

DATA = pathlib.Path(__file__).parent / 'data'


def _kernel_has_contact():
    return 'contact' in inspect.getsource(kernel_module)


pytestmark = pytest.mark.skipif(
    not _kernel_has_contact(),
    reason='the compiled Taylor kernel has no contact terms yet (branch contact-kernel, '
           'issue 8); runs once it is merged')

STEP = 2.5e-4   # s, see the module docstring
TOL = 1e-6      # m / rad, see the module docstring


def _predictor(model):
    from dynamic_predictor.predictor import Predictor, PredictorConfig
    return Predictor(model, PredictorConfig(p=3, q=4, integrals=3, step=STEP))


def _reference(name):
    path = DATA / f'contact_reference_{name}.npz'
    assert path.exists(), f'{path} missing: run python scripts/make_contact_data.py {name}'
    return np.load(path)


@pytest.mark.parametrize('name', ['solo12_stand', 'solo12_trot'])
def test_contact_prediction_against_references(name):
    """solo12_stand over 2 s (touch-down, settling); solo12_trot over 1.1 s (two gait
    cycles: four lift-offs and four touch-downs)."""
    case = get_contact_case(name)
    ref = _reference(name)
    model = case.robot_model()
    assert model.contact is not None
    traj = _predictor(model).predict(case.q0, case.v0, case.duration, command=case.command)
    assert traj.success, traj.message
    q, v = traj.at(ref['t'])
    err_dop = max_position_error(model, ref['dop_q'], q)
    err_mj = max_position_error(model, ref['mj_q'], q)
    ref_gap = max_position_error(model, ref['dop_q'], ref['mj_q'])
    assert err_dop < TOL, f'vs DOP853: {err_dop:.2e} (tolerance {TOL:.0e})'
    assert err_mj < TOL + 2 * ref_gap, f'vs MuJoCo: {err_mj:.2e} (references {ref_gap:.1e})'
    # velocities: the contact transients reach ~0.4 m/s; 1e-4 m/s is 0.03 % of that
    assert np.max(np.abs(v - ref['dop_v'])) < 1e-4


def test_stand_settles_to_the_laws_equilibrium():
    """After 2 s the robot is nearly at rest on its feet (only a frictional creep of ~1e-3
    rad/s is left): base height and attitude are set by the static balance of the law, not
    by the transient, so a prediction restarted from the reference state must match tightly."""
    case = get_contact_case('solo12_stand')
    ref = _reference('solo12_stand')
    assert np.max(np.abs(ref['mj_v'][-1])) < 2e-3  # the reference has (nearly) settled
    model = case.robot_model()
    t0 = float(ref['t'][-11])  # restart 0.1 s before the end from the reference state
    traj = _predictor(model).predict(ref['mj_q'][-11], ref['mj_v'][-11], 0.1, t0=t0,
                                     command=case.command)
    assert traj.success, traj.message
    _, q, _ = traj.final_state()
    # 1e-8 m: 3e-5 of the static penetration; the restart removes the touch-down error
    assert abs(q[2] - ref['mj_q'][-1, 2]) < 1e-8
    assert max_position_error(model, ref['mj_q'][-1:], q[None]) < 1e-7
