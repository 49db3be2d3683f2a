# SPDX-License-Identifier: Apache-2.0
"""The HOP predictor with foot-ground contact against the independent contact references.

References (test/data/contact_reference_<case>.npz, ``python scripts/make_contact_data.py``):
MuJoCo RK4 at dt = 1e-5 with Richardson and the law in ``mjcb_passive``, and SciPy DOP853 at
rtol = atol = 1e-11 on ``pin.aba`` + ``contact_generalized_force``; they agree to ~1e-13 m
/ rad (see each file's meta). The predictor gets the case's zero-order-hold
:class:`~dynamic_predictor.inputs.CommandSchedule` -- the very samples the references'
plant applied -- and the robot config ``solo12_ground`` with its ``contact`` section.

Methods. solo12_stand: p = 3, q = 4, g = 3 (order 7, L-stable) at a fixed h = 0.25 ms (4 steps
per 1 ms command sample, so steps never straddle a command); the engine's error control cuts a
step into sub-steps where its local error estimate exceeds the tolerance (near touch-down).
solo12_trot: the same method with adaptive steps (rtol 1e-9): its touch-downs at ~0.87 m/s
sweep the softplus argument delta / eps by ~2.2 per 0.25 ms step, close to the series' radius
of convergence (|x| < sqrt(x0^2 + pi^2) around the step start's argument x0), where the
estimate, not a fixed step, decides the step size; fixed 1 ms steps through the same
transitions: test/predictor/test_contact_fixed_step.py.

Tolerances, from measured errors (max-norm of ``pin.difference`` at the 100 Hz reference
samples, 2026-12-16): stand 5.7e-11 m/rad and 4.0e-8 (velocity), bound 10x (plain fixed
steps: 2.2e-8 and 5.1e-6, the touch-down transient truncated at order 7 with h = 0.25 ms);
trot 7.4e-12 and 4.4e-10, bound ~13x. For
scale: in stance the penetration is the law's static answer m g / (n k) = 0.31 mm (4 feet), so
a contact force wrong by 0.01 % already shifts it by 3e-8 m -- any wrong contact term fails.
"""

import pathlib

import numpy as np
import pytest

from dynamic_predictor.reference.contact_cases import get_contact_case
from predictor_cases import max_position_error

DATA = pathlib.Path(__file__).parents[1] / 'data'


STEP = 2.5e-4   # s, fixed step of the stand case (module docstring)
# (fixed step or None, position tolerance m/rad, velocity tolerance) per case, measured x 10
CASES = {'solo12_stand': (STEP, 6e-10, 4e-7), 'solo12_trot': (None, 1e-10, 5e-9)}


def _predictor(model, step=STEP):
    from dynamic_predictor.predictor import Predictor, PredictorConfig
    return Predictor(model, PredictorConfig(p=3, q=4, integrals=3, step=step, rtol=1e-9,
                                            atol=1e-11))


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
    step, tol_q, tol_v = CASES[name]
    traj = _predictor(model, step).predict(case.q0, case.v0, case.duration,
                                           command=case.command)
    assert traj.success, traj.message
    q, v = traj.at(ref['t'])
    err_dop = max_position_error(model, ref['dop_q'], q)
    err_mj = max_position_error(model, ref['mj_q'], q)
    ref_gap = max_position_error(model, ref['dop_q'], ref['mj_q'])
    err_v = np.max(np.abs(v - ref['dop_v']))
    print(f'{name}: vs DOP853 {err_dop:.2e}, vs MuJoCo {err_mj:.2e} (references '
          f'{ref_gap:.1e}), velocity {err_v:.2e}')
    assert err_dop < tol_q, f'vs DOP853: {err_dop:.2e} (tolerance {tol_q:.0e})'
    assert err_mj < tol_q + 2 * ref_gap, f'vs MuJoCo: {err_mj:.2e} (references {ref_gap:.1e})'
    assert err_v < tol_v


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
    # measured 4e-16 m (height) and 7e-15 (all coordinates): settled, no touch-down in the
    # window, so only rounding and the references' ~1e-13 gap remain; bound 1e-11 (>= 100x)
    assert abs(q[2] - ref['mj_q'][-1, 2]) < 1e-11
    assert max_position_error(model, ref['mj_q'][-1:], q[None]) < 1e-11
