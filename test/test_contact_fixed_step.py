# SPDX-License-Identifier: Apache-2.0
"""Fixed-step predictions through foot touch-down and lift-off: the contact step limiter.

The limiter (:mod:`dynamic_predictor.contact_limiter`) takes a fixed step as ``2**k`` sub-steps
where the contact law's Taylor series in time has a small radius (softplus/sigmoid poles at
``x = delta/eps = +-i pi``, regularised friction at ``|v_t| = +-i v_eps``). References: the
MuJoCo/SciPy contact references of test/test_contact_predictor.py (test/data, agree to ~1e-11).

Measured on 2026-12-16 (compiled engine, fixed h = 1 ms, rtol 1e-9, atol 1e-11; max-norm of
``pin.difference`` at the 100 Hz reference samples), position error and wall time:

==============  ==========================  ==============================  ============
case, method    without limiter             with limiter                    adaptive
==============  ==========================  ==============================  ============
stand p2q3g2    2.2e-4, 0.90 s              2.0e-10, 2.02 s (8 of 2000)
stand p3q4g3    8.9e-3, 1.06 s              1.3e-8, 2.21 s (8 of 2000)      6.8e-13, 7.5 s
trot  p2q3g2    fails at t = 0.666 s        3.9e-7, 1.83 s (148 of 1100)
trot  p3q4g3    fails at t = 0.466 s        3.1e-5, 4.79 s (161 of 1100)    7.4e-12, 23 s
==============  ==========================  ==============================  ============

go2 (k = 1e5 N/m, 500 Hz commands), p2q3g2 with the limiter: stand 2.7e-9 (7 of 1000 steps
limited, 0.4 s), trot 1.2e-5 (220 of 1100, 1.9 s); the trot misses 1e-6 like solo12's p3q4g3.

(wall time of the prediction, one process on a shared 2-core machine; in brackets the fixed
steps the limiter sub-stepped; adaptive: p3q4g3 at rtol 1e-9.) The limiter costs ~0.55 ms
per fixed step on solo12 (order-0 kernel call for the step-start acceleration, chart
conversion, forward kinematics of the feet), about one compiled p2q3 step; the sub-steps
themselves are a small part (76 of 2068 steps on stand).

trot p3q4g3 misses the 1e-6 target: its error grows in steps the limiter leaves whole (radius
estimate >= 8 ms, e.g. t = 8 ms, 0.47 s) and in one touch-down (t = 0.688 s) where even 2**7
sub-steps do not help, with Newton failures and split steps in stance (88 per run) that p2q3g2
does not have; the cause is not the contact radius (open; see the report of branch
contact-step). With the limiter it reaches 5.3e-6 at h = 0.5 ms and 2.4e-7 at 0.25 ms (1e-4
without), and on stand 1.3e-8 / 1.0e-10 / 5.7e-11 at 1 / 0.5 / 0.25 ms: a step-size error of
p3q4g3 in stance (stiff, nonlinear regularised friction) rather than a touch-down one. Its
tolerance below guards the measured value, not the target.
"""

import pathlib

import numpy as np
import pytest

from dynamic_predictor import Predictor, PredictorConfig
from dynamic_predictor.contact_limiter import MAX_LEVEL, ContactStepLimiter
from dynamic_predictor.model.contact import contact_point_states
from dynamic_predictor.reference.contact_cases import get_contact_case
from predictor_cases import max_position_error


DATA = pathlib.Path(__file__).parent / 'data'
STEP = 1e-3     # s: the ROS node's / bag replay's fixed step and the command sample time
# (case, p, q) -> (position tolerance, velocity tolerance): measured (module docstring) x 5-10
ACCURACY = {
    ('solo12_stand', 2, 3): (2e-9, 2e-6),      # measured 2.0e-10, 1.8e-7
    ('solo12_stand', 3, 4): (1e-7, 6e-6),      # measured 1.3e-8, 6.2e-7
    ('solo12_trot', 2, 3): (2e-6, 2e-3),       # measured 3.9e-7, 3.5e-4
    ('solo12_trot', 3, 4): (1e-4, 5e-2),       # measured 3.1e-5, 9.6e-3 (target missed)
    # go2 (k = 1e5 N/m ground, 500 Hz commands: two fixed steps per command sample)
    ('go2_stand', 2, 3): (3e-8, 5e-6),         # measured 2.7e-9, 5.6e-7
    ('go2_trot', 2, 3): (1e-4, 5e-2),          # measured 1.2e-5, 7.7e-3 (target 1e-6 missed)
}
AGREE_RTOL = 1e-12  # engines: same sub-steps; only the order of floating-point operations differs
#   (see test_compiled_stepper.py); measured <= 3.8e-14 relative on the windows below
EVENT_WINDOW = 0.02   # s: limited steps lie within this of a touch-down / lift-off


def _config(p, q, step=STEP, **kw):
    return PredictorConfig(p=p, q=q, integrals=p, step=step, rtol=1e-9, atol=1e-11, **kw)


def _reference(name):
    return np.load(DATA / f'contact_reference_{name}.npz')


def _limited_step_times(traj):
    """Start times of the fixed steps the limiter sub-stepped (pieces shorter than STEP)."""
    return np.array(sorted({np.floor(t0 / STEP + 1e-6) * STEP for t0, h, _, _ in traj._pieces
                            if h < STEP * (1 - 1e-9)}))


@pytest.mark.parametrize('name,p,q', list(ACCURACY), ids=[f'{n}-p{p}q{q}' for n, p, q in ACCURACY])
def test_fixed_1ms_steps_through_contact_transitions(name, p, q):
    case = get_contact_case(name)
    ref = _reference(name)
    model = case.robot_model()
    traj = Predictor(model, _config(p, q)).predict(case.q0, case.v0, case.duration,
                                                   command=case.command)
    assert traj.success, traj.message
    qq, vv = traj.at(ref['t'])
    err_q = max_position_error(model, ref['dop_q'], qq)
    err_v = float(np.max(np.abs(vv - ref['dop_v'])))
    info = traj.info
    print(f'{name} p{p}q{q}: q {err_q:.2e} v {err_v:.2e}, {info["contact_limited_steps"]} '
          f'limited steps, {info["contact_substeps"]} sub-steps, {info["solve_time"]:.2f} s')
    tol_q, tol_v = ACCURACY[name, p, q]
    assert err_q < tol_q and err_v < tol_v
    # the output grid: every fixed step end is a sample; the sub-steps add samples
    n_grid = round(case.duration / STEP)
    assert info['steps'] == n_grid - info['contact_limited_steps'] + info['contact_substeps']
    assert np.all(np.isin(np.round(np.arange(1, n_grid + 1) * STEP, 12), np.round(traj.t, 12)))


def test_without_limiter_the_touch_down_is_inaccurate():
    """The limiter is what makes the stand case accurate at 1 ms (measured 2.2e-4 without)."""
    case = get_contact_case('solo12_stand')
    ref = _reference('solo12_stand')
    model = case.robot_model()
    traj = Predictor(model, _config(2, 3, contact_limit=False)).predict(
        case.q0, case.v0, case.duration, command=case.command)
    assert traj.info['contact_limited_steps'] == 0
    if traj.success:
        assert max_position_error(model, ref['dop_q'], traj.at(ref['t'])[0]) > 1e-5


def _contact_events(model, ref):
    """Times (midpoints of 100 Hz samples) where a foot crosses the ground plane, and the
    linearly extrapolated crossings (touch-down or lift-off) after the last sample."""
    states = [contact_point_states(model, q, v) for q, v in zip(ref['dop_q'], ref['dop_v'])]
    deltas = np.array([-p[:, 2] for p, _ in states])
    t = ref['t']
    cross = np.any(np.sign(deltas[1:]) != np.sign(deltas[:-1]), axis=1)
    p_end, v_end = states[-1]
    with np.errstate(divide='ignore'):
        t_cross = -p_end[:, 2] / v_end[:, 2]      # to the plane at the last velocity
    later = t[-1] + t_cross[t_cross > 0]
    return np.concatenate([0.5 * (t[1:] + t[:-1])[cross], later])


@pytest.mark.parametrize('name', ['solo12_stand', 'solo12_trot'])
def test_limiter_engages_only_near_contact_transitions(name):
    """Limited steps lie near touch-downs / lift-offs (within EVENT_WINDOW: the radius shrinks
    as a foot approaches, and friction transients follow a touch-down); they are few."""
    case = get_contact_case(name)
    ref = _reference(name)
    model = case.robot_model()
    horizon = 0.1 if name == 'solo12_stand' else case.duration
    traj = Predictor(model, _config(2, 3)).predict(case.q0, case.v0, horizon,
                                                   command=case.command)
    assert traj.success
    limited = _limited_step_times(traj)
    events = _contact_events(model, ref)
    assert len(limited) == traj.info['contact_limited_steps'] >= 1
    assert len(events) >= 1
    dist = np.min(np.abs(limited[:, None] - events[None, :]), axis=1)
    assert np.all(dist < EVENT_WINDOW), limited[dist >= EVENT_WINDOW]
    # measured: stand 8 of 100 steps (all before 15 ms: touch-down at ~7 ms), trot 148 of
    # 1100 (13 %)
    assert traj.info['contact_limited_steps'] <= 0.2 * round(horizon / STEP)


def _window_start(name, t0):
    case = get_contact_case(name)
    ref = _reference(name)
    i = int(np.argmin(np.abs(ref['t'] - t0)))
    return case, float(ref['t'][i]), ref['dop_q'][i], ref['dop_v'][i]


@pytest.mark.parametrize('name,t0,horizon,step', [('solo12_stand', 0.0, 0.02, STEP),
                                                  ('solo12_trot', 0.45, 0.02, STEP),
                                                  ('solo12_trot', 0.45, 0.02, STEP / 4)])
def test_engines_agree_through_touch_down(name, t0, horizon, step):
    """Both engines take the same sub-steps (the limiter sees the same step-start state);
    with 4 fixed steps per command sample also the same whole-segment runs where nothing
    limits."""
    case, t0, q0, v0 = _window_start(name, t0)
    model = case.robot_model()
    out = {}
    for engine in ('python', 'compiled'):
        out[engine] = Predictor(model, _config(2, 3, step, engine=engine)).predict(
            q0, v0, horizon, t0=t0, command=case.command)
    a, b = out['python'], out['compiled']
    assert a.success and b.success
    assert a.info['contact_limited_steps'] >= 1
    for key in ('steps', 'contact_limited_steps', 'contact_substeps', 'split_steps'):
        assert a.info[key] == b.info[key], key
    np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-15)
    for x, y in ((a.q, b.q), (a.v, b.v)):
        assert np.max(np.abs(x - y)) <= AGREE_RTOL * max(1.0, np.max(np.abs(x)))


def test_models_without_contact_are_unchanged():
    """No contact model: no limiter, and the trajectory is bitwise that of contact_limit=False
    (the code path of the predictor before the limiter existed)."""
    case = get_contact_case('solo12_stand')
    model = case.robot_model()
    model.set_contact(None)
    trajs = []
    for limit in (True, False):
        pred = Predictor(model, _config(2, 3, contact_limit=limit))
        trajs.append(pred.predict(case.q0, case.v0, 0.05, command=case.command))
        assert pred._limiter is None
    a, b = trajs
    assert a.success and b.success
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.v, b.v)
    assert a.info['contact_limited_steps'] == a.info['contact_substeps'] == 0


def test_limiter_radii():
    """The radius argument on hand-made states: a foot at the smoothing zone moving at v has
    r = eps pi / v; far above the ground and at rest nothing limits."""
    case = get_contact_case('solo12_stand')
    model = case.robot_model()
    lim = ContactStepLimiter(model)
    eps = model.contact.params.smoothing
    p, pd, _ = lim.point_states(case.q0, case.v0)
    height = float(np.min(p[:, 2]))
    assert height > 10 * eps          # the stand case starts in the air
    q = case.q0.copy()
    q[2] -= height                    # lowest foot exactly on the plane
    v = np.zeros(model.nv)
    v[2] = -0.5                       # whole robot moving down at 0.5 m/s
    r_n, _ = lim.radii(q, v, None, 1e-6)
    assert r_n == pytest.approx(eps * np.pi / 0.5, rel=1e-6)
    n_sub = lim.substeps(q, v, None, STEP)
    assert n_sub == 2 ** MAX_LEVEL or STEP / n_sub <= lim.rho * r_n < 2 * STEP / n_sub
    assert lim.substeps(case.q0, np.zeros(model.nv), None, STEP) == 1
