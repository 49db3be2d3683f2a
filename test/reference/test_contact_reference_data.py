# SPDX-License-Identifier: Apache-2.0
"""The committed contact references (test/data/contact_reference_<case>.npz) are current,
consistent and reproducible.

Made by ``python scripts/make_contact_data.py`` (~8 min): MuJoCo RK4 at dt = 1e-5 with the
contact law in ``mjcb_passive`` and Richardson extrapolation against 2e-5; SciPy DOP853 at
rtol = atol = 1e-11 on ``pin.aba`` + ``contact_generalized_force`` over the whole case; SciPy
Radau at the same tolerance over a 50 ms window. Here: the files match the current case
definitions, the stored references agree, a short stretch of each is reproduced live from a
stored state, and the motion is what the scenario says (touch-down, settling, trot events).
"""

import json
import pathlib

import numpy as np
import pytest

from dynamic_predictor.reference.contact_cases import (TROT_CYCLES, contact_case_names,
                                                       get_contact_case)
from dynamic_predictor.reference.contact_reference import held_index

ROOT = pathlib.Path(__file__).resolve().parents[2]
DATA = ROOT / 'test' / 'data'

# Stored MuJoCo vs DOP853. DOP853 at rtol = atol = 1e-11 has a global error of order 1e-11
# (positions ~0.2 m); MuJoCo's stored error estimate (of its plain dt run, which Richardson
# improves on) is <= ~1e-10. Velocities carry the stiff contact transients (touch-down: the
# normal force rises by ~10 N within ~1 ms), where both errors are larger relative to the state.
AGREE_Q = 1e-10   # m / rad
AGREE_V = 1e-7    # m/s, rad/s
AGREE_F = 1e-4    # N, contact forces (k = 2e4-1e5 N/m times AGREE_Q, plus c times AGREE_V)
MJ_ERR = 1e-9     # MuJoCo's stored error estimate of its plain dt = 1e-5 run
# go2_trot: k = 1e5 N/m ground and 6 cm swings land harder (3x the impact speed of the stand):
# MuJoCo RK4 at dt = 1e-5 is less accurate there. Measured: error estimate 5.9e-7, Richardson
# vs DOP853 3.4e-10 m / 2.5e-7 m/s; bounds ~2-4x those: (MJ_ERR, AGREE_Q, AGREE_V)
LOOSER = {'go2_trot': (2e-6, 1e-9, 1e-6)}


def _bounds(name):
    return LOOSER.get(name, (MJ_ERR, AGREE_Q, AGREE_V))
# live reproduction windows: (start s, length s) -- solo12_stand and go2_stand over the
# touch-down (~5-7 ms), the trots over the first pair's touch-down / second pair's lift-off
# at 0.5 s
WINDOWS = {'solo12_stand': (0.0, 0.02), 'solo12_trot': (0.49, 0.02), 'go2_stand': (0.0, 0.02),
           'go2_trot': (0.49, 0.02)}
# actuator torque limits (N m) the references' PD must stay below (the predictor does not
# saturate): Solo-12's module peak torque, Go2's hip/thigh limit
TORQUE_LIMIT = {'solo12': 2.7, 'go2': 23.7}


def _load(name):
    path = DATA / f'contact_reference_{name}.npz'
    assert path.exists(), f'{path} missing: run python scripts/make_contact_data.py {name}'
    with np.load(path) as f:
        out = {k: f[k] for k in f.files}
    out['meta'] = json.loads(str(out['meta']))
    return out


def test_every_contact_case_has_data():
    assert not [n for n in contact_case_names()
                if not (DATA / f'contact_reference_{n}.npz').exists()]


@pytest.mark.parametrize('name', contact_case_names())
def test_data_match_the_case_and_references_agree(name):
    ref = _load(name)
    meta = ref['meta']
    case = get_contact_case(name)
    model = case.robot_model()
    # the scenario is unchanged: same command at the samples (to round-off: the feed-forward
    # comes from Pinocchio) and the same number of command samples
    np.testing.assert_array_equal(ref['t'], case.t_eval(meta['sample_rate']))
    k = [held_index(case.command, ti) for ti in ref['t']]
    for key in ('q_des', 'v_des', 'tau_ff', 'kp', 'kd'):
        np.testing.assert_allclose(ref[f'cmd_{key}'], getattr(case.command, key)[k],
                                   rtol=1e-12, atol=1e-14,
                                   err_msg='scenario changed: rerun make_contact_data.py')
    assert meta['command_samples'] == len(case.command.times)
    assert meta['contact']['params'] == vars(model.contact.params)
    assert meta['contact']['points'] == [[p.frame, list(p.offset)]
                                         for p in model.contact.points]
    np.testing.assert_allclose(ref['mj_q'][0], case.q0, rtol=0, atol=1e-15)
    mj_err, agree_q, agree_v = _bounds(name)
    assert np.max(ref['mj_err']) < mj_err  # the plain dt = 1e-5 run is already this accurate
    assert np.max(np.abs(ref['mj_q'] - ref['dop_q'])) < agree_q
    assert np.max(np.abs(ref['mj_v'] - ref['dop_v'])) < agree_v
    assert meta['agreement']['max_abs_force'] < AGREE_F
    # Radau (implicit, an independent method) over its window agrees with DOP853
    i0 = int(np.searchsorted(ref['t'], ref['radau_t'][0]))
    n = len(ref['radau_t'])
    assert np.max(np.abs(ref['radau_q'] - ref['dop_q'][i0:i0 + n])) < agree_q
    assert np.max(np.abs(ref['radau_v'] - ref['dop_v'][i0:i0 + n])) < agree_v


@pytest.mark.parametrize('name', contact_case_names())
def test_data_reproduced_over_a_short_window(name):
    """Restart both references from the stored states and reproduce the next 20 ms.

    DOP853 restarts at a command time exactly where the stored run restarted, from the same
    (normalized) state, so it repeats the stored computation (bit-identical here): only
    platform/library round-off can differ (1e-12 / 1e-10 allow for its growth over the
    touch-down). MuJoCo restarts from the Richardson value instead of the two underlying runs;
    measured differences 1e-14 m / 6e-13 m/s, allowed 1e-12 / 1e-10 (round-off growth again).
    The two live runs must also agree with each other (AGREE_Q, AGREE_V).
    """
    ref = _load(name)
    case = get_contact_case(name)
    model = case.robot_model()
    start, span = WINDOWS[name]
    i0 = int(round(start * ref['meta']['sample_rate']))
    i1 = i0 + int(round(span * ref['meta']['sample_rate'])) + 1
    t = ref['t'][i0:i1]
    dop = case.run_aba(t, model=model, q0=ref['dop_q'][i0], v0=ref['dop_v'][i0])
    assert dop.success, dop.message
    assert np.max(np.abs(dop.q - ref['dop_q'][i0:i1])) < 1e-12
    assert np.max(np.abs(dop.v - ref['dop_v'][i0:i1])) < 1e-10
    mj = case.run_mujoco(t, dt=1e-5, richardson=True, model=model, q0=ref['mj_q'][i0],
                         v0=ref['mj_v'][i0])
    assert mj.success, mj.message
    assert np.max(np.abs(mj.q - ref['mj_q'][i0:i1])) < 1e-12
    assert np.max(np.abs(mj.v - ref['mj_v'][i0:i1])) < 1e-10
    assert np.max(np.abs(mj.extra['contact_force'] - ref['mj_force'][i0:i1])) < AGREE_F
    _, agree_q, agree_v = _bounds(name)
    assert np.max(np.abs(mj.q - dop.q)) < agree_q
    assert np.max(np.abs(mj.v - dop.v)) < agree_v


# speeds (m/s, rad/s) left at the end of the standing cases: solo12 after 2 s only creeps
# (regularised friction cannot hold a tangential load: the feet slide at ~v_eps f_t / (mu f_n);
# ~1e-3 rad/s measured), go2 after 1 s still sways slowly under its light PD damping (~1e-2)
END_SPEED = {'solo12_stand': 2e-3, 'go2_stand': 2e-2}


@pytest.mark.parametrize('name', sorted(END_SPEED))
def test_stand_touches_down_and_comes_to_rest(name):
    ref = _load(name)
    f = ref['mj_force']
    weight = ref['meta']['motion']['weight']
    # released above the ground: the smooth law gives k eps exp(-clearance / eps) ~ 1e-8 N
    assert np.max(np.abs(f[0])) < 1e-6
    assert np.all(f[-1, :, 2] > 0.2 * weight / 4)  # standing on all four feet
    # at rest: the feet carry the weight (1 %: the remaining settling motion)
    assert np.sum(f[-1, :, 2]) == pytest.approx(weight, rel=1e-2)
    assert np.max(np.abs(ref['mj_v'][-1])) < END_SPEED[name]
    # the PD never needs more than the actuators' limits (the predictor does not saturate)
    assert ref['meta']['motion']['max_abs_actuator_torque'] < TORQUE_LIMIT[name.split('_')[0]]


@pytest.mark.parametrize('name', ['solo12_trot', 'go2_trot'])
def test_trot_lifts_and_lands_each_pair(name):
    from dynamic_predictor.model.contact import contact_point_states

    ref = _load(name)
    case = get_contact_case(name)
    model = case.robot_model()
    fz = ref['mj_force'][:, :, 2]
    loaded = fz > 0.05 * ref['meta']['motion']['weight'] / 4
    # every foot leaves the ground once per cycle and lands again
    lift_offs = np.sum(np.diff(loaded.astype(int), axis=0) == -1, axis=0)
    touch_downs = np.sum(np.diff(loaded.astype(int), axis=0) == 1, axis=0)
    assert np.all(lift_offs == TROT_CYCLES), lift_offs
    assert np.all(touch_downs >= TROT_CYCLES), touch_downs  # + the initial touch-down
    heights = np.array([contact_point_states(model, q, v)[0][:, 2]
                        for q, v in zip(ref['mj_q'], ref['mj_v'])])
    assert np.all(heights.max(axis=0) > 0.02)  # feet lift by more than 2 cm
    assert ref['meta']['motion']['max_abs_actuator_torque'] < TORQUE_LIMIT[name.split('_')[0]]
